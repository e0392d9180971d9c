//! The MCAP recorder: one file per protocol run, everything the run did and saw.
//!
//! # Shape
//! [`Recorder::create`] writes the header, the `run` metadata record and the `protocol.toml`
//! and `scene.toml` attachments, then hands the file to a dedicated writer thread, the only
//! owner of the `mcap::Writer`. Callers (the experiments, every realization's task) hold cheap
//! clones of [`Recorder`] and send over a bounded channel: a send awaits free capacity
//! (backpressure) instead of queueing without limit or dropping. Messages are encoded on the
//! caller's task, so the writer thread only compresses and writes.
//!
//! # Topics
//! | topic | schema | encoding |
//! | --- | --- | --- |
//! | `/protocol/events`, `/shaker/command`, `/shaker/status`, `/accel`, `/camera/exact`, `/camera/clips`, `/analysis/curves`, `/analysis/results` | `kovacs/...` ([`Topic::schema_name`]), `jsonschema` | `json` |
//! | `/log` | `foxglove.Log` ([`LOG_SCHEMA`]), `jsonschema` | `json` |
//! | `/camera/frames` | `kovacs/CameraFrame`, `ros2msg` | `cdr` |
//! | `/camera/positions` | `kovacs/Positions`, `ros2msg` | `cdr` |
//! | `/scope/drive`, `/scope/trigger` | `kovacs/ScopeTrace`, `ros2msg` | `cdr` |
//!
//! The binary topics use ROS 2's schema and wire formats (little-endian CDR) so that Foxglove, the
//! `mcap` CLI and Python's `mcap-ros2-support` decode them with no plugin. Chunks are zstd
//! compressed, [`CHUNK_SIZE`] bytes before compression, and carry no message indexes
//! (see `write_options`). Every JSON message is an object ([`Recorder::json`]).
//!
//! # Time
//! A message's log time is the recording's run clock when the writer thread wrote it: ns since
//! the Unix epoch, from `started_unix_ns` on a monotonic clock ([`LOG_TIME_CLOCK`]). Log times
//! therefore never decrease in file order and advance with the run, as Foxglove's timeline
//! and time plots expect, and a crash's loss can be read against the wall clock. Its publish
//! time is the rig time the caller stamped it with ([`RigTime::as_nanos`]): realizations run on
//! independent simulated rigs whose clocks each start at zero, so publish times of different
//! realizations overlap, and messages carry `realization` and `step` to separate them
//! ([`Placement`] says which topics do). Frames are stamped on the rig clock as
//! `trigger + t` by [`Recorder::frames_at`]; plain [`Recorder::frames`] has no trigger
//! instant and stamps them with the latest rig time the recorder has seen (the instant they
//! were handed over), their `t` field still giving the camera time.
//!
//! # Durability
//! [`Recorder::flush`] (called at every step boundary) closes the open chunk, flushes and
//! fsyncs the file, so a crash after it loses nothing sent before it; the writer does the
//! same on its own once the oldest unflushed message is [`RecorderOptions::flush_interval`]
//! old (1 s by default), so a crash mid-step loses about that much. [`inspect`] reads such
//! a file up to its last complete chunk, and [`recover`] rewrites it into a finished one (the
//! writer holds an advisory lock on its file, so recovery never touches a live recording).
//! [`Recorder::finish`] writes the summary and footer
//! and must be called explicitly: dropping every handle does finish the file, but with a
//! warning, since the executor finishes it on every path out of a protocol.
//! An error in the writer thread (disk full, ...) is kept and returned by the next `flush` or
//! `finish`; the fire-and-forget record methods log it once.

mod cdr;
mod inspect;
mod log_layer;
mod options;
mod recover;
mod topics;
mod writer;

#[cfg(test)]
mod tests;

