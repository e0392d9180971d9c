//! One protocol run from its inputs to its files, shared by `kovacsd run` and `kovacsd serve`:
//! the rig it drives (simulated rigs from a scene, or the lab rig from a rig config), the
//! recording, the run's end event, `results.json`, and the safe state after a crash.

use crate::protocol::{Ctx, Progress, Protocol, ProtocolError, RunError, run_kovacs};
use crate::recorder::{
    self, Interruption, LogLayer, Recorder, RecorderError, RecordingSummary, Recovery, RunInfo,
    ShakerStop, Topic,
};
use crate::results::Results;
use kovacs_drivers::lab::{Lab, RigConfig, RigConfigError, SingleRig};
use kovacs_drivers::{DriverError, Instrument, RigKind, RigPool, RigTime, Shaker};
use kovacs_sim::scene::SceneError;
use kovacs_sim::{Scene, Sim, SimPool};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, SystemTime};
use tokio_util::sync::CancellationToken;

/// The protocols embedded in the binary, by name (see [`Protocol::named`]).
pub const NAMED_PROTOCOLS: [&str; 2] = ["paper-simulation", "paper-experiment"];

/// How long a stop may take to reach a shaker after a crash before giving up on it.
const STOP_TIMEOUT: Duration = Duration::from_secs(15);

#[derive(Debug, thiserror::Error)]
pub enum RunnerError {
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
    #[error("no protocol file {spec}, and no embedded protocol of that name ({})", NAMED_PROTOCOLS.join(", "))]
    NoProtocol { spec: String },
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error(transparent)]
    RigConfig(#[from] RigConfigError),
    #[error("--rig and --scene exclude each other: a run drives the lab rig or a simulated one")]
    RigAndScene,
    #[error("pace must be a positive number of simulated seconds per second, got {0}")]
    Pace(f64),
    #[error("cannot connect the rig {rig}: {source}")]
    Connect { rig: String, source: DriverError },
    #[error(transparent)]
    Recorder(#[from] RecorderError),
    #[error("cannot write {}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot serialize the results: {0}")]
    Json(#[from] serde_json::Error),
}

/// A protocol by embedded name or by file path.
pub fn load_protocol(spec: &str) -> Result<Protocol, RunnerError> {
    if let Some(p) = Protocol::named(spec) {
        return Ok(p);
    }
    let path = Path::new(spec);
    if !path.exists() {
        return Err(RunnerError::NoProtocol {
            spec: spec.to_string(),
        });
    }
    Ok(Protocol::load(path)?)
}

/// `None` for as fast as possible; refuses what is not a positive, finite pace.
pub fn check_pace(pace: Option<f64>) -> Result<Option<f64>, RunnerError> {
    match pace {
        Some(p) if !(p.is_finite() && p > 0.0) => Err(RunnerError::Pace(p)),
        p => Ok(p),
    }
}

/// What a run drives, as configured: a scene of simulated rigs or the lab's rig config.
#[derive(Debug, Clone)]
pub enum RigSpec {
    Scene(Box<Scene>),
    Lab(Box<RigConfig>),
}

impl RigSpec {
    /// From the `--rig` / `--scene` options; the embedded kinetic scene when neither is given.
    pub fn from_paths(rig: Option<&Path>, scene: Option<&Path>) -> Result<RigSpec, RunnerError> {
        match (rig, scene) {
            (Some(_), Some(_)) => Err(RunnerError::RigAndScene),
            (Some(rig), None) => Ok(RigSpec::Lab(Box::new(RigConfig::load(rig)?))),
            (None, Some(scene)) => Ok(RigSpec::Scene(Box::new(Scene::load(scene)?))),
            (None, None) => Ok(RigSpec::Scene(Box::new(Scene::default_kinetic()))),
        }
    }

    pub fn name(&self) -> &str {
        match self {
            RigSpec::Scene(s) => &s.name,
            RigSpec::Lab(c) => &c.name,
        }
    }

    /// The configuration text, recorded with every run.
    pub fn source(&self) -> &str {
        match self {
            RigSpec::Scene(s) => &s.source,
            RigSpec::Lab(c) => &c.source,
        }
    }

    pub fn is_lab(&self) -> bool {
        matches!(self, RigSpec::Lab(_))
    }
}

/// The rig a run drives: fresh simulated rigs, or the lab's one rig through its drivers.
#[derive(Debug, Clone)]
pub enum Target {
    Sim(Arc<SimPool>),
    Lab(Arc<SingleRig<Lab>>),
}

impl Target {
    /// Builds the simulated pool (`jobs` rigs at once, at `pace`), or connects the lab rig,
    /// which stops its shaker first.
    pub async fn connect(
        spec: &RigSpec,
        jobs: usize,
        pace: Option<f64>,
    ) -> Result<Target, RunnerError> {
        Ok(match spec {
            RigSpec::Lab(config) => {
                let rig = kovacs_drivers::lab::connect(config)
                    .await
                    .map_err(|source| RunnerError::Connect {
                        rig: config.name.clone(),
                        source,
                    })?;
                Target::Lab(Arc::new(SingleRig::new(rig)))
            }
            RigSpec::Scene(scene) => Target::Sim(Arc::new(SimPool::new(
                Arc::new((**scene).clone()),
                jobs,
                pace,
            ))),
        })
    }

    /// Commands the shaker to stop and asks whether it is still driven: what makes the rig
    /// safe after a crash. A simulated rig has nothing left running once its process died, but
    /// is stopped all the same, so that the twin goes down the lab's path.
    pub async fn stop_shaker(&self, rig_name: &str) -> ShakerStop {
        match self {
            Target::Sim(pool) => stop_on::<Sim, _>(pool.as_ref(), rig_name).await,
            Target::Lab(pool) => stop_on::<Lab, _>(pool.as_ref(), rig_name).await,
        }
    }
}

async fn stop_on<K: RigKind, P: RigPool<K>>(pool: &P, rig_name: &str) -> ShakerStop {
    let mut stop = ShakerStop {
        rig: rig_name.to_string(),
        accepted: false,
        running: None,
        error: None,
    };
    let mut rig = match tokio::time::timeout(STOP_TIMEOUT, pool.acquire(0)).await {
        Ok(Ok(rig)) => rig,
        Ok(Err(e)) => {
            stop.error = Some(e.to_string());
            return stop;
        }
        Err(_) => {
            stop.error = Some("the rig was not available in time".into());
            return stop;
        }
    };
    match tokio::time::timeout(STOP_TIMEOUT, rig.shaker.stop()).await {
        Ok(Ok(())) => stop.accepted = true,
        Ok(Err(e)) => stop.error = Some(e.to_string()),
        Err(_) => stop.error = Some("the stop command timed out".into()),
    }
    if let Ok(Ok(status)) = tokio::time::timeout(STOP_TIMEOUT, rig.shaker.status()).await {
        stop.running = Some(status.running);
    }
    pool.release(rig).await;
    stop
}

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Outcome {
    Finished,
    Aborted,
    Failed,
}

impl Outcome {
    pub fn as_str(self) -> &'static str {
        match self {
            Outcome::Finished => "finished",
            Outcome::Aborted => "aborted",
            Outcome::Failed => "failed",
        }
    }
}

/// One run to carry out.
pub struct RunRequest<'a> {
    pub id: String,
    pub protocol: Arc<Protocol>,
    /// The recording to create.
    pub mcap: PathBuf,
    /// Where `results.json` goes, if the run finishes.
    pub results: PathBuf,
    /// Cancelling it aborts the run safely: every shaker stopped, the recording finished.
    pub cancel: CancellationToken,
    pub progress: Option<Progress>,
    /// The log layer to attach the recording to, so that `/log` holds the run's logs.
    pub log_layer: Option<&'a LogLayer>,
}

