//! The Phantom's clip folder: the driver finds the clip the trigger made, refuses clips that
//! are not usable (wrong rate, truncated, late or missing), waits for one still being written,
//! leaves other recordings' clips alone, and returns the located spheres where they were
//! drawn, with the file referenced by its SHA-256 (checked against coreutils' `sha256sum`).

use kovacs_drivers::cine::{CineSpec, CineTime, CineWriter, Image, PhantomConfig};
use kovacs_drivers::lab::{PhantomFolderCamera, PhantomFolderConfig};
use kovacs_drivers::{Camera, ErrorKind, FrameData, Hertz};
use kovacs_sim::render::{RenderConfig, Renderer};
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

const FPS: f64 = 1000.0;

fn folder(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("kovacs-phantom-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn config(dir: &Path) -> PhantomFolderConfig {
    let mut c: PhantomFolderConfig = toml::from_str(&format!(
        r#"
        folder = "{}"
        pixel_size = 2.5e-4
        sphere_diameter = 9.5
        sphere_mass = 5.55e-5
        search_range = 4.0
        save_timeout = 1.0
        clock_tolerance = 0.2
        poll_interval = 0.01
        recording = {{ fps = 1000.0, pre_trigger_frames = 3, post_trigger_frames = 200 }}
        "#,
        dir.display()
    ))
    .unwrap();
    c.validate().unwrap();
    c.threads = 1;
    c
}

/// Four spheres on a 96 x 80 frame, each moving 0.05 px per frame along x (clear of the
/// edges over the 200 frames).
fn truth(frame: i64) -> (Vec<f64>, Vec<f64>) {
    let dx = 0.05 * frame as f64;
    (
        vec![20.0 + dx, 50.2 + dx, 30.7 + dx, 62.4 + dx],
        vec![20.0, 22.5, 50.3, 55.1],
    )
}

fn now_unix() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
}

/// The `pre` + `post` frames of a clip: rendered apart from the writing, so that a test can
/// render before it arms the camera and keep only the (fast) writing between its trigger and
/// its stop, as a camera that has its images when it saves them.
fn images(pre: u32, post: u32) -> Vec<Image> {
    let renderer = Renderer::new(RenderConfig {
        width: 96,
        height: 80,
        ..RenderConfig::default()
    })
    .unwrap();
    (0..pre + post)
        .map(|i| {
            let number = i64::from(i) - i64::from(pre);
            let (xs, ys) = truth(number);
            Image {
                width: 96,
                height: 80,
                bits: 16,
                pixels: renderer.render(&xs, &ys, 7 + u64::from(i)).pixels,
            }
        })
        .collect()
}

/// Writes a clip of `pre` + `post` frames at `fps`, triggered at `trigger` (Unix seconds).
fn write_clip(path: &Path, fps: f64, pre: u32, post: u32, trigger: f64) {
    write_images(path, fps, pre, post, trigger, &images(pre, post));
}

fn write_images(path: &Path, fps: f64, pre: u32, post: u32, trigger: f64, images: &[Image]) {
    let camera = PhantomConfig {
        pre_trigger_frames: pre,
        post_trigger_frames: post,
        fps: Hertz::new(fps).unwrap(),
    };
    let mut spec = CineSpec::recording(&camera, 96, 80, 16).unwrap();
    spec.real_bits = 12;
    spec.trigger_time = CineTime::from_secs_f64(trigger).unwrap();
    let mut w = CineWriter::create(path, spec.clone()).unwrap();
    for (i, image) in (0..).zip(images) {
        w.write_frame(image, spec.nominal_time(i)).unwrap();
    }
    w.finish().unwrap();
}

fn fps() -> Hertz {
    Hertz::new(FPS).unwrap()
}

#[tokio::test]
async fn the_triggered_clip_is_found_located_and_referenced() {
    let dir = folder("found");
    // A clip of an earlier recording, there before the arming: never taken.
    write_clip(&dir.join("old.cine"), FPS, 0, 100, now_unix() - 30.0);
    let (other, ours) = (images(0, 100), images(3, 200));
    let mut cam = PhantomFolderCamera::new(config(&dir)).unwrap();
    cam.start(fps()).await.unwrap();
    let trigger = now_unix();
    tokio::time::sleep(Duration::from_millis(40)).await;
    // Another recording's clip saved meanwhile (triggered long before): left alone.
    write_images(&dir.join("other.cine"), FPS, 0, 100, trigger - 10.0, &other);
    let path = dir.join("clip.cine");
    write_images(&path, FPS, 3, 200, trigger, &ours);
    let clip = cam.stop().await.unwrap();

    let source = clip.source.as_ref().expect("the clip names its file");
    assert_eq!(Path::new(&source.path), path);
    assert_eq!(source.size, std::fs::metadata(&path).unwrap().len());
    assert_eq!(source.frames_in_file, 203);
    assert!((source.trigger_unix_s - trigger).abs() < 1e-6);
    let sum = std::process::Command::new("sha256sum")
        .arg(&path)
        .output()
        .expect("coreutils' sha256sum");
    let sum = String::from_utf8(sum.stdout).unwrap();
    assert_eq!(sum.split_whitespace().next().unwrap(), source.sha256);

    // Frames from the trigger on (the 3 pre-trigger ones skipped), at least to the stop.
    assert_eq!(clip.fps, FPS);
    assert!(
        clip.frames.len() >= 40 && clip.frames.len() <= 200,
        "{}",
        clip.frames.len()
    );
    for (k, f) in clip.frames.iter().enumerate() {
        assert_eq!(f.index, k as u64);
        assert!((f.t - k as f64 / FPS).abs() < 1e-12);
        let FrameData::Located(l) = &f.data else {
            panic!("frame {k} is not located: {:?}", f.data);
        };
        assert_eq!((l.width, l.height), (96, 80));
        assert_eq!(l.pixel_size_m, 2.5e-4);
        assert_eq!(l.search_range_px, 4.0);
        let (xs, ys) = truth(k as i64);
        assert_eq!(l.x_px.len(), 4, "frame {k}: {l:?}");
        for (x, y) in xs.iter().zip(&ys) {
            let best = l
                .x_px
                .iter()
                .zip(&l.y_px)
                .map(|(&a, &b)| ((f64::from(a) - x).powi(2) + (f64::from(b) - y).powi(2)).sqrt())
                .fold(f64::INFINITY, f64::min);
            assert!(
                best < 0.1,
                "frame {k}: sphere at ({x}, {y}) found {best} px off"
            );
        }
    }
}

