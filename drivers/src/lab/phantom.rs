//! The lab's camera: a Phantom whose own software saves every triggered clip as a .cine file
//! into a folder (typically a network share), from which this driver takes the clip the
//! trigger produced and turns it into located frames for the protocol.
//!
//! The camera's control protocol is closed, so the daemon does not arm it: the operator sets
//! the Phantom, in its software, to the rate, the pre- and post-trigger frames of
//! `[camera.recording]`, external trigger from the trigger box, and auto-save to `folder`.
//! The daemon then only fires the trigger box; at [`Camera::stop`] it waits for the saved
//! clip and checks that it is the one the trigger made:
//!
//! | check | refused as |
//! | --- | --- |
//! | a new `.cine` file appears within `save_timeout` s of the stop | `Timeout`: "no clip ... (late or missing)", naming what the folder held |
//! | its header's trigger time lies between the arming and the stop, within `clock_tolerance` | other clips are left alone (another recording's) |
//! | its frame rate is the protocol's | `Protocol`: "recorded at N fps, the protocol asks M" |
//! | it holds a frame for every frame interval of the record | `Protocol`: "truncated" |
//!
//! A file still being written (the header or the images not all there yet, or its size still
//! changing) is waited for, up to `save_timeout`. The clip is then read frame by frame: each
//! image is located with the project's tracker (`kovacs_tracking`) and dropped, so a clip of
//! thousands of megapixel frames costs its positions only; the frames come back as
//! [`FrameData::Located`], stamped from the trigger by their image numbers, and linked into
//! velocities by the analysis. The clip is referenced (path, size, SHA-256), not copied.
//!
//! Pixel samples are mapped through the file's black and white levels before locating (the
//! tracker's thresholds are in counts above the plate's background, and a clip saved with a
//! raised black level would otherwise shift them).

use crate::camera::{Camera, Clip, ClipSource, Frame, FrameData, Located};
use crate::error::{DriverError, ErrorKind, Instrument, Result};
use crate::units::Hertz;
use kovacs_cine::{CineFile, PhantomConfig};
use kovacs_tracking::{ClipLocator, Image, LocateParams, MAX_REDETECT};
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// The lab camera's section of the rig file (`driver = "phantom-folder"`). Every number has a
/// range, checked when the rig file is read ([`PhantomFolderConfig::validate`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhantomFolderConfig {
    /// Where the camera's software saves each triggered clip. Must exist when the rig connects.
    pub folder: PathBuf,
    /// Metres per pixel in the plane of the spheres (the calibration of the lens):
    /// 1e-6 to 1e-2.
    pub pixel_size: f64,
    /// A sphere's apparent diameter, px: 3 to 100. Sets the tracker's feature size.
    pub sphere_diameter: f64,
    /// Mass of one sphere, kg: 1e-9 to 1.
    pub sphere_mass: f64,
    /// Farthest a sphere moves between two frames and is still linked, px: above 0, at most
    /// the sphere diameter. Default: half the diameter.
    #[serde(default)]
    pub search_range: Option<f64>,
    /// Least distance between two located spheres, px: above 0, at most the diameter.
    /// Default: the tracker's (half its feature size).
    #[serde(default)]
    pub separation: Option<f64>,
    /// Least integrated brightness of a sphere, counts above the background: 0 to 1e9.
    #[serde(default)]
    pub minmass: f64,
    /// Largest eccentricity of a located sphere, 0 to 1: overlapping spheres at different
    /// heights merge into elongated blobs whose centre is no sphere's. Default 0.15.
    #[serde(default = "default_max_ecc")]
    pub max_ecc: f64,
    /// Threads that locate one frame: 1 to 64 (results do not depend on it).
    #[serde(default = "one")]
    pub threads: usize,
    /// Frames from one full locate to the next, 1 to 1000: in between, each frame's spheres
    /// are refined from the previous frame's (`kovacs_tracking::ClipLocator`), which skips
    /// the band-pass and the integer centroids; a sphere that enters the view or was missed
    /// is found at the next full locate. 1 locates every frame in full. Default 10.
    #[serde(default = "default_redetect")]
    pub redetect_every: usize,
    /// Seconds after the stop the camera's software may take to save the clip: 0.1 to 3600.
    #[serde(default = "default_save_timeout")]
    pub save_timeout: f64,
    /// Seconds the camera's clock may differ from this machine's: 0 to 600.
    #[serde(default = "default_clock_tolerance")]
    pub clock_tolerance: f64,
    /// Seconds between looks into the folder: 0.01 to 10.
    #[serde(default = "default_poll")]
    pub poll_interval: f64,
    /// What the operator set in the camera's software; checked against every clip.
    #[serde(default)]
    pub recording: PhantomConfig,
}