pub use inspect::{AttachmentInfo, Inspection, TopicInfo, inspect};
pub use log_layer::LogLayer;
pub use options::{
    DEFAULT_FLUSH_INTERVAL, FLUSH_INTERVAL_ENV, FLUSH_INTERVAL_RANGE_S, RecorderOptions,
};
pub use recover::{Interruption, Recovery, ShakerStop, is_unfinished, recover};
pub use topics::{
    CAMERA_FRAME_SCHEMA, CAMERA_FRAMES, LOG_SCHEMA, Placement, SCOPE_DRIVE, SCOPE_TRACE_SCHEMA,
    SCOPE_TRIGGER, Topic,
};

use crate::positions::PositionFrame;
use kovacs_drivers::{Frame, RigTime, ScopeSignal, Trace};
use std::borrow::Cow;
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use tokio::sync::{mpsc, oneshot};
use topics::Stream;
use writer::{Batch, Command, Sink, WriterThread};

/// The recorder's module path: the [`LogLayer`] ignores events from here, so that the
/// recorder's own warnings never feed back into it.
const MODULE: &str = module_path!();

/// Target uncompressed size of a chunk. 4 MiB holds some 60 000 camera frames: large enough
/// for zstd to find the redundancy between frames and to keep the chunk index small, small
/// enough that a reader seeking into the file decompresses little it does not need. Every
/// `flush` closes the chunk early anyway.
pub const CHUNK_SIZE: u64 = 4 << 20;

/// Commands the channel holds before senders wait. With frame batches of
/// [`FRAMES_PER_BATCH`] this bounds the queued frames to a few tens of MiB.
const CHANNEL_CAPACITY: usize = 256;

/// Frames per channel command: amortises the channel's cost without letting one clip of a
/// million frames sit in the queue as one allocation.
const FRAMES_PER_BATCH: usize = 1024;

/// zstd worker threads per recording. One lets a chunk's compression overlap the writer
/// thread's own work; more gain nothing, since zstd compresses a chunk of [`CHUNK_SIZE`] as
/// a single job (its jobs are about 8 MiB at the default level), and would only take cores
/// from the simulations. (The crate's default is one per physical core.)
const COMPRESSION_THREADS: u32 = 1;

/// What the `run` metadata says the log times are (see the module doc).
pub const LOG_TIME_CLOCK: &str =
    "run clock: ns since the Unix epoch, monotonic from started_unix_ns";

/// The MCAP writer's settings, the same for a recording and for its recovery. No message
/// indexes: they cost 16 bytes per message outside the compressed chunks (66 % of a file of
/// camera frames), and no reader needs them: Foxglove, the `mcap` tools and Python's reader
/// find messages through the chunk indexes and decompress whole chunks (BENCHMARKS.md).
pub(crate) fn write_options(library: String, message_indexes: bool) -> mcap::WriteOptions {
    mcap::WriteOptions::new()
        .compression(Some(mcap::Compression::Zstd))
        .chunk_size(Some(CHUNK_SIZE))
        .compression_threads(COMPRESSION_THREADS)
        .emit_message_indexes(message_indexes)
        .library(library)
}

/// The clock of every log time: the recording's start on the Unix clock, advanced by a
/// monotonic clock, so that log times never go back in file order (the wall clock may be
/// stepped) and still read as dates in Foxglove.
#[derive(Debug, Clone, Copy)]
pub(crate) struct RunClock {
    origin: std::time::Instant,
    pub origin_unix_ns: u64,
}

impl RunClock {
    fn start() -> Self {
        RunClock {
            origin: std::time::Instant::now(),
            origin_unix_ns: u64::try_from(unix_ns()).unwrap_or(u64::MAX),
        }
    }

    pub(crate) fn now_ns(&self) -> u64 {
        let elapsed = u64::try_from(self.origin.elapsed().as_nanos()).unwrap_or(u64::MAX);
        self.origin_unix_ns.saturating_add(elapsed)
    }
}

