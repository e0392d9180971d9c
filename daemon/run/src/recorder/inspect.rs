//! What a recording holds, read back with the `mcap` crate: for `kovacsd inspect` and for
//! checking the file a crash left behind.

use super::RecorderError;
use mcap::read::{ChunkReader, LinearReader, Options};
use mcap::records::Record;
use serde::Serialize;
use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::{Path, PathBuf};

/// The protocol keys the summary shows, in this order.
const PROTOCOL_KEYS: [&str; 5] = ["name", "gamma_0", "gamma_s", "gamma_w", "realizations"];

/// A recording's contents, as [`inspect`] found them.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Inspection {
    pub path: PathBuf,
    /// Whether the file has its summary and footer, i.e. was finished. An unfinished file (a
    /// crash, or a run still being recorded) is read up to its last complete chunk.
    pub finished: bool,
    /// For a file read by streaming: why reading stopped before the end of the file, if it did
    /// (typically the chunk a crash cut short).
    pub stopped_at: Option<String>,
    pub messages: u64,
    /// One entry per channel, sorted by topic.
    pub topics: Vec<TopicInfo>,
    /// Smallest and largest log time, in s on the run clock (Unix time; see the recorder's
    /// module doc).
    pub first_log_time_s: Option<f64>,
    pub last_log_time_s: Option<f64>,
    /// Metadata records by name: `run`, and `run_end` in a finished file.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    pub attachments: Vec<AttachmentInfo>,
    /// The `protocol.toml` attachment's main keys it has: `name`, `gamma_0`, `gamma_s`,
    /// `gamma_w`, `realizations`.
    pub protocol: BTreeMap<String, toml::Value>,
    /// Why `protocol.toml` could not be summarised, if it is there but is not TOML.
    pub protocol_error: Option<String>,
}

impl Inspection {
    /// The `run` metadata record, empty if absent.
    pub fn run(&self) -> BTreeMap<String, String> {
        self.metadata.get("run").cloned().unwrap_or_default()
    }

