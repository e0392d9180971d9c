//! Recovery of a recording that a crash (SIGKILL, power loss) left without its summary and
//! footer.
//!
//! The recorder closes a chunk and fsyncs at every step boundary and at least every flush
//! interval (one second by default), so such a file is whole up to its last complete chunk and
//! ends in a torn one. [`recover`] streams it with the `mcap`
//! crate's lenient [`LinearReader`] (end magic not required), decompresses every complete
//! chunk whole (CRC checked; the first bad or torn record ends the read), and writes what it
//! read into a new, finished file at the original path, keeping the schema and channel ids,
//! sequences and log times, the `run` metadata and the attachments. It then appends what the
//! crash itself means: a `run` / `interrupted` event on `/protocol/events`, the shaker stop
//! commanded after the restart (if any) on `/shaker/status`, and a `recovery` metadata record.
//!
//! Nothing is lost: the original bytes are first renamed to `<file>.partial`, and the new file
//! is written beside it and renamed into place only once complete and synced. A crash during
//! recovery leaves the `.partial` file, which the next recovery starts from.
//!
//! A recording being written is never touched: the recorder holds an exclusive advisory lock
//! on its file for as long as it writes (the kernel drops it when the process dies), and
//! recovery first takes the same lock.

use super::topics::Stream;
use super::{RecorderError, Topic, unix_ns, write_options};
use mcap::read::{ChunkReader, LinearReader, Options};
use mcap::records::{MessageHeader, Metadata, Record};
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::fs::{File, OpenOptions, TryLockError};
use std::io::BufWriter;
use std::path::{Path, PathBuf};

/// What the restart did about the crash, recorded into the recovered file.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Interruption {
    /// Why the run ended, in words.
    pub detail: String,
    /// The shaker stop commanded after the restart, if a rig was at hand.
    pub shaker_stop: Option<ShakerStop>,
}

/// A shaker stop, as `/shaker/status` records it: after every realization (event
/// [`ShakerStop::STOPPED`]) and after a crash (step `recovery`, event
/// [`ShakerStop::COMMANDED`]), in one shape.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct ShakerStop {
    /// The rig the stop went to.
    pub rig: String,
    /// The step of the realization that ended, or `recovery`.
    pub step: String,
    pub event: String,
    /// The realization that ended, if the stop ended one (absent otherwise: every topic's
    /// schema has `realization` as an integer).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub realization: Option<u32>,
    /// Whether the controller accepted the stop.
    pub accepted: bool,
    /// Whether the controller then reported itself driven (`None`: no report, so the state
    /// of the shaker is unknown).
    pub running: Option<bool>,
    /// What went wrong, if anything did.
    pub error: Option<String>,
}

impl ShakerStop {
    pub const STOPPED: &'static str = "stopped";
    pub const COMMANDED: &'static str = "stop-commanded";
    pub const RECOVERY: &'static str = "recovery";

    /// A stop commanded to make a rig safe after a crash, before anything was sent.
    pub fn recovery(rig: &str) -> ShakerStop {
        ShakerStop {
            rig: rig.to_string(),
            step: ShakerStop::RECOVERY.into(),
            event: ShakerStop::COMMANDED.into(),
            realization: None,
            accepted: false,
            running: None,
            error: None,
        }
    }
}

/// What [`recover`] did.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Recovery {
    /// The recovered, finished file.
    pub path: PathBuf,
    /// The original bytes, kept.
    pub partial: PathBuf,
    /// Messages carried over.
    pub messages: u64,
    /// Complete chunks carried over.
    pub chunks: u64,
    /// Why reading stopped before the end of the original (the torn chunk), if it did.
    pub stopped_at: Option<String>,
    /// Size of the original, bytes.
    pub original_bytes: u64,
}