fn default_max_ecc() -> f64 {
    0.15
}
fn one() -> usize {
    1
}
fn default_redetect() -> usize {
    10
}
fn default_save_timeout() -> f64 {
    120.0
}
fn default_clock_tolerance() -> f64 {
    2.0
}
fn default_poll() -> f64 {
    0.05
}

/// A value of the config outside its range, naming the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("`camera.{field}` {message}")]
pub struct PhantomFolderConfigError {
    pub field: &'static str,
    pub message: String,
}

impl PhantomFolderConfig {
    /// Refuses every value outside its documented range.
    pub fn validate(&self) -> std::result::Result<(), PhantomFolderConfigError> {
        let range = |field: &'static str, v: f64, lo: f64, hi: f64, open_lo: bool| {
            let below = if open_lo { v <= lo } else { v < lo };
            if !v.is_finite() || below || v > hi {
                let lo_bracket = if open_lo { "(" } else { "[" };
                Err(PhantomFolderConfigError {
                    field,
                    message: format!("= {v} is outside {lo_bracket}{lo}, {hi}]"),
                })
            } else {
                Ok(())
            }
        };
        if self.folder.as_os_str().is_empty() {
            return Err(PhantomFolderConfigError {
                field: "folder",
                message: "is empty: the folder the camera's software saves clips to".into(),
            });
        }
        range("pixel_size", self.pixel_size, 1e-6, 1e-2, false)?;
        range("sphere_diameter", self.sphere_diameter, 3.0, 100.0, false)?;
        range("sphere_mass", self.sphere_mass, 1e-9, 1.0, false)?;
        if let Some(s) = self.search_range {
            range("search_range", s, 0.0, self.sphere_diameter, true)?;
        }
        if let Some(s) = self.separation {
            range("separation", s, 0.0, self.sphere_diameter, true)?;
        }
        range("minmass", self.minmass, 0.0, 1e9, false)?;
        range("max_ecc", self.max_ecc, 0.0, 1.0, false)?;
        range("threads", self.threads as f64, 1.0, 64.0, false)?;
        range(
            "redetect_every",
            self.redetect_every as f64,
            1.0,
            MAX_REDETECT as f64,
            false,
        )?;
        range("save_timeout", self.save_timeout, 0.1, 3600.0, false)?;
        range("clock_tolerance", self.clock_tolerance, 0.0, 600.0, false)?;
        range("poll_interval", self.poll_interval, 0.01, 10.0, false)?;
        self.recording
            .validate()
            .map_err(|e| PhantomFolderConfigError {
                field: "recording",
                message: e.to_string(),
            })?;
        Ok(())
    }

    fn locate_params(&self) -> LocateParams {
        LocateParams {
            separation: self.separation,
            minmass: self.minmass,
            max_ecc: Some(self.max_ecc),
            threads: self.threads,
            ..LocateParams::for_sphere(self.sphere_diameter)
        }
    }

    /// The longest record a clip of the configured recording covers, s.
    pub fn longest_record(&self) -> f64 {
        f64::from(self.recording.post_trigger_frames.saturating_sub(1)) / self.recording.fps.value()
    }
}

fn err(kind: ErrorKind, message: impl Into<String>) -> DriverError {
    DriverError::new(Instrument::Camera, kind, message)
}

/// What one look into the folder saw of a file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Seen {
    len: u64,
    modified: Option<SystemTime>,
}

/// An armed recording: when, at what rate, and what the folder held before.
#[derive(Debug)]
struct Armed {
    fps: Hertz,
    at: SystemTime,
    before: HashMap<PathBuf, Seen>,
}

