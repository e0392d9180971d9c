//! An emulated Phantom: records on its own trigger input and saves each clip as a .cine file
//! into a folder, as the camera's software does in the lab. It never talks to the daemon; the
//! lab camera driver (`kovacs_drivers::lab::phantom`) finds the clips in the folder.
//!
//! Armed all the time: when the trigger box fires, the simulated camera (whose scene must
//! render images) exposes `post_trigger_frames` frames, and the clip is written under a
//! hidden name and then renamed to `clip-NNNNN.cine`, so that a reader never opens half a
//! file. There are no pre-trigger frames: the simulated camera keeps no ring buffer. Images of
//! 12 bits are saved packed (two samples in three bytes), as a VEO's software saves them.

use kovacs_drivers::cine::{CineSpec, CineTime, CineWriter, Image, PhantomConfig};
use kovacs_drivers::{Camera, FrameData};
use kovacs_sim::rig::SimCamera;
use std::path::PathBuf;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// How often the recording world is brought up to the wall clock.
const STEP: Duration = Duration::from_millis(10);

pub(super) struct EmulatedPhantom {
    pub camera: SimCamera,
    pub recording: PhantomConfig,
    pub folder: PathBuf,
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
            let trigger = loop {
                if let Some(t) = self.camera.triggered_at() {
                    break t;
                }
                tokio::time::sleep(Duration::from_millis(2)).await;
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
            let images: Vec<_> = clip
                .frames
                .into_iter()
                .filter_map(|f| match f.data {
                    FrameData::Image(img) => Some(img),
                    _ => None,
                })
                .take(post as usize)
                .collect();
            if images.is_empty() {
                tracing::error!("the emulated Phantom's scene renders no images: no clip saved");
                continue;
            }
            let wall = self.wall_epoch + Duration::from_secs_f64(trigger.max(0.0));
            let unix = wall
                .duration_since(UNIX_EPOCH)
                .map(|d| d.as_secs_f64())
                .unwrap_or(0.0);
            let folder = self.folder.clone();
            let recording = self.recording;
            let saved =
                tokio::task::spawn_blocking(move || save(&folder, n, &recording, unix, images))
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

fn save(
    folder: &std::path::Path,
    n: u32,
    recording: &PhantomConfig,
    trigger_unix_s: f64,
    images: Vec<kovacs_drivers::CameraImage>,
) -> anyhow::Result<PathBuf> {
    let first = &images[0];
    let camera = PhantomConfig {
        pre_trigger_frames: 0,
        post_trigger_frames: images.len() as u32,
        fps: recording.fps,
    };
    // As a VEO saves its 12-bit samples: packed, two in three bytes.
    let packed = first.bit_depth == 12 && (first.width * first.height) % 2 == 0;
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