/// Makes a serialized JSON message an object, as Foxglove requires of JSON messages: an
/// array becomes `{"items": [...]}`, any other value `{"value": ...}`; objects are kept.
fn wrap_non_object(data: &mut Vec<u8>) {
    let key: &[u8] = match data.first() {
        Some(b'{') | None => return,
        Some(b'[') => b"{\"items\":",
        Some(_) => b"{\"value\":",
    };
    let mut wrapped = Vec::with_capacity(data.len() + key.len() + 1);
    wrapped.extend_from_slice(key);
    wrapped.extend_from_slice(data);
    wrapped.push(b'}');
    *data = wrapped;
}

/// What a recording is of; written into the file as the `run` metadata and two attachments.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunInfo {
    pub run_id: String,
    pub protocol_name: String,
    /// The protocol file as run, attached as `protocol.toml`.
    pub protocol_toml: String,
    pub scene_name: String,
    /// The rig or scene configuration, attached as `scene.toml`.
    pub scene_toml: String,
    pub software_version: String,
}

/// What [`Recorder::finish`] reports.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordingSummary {
    pub path: PathBuf,
    /// Messages in the file.
    pub messages: u64,
    /// Size of the finished file.
    pub bytes: u64,
}

/// Errors of the recorder and of [`inspect`].
#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    #[error("cannot create the recording {}: {source}", path.display())]
    Create {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot write the recording {}: {source}", path.display())]
    Mcap {
        path: PathBuf,
        source: mcap::McapError,
    },
    #[error("cannot write the recording {}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The writer failed earlier; the first `flush`/`finish` after the failure got the error
    /// itself, later ones get this.
    #[error("the recording {} failed earlier: {message}", path.display())]
    Failed { path: PathBuf, message: String },
    #[error("the recording {} is already finished", path.display())]
    Finished { path: PathBuf },
    #[error("the writer thread of the recording {} stopped unexpectedly", path.display())]
    WriterGone { path: PathBuf },
    #[error("cannot start the recorder's writer thread: {0}")]
    Spawn(std::io::Error),
    /// A flush interval outside [`FLUSH_INTERVAL_RANGE_S`], or not a number.
    #[error("invalid recording flush interval: {0}")]
    FlushInterval(String),
    #[error("cannot read {}: {source}", path.display())]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{} is not a readable MCAP file: {source}", path.display())]
    Parse {
        path: PathBuf,
        source: mcap::McapError,
    },
    /// A live recorder holds the file (see [`recover`]).
    #[error("the recording {} is being written by a running process", path.display())]
    InUse { path: PathBuf },
}

/// State every handle and the writer thread share.
pub(crate) struct Shared {
    path: PathBuf,
    /// [`RecorderOptions::positions`].
    positions: bool,
    /// The largest log time sent so far, in ns: the `/log` topic's clock.
    latest_ns: AtomicU64,
    /// Set by the writer thread on its first error.
    failed: AtomicBool,
    /// Set by the writer thread once the file is closed.
    finished: AtomicBool,
    failure_logged: AtomicBool,
    closed_logged: AtomicBool,
    dropped_after_close: AtomicU64,
    dropped_log_events: AtomicU64,
    /// `/log` events that met a full channel: the tracing callback cannot wait, so they are
    /// parked here and written before the writer's next command, up to [`LOG_BACKLOG`].
    log_overflow: std::sync::Mutex<Vec<Batch>>,
}

/// `/log` events parked beyond the channel before any are dropped: the logs of a run are a few
/// hundred lines, so this bounds memory only against a runaway logger.
pub(crate) const LOG_BACKLOG: usize = 65_536;

impl Shared {
    fn new(path: &Path, positions: bool) -> Self {
        Shared {
            path: path.to_path_buf(),
            positions,
            latest_ns: AtomicU64::new(0),
            failed: AtomicBool::new(false),
            finished: AtomicBool::new(false),
            failure_logged: AtomicBool::new(false),
            closed_logged: AtomicBool::new(false),
            dropped_after_close: AtomicU64::new(0),
            dropped_log_events: AtomicU64::new(0),
            log_overflow: std::sync::Mutex::new(Vec::new()),
        }
    }