/// Whether `path` is a recording without its summary (one a crash cut short).
pub fn is_unfinished(path: &Path) -> Result<bool, RecorderError> {
    let buf = std::fs::read(path).map_err(|source| RecorderError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    Ok(!is_finished(&buf))
}

fn is_finished(buf: &[u8]) -> bool {
    buf.starts_with(mcap::MAGIC)
        && buf.ends_with(mcap::MAGIC)
        && matches!(mcap::Summary::read(buf), Ok(Some(_)))
}

/// The name the original bytes are kept under: `<file>.partial`, numbered if taken.
fn partial_path(path: &Path) -> PathBuf {
    let base = path.as_os_str().to_owned();
    let mut n = 1;
    loop {
        let mut name = base.clone();
        name.push(".partial");
        if n > 1 {
            name.push(format!(".{n}"));
        }
        let candidate = PathBuf::from(name);
        if !candidate.exists() {
            return candidate;
        }
        n += 1;
    }
}

/// Recovers the recording at `path` (see the module doc). Returns `None` when the file is
/// finished already. If `path` is missing but `<path>.partial` exists (a recovery that was
/// itself interrupted), recovers from that. Fails with [`RecorderError::InUse`] while a live
/// recorder holds the file.
pub fn recover(path: &Path, note: &Interruption) -> Result<Option<Recovery>, RecorderError> {
    let io = |source| RecorderError::Io {
        path: path.to_path_buf(),
        source,
    };
    let mut kept = PathBuf::from(format!("{}.partial", path.display()));
    let source = if path.exists() {
        let file = OpenOptions::new().read(true).open(path).map_err(io)?;
        match file.try_lock() {
            Ok(()) => {}
            Err(TryLockError::WouldBlock) => {
                return Err(RecorderError::InUse {
                    path: path.to_path_buf(),
                });
            }
            Err(TryLockError::Error(e)) => return Err(io(e)),
        }
        let buf = std::fs::read(path).map_err(io)?;
        if is_finished(&buf) {
            return Ok(None);
        }
        kept = partial_path(path);
        std::fs::rename(path, &kept).map_err(io)?;
        sync_dir(path);
        drop(file);
        buf
    } else if kept.exists() {
        std::fs::read(&kept).map_err(|source| RecorderError::Read {
            path: kept.clone(),
            source,
        })?
    } else {
        return Err(RecorderError::Read {
            path: path.to_path_buf(),
            source: std::io::Error::from(std::io::ErrorKind::NotFound),
        });
    };
    if !source.starts_with(mcap::MAGIC) {
        return Err(RecorderError::Parse {
            path: kept,
            source: mcap::McapError::BadMagic,
        });
    }

    let tmp = PathBuf::from(format!("{}.recovering", path.display()));
    let file = File::create(&tmp).map_err(|source| RecorderError::Create {
        path: tmp.clone(),
        source,
    })?;
    let sync = file.try_clone().map_err(io)?;
    let mcap_err = |source| RecorderError::Mcap {
        path: tmp.clone(),
        source,
    };
    let options = write_options(
        format!(
            "kovacsd/{} (recovered) {}",
            env!("CARGO_PKG_VERSION"),
            mcap::LIBRARY_IDENTIFIER
        ),
        false,
    );
    let mut out = options
        .create(BufWriter::with_capacity(1 << 20, file))
        .map_err(mcap_err)?;
    let mut copy = Copy::default();
    let stopped_at = copy.run(&source, &mut out).map_err(mcap_err)?;
    copy.append_interruption(&mut out, note, &kept, stopped_at.as_deref())
        .map_err(mcap_err)?;
    out.finish().map_err(mcap_err)?;
    out.into_inner()
        .into_inner()
        .map_err(|e| io(e.into_error()))?;
    sync.sync_all().map_err(io)?;
    drop(sync);
    std::fs::rename(&tmp, path).map_err(io)?;
    sync_dir(path);
    Ok(Some(Recovery {
        path: path.to_path_buf(),
        partial: kept,
        messages: copy.messages,
        chunks: copy.chunks,
        stopped_at,
        original_bytes: source.len() as u64,
    }))
}

/// Makes a rename durable. Best effort: not every file system can sync a directory.
fn sync_dir(path: &Path) {
    if let Some(dir) = path.parent()
        && let Ok(d) = File::open(if dir.as_os_str().is_empty() {
            Path::new(".")
        } else {
            dir
        })
    {
        let _ = d.sync_all();
    }
}

/// The copy of one file's records into a new writer.
#[derive(Default)]
struct Copy {
    /// Channel id by topic, for the records appended after the copy.
    topics: HashMap<String, u16>,
    /// The next sequence number of every channel.
    sequences: HashMap<u16, u32>,
    latest_log_time: u64,
    latest_publish_time: u64,
    messages: u64,
    chunks: u64,
}

type Out = mcap::Writer<BufWriter<File>>;

impl Copy {
    /// Copies every record up to the first one that cannot be read; returns why it stopped,
    /// if before the end.
    fn run(&mut self, buf: &[u8], out: &mut Out) -> Result<Option<String>, mcap::McapError> {
        let reader = match LinearReader::new_with_options(buf, Options::IgnoreEndMagic.into()) {
            Ok(r) => r,
            Err(e) => return Ok(Some(e.to_string())),
        };
        for record in reader {
            match record {
                Ok(Record::Chunk { header, data }) => {
                    // Whole or not at all: a chunk's records are written only once all of
                    // them decompressed and its CRC matched.
                    let records: Result<Vec<Record<'_>>, _> =
                        ChunkReader::new(header, &data).and_then(|r| r.collect());
                    match records {
                        Ok(records) => {
                            for r in records {
                                self.record(r, out)?;
                            }
                            self.chunks += 1;
                        }
                        Err(e) => return Ok(Some(format!("bad chunk: {e}"))),
                    }
                }
                Ok(Record::DataEnd(_)) => return Ok(None),
                Ok(r) => self.record(r, out)?,
                Err(e) => return Ok(Some(e.to_string())),
            }
        }
        Ok(None)
    }

    fn record(&mut self, record: Record<'_>, out: &mut Out) -> Result<(), mcap::McapError> {
        match record {
            Record::Schema { header, data } => {
                out.add_schema_with_id(header.id, &header.name, &header.encoding, &data)?;
            }
            Record::Channel(c) => {
                out.add_channel_with_id(
                    c.id,
                    c.schema_id,
                    &c.topic,
                    &c.message_encoding,
                    &c.metadata,
                )?;
                self.topics.insert(c.topic, c.id);
            }
            Record::Message { header, data } => {
                out.write_to_known_channel(&header, &data)?;
                let next = self.sequences.entry(header.channel_id).or_insert(0);
                *next = (*next).max(header.sequence.wrapping_add(1));
                self.latest_log_time = self.latest_log_time.max(header.log_time);
                self.latest_publish_time = self.latest_publish_time.max(header.publish_time);
                self.messages += 1;
            }
            Record::Metadata(m) => out.write_metadata(&m)?,
            Record::Attachment { header, data, .. } => out.attach(&mcap::Attachment {
                log_time: header.log_time,
                create_time: header.create_time,
                name: header.name,
                media_type: header.media_type,
                data,
            })?,
            // The header is the new writer's own; indexes and the rest are rebuilt.
            _ => {}
        }
        Ok(())
    }

    fn channel(&mut self, topic: Topic, out: &mut Out) -> Result<u16, mcap::McapError> {
        if let Some(&id) = self.topics.get(topic.name()) {
            return Ok(id);
        }
        let spec = Stream::Json(topic).spec();
        let schema = out.add_schema(spec.schema_name, spec.schema_encoding, &spec.schema_data)?;
        let id = out.add_channel(schema, spec.topic, spec.message_encoding, &BTreeMap::new())?;
        self.topics.insert(topic.name().to_string(), id);
        Ok(id)
    }

    fn json(
        &mut self,
        out: &mut Out,
        topic: Topic,
        message: &serde_json::Value,
    ) -> Result<(), mcap::McapError> {
        let channel_id = self.channel(topic, out)?;
        let sequence = self.sequences.entry(channel_id).or_insert(0);
        let header = MessageHeader {
            channel_id,
            sequence: *sequence,
            log_time: self.latest_log_time,
            publish_time: self.latest_publish_time,
        };
        *sequence = sequence.wrapping_add(1);
        let data = serde_json::to_vec(message).expect("JSON values serialize");
        out.write_to_known_channel(&header, &data)
    }

    /// The records of the crash itself, stamped at the latest log time read so they sort last.
    fn append_interruption(
        &mut self,
        out: &mut Out,
        note: &Interruption,
        kept: &Path,
        stopped_at: Option<&str>,
    ) -> Result<(), mcap::McapError> {
        let detail = if note.detail.is_empty() {
            "the daemon stopped before the run ended; recovered up to the last complete chunk"
        } else {
            note.detail.as_str()
        };
        let messages = self.messages;
        self.json(
            out,
            Topic::ProtocolEvents,
            &serde_json::json!({"step": "run", "event": "interrupted", "detail": detail}),
        )?;
        if let Some(stop) = &note.shaker_stop {
            self.json(
                out,
                Topic::ShakerStatus,
                &serde_json::to_value(stop).expect("plain data"),
            )?;
        }
        let mut metadata = BTreeMap::from([
            ("recovered_unix_ns".to_string(), unix_ns().to_string()),
            ("messages_recovered".to_string(), messages.to_string()),
            ("chunks_recovered".to_string(), self.chunks.to_string()),
            (
                "original".to_string(),
                kept.file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default(),
            ),
            ("detail".to_string(), detail.to_string()),
        ]);
        if let Some(why) = stopped_at {
            metadata.insert("stopped_at".to_string(), why.to_string());
        }
        if let Some(stop) = &note.shaker_stop {
            metadata.insert("shaker_stop_accepted".into(), stop.accepted.to_string());
        }
        out.write_metadata(&Metadata {
            name: "recovery".into(),
            metadata,
        })?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::recorder::{Recorder, RunInfo};
    use kovacs_drivers::RigTime;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!(
            "kovacs-recover-{name}-{}-{}",
            std::process::id(),
            unix_ns()
        ));
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn info() -> RunInfo {
        RunInfo {
            run_id: "r".into(),
            protocol_name: "p".into(),
            protocol_toml: "name = \"p\"\n".into(),
            scene_name: "s".into(),
            scene_toml: "physics = \"kinetic\"\n".into(),
            software_version: "test".into(),
        }
    }

    /// (topic, JSON) of every message, read with the crate's strict reader.
    fn messages(path: &Path) -> Vec<(String, serde_json::Value)> {
        let bytes = std::fs::read(path).unwrap();
        assert!(mcap::Summary::read(&bytes).unwrap().is_some(), "finished");
        mcap::MessageStream::new(&bytes)
            .unwrap()
            .map(|m| {
                let m = m.unwrap();
                (
                    m.channel.topic.clone(),
                    serde_json::from_slice(&m.data).unwrap(),
                )
            })
            .collect()
    }

    fn is_in_use(r: Result<Option<Recovery>, RecorderError>) -> bool {
        matches!(r, Err(RecorderError::InUse { .. }))
    }

    /// A crash after a flush: what was flushed comes back, the crash is recorded, the
    /// original is kept byte for byte, and a live recording is never touched.
    #[tokio::test]
    async fn a_crashed_recording_comes_back_up_to_its_flush() {
        let dir = scratch("crash");
        let path = dir.join("run.mcap");
        let rec = Recorder::create(&path, &info()).unwrap();
        for i in 0..50u32 {
            rec.json(
                Topic::Accel,
                RigTime::from_secs(f64::from(i)),
                &serde_json::json!({"realization": i, "step": "1-steady"}),
            )
            .await;
        }
        rec.flush().await.unwrap();
        // The file is being written: recovery keeps off it.
        assert!(is_in_use(recover(&path, &Interruption::default())));
        for i in 50..60u32 {
            rec.json(
                Topic::Accel,
                RigTime::from_secs(f64::from(i)),
                &serde_json::json!({"realization": i, "step": "2-steady-gamma_w"}),
            )
            .await;
        }
        rec.abandon().await;
        let original = std::fs::read(&path).unwrap();
        assert!(!original.ends_with(mcap::MAGIC));
        assert!(is_unfinished(&path).unwrap());

        let note = Interruption {
            detail: "killed".into(),
            shaker_stop: Some(ShakerStop {
                accepted: true,
                running: Some(false),
                ..ShakerStop::recovery("kinetic")
            }),
        };
        let r = recover(&path, &note).unwrap().expect("recovered");
        assert_eq!(std::fs::read(&r.partial).unwrap(), original);
        assert!(r.messages >= 50 && r.messages <= 60, "{r:?}");
        let m = messages(&path);
        let accel: Vec<u64> = m
            .iter()
            .filter(|(t, _)| t == "/accel")
            .map(|(_, v)| v["realization"].as_u64().unwrap())
            .collect();
        assert_eq!(accel.len() as u64, r.messages);
        assert_eq!(
            accel[..50],
            (0..50).collect::<Vec<u64>>()[..],
            "every flushed message"
        );
        let (topic, event) = &m[m.len() - 2];
        assert_eq!(topic, "/protocol/events");
        assert_eq!(event["event"], "interrupted");
        assert_eq!(event["detail"], "killed");
        let (topic, stop) = m.last().unwrap();
        assert_eq!(topic, "/shaker/status");
        assert_eq!(stop["running"], false);
        // The run metadata and the attachments survive.
        let inspection = crate::recorder::inspect(&path).unwrap();
        assert!(inspection.finished);
        assert_eq!(inspection.run()["run_id"], "r");
        assert!(inspection.metadata.contains_key("recovery"));
        assert_eq!(inspection.attachments.len(), 2);
        // Nothing more to do on a finished file.
        assert!(recover(&path, &note).unwrap().is_none());
        let _ = std::fs::remove_dir_all(&dir);
    }

    /// A file cut at any byte: recovery always yields a valid file, never fewer messages for
    /// a longer prefix, and all of them for the whole data section.
    #[tokio::test]
    async fn any_truncation_recovers_to_a_valid_prefix() {
        let dir = scratch("truncate");
        let whole = dir.join("whole.mcap");
        let rec = Recorder::create(&whole, &info()).unwrap();
        for i in 0..40u32 {
            rec.json(
                Topic::ProtocolEvents,
                RigTime::from_secs(f64::from(i)),
                &serde_json::json!({"step": "s", "event": "e", "i": i}),
            )
            .await;
            if i % 10 == 9 {
                rec.flush().await.unwrap();
            }
        }
        rec.finish().await.unwrap();
        let bytes = std::fs::read(&whole).unwrap();
        let data_end = {
            let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
            summary
                .chunk_indexes
                .iter()
                .map(|c| c.chunk_start_offset + c.chunk_length)
                .max()
                .unwrap() as usize
        };
        let mut last = 0;
        let step = (bytes.len() / 60).max(1);
        for cut in (8..bytes.len()).step_by(step).chain([data_end]) {
            let path = dir.join(format!("cut-{cut}.mcap"));
            std::fs::write(&path, &bytes[..cut]).unwrap();
            let Some(r) = recover(&path, &Interruption::default()).unwrap() else {
                panic!("a cut file is unfinished");
            };
            let events = messages(&path)
                .into_iter()
                .filter(|(_, v)| v["event"] == "e")
                .count() as u64;
            assert_eq!(events, r.messages);
            assert!(r.messages >= last || cut == data_end, "cut {cut}");
            last = r.messages;
            if cut == data_end {
                assert_eq!(r.messages, 40, "the whole data section");
            }
        }
        // The cut files flushed every ten messages: each complete chunk came back whole.
        assert!(last % 10 == 0);
        let _ = std::fs::remove_dir_all(&dir);
    }
}