/// The Phantom, as seen through the folder its software saves clips to.
#[derive(Debug)]
pub struct PhantomFolderCamera {
    config: PhantomFolderConfig,
    armed: Option<Armed>,
}

fn cine_files(folder: &Path) -> Result<HashMap<PathBuf, Seen>> {
    let entries = std::fs::read_dir(folder).map_err(|e| {
        err(
            ErrorKind::Disconnected,
            format!("cannot list the clip folder {}: {e}", folder.display()),
        )
    })?;
    let mut files = HashMap::new();
    for entry in entries.flatten() {
        let path = entry.path();
        let is_cine = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("cine"));
        if !is_cine {
            continue;
        }
        if let Ok(meta) = entry.metadata()
            && meta.is_file()
        {
            files.insert(
                path,
                Seen {
                    len: meta.len(),
                    modified: meta.modified().ok(),
                },
            );
        }
    }
    Ok(files)
}

fn unix(t: SystemTime) -> f64 {
    t.duration_since(UNIX_EPOCH)
        .map(|d| d.as_secs_f64())
        .unwrap_or(0.0)
}

/// Why a candidate file is not (yet) the clip.
enum Verdict {
    /// Not this recording's: triggered outside the window.
    Other(String),
    /// Still being written: look again.
    Incomplete(String),
    /// This recording's clip, but unusable.
    Refused(DriverError),
    /// This recording's clip, complete: the frames it needs are `0..needed`.
    Clip { needed: u64, trigger_unix_s: f64 },
}

impl PhantomFolderCamera {
    /// The driver for `config`; fails if the folder is not there, before anything moves.
    pub fn new(config: PhantomFolderConfig) -> Result<Self> {
        config
            .validate()
            .map_err(|e| err(ErrorKind::OutOfRange, e.to_string()))?;
        if !config.folder.is_dir() {
            return Err(err(
                ErrorKind::Disconnected,
                format!(
                    "the clip folder {} does not exist or is not a folder",
                    config.folder.display()
                ),
            ));
        }
        Ok(PhantomFolderCamera {
            config,
            armed: None,
        })
    }

    fn judge(&self, path: &Path, armed: &Armed, stopped: SystemTime) -> Verdict {
        let mut file = match CineFile::open(path) {
            Ok(f) => f,
            Err(e) => return Verdict::Incomplete(e.to_string()),
        };
        // The headers and offsets come first: a file is whole once its last image is there.
        let last = file.frame_count().saturating_sub(1);
        if let Err(e) = file.read_frame(last) {
            return Verdict::Incomplete(e.to_string());
        }
        let trigger = file.header().trigger_time.as_secs_f64();
        let tol = self.config.clock_tolerance;
        let (from, to) = (unix(armed.at) - tol, unix(stopped) + tol);
        if trigger < from || trigger > to {
            return Verdict::Other(format!(
                "{} was triggered at {trigger:.3} s, outside {from:.3}..{to:.3}",
                path.display()
            ));
        }
        if let Err(e) = file.levels() {
            return Verdict::Refused(err(
                ErrorKind::Protocol,
                format!(
                    "the clip {}: {e}; save clips as 12-bit packed, 8- or 16-bit in the \
                     camera's software",
                    path.display()
                ),
            ));
        }
        let rate = f64::from(file.header().setup.frame_rate);
        let want = armed.fps.value();
        // The camera stores the rate as a whole number of frames per second.
        if (rate - want).abs() > 0.5 {
            return Verdict::Refused(err(
                ErrorKind::Protocol,
                format!(
                    "the clip {} was recorded at {rate} fps, the protocol asks {want} fps",
                    path.display()
                ),
            ));
        }
        // Every frame interval of the record, from the trigger to the stop.
        let record = (unix(stopped) - trigger).max(0.0);
        let needed = (record * rate).floor() as u64 + 1;
        let h = file.header();
        let post = u64::from(h.post_trigger_frames());
        if post < needed {
            return Verdict::Refused(err(
                ErrorKind::Protocol,
                format!(
                    "the clip {} is truncated: {post} frames from the trigger on, {needed} \
                     needed for the {record:.3} s record (camera post-trigger setting {})",
                    path.display(),
                    h.setup.post_trigger
                ),
            ));
        }
        Verdict::Clip {
            needed,
            trigger_unix_s: trigger,
        }
    }

