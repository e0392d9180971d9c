//! The runs the daemon knows: their records on disk (`<data>/runs/<id>/run.json`), the queue,
//! the run in progress, and the live state a panel shows.
//!
//! Data layout:
//! ```text
//! <data>/token                     the control token, if generated (mode 0600)
//! <data>/kovacsd.lock              held by the one daemon serving this directory
//! <data>/runs/<id>/run.json        the run's record (RUN of the API)
//! <data>/runs/<id>/protocol.toml   the protocol as submitted
//! <data>/runs/<id>/recording.mcap  the recording (and recording.mcap.partial after a crash)
//! <data>/runs/<id>/results.json    the results of a finished run
//! ```

use kovacs_run::eta::EtaReading;
use kovacs_run::executor::RunnerError;
use kovacs_run::files;
use kovacs_run::progress::Progress;
use kovacs_run::protocol::AnyProtocol;
use serde::{Deserialize, Serialize};
use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::time::SystemTime;
use tokio_util::sync::CancellationToken;

pub const RUN_RECORD: &str = "run.json";
pub const RECORDING: &str = "recording.mcap";
pub const RESULTS: &str = "results.json";
pub const PROTOCOL: &str = "protocol.toml";

/// The most characters of a protocol's name that go into a run id. A file name may have 255
/// bytes on the usual file systems; a name longer than that would make the run's directory
/// impossible to create.
pub const ID_NAME_CHARS: usize = 64;

/// Where a run is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RunStatus {
    Queued,
    Running,
    Paused,
    Finished,
    Aborted,
    Failed,
    /// The daemon died during the run; its recording was recovered at the next start.
    Interrupted,
}

impl RunStatus {
    /// The run holds the rig.
    pub fn is_active(self) -> bool {
        matches!(self, RunStatus::Running | RunStatus::Paused)
    }
}

/// A run's record: what `GET /api/runs/{id}` answers and `run.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunRecord {
    pub id: String,
    /// The protocol's name.
    pub protocol: String,
    /// The protocol's kind: kovacs, step-down or manifold (records written before kinds
    /// were served are Kovacs runs).
    #[serde(default = "kovacs_kind")]
    pub kind: String,
    pub status: RunStatus,
    /// RFC 3339 times.
    pub submitted: String,
    pub started: Option<String>,
    pub ended: Option<String>,
    pub error: Option<String>,
    pub has_results: bool,
    pub has_recording: bool,
    /// The rig or scene it ran on.
    #[serde(default)]
    pub rig: String,
    /// What the restart after a crash did: the recovery of the recording and the shaker stop.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub recovery: Option<serde_json::Value>,
    /// What the run was admitted at: its cost estimated before it was queued.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub estimate: Option<EstimateView>,
}

/// A run's cost estimate (`kovacs_run::admission`), as records and the panel show it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EstimateView {
    pub realizations: u64,
    /// Rig seconds at least and at most.
    pub rig_seconds_min: f64,
    pub rig_seconds_max: f64,
    /// Bytes of the recording and of the data in memory, at most.
    pub recording_bytes: f64,
    pub memory_bytes: f64,
}

impl EstimateView {
    pub fn of(e: &kovacs_run::admission::Estimate) -> EstimateView {
        EstimateView {
            realizations: e.realizations,
            rig_seconds_min: e.rig_seconds_min,
            rig_seconds_max: e.rig_seconds_max,
            recording_bytes: e.recording_bytes,
            memory_bytes: e.memory_bytes,
        }
    }
}

fn kovacs_kind() -> String {
    "kovacs".into()
}

/// The data directory's layout.
#[derive(Debug, Clone)]
pub struct DataDir {
    pub root: PathBuf,
}

impl DataDir {
    pub fn runs(&self) -> PathBuf {
        self.root.join("runs")
    }

    pub fn run_dir(&self, id: &str) -> PathBuf {
        self.runs().join(id)
    }

    pub fn file(&self, id: &str, name: &str) -> PathBuf {
        self.run_dir(id).join(name)
    }

    /// Writes the record durably (whole or not at all).
    pub fn save(&self, record: &RunRecord) -> Result<(), RunnerError> {
        let dir = self.run_dir(&record.id);
        std::fs::create_dir_all(&dir).map_err(|source| RunnerError::Io {
            path: dir.clone(),
            source,
        })?;
        files::write_atomically(
            &dir.join(RUN_RECORD),
            &serde_json::to_vec_pretty(record).map_err(RunnerError::Json)?,
        )
    }