/// What [`execute`] did.
#[derive(Debug)]
pub struct RunReport {
    pub outcome: Outcome,
    /// Why the run failed or was aborted.
    pub error: Option<String>,
    /// The instrument a driver failure came from.
    pub failed_instrument: Option<Instrument>,
    pub results: Option<Results>,
    /// Set when `results.json` was written.
    pub results_path: Option<PathBuf>,
    pub recording: RecordingSummary,
}

/// Runs the protocol on `target`, recording everything; on every way out the shakers end
/// stopped, the run's end is recorded (`finished`, `aborted` or `failed`), and the recording
/// is finished. Errors are those before the run starts (the recording cannot be created) or
/// after it (the recording or results cannot be written).
pub async fn execute(
    target: &Target,
    rig: &RigSpec,
    req: RunRequest<'_>,
) -> Result<RunReport, RunnerError> {
    let protocol = req.protocol.clone();
    let recorder = Recorder::create(
        &req.mcap,
        &RunInfo {
            run_id: req.id.clone(),
            protocol_name: protocol.name.clone(),
            protocol_toml: protocol.source.clone(),
            scene_name: rig.name().to_string(),
            scene_toml: rig.source().to_string(),
            software_version: env!("CARGO_PKG_VERSION").to_string(),
        },
    )?;
    if let Some(layer) = req.log_layer {
        layer.attach(&recorder);
    }
    tracing::info!(
        "run {}: protocol {} on {}, recording to {}",
        req.id,
        protocol.name,
        rig.name(),
        req.mcap.display()
    );
    let ctx = Ctx {
        protocol: protocol.clone(),
        recorder: recorder.clone(),
        cancel: req.cancel.clone(),
        rig_name: rig.name().to_string(),
        progress: req.progress.clone(),
    };
    let outcome = match target {
        Target::Sim(pool) => run_kovacs::<Sim, _>(pool.clone(), ctx).await,
        Target::Lab(pool) => run_kovacs::<Lab, _>(pool.clone(), ctx).await,
    };
    let status = match &outcome {
        Ok(_) => Outcome::Finished,
        Err(RunError::Cancelled) => Outcome::Aborted,
        Err(_) => Outcome::Failed,
    };
    let error = outcome.as_ref().err().map(|e| e.to_string());
    let failed_instrument = match &outcome {
        Err(RunError::Driver(e)) => Some(e.instrument),
        _ => None,
    };
    recorder
        .json(
            Topic::ProtocolEvents,
            RigTime::EPOCH,
            &serde_json::json!({
                "step": "run",
                "event": status.as_str(),
                "detail": error.clone().unwrap_or_default(),
            }),
        )
        .await;
    let results = match outcome {
        Ok(mut results) => {
            results.run_id = req.id.clone();
            results.mcap = req.mcap.display().to_string();
            recorder
                .json(Topic::AnalysisResults, RigTime::EPOCH, &results.kovacs)
                .await;
            Some(results)
        }
        Err(e) => {
            tracing::error!("run {}: {}", status.as_str(), e);
            None
        }
    };
    if let Some(layer) = req.log_layer {
        layer.detach();
    }
    let recording = recorder.finish().await?;
    let mut results_path = None;
    if let Some(results) = &results {
        write_atomically(
            &req.results,
            serde_json::to_string_pretty(results)?.as_bytes(),
        )?;
        results_path = Some(req.results.clone());
    }
    Ok(RunReport {
        outcome: status,
        error,
        failed_instrument,
        results,
        results_path,
        recording,
    })
}