#[tokio::test]
async fn a_clip_at_another_rate_is_refused_naming_both() {
    let dir = folder("rate");
    let mut cam = PhantomFolderCamera::new(config(&dir)).unwrap();
    cam.start(fps()).await.unwrap();
    write_clip(&dir.join("clip.cine"), 500.0, 0, 100, now_unix());
    let e = cam.stop().await.unwrap_err();
    assert_eq!(e.kind, ErrorKind::Protocol, "{e}");
    let m = e.to_string();
    assert!(m.contains("500 fps") && m.contains("1000 fps"), "{m}");
}

#[tokio::test]
async fn a_clip_shorter_than_the_record_is_refused_as_truncated() {
    let dir = folder("short");
    let mut cam = PhantomFolderCamera::new(config(&dir)).unwrap();
    cam.start(fps()).await.unwrap();
    let trigger = now_unix();
    tokio::time::sleep(Duration::from_millis(120)).await;
    write_clip(&dir.join("clip.cine"), FPS, 0, 20, trigger);
    let e = cam.stop().await.unwrap_err();
    assert_eq!(e.kind, ErrorKind::Protocol, "{e}");
    assert!(e.to_string().contains("truncated"), "{e}");
}

#[tokio::test]
async fn no_clip_is_a_timeout_that_says_what_the_folder_held() {
    let dir = folder("missing");
    let mut cam = PhantomFolderCamera::new(config(&dir)).unwrap();
    cam.start(fps()).await.unwrap();
    write_clip(&dir.join("other.cine"), FPS, 0, 50, now_unix() - 60.0);
    let begun = std::time::Instant::now();
    let e = cam.stop().await.unwrap_err();
    assert_eq!(e.kind, ErrorKind::Timeout, "{e}");
    let m = e.to_string();
    assert!(
        m.contains("late or missing") && m.contains("other.cine"),
        "{m}"
    );
    // Bounded by save_timeout (1 s) and a few polls.
    assert!(begun.elapsed() < Duration::from_secs(5));
}

#[tokio::test]
async fn a_clip_still_being_written_is_waited_for() {
    let dir = folder("writing");
    let frames = images(0, 60);
    let mut cam = PhantomFolderCamera::new(config(&dir)).unwrap();
    cam.start(fps()).await.unwrap();
    let trigger = now_unix();
    let whole = dir.join("whole.tmp");
    write_images(&whole, FPS, 0, 60, trigger, &frames);
    let bytes = std::fs::read(&whole).unwrap();
    std::fs::remove_file(&whole).unwrap();
    let path = dir.join("clip.cine");
    // The header and half the images now, the rest 150 ms later, as a slow share would.
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    let rest = bytes[bytes.len() / 2..].to_vec();
    let writer = {
        let path = path.clone();
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(150));
            use std::io::Write;
            let mut f = std::fs::OpenOptions::new()
                .append(true)
                .open(&path)
                .unwrap();
            f.write_all(&rest).unwrap();
        })
    };
    let clip = cam.stop().await.unwrap();
    writer.join().unwrap();
    assert!(!clip.frames.is_empty());
    assert_eq!(clip.source.unwrap().size, bytes.len() as u64);
}

#[test]
fn every_number_of_the_config_is_checked_naming_its_field() {
    let dir = folder("config");
    let good = config(&dir);
    type Spoil = Box<dyn Fn(&mut PhantomFolderConfig)>;
    let cases: Vec<(&str, Spoil)> = vec![
        ("pixel_size", Box::new(|c| c.pixel_size = 0.0)),
        ("sphere_diameter", Box::new(|c| c.sphere_diameter = 1.0)),
        ("sphere_mass", Box::new(|c| c.sphere_mass = f64::NAN)),
        ("search_range", Box::new(|c| c.search_range = Some(50.0))),
        ("separation", Box::new(|c| c.separation = Some(-1.0))),
        ("max_ecc", Box::new(|c| c.max_ecc = 1.5)),
        ("threads", Box::new(|c| c.threads = 0)),
        ("redetect_every", Box::new(|c| c.redetect_every = 1001)),
        ("save_timeout", Box::new(|c| c.save_timeout = 1e9)),
        ("clock_tolerance", Box::new(|c| c.clock_tolerance = -1.0)),
        ("poll_interval", Box::new(|c| c.poll_interval = 0.0)),
        (
            "recording",
            Box::new(|c| c.recording.post_trigger_frames = 0),
        ),
    ];
    for (field, spoil) in cases {
        let mut c = good.clone();
        spoil(&mut c);
        let e = c.validate().unwrap_err();
        assert_eq!(e.field, field, "{e}");
        assert!(e.to_string().contains(&format!("`camera.{field}`")), "{e}");
    }
    let mut c = good;
    c.folder = dir.join("nowhere");
    let e = PhantomFolderCamera::new(c).unwrap_err();
    assert!(e.to_string().contains("nowhere"), "{e}");
}