    /// Waits for the armed recording's clip; returns its path, the frames needed and the
    /// trigger time.
    async fn find_clip(&self, armed: &Armed, stopped: SystemTime) -> Result<(PathBuf, u64, f64)> {
        let folder = &self.config.folder;
        let deadline = Instant::now() + Duration::from_secs_f64(self.config.save_timeout);
        let poll = Duration::from_secs_f64(self.config.poll_interval);
        let mut last: HashMap<PathBuf, Seen> = HashMap::new();
        let mut notes: HashMap<PathBuf, String> = HashMap::new();
        loop {
            let now = cine_files(folder)?;
            let mut fresh: Vec<(&PathBuf, &Seen)> = now
                .iter()
                .filter(|(p, s)| armed.before.get(*p) != Some(s))
                .collect();
            fresh.sort_by_key(|(p, s)| (s.modified, (*p).clone()));
            for (path, seen) in fresh {
                // A file whose size changed since the last look is still being written.
                if last.get(path) != Some(seen) {
                    notes.insert(path.clone(), "still being written".into());
                    continue;
                }
                match self.judge(path, armed, stopped) {
                    Verdict::Clip {
                        needed,
                        trigger_unix_s,
                    } => return Ok((path.clone(), needed, trigger_unix_s)),
                    Verdict::Refused(e) => return Err(e),
                    Verdict::Other(why) | Verdict::Incomplete(why) => {
                        notes.insert(path.clone(), why);
                    }
                }
            }
            if Instant::now() >= deadline {
                let mut seen: Vec<String> = notes
                    .iter()
                    .map(|(p, why)| format!("{}: {why}", p.display()))
                    .collect();
                seen.sort();
                let seen = if seen.is_empty() {
                    "no new .cine file".to_string()
                } else {
                    seen.join("; ")
                };
                return Err(err(
                    ErrorKind::Timeout,
                    format!(
                        "no clip of this recording in {} within {} s of the stop (late or \
                         missing): {seen}",
                        folder.display(),
                        self.config.save_timeout
                    ),
                ));
            }
            last = now;
            tokio::time::sleep(poll).await;
        }
    }
}

