//! What one lab clip costs between the camera's save and the protocol's next step: a clip of
//! lab-like frames (1024 x 1024, 12-bit packed as a VEO saves them, 4711 spheres of 9.5 px
//! on the plate, moving 0.1 px per axis per frame) written as a .cine file, then read and
//! located by the lab camera's own path (`kovacs_drivers::lab::phantom::read_clip`: read,
//! unpack, black and white levels, locate, SHA-256 of the file) and turned into per-frame T
//! and K by the daemon's (`kovacs_run::measure::frames::measured`: link, noise floor,
//! moments). Printed per stage in ms per frame, and the time of the lab's 1.5 s clip
//! (1500 frames) at that rate, on 1 and 2 locating threads.
//!
//! ```text
//! cargo bench -p kovacs-run --bench clip                       # 200 frames
//! KOVACS_CLIP_FRAMES=1500 cargo bench -p kovacs-run --bench clip
//! KOVACS_CLIP_REDETECT=1 cargo bench -p kovacs-run --bench clip   # every frame in full
//! ```
//!
//! `KOVACS_CLIP_REDETECT` sets the camera's `redetect_every` (default: the config's, 10).
//!
//! The file lives in the system's temporary folder while the bench runs (1.5 MB a frame) and
//! is read from the page cache, as a clip just saved to a local disk would be; from a network
//! share the reading adds the share's time.

use kovacs_drivers::cine::{CineFile, CineSpec, CineTime, CineWriter, Image, PhantomConfig};
use kovacs_drivers::lab::phantom::{PhantomFolderConfig, read_clip};
use kovacs_run::measure::frames::measured;
use kovacs_sim::render::{Region, RenderConfig, Renderer, jitter_discs, random_discs};
use std::path::Path;
use std::time::Instant;

const D: f64 = 9.5;
const LAB_CLIP: f64 = 1500.0;

fn main() {
    let frames: usize = std::env::var("KOVACS_CLIP_FRAMES")
        .ok()
        .map(|v| v.parse().expect("KOVACS_CLIP_FRAMES: a number of frames"))
        .unwrap_or(200);
    assert!(frames >= 4, "KOVACS_CLIP_FRAMES: at least 4");
    let dir = std::env::temp_dir().join(format!("kovacs-clip-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("clip.cine");
    let redetect: Option<usize> = std::env::var("KOVACS_CLIP_REDETECT").ok().map(|v| {
        v.parse()
            .expect("KOVACS_CLIP_REDETECT: frames between full locates")
    });
    let t0 = Instant::now();
    write_clip(&path, frames);
    let size = std::fs::metadata(&path).unwrap().len();
    println!(
        "{frames} frames of 1024x1024 packed 12-bit, {:.0} MB, rendered and written in {:.1} s; load: {}",
        size as f64 / 1e6,
        t0.elapsed().as_secs_f64(),
        std::fs::read_to_string("/proc/loadavg")
            .unwrap_or_default()
            .trim()
    );

    // Reading alone: the file's frames through the levels, nothing located.
    let t = Instant::now();
    let mut file = CineFile::open(&path).unwrap();
    for i in 0..file.frame_count() {
        std::hint::black_box(file.read_frame_by_levels(i).unwrap());
    }
    let read = t.elapsed().as_secs_f64() / frames as f64;
    println!("read, unpack and levels alone: {:.2} ms/frame", read * 1e3);

    for threads in [1, 2] {
        let mut config = lab_camera(&dir, threads);
        if let Some(r) = redetect {
            config.redetect_every = r;
            config.validate().unwrap();
        }
        println!("redetect_every {}", config.redetect_every);
        let t = Instant::now();
        let clip = read_clip(&config, &path, frames as u64, 0.0).unwrap();
        let camera = t.elapsed().as_secs_f64() / frames as f64;
        let located: usize = clip
            .frames
            .iter()
            .map(|f| match &f.data {
                kovacs_drivers::FrameData::Located(l) => l.x_px.len(),
                _ => 0,
            })
            .sum();
        let t = Instant::now();
        let m = measured(clip).unwrap();
        let analysis = t.elapsed().as_secs_f64() / frames as f64;
        let with_t = m
            .clip
            .frames
            .iter()
            .filter(|f| matches!(f.data, kovacs_drivers::FrameData::Moments(_)))
            .count();
        let total = camera + analysis;
        println!(
            "threads {threads}: camera (read, locate, SHA-256) {:.2} ms/frame, analysis (link, \
             T, K) {:.2} ms/frame, total {:.2} ms/frame = {:.0} frames/s; a 1500-frame clip \
             {:.1} s; {:.0} spheres located per frame, {with_t} intervals with T",
            camera * 1e3,
            analysis * 1e3,
            total * 1e3,
            1.0 / total,
            total * LAB_CLIP,
            located as f64 / frames as f64,
        );
        println!(
            "RESULT threads={threads} read_ms={:.3} camera_ms={:.3} analysis_ms={:.3} total_ms={:.3} clip1500_s={:.2}",
            read * 1e3,
            camera * 1e3,
            analysis * 1e3,
            total * 1e3,
            total * LAB_CLIP
        );
    }
    std::fs::remove_dir_all(&dir).ok();
}

/// The lab's camera section as a rig file would give it, with `threads` locating threads.
fn lab_camera(folder: &Path, threads: usize) -> PhantomFolderConfig {
    let text = format!(
        "folder = {folder:?}\npixel_size = 2.50792e-4\nsphere_diameter = {D}\n\
         sphere_mass = 5.55e-5\nthreads = {threads}\n"
    );
    let config: PhantomFolderConfig = toml::from_str(&text).unwrap();
    config.validate().unwrap();
    config
}

/// Lab-like frames, each the previous one's spheres moved by N(0, 0.1 px) per axis, saved
/// as the Phantom's software saves a 12-bit clip.
fn write_clip(path: &Path, frames: usize) {
    let renderer = Renderer::new(RenderConfig::default()).unwrap();
    let region = Region::Plate {
        cx: 511.5,
        cy: 511.5,
        radius: 512.0,
    };
    let (mut xs, mut ys) = random_discs(region, 4711, D, 11);
    let camera = PhantomConfig {
        pre_trigger_frames: 0,
        post_trigger_frames: frames as u32,
        ..PhantomConfig::default()
    };
    let mut spec = CineSpec::recording(&camera, 1024, 1024, 12).unwrap().pack();
    spec.real_bits = 12;
    spec.trigger_time = CineTime::default();
    let mut writer = CineWriter::create(path, spec.clone()).unwrap();
    for i in 0..frames {
        if i > 0 {
            (xs, ys) = jitter_discs(&xs, &ys, 0.1, D, 100 + i as u64);
        }
        let img = renderer.render(&xs, &ys, i as u64);
        assert_eq!(img.bit_depth, 12, "the lab renderer's depth");
        let image = Image {
            width: img.width as u32,
            height: img.height as u32,
            bits: 12,
            pixels: img.pixels,
        };
        writer
            .write_frame(&image, spec.nominal_time(i as u32))
            .unwrap();
    }
    writer.finish().unwrap();
}