    /// Every record on disk, oldest first; unreadable ones are logged and skipped.
    pub fn load_all(&self) -> Vec<RunRecord> {
        let mut records = Vec::new();
        let Ok(entries) = std::fs::read_dir(self.runs()) else {
            return records;
        };
        for entry in entries.flatten() {
            let path = entry.path().join(RUN_RECORD);
            if !path.exists() {
                continue;
            }
            match std::fs::read(&path)
                .map_err(|e| e.to_string())
                .and_then(|b| serde_json::from_slice::<RunRecord>(&b).map_err(|e| e.to_string()))
            {
                Ok(r) => records.push(r),
                Err(e) => tracing::warn!("skipping {}: {e}", path.display()),
            }
        }
        records.sort_by(|a, b| a.submitted.cmp(&b.submitted).then(a.id.cmp(&b.id)));
        records
    }
}

/// Marks the record beside a recovered `recording.mcap` interrupted, if it says the run was
/// still going: for `kovacsd recover` on a daemon's data directory.
pub fn mark_interrupted_beside(mcap: &Path, recovery: serde_json::Value) -> Option<RunRecord> {
    if mcap.file_name()? != RECORDING {
        return None;
    }
    let dir = mcap.parent()?;
    let bytes = std::fs::read(dir.join(RUN_RECORD)).ok()?;
    let mut record: RunRecord = serde_json::from_slice(&bytes).ok()?;
    if !record.status.is_active() {
        return None;
    }
    interrupt(&mut record, recovery);
    let data = DataDir {
        root: dir.parent()?.parent()?.to_path_buf(),
    };
    data.save(&record).ok()?;
    Some(record)
}

/// What a crash during the run means for its record.
pub fn interrupt(record: &mut RunRecord, recovery: serde_json::Value) {
    record.status = RunStatus::Interrupted;
    record.ended.get_or_insert_with(now);
    record.error = Some(
        "interrupted: the daemon stopped during the run; the recording was recovered up to its \
         last flush"
            .into(),
    );
    record.recovery = Some(recovery);
}

pub fn now() -> String {
    files::rfc3339(SystemTime::now())
}

/// The run that holds the rig.
pub struct Active {
    pub id: String,
    pub cancel: CancellationToken,
    pub progress: Progress,
    /// An abort was asked for and the run is on its way out.
    pub aborting: bool,
}

/// Everything the daemon knows about runs, behind one mutex (held only briefly, never
/// across an await).
#[derive(Default)]
pub struct Runs {
    pub records: HashMap<String, RunRecord>,
    /// Ids in submission order.
    pub order: Vec<String>,
    pub queue: VecDeque<String>,
    /// The protocols of queued runs.
    pub protocols: HashMap<String, AnyProtocol>,
    pub active: Option<Active>,
    /// The progress of the latest run that ended, for its curves until the next one starts.
    pub recent: Option<(String, Progress)>,
}

impl Runs {
    pub fn insert(&mut self, record: RunRecord) {
        if !self.records.contains_key(&record.id) {
            self.order.push(record.id.clone());
        }
        self.records.insert(record.id.clone(), record);
    }

    /// Newest first.
    pub fn list(&self) -> Vec<RunRecord> {
        self.order
            .iter()
            .rev()
            .filter_map(|id| self.records.get(id).cloned())
            .collect()
    }

    /// A run id not taken yet, from the protocol's name (its first [`ID_NAME_CHARS`]
    /// characters, so that the run's directory name stays within what file systems take)
    /// and the time.
    pub fn fresh_id(&self, protocol: &str, data: &DataDir) -> String {
        let name: String = protocol.chars().take(ID_NAME_CHARS).collect();
        let base = files::run_id(&name, SystemTime::now());
        let mut id = base.clone();
        let mut n = 2;
        while self.records.contains_key(&id) || data.run_dir(&id).exists() {
            id = format!("{base}-{n}");
            n += 1;
        }
        id
    }

    /// The progress to read a run's live data from, if it is the active or the latest one.
    pub fn progress_of(&self, id: &str) -> Option<Progress> {
        match (&self.active, &self.recent) {
            (Some(a), _) if a.id == id => Some(a.progress.clone()),
            (_, Some((r, p))) if r == id => Some(p.clone()),
            _ => None,
        }
    }