    /// Messages on `topic`, 0 if it has none.
    pub fn count(&self, topic: &str) -> u64 {
        self.topics
            .iter()
            .filter(|t| t.topic == topic)
            .map(|t| t.messages)
            .sum()
    }
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct TopicInfo {
    pub topic: String,
    /// Empty when the channel has no schema.
    pub schema_name: String,
    pub schema_encoding: String,
    pub message_encoding: String,
    pub messages: u64,
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct AttachmentInfo {
    pub name: String,
    pub media_type: String,
    pub size: u64,
}

/// Reads the recording at `path`. A finished file is described from its summary section; one
/// without a usable summary (cut short by a crash, or still being written) is streamed from
/// the start and reported as unfinished, counting the messages of every complete chunk.
pub fn inspect(path: &Path) -> Result<Inspection, RecorderError> {
    let buf = std::fs::read(path).map_err(|source| RecorderError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let parse = |source| RecorderError::Parse {
        path: path.to_path_buf(),
        source,
    };
    if !buf.starts_with(mcap::MAGIC) {
        return Err(parse(mcap::McapError::BadMagic));
    }
    // Only a file that ends in the magic has a footer to look for; reading one that does not
    // is the unfinished case, not an error.
    let summary = if buf.ends_with(mcap::MAGIC) {
        mcap::Summary::read(&buf).ok()
    } else {
        None
    };
    let mut inspection = match summary {
        Some(Some(summary)) if summary.stats.is_some() => {
            from_summary(&buf, &summary).map_err(parse)?
        }
        // A footer without a summary, or a summary without statistics: a finished file
        // written by another tool; only streaming can count it.
        Some(_) => {
            let mut i = from_stream(&buf);
            i.finished = true;
            i
        }
        None => from_stream(&buf),
    };
    inspection.path = path.to_path_buf();
    Ok(inspection)
}

fn empty() -> Inspection {
    Inspection {
        path: PathBuf::new(),
        finished: false,
        stopped_at: None,
        messages: 0,
        topics: Vec::new(),
        first_log_time_s: None,
        last_log_time_s: None,
        metadata: BTreeMap::new(),
        attachments: Vec::new(),
        protocol: BTreeMap::new(),
        protocol_error: None,
    }
}

fn from_summary(buf: &[u8], summary: &mcap::Summary) -> Result<Inspection, mcap::McapError> {
    let mut out = empty();
    out.finished = true;
    let stats = summary.stats.as_ref().expect("checked by the caller");
    out.messages = stats.message_count;
    if stats.message_count > 0 {
        out.first_log_time_s = Some(stats.message_start_time as f64 * 1e-9);
        out.last_log_time_s = Some(stats.message_end_time as f64 * 1e-9);
    }
    for (id, channel) in &summary.channels {
        let schema = channel.schema.as_deref();
        out.topics.push(TopicInfo {
            topic: channel.topic.clone(),
            schema_name: schema.map(|s| s.name.clone()).unwrap_or_default(),
            schema_encoding: schema.map(|s| s.encoding.clone()).unwrap_or_default(),
            message_encoding: channel.message_encoding.clone(),
            messages: stats.channel_message_counts.get(id).copied().unwrap_or(0),
        });
    }
    for index in &summary.metadata_indexes {
        let m = mcap::read::metadata(buf, index)?;
        out.metadata.insert(m.name, m.metadata);
    }
    for index in &summary.attachment_indexes {
        out.attachments.push(AttachmentInfo {
            name: index.name.clone(),
            media_type: index.media_type.clone(),
            size: index.data_size,
        });
        if index.name == "protocol.toml" {
            let a = mcap::read::attachment(buf, index)?;
            summarise_protocol(&mut out, &a.data);
        }
    }
    sort(&mut out);
    Ok(out)
}

/// Streams the data section. Each chunk is decompressed whole before any of its records is
/// counted, so the counts stop exactly at the last complete chunk.
fn from_stream(buf: &[u8]) -> Inspection {
    let mut out = empty();
    let mut schemas: HashMap<u16, (String, String)> = HashMap::new();
    let mut channels: HashMap<u16, mcap::records::Channel> = HashMap::new();
    let mut counts: BTreeMap<u16, u64> = BTreeMap::new();
    let mut bounds: Option<(u64, u64)> = None;

    let mut on_record = |record: Record<'_>, out: &mut Inspection| match record {
        Record::Schema { header, .. } => {
            schemas.insert(header.id, (header.name, header.encoding));
        }
        Record::Channel(c) => {
            channels.insert(c.id, c);
        }
        Record::Message { header, .. } => {
            *counts.entry(header.channel_id).or_insert(0) += 1;
            let t = header.log_time;
            bounds = Some(bounds.map_or((t, t), |(a, b)| (a.min(t), b.max(t))));
        }
        Record::Metadata(m) => {
            out.metadata.insert(m.name, m.metadata);
        }
        Record::Attachment { header, data, .. } => {
            out.attachments.push(AttachmentInfo {
                name: header.name.clone(),
                media_type: header.media_type,
                size: data.len() as u64,
            });
            if header.name == "protocol.toml" {
                summarise_protocol(out, &data);
            }
        }
        _ => {}
    };

    let reader = match LinearReader::new_with_options(buf, Options::IgnoreEndMagic.into()) {
        Ok(r) => r,
        Err(e) => {
            out.stopped_at = Some(e.to_string());
            return out;
        }
    };
    for record in reader {
        match record {
            Ok(Record::Chunk { header, data }) => {
                let records: Result<Vec<Record<'_>>, _> =
                    ChunkReader::new(header, &data).and_then(|r| r.collect());
                match records {
                    Ok(records) => {
                        for r in records {
                            on_record(r, &mut out);
                        }
                    }
                    Err(e) => {
                        out.stopped_at = Some(format!("bad chunk: {e}"));
                        break;
                    }
                }
            }
            // The summary section after it only repeats what the data section said.
            Ok(Record::DataEnd(_)) => break,
            Ok(r) => on_record(r, &mut out),
            Err(e) => {
                out.stopped_at = Some(e.to_string());
                break;
            }
        }
    }

    out.messages = counts.values().sum();
    if let Some((a, b)) = bounds {
        out.first_log_time_s = Some(a as f64 * 1e-9);
        out.last_log_time_s = Some(b as f64 * 1e-9);
    }
    for (id, channel) in channels {
        let (schema_name, schema_encoding) =
            schemas.get(&channel.schema_id).cloned().unwrap_or_default();
        out.topics.push(TopicInfo {
            topic: channel.topic,
            schema_name,
            schema_encoding,
            message_encoding: channel.message_encoding,
            messages: counts.get(&id).copied().unwrap_or(0),
        });
    }
    sort(&mut out);
    out
}

fn sort(out: &mut Inspection) {
    out.topics.sort_by(|a, b| {
        a.topic
            .cmp(&b.topic)
            .then(a.schema_name.cmp(&b.schema_name))
    });
}

fn summarise_protocol(out: &mut Inspection, data: &[u8]) {
    let parsed = std::str::from_utf8(data)
        .map_err(|e| e.to_string())
        .and_then(|s| s.parse::<toml::Table>().map_err(|e| e.to_string()));
    match parsed {
        Ok(table) => {
            for key in PROTOCOL_KEYS {
                if let Some(v) = table.get(key) {
                    out.protocol.insert(key.to_string(), v.clone());
                }
            }
        }
        Err(e) => out.protocol_error = Some(e),
    }
}

impl fmt::Display for Inspection {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let state = if self.finished {
            "finished"
        } else {
            "UNFINISHED (read up to its last complete chunk)"
        };
        writeln!(f, "file: {} ({state})", self.path.display())?;
        if let Some(why) = &self.stopped_at {
            writeln!(f, "  reading stopped at: {why}")?;
        }
        for (name, entries) in &self.metadata {
            writeln!(f, "metadata {name}:")?;
            for (k, v) in entries {
                writeln!(f, "  {k}: {v}")?;
            }
        }
        if !self.protocol.is_empty() || self.protocol_error.is_some() {
            writeln!(f, "protocol:")?;
            for key in PROTOCOL_KEYS {
                if let Some(v) = self.protocol.get(key) {
                    writeln!(f, "  {key} = {v}")?;
                }
            }
            if let Some(e) = &self.protocol_error {
                writeln!(f, "  (protocol.toml is not valid TOML: {e})")?;
            }
        }
        writeln!(f, "topics ({} messages):", self.messages)?;
        let width = self.topics.iter().map(|t| t.topic.len()).max().unwrap_or(0);
        for t in &self.topics {
            writeln!(
                f,
                "  {:width$}  {:>10}  {} ({}, {})",
                t.topic, t.messages, t.schema_name, t.schema_encoding, t.message_encoding
            )?;
        }
        match (self.first_log_time_s, self.last_log_time_s) {
            (Some(a), Some(b)) => writeln!(
                f,
                "time span: {:.3} s of run clock (Unix {a:.3} s .. {b:.3} s)",
                b - a
            )?,
            _ => writeln!(f, "time span: none (no messages)")?,
        }
        writeln!(f, "attachments:")?;
        for a in &self.attachments {
            writeln!(f, "  {} ({}, {} bytes)", a.name, a.media_type, a.size)?;
        }
        Ok(())
    }
}
