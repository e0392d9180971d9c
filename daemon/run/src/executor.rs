//! The one executor: a run of any experiment from its inputs to its files, for `kovacsd run`,
//! `kovacsd run --phase` and `kovacsd serve` alike.
//!
//! It creates the recording with the run's metadata, attaches the log layer, builds the
//! context every realization shares, runs the experiment on the rig's pool (simulated or lab:
//! the one `match` on the rig kind), classifies the outcome by the error's variant, records the
//! run's end, finishes the recording, and writes the output file atomically. On every way out
//! the shakers end stopped (the scheduler sees to each realization's) and the recording is a
//! finished MCAP file.

use crate::context::Ctx;
use crate::error::RunError;
pub use crate::error::RunnerError;
use crate::progress::Progress;
use crate::protocol::Acquisition;
use crate::recorder::{LogLayer, Recorder, RecorderOptions, RecordingSummary, RunInfo, Topic};
use crate::target::{RigSpec, Target};
use kovacs_drivers::lab::Lab;
use kovacs_drivers::{Instrument, RigKind, RigPool, RigTime};
use kovacs_sim::Sim;
use serde::Serialize;
use std::future::Future;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use tokio_util::sync::CancellationToken;

/// A protocol of any kind by embedded name or by file path.
pub fn load_protocol(spec: &str) -> Result<crate::protocol::AnyProtocol, RunnerError> {
    use crate::protocol::AnyProtocol;
    if let Some(p) = AnyProtocol::named(spec) {
        return Ok(p);
    }
    let path = Path::new(spec);
    if !path.exists() {
        return Err(RunnerError::NoProtocol {
            spec: spec.to_string(),
        });
    }
    Ok(AnyProtocol::load(path)?)
}

/// An experiment the executor can carry out: a protocol of any kind, or a phase of a split
/// run. It says what it measures with and how its output is recorded and written; the
/// executor does everything else.
pub trait Experiment: Send + Sync {
    type Output: Send;

    fn name(&self) -> &str;
    /// The protocol file's text, recorded with the run.
    fn source(&self) -> &str;
    /// What the log's first line calls it (`kovacs protocol paper-simulation`).
    fn describe(&self) -> String;
    fn acquisition(&self) -> Acquisition;
    fn seed(&self) -> u64;

    /// The experiment on rigs from `pool`.
    fn run<K: RigKind, P: RigPool<K> + 'static>(
        &self,
        pool: Arc<P>,
        ctx: Ctx,
    ) -> impl Future<Output = Result<Self::Output, RunError>> + Send;

    /// The step that the run's end event names.
    fn end_step(&self) -> String {
        "run".into()
    }

    /// The end event's detail: what went wrong, if anything.
    fn end_detail(&self, error: Option<&RunError>) -> String {
        error.map(|e| e.to_string()).unwrap_or_default()
    }

    /// Gives the output the run's id and recording.
    fn stamp(&self, output: &mut Self::Output, run_id: &str, mcap: &Path);

    /// What `/analysis/results` records of the output, if anything.
    fn results_message(&self, output: &Self::Output) -> Option<serde_json::Value>;

    /// The output file's bytes.
    fn file_bytes(&self, output: &Self::Output) -> Result<Vec<u8>, serde_json::Error>;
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

    pub fn of<T>(result: &Result<T, RunError>) -> Outcome {
        match result {
            Ok(_) => Outcome::Finished,
            Err(RunError::Cancelled) => Outcome::Aborted,
            Err(_) => Outcome::Failed,
        }
    }
}

/// One run to carry out.
pub struct RunRequest<'a> {
    pub id: String,
    /// The recording to create.
    pub mcap: PathBuf,
    /// Where the output (`results.json`, a part file) goes, if the run finishes.
    pub output: PathBuf,
    /// Cancelling it aborts the run safely: every shaker stopped, the recording finished.
    pub cancel: CancellationToken,
    pub progress: Option<Progress>,
    /// The log layer to attach the recording to, so that `/log` holds the run's logs.
    pub log_layer: Option<&'a LogLayer>,
    /// How the recording is written: its flush interval (`--flush-interval`).
    pub recorder: RecorderOptions,
}

/// What [`execute`] did.
#[derive(Debug)]
pub struct RunReport<O> {
    pub outcome: Outcome,
    /// Why the run failed or was aborted.
    pub error: Option<String>,
    /// The instrument a driver failure came from.
    pub failed_instrument: Option<Instrument>,
    pub output: Option<O>,
    /// Set when the output file was written.
    pub output_path: Option<PathBuf>,
    pub recording: RecordingSummary,
}