    /// The live state, as `GET /api/status` and the `live` event show it.
    pub fn live(&self) -> LiveView {
        let Some(active) = &self.active else {
            return LiveView::idle();
        };
        let l = active.progress.live();
        let state = if active.aborting {
            "aborting"
        } else if l.paused {
            "paused"
        } else if l.pause_requested {
            "pausing"
        } else {
            "running"
        };
        LiveView {
            run_id: Some(active.id.clone()),
            state,
            step: l.step,
            step_index: l.step_index,
            realization: l.realization,
            realizations: l.realizations,
            realizations_done: l.realizations_done,
            gamma_setpoint: l.gamma_setpoint,
            gamma_measured: l.gamma_measured,
            latest_t: l.latest_t,
            // Whole seconds: the live state is published when it changes, and a clock that
            // ticks in it would publish it every sampling period.
            eta: active.progress.eta().map(|e| EtaReading {
                elapsed: e.elapsed.round(),
                remaining: e.remaining.map(f64::round),
                ..e
            }),
        }
    }
}

/// LIVE of the API.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LiveView {
    pub run_id: Option<String>,
    /// `idle`, `running`, `pausing`, `paused` or `aborting`.
    pub state: &'static str,
    pub step: Option<String>,
    pub step_index: Option<u32>,
    pub realization: Option<u32>,
    pub realizations: Option<u32>,
    pub realizations_done: Option<u32>,
    pub gamma_setpoint: Option<f64>,
    pub gamma_measured: Option<f64>,
    pub latest_t: Option<f64>,
    /// How far the run is and the time it has left (`kovacs_run::eta`).
    pub eta: Option<EtaReading>,
}

impl LiveView {
    pub fn idle() -> LiveView {
        LiveView {
            run_id: None,
            state: "idle",
            step: None,
            step_index: None,
            realization: None,
            realizations: None,
            realizations_done: None,
            gamma_setpoint: None,
            gamma_measured: None,
            latest_t: None,
            eta: None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(id: &str, status: RunStatus) -> RunRecord {
        RunRecord {
            id: id.into(),
            protocol: "p".into(),
            kind: kovacs_kind(),
            status,
            submitted: now(),
            started: None,
            ended: None,
            error: None,
            has_results: false,
            has_recording: true,
            rig: "kinetic".into(),
            recovery: None,
            estimate: None,
        }
    }

    #[test]
    fn records_round_trip_and_an_active_one_is_marked_interrupted() {
        let root = std::env::temp_dir().join(format!("kovacs-state-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let data = DataDir { root: root.clone() };
        data.save(&record("a", RunStatus::Finished)).unwrap();
        data.save(&record("b", RunStatus::Running)).unwrap();
        let all = data.load_all();
        assert_eq!(all.len(), 2);
        assert_eq!(all[0].status, RunStatus::Finished);
        let marked = mark_interrupted_beside(
            &data.file("b", RECORDING),
            serde_json::json!({"by": "test"}),
        )
        .unwrap();
        assert_eq!(marked.status, RunStatus::Interrupted);
        assert!(marked.ended.is_some());
        assert!(
            mark_interrupted_beside(&data.file("a", RECORDING), serde_json::json!({})).is_none()
        );
        let again: Vec<_> = data.load_all().into_iter().map(|r| r.status).collect();
        assert!(again.contains(&RunStatus::Interrupted));
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn the_list_is_newest_first_and_ids_are_unique() {
        let mut runs = Runs::default();
        runs.insert(record("x-1", RunStatus::Finished));
        runs.insert(record("x-2", RunStatus::Queued));
        let ids: Vec<_> = runs.list().into_iter().map(|r| r.id).collect();
        assert_eq!(ids, vec!["x-2", "x-1"]);
        let data = DataDir {
            root: std::env::temp_dir().join("kovacs-state-nonexistent"),
        };
        let a = runs.fresh_id("p", &data);
        runs.insert(record(&a, RunStatus::Queued));
        let b = runs.fresh_id("p", &data);
        assert_ne!(a, b);
        assert_eq!(runs.live(), LiveView::idle());
        let long = runs.fresh_id(&"é".repeat(300), &data);
        assert!(long.len() < 100, "{long}");
    }
}