    /// Why the writer thread no longer answers.
    fn gone_error(&self) -> RecorderError {
        if self.finished.load(Ordering::Acquire) {
            RecorderError::Finished {
                path: self.path.clone(),
            }
        } else {
            RecorderError::WriterGone {
                path: self.path.clone(),
            }
        }
    }

    /// Accounts for messages the writer will never see, logging once per recording.
    fn dropped(&self, topic: &str, messages: usize) {
        self.dropped_after_close
            .fetch_add(messages as u64, Ordering::Relaxed);
        if self.finished.load(Ordering::Acquire) {
            if !self.closed_logged.swap(true, Ordering::Relaxed) {
                tracing::warn!(
                    path = %self.path.display(),
                    topic,
                    "the recording is finished; messages sent to it from now on are dropped"
                );
            }
        } else if !self.failure_logged.swap(true, Ordering::Relaxed) {
            tracing::error!(
                path = %self.path.display(),
                topic,
                "the recording's writer died; messages sent to it from now on are dropped"
            );
        }
    }
}

/// An error with all its causes, for logs and for the text kept of a failure: `McapError`'s
/// own message hides the I/O error underneath ("disk full").
pub(crate) fn with_causes(error: &dyn std::error::Error) -> String {
    let mut text = error.to_string();
    let mut cause = error.source();
    while let Some(c) = cause {
        let c_text = c.to_string();
        if !text.contains(&c_text) {
            text.push_str(": ");
            text.push_str(&c_text);
        }
        cause = c.source();
    }
    text
}

/// Nanoseconds since the Unix epoch, for wall-clock stamps (not log times).
fn unix_ns() -> u128 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos())
        .unwrap_or(0)
}

/// A handle on one recording. Clones are cheap and share the file; `Send + Sync`.
#[derive(Clone)]
pub struct Recorder {
    tx: mpsc::Sender<Command>,
    shared: Arc<Shared>,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("path", &self.shared.path)
            .finish_non_exhaustive()
    }
}

impl Recorder {
    /// Creates the file at `path` (replacing one already there), writes the header, the `run`
    /// metadata (`run_id`, `protocol`, `scene`, `software_version`, `started_unix_ns`) and the
    /// `protocol.toml` and `scene.toml` attachments, makes them durable, and starts the
    /// writer thread. Its options are [`RecorderOptions::from_env`]: the defaults unless the
    /// daemon's environment sets the flush interval.
    pub fn create(path: &Path, info: &RunInfo) -> Result<Recorder, RecorderError> {
        Self::create_with(path, info, RecorderOptions::from_env()?)
    }

    /// [`Self::create`] with explicit options.
    pub fn create_with(
        path: &Path,
        info: &RunInfo,
        options: RecorderOptions,
    ) -> Result<Recorder, RecorderError> {
        let create = |source| RecorderError::Create {
            path: path.to_path_buf(),
            source,
        };
        // Locked before it is emptied, so that a file another recorder is writing is never
        // truncated, and held while the writer lives, so that `recover` leaves it alone.
        let file = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(path)
            .map_err(create)?;
        file.try_lock().map_err(|e| {
            create(match e {
                std::fs::TryLockError::WouldBlock => std::io::Error::new(
                    std::io::ErrorKind::ResourceBusy,
                    "another recorder is writing this file",
                ),
                std::fs::TryLockError::Error(e) => e,
            })
        })?;
        file.set_len(0).map_err(create)?;
        let sync = file.try_clone().map_err(create)?;
        Self::start(
            path,
            BufWriter::with_capacity(1 << 20, file),
            Some(sync),
            info,
            options,
        )
    }

