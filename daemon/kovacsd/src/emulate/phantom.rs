//! An emulated Phantom: records on its own trigger input and saves each clip as a .cine file
//! into a folder, as the camera's software does in the lab. It never talks to the daemon; the
//! lab camera driver (`kovacs_drivers::lab::phantom`) finds the clips in the folder.
//!
//! Armed all the time: when the trigger box fires, the simulated camera exposes
//! `post_trigger_frames` frames (the spheres' true positions), which are rendered as the scene's
//! camera would see them when the clip is saved, on every core but one: rendered one by one inside the
//! paced world, 1000 frames a second fall behind the wall clock (1.7 s of work per second on
//! the small scene), and the instruments with them. The clip is written under a hidden name and
//! then renamed to `clip-NNNNN.cine`, so that a reader never opens half a file. There are no
//! pre-trigger frames: the simulated camera keeps no ring buffer. Images of 12 bits are saved
//! packed (two samples in three bytes), as a VEO's software saves them.

use kovacs_drivers::cine::{CineSpec, CineTime, CineWriter, Image, PhantomConfig};
use kovacs_drivers::{Camera, FrameData, Particles};
use kovacs_sim::render::{Image16, Renderer};
use kovacs_sim::rig::SimCamera;
use rayon::prelude::*;
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// How often the recording world is brought up to the wall clock.
const STEP: Duration = Duration::from_millis(10);

pub(super) struct EmulatedPhantom {
    pub camera: SimCamera,
    /// The scene's camera renderer and the box it shows, m.
    pub renderer: Renderer,
    pub box_m: f64,
    pub recording: PhantomConfig,
    pub folder: PathBuf,
    /// Renders the clips: every core but one, which the paced world and the other emulated
    /// instruments keep (a trigger box that answers late fails the run).
    pub pool: std::sync::Arc<rayon::ThreadPool>,
    /// The rig clock's zero, and the same instant on the wall clock.
    pub epoch: Instant,
    pub wall_epoch: SystemTime,
}

impl EmulatedPhantom {
    /// Records and saves clips until the task is dropped or a clip cannot be saved.
    pub async fn run(mut self) -> std::io::Result<()> {
        let fps = self.recording.fps;
        let post = self.recording.post_trigger_frames;
        for n in 1u32.. {
            self.camera
                .start(fps)
                .await
                .map_err(std::io::Error::other)?;
            // The world is kept up with the wall clock while waiting too: a trigger that found
            // it seconds behind would wait for those seconds of physics, and every instrument
            // with it.
            let mut caught_up = Instant::now();
            let trigger = loop {
                if let Some(t) = self.camera.triggered_at() {
                    break t;
                }
                tokio::time::sleep(Duration::from_millis(2)).await;
                if caught_up.elapsed() >= STEP {
                    self.camera
                        .catch_up()
                        .await
                        .map_err(std::io::Error::other)?;
                    caught_up = Instant::now();
                }
            };
            let end = trigger + f64::from(post) / fps.value();
            let at = self.epoch + Duration::from_secs_f64(end.max(0.0));
            // Frames are rendered as the world advances: in steps of STEP, not all at the end.
            while Instant::now() < at {
                tokio::time::sleep(STEP.min(at - Instant::now())).await;
                self.camera
                    .catch_up()
                    .await
                    .map_err(std::io::Error::other)?;
            }
            let clip = self.camera.stop().await.map_err(std::io::Error::other)?;
            let frames: Vec<Particles> = clip
                .frames
                .into_iter()
                .filter_map(|f| match f.data {
                    FrameData::Particles(p) => Some(p),
                    _ => None,
                })
                .take(post as usize)
                .collect();
            if frames.is_empty() {
                tracing::error!("the emulated Phantom's clip holds no positions: no clip saved");
                continue;
            }
            let wall = self.wall_epoch + Duration::from_secs_f64(trigger.max(0.0));
            let unix = wall
                .duration_since(UNIX_EPOCH)
                .map(|d| d.as_secs_f64())
                .unwrap_or(0.0);
            let folder = self.folder.clone();
            let recording = self.recording;
            let renderer = self.renderer.clone();
            let box_m = self.box_m;
            let pool = self.pool.clone();
            let saved = tokio::task::spawn_blocking(move || {
                let images = pool.install(|| render(&renderer, box_m, n, &frames));
                save(&folder, n, &recording, unix, images)
            })
            .await
            .map_err(std::io::Error::other)?;
            match saved {
                Ok(path) => {
                    tracing::debug!(clip = %path.display(), "the emulated Phantom saved a clip")
                }
                Err(e) => {
                    tracing::error!("the emulated Phantom cannot save a clip: {e}");
                    return Err(std::io::Error::other(e));
                }
            }
        }
        Ok(())
    }
}

/// The render pool of [`EmulatedPhantom::pool`].
pub(super) fn render_pool() -> std::io::Result<std::sync::Arc<rayon::ThreadPool>> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    rayon::ThreadPoolBuilder::new()
        .num_threads(cores.saturating_sub(1).max(1))
        .thread_name(|i| format!("phantom-render-{i}"))
        .build()
        .map(std::sync::Arc::new)
        .map_err(std::io::Error::other)
}

/// The clip's frames as the scene's camera sees them, each with its own noise (seeded by the
/// clip and the frame, so a clip renders alike on any number of threads).
fn render(renderer: &Renderer, box_m: f64, clip: u32, frames: &[Particles]) -> Vec<Image16> {
    frames
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            let xs: Vec<f64> = p.x.iter().map(|&v| f64::from(v)).collect();
            let ys: Vec<f64> = p.y.iter().map(|&v| f64::from(v)).collect();
            let seed = (u64::from(clip) << 32) | i as u64;
            renderer.render_m(&xs, &ys, [box_m, box_m], seed).0
        })
        .collect()
}

fn save(
    folder: &std::path::Path,
    n: u32,
    recording: &PhantomConfig,
    trigger_unix_s: f64,
    images: Vec<Image16>,
) -> anyhow::Result<PathBuf> {
    let first = &images[0];
    let camera = PhantomConfig {
        pre_trigger_frames: 0,
        post_trigger_frames: images.len() as u32,
        fps: recording.fps,
    };
    // As a VEO saves its 12-bit samples: packed, two in three bytes.
    let packed = first.bit_depth == 12 && (first.width * first.height).is_multiple_of(2);
    let bits = if packed { 12 } else { 16 };
    let mut spec = CineSpec::recording(&camera, first.width as u32, first.height as u32, bits)?;
    if packed {
        spec = spec.pack();
    }
    spec.real_bits = u32::from(first.bit_depth);
    spec.post_trigger = recording.post_trigger_frames;
    spec.trigger_time = CineTime::from_secs_f64(trigger_unix_s).unwrap_or_default();
    let part = folder.join(format!(".clip-{n:05}.cine.part"));
    let path = folder.join(format!("clip-{n:05}.cine"));
    let mut writer = CineWriter::create(&part, spec.clone())?;
    for (i, img) in images.into_iter().enumerate() {
        let image = Image {
            width: img.width as u32,
            height: img.height as u32,
            bits,
            pixels: img.pixels,
        };
        writer.write_frame(&image, spec.nominal_time(i as u32))?;
    }
    writer.finish()?;
    std::fs::rename(&part, &path)?;
    Ok(path)
}