/// Writes `path` whole or not at all: a temporary file beside it, synced, then renamed.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), RunnerError> {
    use std::io::Write;
    let io = |source| RunnerError::Io {
        path: path.to_path_buf(),
        source,
    };
    let tmp = PathBuf::from(format!("{}.tmp", path.display()));
    let mut f = std::fs::File::create(&tmp).map_err(io)?;
    f.write_all(bytes).map_err(io)?;
    f.sync_all().map_err(io)?;
    drop(f);
    std::fs::rename(&tmp, path).map_err(io)?;
    if let Some(dir) = path.parent()
        && let Ok(d) = std::fs::File::open(if dir.as_os_str().is_empty() {
            Path::new(".")
        } else {
            dir
        })
    {
        let _ = d.sync_all();
    }
    Ok(())
}

/// The recordings under `dir` (to `depth` levels of folders) that a crash left unfinished:
/// `*.mcap` files not ending in the MCAP magic, and `*.mcap.partial` files whose recovery was
/// itself cut short (no `*.mcap` beside them).
pub fn unfinished_recordings(dir: &Path, depth: usize) -> Vec<PathBuf> {
    let mut found = Vec::new();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return found;
    };
    let mut entries: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
    entries.sort();
    for path in entries {
        if path.is_dir() {
            if depth > 0 {
                found.extend(unfinished_recordings(&path, depth - 1));
            }
            continue;
        }
        let name = path.to_string_lossy();
        if name.ends_with(".mcap") {
            if !ends_with_magic(&path) {
                found.push(path);
            }
        } else if let Some(base) = name.strip_suffix(".mcap.partial") {
            let mcap = PathBuf::from(format!("{base}.mcap"));
            if !mcap.exists() {
                found.push(mcap);
            }
        }
    }
    found
}

/// A cheap test for a finished file: its last bytes are the MCAP magic. [`recorder::recover`]
/// checks the summary itself.
fn ends_with_magic(path: &Path) -> bool {
    use std::io::{Read, Seek, SeekFrom};
    let Ok(mut f) = std::fs::File::open(path) else {
        return true;
    };
    let n = mcap::MAGIC.len() as i64;
    let mut tail = vec![0; mcap::MAGIC.len()];
    f.seek(SeekFrom::End(-n)).is_ok() && f.read_exact(&mut tail).is_ok() && tail == mcap::MAGIC
}

/// What recovery did for one file.
#[derive(Debug, Serialize)]
pub struct Recovered {
    pub path: PathBuf,
    /// `None` when the file turned out finished.
    pub recovery: Option<Recovery>,
    pub error: Option<String>,
}