    /// [`Self::create`] over any sink: the file, or a failing one in tests.
    fn start<W: Sink>(
        path: &Path,
        sink: W,
        sync: Option<File>,
        info: &RunInfo,
        options: RecorderOptions,
    ) -> Result<Recorder, RecorderError> {
        let mcap_err = |source| RecorderError::Mcap {
            path: path.to_path_buf(),
            source,
        };
        let mut mcap = write_options(
            format!(
                "kovacsd/{} {}",
                env!("CARGO_PKG_VERSION"),
                mcap::LIBRARY_IDENTIFIER
            ),
            options.message_indexes,
        )
        .create(sink)
        .map_err(mcap_err)?;
        // The origin of the run clock, the log time of every message (see the module doc).
        let clock = RunClock::start();
        let started = u128::from(clock.origin_unix_ns);
        let run = mcap::records::Metadata {
            name: "run".into(),
            metadata: BTreeMap::from([
                ("run_id".to_string(), info.run_id.clone()),
                ("protocol".to_string(), info.protocol_name.clone()),
                ("scene".to_string(), info.scene_name.clone()),
                (
                    "software_version".to_string(),
                    info.software_version.clone(),
                ),
                ("started_unix_ns".to_string(), started.to_string()),
                ("log_time".to_string(), LOG_TIME_CLOCK.to_string()),
                ("flush_interval_s".to_string(), options.metadata_value()),
            ]),
        };
        mcap.write_metadata(&run).map_err(mcap_err)?;
        for (name, text) in [
            ("protocol.toml", &info.protocol_toml),
            ("scene.toml", &info.scene_toml),
        ] {
            let attachment = mcap::Attachment {
                log_time: 0,
                create_time: u64::try_from(started).unwrap_or(u64::MAX),
                name: name.into(),
                media_type: "application/toml".into(),
                data: Cow::Borrowed(text.as_bytes()),
            };
            mcap.attach(&attachment).map_err(mcap_err)?;
        }
        mcap.flush().map_err(mcap_err)?;
        if let Some(file) = &sync {
            file.sync_data().map_err(|source| RecorderError::Io {
                path: path.to_path_buf(),
                source,
            })?;
        }

        let shared = Arc::new(Shared::new(path, options.positions));
        let (tx, rx) = mpsc::channel(CHANNEL_CAPACITY);
        // The writer waits on its channel and on the flush deadline at once: a runtime of
        // its own, with only a timer, so that no runtime of the caller's is needed.
        let timer = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .build()
            .map_err(RecorderError::Spawn)?;
        let thread = WriterThread::new(
            shared.clone(),
            mcap,
            sync,
            rx,
            clock,
            options.flush_interval,
        );
        std::thread::Builder::new()
            .name("mcap-recorder".into())
            .spawn(move || thread.run(&timer))
            .map_err(RecorderError::Spawn)?;
        Ok(Recorder { tx, shared })
    }

    /// The file this recorder writes.
    pub fn path(&self) -> &Path {
        &self.shared.path
    }

    /// The largest rig time any message carried so far: the clock of `/log`.
    pub fn latest_time(&self) -> RigTime {
        RigTime::from_secs(self.shared.latest_ns.load(Ordering::Relaxed) as f64 * 1e-9)
    }

    /// `/log` events the [`LogLayer`] dropped because the channel was full.
    pub fn dropped_log_events(&self) -> u64 {
        self.shared.dropped_log_events.load(Ordering::Relaxed)
    }

    /// Messages that never reached the file because it was finished or its writer failed.
    pub fn dropped_messages(&self) -> u64 {
        self.shared.dropped_after_close.load(Ordering::Relaxed)
    }