/// Runs `experiment` on `target`, recording everything; on every way out the shakers end
/// stopped, the run's end is recorded (`finished`, `aborted` or `failed`), and the recording
/// is finished. Errors are those before the run starts (the recording cannot be created) or
/// after it (the recording or the output cannot be written).
pub async fn execute<E: Experiment>(
    target: &Target,
    rig: &RigSpec,
    experiment: &E,
    req: RunRequest<'_>,
) -> Result<RunReport<E::Output>, RunnerError> {
    let recorder = Recorder::create_with(
        &req.mcap,
        &RunInfo {
            run_id: req.id.clone(),
            protocol_name: experiment.name().to_string(),
            protocol_toml: experiment.source().to_string(),
            scene_name: rig.name().to_string(),
            scene_toml: rig.source().to_string(),
            software_version: env!("CARGO_PKG_VERSION").to_string(),
        },
        req.recorder,
    )?;
    if let Some(layer) = req.log_layer {
        layer.attach(&recorder);
    }
    tracing::info!(
        "run {}: {} on {}, recording to {}",
        req.id,
        experiment.describe(),
        rig.name(),
        req.mcap.display()
    );
    let ctx = context(experiment, &recorder, &req, rig.name());
    let result = match target {
        Target::Sim(pool) => experiment.run::<Sim, _>(pool.clone(), ctx).await,
        Target::Lab(pool) => experiment.run::<Lab, _>(pool.clone(), ctx).await,
    };
    finish(experiment, recorder, result, req).await
}

/// What every realization of the run shares.
fn context<E: Experiment>(e: &E, recorder: &Recorder, req: &RunRequest<'_>, rig: &str) -> Ctx {
    Ctx {
        acquisition: e.acquisition(),
        seed: e.seed(),
        recorder: recorder.clone(),
        cancel: req.cancel.clone(),
        rig_name: rig.to_string(),
        progress: req.progress.clone(),
    }
}