/// Recovers every unfinished recording under `dir` (see [`unfinished_recordings`]), noting
/// `interruption` in each. Recordings a live process writes are left alone.
pub fn recover_all(paths: &[PathBuf], interruption: &Interruption) -> Vec<Recovered> {
    paths
        .iter()
        .map(|path| match recorder::recover(path, interruption) {
            Ok(recovery) => {
                if let Some(r) = &recovery {
                    tracing::warn!(
                        "recovered the interrupted recording {}: {} messages in {} chunks kept \
                         (original kept as {})",
                        path.display(),
                        r.messages,
                        r.chunks,
                        r.partial.display()
                    );
                }
                Recovered {
                    path: path.clone(),
                    recovery,
                    error: None,
                }
            }
            Err(e) => {
                match &e {
                    RecorderError::InUse { .. } => {
                        tracing::info!("{} is being recorded; left alone", path.display())
                    }
                    e => tracing::error!("cannot recover {}: {e}", path.display()),
                }
                Recovered {
                    path: path.clone(),
                    recovery: None,
                    error: Some(e.to_string()),
                }
            }
        })
        .collect()
}

/// A run name from the protocol and the UTC time, so that runs sort by start. Characters
/// other than letters, digits, `.`, `_` and `-` become `-`, so the name is a safe file name.
pub fn run_id(protocol: &str, at: SystemTime) -> String {
    let c = Civil::of(at);
    let name: String = protocol
        .chars()
        .map(|ch| {
            if ch.is_ascii_alphanumeric() || matches!(ch, '.' | '_' | '-') {
                ch
            } else {
                '-'
            }
        })
        .collect();
    let name = name.trim_start_matches('.');
    format!(
        "{}-{:04}{:02}{:02}-{:02}{:02}{:02}",
        if name.is_empty() { "run" } else { name },
        c.year,
        c.month,
        c.day,
        c.hour,
        c.minute,
        c.second
    )
}

/// RFC 3339 UTC time with milliseconds, e.g. `2026-12-15T18:55:39.123Z`.
pub fn rfc3339(at: SystemTime) -> String {
    let c = Civil::of(at);
    format!(
        "{:04}-{:02}-{:02}T{:02}:{:02}:{:02}.{:03}Z",
        c.year, c.month, c.day, c.hour, c.minute, c.second, c.millis
    )
}

/// A UTC calendar time.
struct Civil {
    year: i64,
    month: i64,
    day: i64,
    hour: u64,
    minute: u64,
    second: u64,
    millis: u32,
}

impl Civil {
    fn of(at: SystemTime) -> Civil {
        let d = at
            .duration_since(SystemTime::UNIX_EPOCH)
            .unwrap_or(Duration::ZERO);
        let secs = d.as_secs();
        let (days, rem) = (secs / 86_400, secs % 86_400);
        // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
        let z = days as i64 + 719_468;
        let era = z.div_euclid(146_097);
        let doe = z.rem_euclid(146_097);
        let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
        let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
        let mp = (5 * doy + 2) / 153;
        let day = doy - (153 * mp + 2) / 5 + 1;
        let month = if mp < 10 { mp + 3 } else { mp - 9 };
        let year = yoe + era * 400 + i64::from(month <= 2);
        Civil {
            year,
            month,
            day,
            hour: rem / 3600,
            minute: rem / 60 % 60,
            second: rem % 60,
            millis: d.subsec_millis(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calendar_times_match_known_dates() {
        let at = |s: u64| SystemTime::UNIX_EPOCH + Duration::from_secs(s);
        assert_eq!(rfc3339(at(0)), "1970-01-01T00:00:00.000Z");
        // 2000-02-29 (a leap day of a century leap year) 12:34:56.
        assert_eq!(rfc3339(at(951_827_696)), "2000-02-29T12:34:56.000Z");
        assert_eq!(
            rfc3339(at(1_781_539_200) + Duration::from_millis(5)),
            "2026-06-15T16:00:00.005Z"
        );
        assert_eq!(run_id("p", at(951_827_696)), "p-20000229-123456");
    }

    #[test]
    fn run_ids_are_safe_file_names() {
        let id = run_id("../etc/pass wd", SystemTime::UNIX_EPOCH);
        assert!(!id.contains('/') && !id.starts_with('.'), "{id}");
        assert_eq!(run_id("", SystemTime::UNIX_EPOCH), "run-19700101-000000");
    }

    #[test]
    fn pace_must_be_positive() {
        assert!(check_pace(Some(0.0)).is_err());
        assert!(check_pace(Some(f64::NAN)).is_err());
        assert_eq!(check_pace(Some(2.0)).unwrap(), Some(2.0));
        assert_eq!(check_pace(None).unwrap(), None);
    }
}