    /// Records `message` as JSON on a low-rate topic, stamped with rig time `log_time` (the
    /// publish time; see the module doc). A message that is not an object is wrapped into one
    /// (`{"items": [...]}` for a list, `{"value": ...}` otherwise), since Foxglove reads JSON
    /// objects only. A message that cannot be serialized (e.g. a map with non-string keys) is
    /// logged and dropped.
    pub async fn json<T: serde::Serialize + ?Sized>(
        &self,
        topic: Topic,
        log_time: RigTime,
        message: &T,
    ) {
        let mut batch = Batch::new(Stream::Json(topic));
        if let Err(e) = serde_json::to_writer(&mut batch.data, message) {
            tracing::error!(%topic, "cannot serialize a message, dropped: {e}");
            return;
        }
        wrap_non_object(&mut batch.data);
        batch.end_message(log_time.as_nanos());
        self.send(batch).await;
    }

    /// Records frames on `/camera/frames`, one `kovacs/CameraFrame` each, stamped with the
    /// latest rig time seen (see the module doc); prefer [`Self::frames_at`] when the
    /// trigger instant is known.
    pub async fn frames(&self, realization: u32, step: &str, frames: &[Frame]) {
        let now = self.shared.latest_ns.load(Ordering::Relaxed);
        self.send_frames(realization, step, frames, |_| now).await;
    }

    /// Records frames on `/camera/frames`, each stamped at rig time `trigger + frame.t`, the
    /// trigger being the instant the trigger box reported for the clip.
    pub async fn frames_at(
        &self,
        realization: u32,
        step: &str,
        trigger: RigTime,
        frames: &[Frame],
    ) {
        self.send_frames(realization, step, frames, |f| (trigger + f.t).as_nanos())
            .await;
    }

    async fn send_frames(
        &self,
        realization: u32,
        step: &str,
        frames: &[Frame],
        log_time: impl Fn(&Frame) -> u64,
    ) {
        for part in frames.chunks(FRAMES_PER_BATCH) {
            let mut batch = Batch::new(Stream::CameraFrames);
            batch.data.reserve(part.len() * (64 + step.len()));
            batch.messages.reserve(part.len());
            for frame in part {
                cdr::encode_camera_frame(&mut batch.data, realization, step, frame);
                batch.end_message(log_time(frame));
            }
            self.send(batch).await;
        }
    }

    /// Records every frame's positions on `/camera/positions`, one `kovacs/Positions` each,
    /// stamped at rig time `trigger + frame.t`; `extent` is the view's width and height, m.
    /// Nothing where the recording was created without positions
    /// ([`RecorderOptions::positions`]).
    pub async fn positions_at(
        &self,
        realization: u32,
        step: &str,
        trigger: RigTime,
        extent: [f64; 2],
        frames: &[PositionFrame],
    ) {
        if !self.shared.positions {
            return;
        }
        // A batch of about 1 MB: the lab's 4711 spheres take 38 kB a frame.
        let per = frames
            .first()
            .map_or(1, |f| (1 << 20) / (64 + 8 * f.x.len()).max(1))
            .clamp(1, FRAMES_PER_BATCH);
        for part in frames.chunks(per) {
            let mut batch = Batch::new(Stream::CameraPositions);
            batch
                .data
                .reserve(part.iter().map(|f| 64 + step.len() + 8 * f.x.len()).sum());
            batch.messages.reserve(part.len());
            for frame in part {
                cdr::encode_positions(&mut batch.data, realization, step, extent, frame);
                batch.end_message((trigger + frame.t).as_nanos());
            }
            self.send(batch).await;
        }
    }

    /// Records a scope capture on `/scope/drive` or `/scope/trigger` as one
    /// `kovacs/ScopeTrace`, stamped at its first sample's rig time `t0`.
    pub async fn trace(&self, realization: u32, step: &str, trace: &Trace) {
        let stream = match trace.signal {
            ScopeSignal::Drive => Stream::ScopeDrive,
            ScopeSignal::Trigger => Stream::ScopeTrigger,
        };
        let mut batch = Batch::new(stream);
        batch.data.reserve(64 + step.len() + 4 * trace.volts.len());
        cdr::encode_scope_trace(&mut batch.data, realization, step, trace);
        batch.end_message(trace.t0.as_nanos());
        self.send(batch).await;
    }