/// Reads `needed` frames from the trigger on, locating each; the clip's reference beside.
/// What [`Camera::stop`] does with the clip it found; public so that the time a lab clip
/// costs can be measured on its own (`cargo bench -p kovacs-run --bench clip`).
///
/// Three things overlap, as the protocol waits for the clip's temperatures: a thread reads
/// and unpacks the images (a few frames ahead of the tracker, so that memory stays a few
/// frames'), another hashes the file, and this one locates, in full every `redetect_every`
/// frames and from the previous frame's spheres in between.
pub fn read_clip(
    config: &PhantomFolderConfig,
    path: &Path,
    needed: u64,
    trigger_unix_s: f64,
) -> Result<Clip> {
    let bad = |e: kovacs_cine::CineError| {
        err(
            ErrorKind::Protocol,
            format!("the clip {}: {e}", path.display()),
        )
    };
    let mut file = CineFile::open(path).map_err(bad)?;
    let fps = f64::from(file.header().setup.frame_rate);
    let bits = file
        .header()
        .setup
        .real_bpp
        .map_or(file.header().bit_count as u8, |b| b.clamp(1, 16) as u8);
    // Refused here, before any thread starts, rather than at the first frame.
    file.levels().map_err(bad)?;
    let mut locator = ClipLocator::new(config.locate_params(), config.redetect_every)
        .map_err(|e| err(ErrorKind::OutOfRange, format!("tracker: {e}")))?;
    let search = config.search_range.unwrap_or(0.5 * config.sphere_diameter);
    let frames_in_file = file.frame_count() as u64;
    std::thread::scope(|s| {
        let hashed = s.spawn(|| digest(path));
        let (tx, rx) = std::sync::mpsc::sync_channel(READ_AHEAD);
        s.spawn(move || {
            for i in 0..file.frame_count() {
                let number = file.image_number(i);
                if number < 0 {
                    continue;
                }
                if number as u64 >= needed {
                    break;
                }
                let image = file.read_frame_by_levels(i).map(|img| (number, img));
                let failed = image.is_err();
                // The receiver gone (a frame failed to locate) or this frame failed: stop.
                if tx.send(image).is_err() || failed {
                    break;
                }
            }
        });
        let mut frames = Vec::with_capacity(needed.min(frames_in_file) as usize);
        for image in rx {
            let (number, img) = image.map_err(bad)?;
            let (w, h) = (img.width as usize, img.height as usize);
            let at = |e: &dyn std::fmt::Display| {
                err(
                    ErrorKind::Protocol,
                    format!("the clip {} image {number}: {e}", path.display()),
                )
            };
            let image = Image::new(w, h, bits, img.pixels).map_err(|e| at(&e))?;
            let features = locator.next(&image).map_err(|e| at(&e))?;
            frames.push(Frame {
                index: number as u64,
                t: number as f64 / fps,
                data: FrameData::Located(Located {
                    x_px: features.iter().map(|f| f.x as f32).collect(),
                    y_px: features.iter().map(|f| f.y as f32).collect(),
                    width: w,
                    height: h,
                    pixel_size_m: config.pixel_size,
                    sphere_diameter_px: config.sphere_diameter,
                    search_range_px: search,
                    mass: config.sphere_mass,
                    exact: None,
                }),
            });
        }
        let (size, sha256) = hashed
            .join()
            .map_err(|_| err(ErrorKind::Protocol, "the clip's hashing thread panicked"))??;
        Ok(Clip {
            fps,
            frames,
            source: Some(ClipSource {
                path: path.display().to_string(),
                size,
                sha256,
                frames_in_file,
                trigger_unix_s,
            }),
        })
    })
}

/// Images read ahead of the tracker: enough that it never waits on a read, few enough that
/// a clip's memory stays a few frames' (1024 x 1024 x 2 bytes each).
const READ_AHEAD: usize = 4;

/// Size and SHA-256 of the file, read once more in full: the reference must name the bytes
/// kept, not the frames read.
fn digest(path: &Path) -> Result<(u64, String)> {
    let f = std::fs::File::open(path).map_err(|e| {
        err(
            ErrorKind::Disconnected,
            format!("cannot reopen {}: {e}", path.display()),
        )
    })?;
    let mut hasher = Sha256::new();
    // Large reads: the default 8 KiB copy costs a system call per 8 KiB of a 2 GB clip.
    let mut f = std::io::BufReader::with_capacity(1 << 20, f);
    let size = std::io::copy(&mut f, &mut hasher).map_err(|e| {
        err(
            ErrorKind::Disconnected,
            format!("cannot read {}: {e}", path.display()),
        )
    })?;
    let hash = hasher.finalize();
    let hex = hash.iter().map(|b| format!("{b:02x}")).collect();
    Ok((size, hex))
}

impl Camera for PhantomFolderCamera {
    async fn start(&mut self, fps: Hertz) -> Result<()> {
        let set = self.config.recording.fps.value();
        if (fps.value() - set).abs() > 0.5 {
            return Err(err(
                ErrorKind::OutOfRange,
                format!(
                    "the protocol asks {} fps, the camera is set to {set} fps \
                     (`camera.recording.fps`)",
                    fps.value()
                ),
            ));
        }
        let before = cine_files(&self.config.folder)?;
        self.armed = Some(Armed {
            fps,
            at: SystemTime::now(),
            before,
        });
        Ok(())
    }

    async fn stop(&mut self) -> Result<Clip> {
        let armed = self
            .armed
            .take()
            .ok_or_else(|| err(ErrorKind::State, "stop without a recording"))?;
        let stopped = SystemTime::now();
        let (path, needed, trigger) = self.find_clip(&armed, stopped).await?;
        let config = self.config.clone();
        tokio::task::spawn_blocking(move || read_clip(&config, &path, needed, trigger))
            .await
            .map_err(|e| err(ErrorKind::Protocol, format!("the clip reader failed: {e}")))?
    }
}