/// Everything after the experiment ran: the end event, the output, the finished recording.
/// Apart from [`execute`] so that the unit tests drive it on a stub pool.
async fn finish<E: Experiment>(
    experiment: &E,
    recorder: Recorder,
    result: Result<E::Output, RunError>,
    req: RunRequest<'_>,
) -> Result<RunReport<E::Output>, RunnerError> {
    let outcome = Outcome::of(&result);
    let error = result.as_ref().err().map(|e| e.to_string());
    let failed_instrument = result.as_ref().err().and_then(RunError::instrument);
    recorder
        .json(
            Topic::ProtocolEvents,
            RigTime::EPOCH,
            &serde_json::json!({
                "step": experiment.end_step(),
                "event": outcome.as_str(),
                "detail": experiment.end_detail(result.as_ref().err()),
            }),
        )
        .await;
    let output = match result {
        Ok(mut output) => {
            experiment.stamp(&mut output, &req.id, &req.mcap);
            if let Some(message) = experiment.results_message(&output) {
                recorder
                    .json(Topic::AnalysisResults, RigTime::EPOCH, &message)
                    .await;
            }
            Some(output)
        }
        Err(e) => {
            tracing::error!("run {}: {}", outcome.as_str(), e);
            None
        }
    };
    if let Some(layer) = req.log_layer {
        layer.detach();
    }
    let recording = recorder.finish().await?;
    let mut output_path = None;
    if let Some(output) = &output {
        crate::files::write_atomically(&req.output, &experiment.file_bytes(output)?)?;
        output_path = Some(req.output.clone());
    }
    Ok(RunReport {
        outcome,
        error,
        failed_instrument,
        output,
        output_path,
        recording,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scheduler::{Job, Work, run_jobs};
    use crate::testing::{StubKind, StubPool, acquisition, messages, scratch, stop_records};
    use kovacs_drivers::Rig;

    /// An experiment of stub realizations: the sum of numbers drawn from each rig's seed.
    struct Sum {
        jobs: u32,
        fail: bool,
    }

    struct Draw;

    impl Work<StubKind> for Draw {
        type Output = u64;

        async fn run(
            &self,
            rig: &mut Rig<StubKind>,
            _ctx: &Ctx,
            _step: &'static str,
            _index: u32,
            _prepared: bool,
        ) -> Result<u64, RunError> {
            rig.shaker.drive();
            for _ in 0..rig.shaker.seed % 5 {
                tokio::task::yield_now().await;
            }
            Ok(rig.shaker.seed >> 40)
        }
    }

    impl Sum {
        async fn on(&self, pool: Arc<StubPool>, ctx: Ctx) -> Result<Vec<u64>, RunError> {
            let jobs = (0..self.jobs)
                .map(|index| Job {
                    step: "3-relaxation",
                    stream: 3,
                    group: 0,
                    index,
                    work: Draw,
                })
                .collect();
            let out = run_jobs(&pool, &ctx, jobs).await?;
            ctx.boundary("3-relaxation", format!("{} realizations", out.len()))
                .await?;
            if self.fail {
                return Err(RunError::Analysis("nothing to report".into()));
            }
            Ok(out)
        }
    }

    impl Experiment for Sum {
        type Output = Vec<u64>;
        fn name(&self) -> &str {
            "sum"
        }
        fn source(&self) -> &str {
            "name = \"sum\""
        }
        fn describe(&self) -> String {
            "a stub experiment".into()
        }
        fn acquisition(&self) -> Acquisition {
            acquisition()
        }
        fn seed(&self) -> u64 {
            7
        }
        async fn run<K: RigKind, P: RigPool<K> + 'static>(
            &self,
            _pool: Arc<P>,
            _ctx: Ctx,
        ) -> Result<Vec<u64>, RunError> {
            Err(RunError::Internal("the stub runs on the stub pool only"))
        }
        fn stamp(&self, output: &mut Vec<u64>, _run_id: &str, _mcap: &Path) {
            output.push(u64::MAX);
        }
        fn results_message(&self, output: &Vec<u64>) -> Option<serde_json::Value> {
            Some(serde_json::json!({ "values": output.len() }))
        }
        fn file_bytes(&self, output: &Vec<u64>) -> Result<Vec<u8>, serde_json::Error> {
            serde_json::to_vec(output)
        }
    }

    /// What `execute` does, on the stub pool: the same `context`, the same `finish`.
    async fn run(e: &Sum, capacity: usize, cancel: bool) -> (RunReport<Vec<u64>>, PathBuf) {
        let dir = scratch("executor");
        let mcap = dir.join("run.mcap");
        let recorder = Recorder::create(&mcap, &crate::testing::run_info("r")).unwrap();
        let req = RunRequest {
            id: "r".into(),
            mcap: mcap.clone(),
            output: dir.join("results.json"),
            cancel: CancellationToken::new(),
            progress: None,
            log_layer: None,
            recorder: RecorderOptions::default(),
        };
        if cancel {
            req.cancel.cancel();
        }
        let ctx = context(e, &recorder, &req, "stub");
        let pool = Arc::new(StubPool::new(capacity));
        let result = e.on(pool.clone(), ctx).await;
        let report = finish(e, recorder, result, req).await.unwrap();
        assert!(pool.all_stopped());
        (report, mcap)
    }

    fn end_event(mcap: &Path) -> serde_json::Value {
        messages(mcap, "/protocol/events")
            .into_iter()
            .find(|v| v["step"] == "run")
            .expect("the run's end is recorded")
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 4)]
    async fn a_finished_run_writes_its_output_the_same_for_any_capacity() {
        let e = Sum {
            jobs: 12,
            fail: false,
        };
        let (one, mcap_one) = run(&e, 1, false).await;
        let (eight, mcap_eight) = run(&e, 8, false).await;
        assert_eq!(one.outcome, Outcome::Finished);
        let written =
            |r: &RunReport<Vec<u64>>| std::fs::read(r.output_path.as_ref().unwrap()).unwrap();
        assert_eq!(written(&one), written(&eight));
        assert_eq!(
            one.output.as_ref().unwrap().last(),
            Some(&u64::MAX),
            "stamped"
        );
        assert_eq!(end_event(&mcap_one)["event"], "finished");
        assert_eq!(messages(&mcap_eight, "/analysis/results")[0]["values"], 13);
        assert_eq!(stop_records(&mcap_one).len(), 12);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn aborts_and_failures_are_told_apart_by_variant() {
        let (aborted, mcap) = run(
            &Sum {
                jobs: 4,
                fail: false,
            },
            2,
            true,
        )
        .await;
        assert_eq!(aborted.outcome, Outcome::Aborted);
        assert!(aborted.output_path.is_none() && aborted.output.is_none());
        assert_eq!(end_event(&mcap)["event"], "aborted");
        let (failed, mcap) = run(
            &Sum {
                jobs: 4,
                fail: true,
            },
            2,
            false,
        )
        .await;
        assert_eq!(failed.outcome, Outcome::Failed);
        assert_eq!(failed.error.as_deref(), Some("nothing to report"));
        assert_eq!(end_event(&mcap)["detail"], "nothing to report");
        // The realizations before the failure are in the recording all the same.
        assert_eq!(stop_records(&mcap).len(), 4);
    }
}