    async fn send(&self, batch: Batch) {
        if batch.messages.is_empty() {
            return;
        }
        self.shared
            .latest_ns
            .fetch_max(batch.latest(), Ordering::Relaxed);
        if self.shared.failed.load(Ordering::Acquire) {
            self.shared
                .dropped(batch.stream.topic(), batch.messages.len());
            return;
        }
        if let Err(mpsc::error::SendError(Command::Batch(b))) =
            self.tx.send(Command::Batch(batch)).await
        {
            self.shared.dropped(b.stream.topic(), b.messages.len());
        }
    }

    /// For the [`LogLayer`]: never waits, counts what the full channel refuses.
    pub(crate) fn try_send_log(&self, batch: Batch) {
        match self.tx.try_send(Command::Batch(batch)) {
            Ok(()) => {}
            Err(mpsc::error::TrySendError::Full(Command::Batch(batch))) => {
                let mut parked = self
                    .shared
                    .log_overflow
                    .lock()
                    .unwrap_or_else(|p| p.into_inner());
                if parked.len() < LOG_BACKLOG {
                    parked.push(batch);
                } else {
                    self.shared
                        .dropped_log_events
                        .fetch_add(1, Ordering::Relaxed);
                }
            }
            Err(mpsc::error::TrySendError::Full(_)) => {}
            // Finished or failed: the layer outlives recordings and logs nothing about it.
            Err(mpsc::error::TrySendError::Closed(_)) => {}
        }
    }

    /// Takes the parked `/log` events, for the writer.
    pub(crate) fn take_log_overflow(shared: &Shared) -> Vec<Batch> {
        std::mem::take(
            &mut *shared
                .log_overflow
                .lock()
                .unwrap_or_else(|p| p.into_inner()),
        )
    }

    pub(crate) fn latest_ns(&self) -> u64 {
        self.shared.latest_ns.load(Ordering::Relaxed)
    }

    pub(crate) fn is_closed(&self) -> bool {
        self.shared.finished.load(Ordering::Acquire) || self.shared.failed.load(Ordering::Acquire)
    }

    /// A step boundary: closes the open chunk and flushes and fsyncs the file. Returns once
    /// everything sent before it is on disk, or the writer's kept error.
    pub async fn flush(&self) -> Result<(), RecorderError> {
        let (reply, answer) = oneshot::channel();
        self.tx
            .send(Command::Flush(reply))
            .await
            .map_err(|_| self.shared.gone_error())?;
        answer.await.map_err(|_| self.shared.gone_error())?
    }

    /// Writes the summary and footer and closes the file, after everything sent before it.
    /// Other clones may stay alive; what they send afterwards is dropped with a warning.
    pub async fn finish(self) -> Result<RecordingSummary, RecorderError> {
        let (reply, answer) = oneshot::channel();
        self.tx
            .send(Command::Finish(reply))
            .await
            .map_err(|_| self.shared.gone_error())?;
        answer.await.map_err(|_| self.shared.gone_error())?
    }

    /// Test only: stops the writer as a crash would, leaving the file without a summary.
    #[cfg(test)]
    pub(crate) async fn abandon(self) {
        let (reply, answer) = oneshot::channel();
        if self.tx.send(Command::Abandon(reply)).await.is_ok() {
            let _ = answer.await;
        }
    }

    /// Test only: a recorder over an arbitrary sink.
    #[cfg(test)]
    pub(crate) fn with_sink<W: Sink>(
        path: &Path,
        sink: W,
        info: &RunInfo,
        options: RecorderOptions,
    ) -> Result<Recorder, RecorderError> {
        Self::start(path, sink, None, info, options)
    }
}
