//! What every realization of a run shares, whatever the protocol kind.

use crate::error::RunError;
use crate::progress::Progress;
use crate::protocol::sections::Acquisition;
use crate::recorder::Recorder;
use tokio_util::sync::CancellationToken;

/// The run's recording, cancellation, watchers and what its realizations measure with.
#[derive(Clone)]
pub struct Ctx {
    pub acquisition: Acquisition,
    /// The protocol's seed: every realization's seed derives from it.
    pub seed: u64,
    pub recorder: Recorder,
    pub cancel: CancellationToken,
    /// Scene or rig name, for the results and the stop records.
    pub rig_name: String,
    /// Where watchers follow the run and pause it; `None` runs unobserved.
    pub progress: Option<Progress>,
}

impl Ctx {
    /// A context with no watcher.
    pub fn new(
        acquisition: Acquisition,
        seed: u64,
        recorder: Recorder,
        cancel: CancellationToken,
        rig_name: String,
    ) -> Ctx {
        Ctx {
            acquisition,
            seed,
            recorder,
            cancel,
            rig_name,
            progress: None,
        }
    }

    pub(crate) fn step_started(&self, step: &str, index: u32, realizations: usize) {
        if let Some(p) = &self.progress {
            p.step_started(step, index, realizations as u32);
        }
    }

    /// A step boundary where a pause asked for takes effect; the pause and the resumption
    /// are recorded, so that the recording says why the rig stood still.
    pub(crate) async fn pause_point(&self, after: &str) -> Result<(), RunError> {
        let Some(p) = &self.progress else {
            return Ok(());
        };
        if !p.pause_requested() {
            return Ok(());
        }
        self.event(after, "paused", String::new()).await;
        let gate = p.gate(after, &self.cancel).await;
        self.event(
            after,
            if gate.is_ok() {
                "resumed"
            } else {
                "aborted-while-paused"
            },
            String::new(),
        )
        .await;
        gate
    }

    async fn event(&self, step: &str, event: &str, detail: String) {
        #[derive(serde::Serialize)]
        struct StepEvent<'a> {
            step: &'a str,
            event: &'a str,
            detail: String,
        }
        self.recorder
            .json(
                crate::recorder::Topic::ProtocolEvents,
                kovacs_drivers::RigTime::EPOCH,
                &StepEvent {
                    step,
                    event,
                    detail,
                },
            )
            .await;
    }

    /// Records an averaged curve of the run under `name` (`relaxation/T`, `kovacs/8.5/T`).
    pub(crate) async fn curve(&self, name: String, curve: &crate::analysis::AveragedCurve) {
        #[derive(serde::Serialize)]
        struct CurveRecord<'a> {
            name: String,
            curve: &'a crate::analysis::AveragedCurve,
        }
        self.recorder
            .json(
                crate::recorder::Topic::AnalysisCurve,
                kovacs_drivers::RigTime::EPOCH,
                &CurveRecord { name, curve },
            )
            .await;
    }

    /// Records the end of a step, tells the watchers, and flushes the recording so that a
    /// crash later loses nothing of it.
    pub(crate) async fn boundary(&self, step: &str, detail: String) -> Result<(), RunError> {
        tracing::info!("{step}: {detail}");
        if let Some(p) = &self.progress {
            p.step_done(step, &detail);
        }
        self.event(step, "step-done", detail).await;
        self.recorder
            .flush()
            .await
            .map_err(|e| RunError::Recorder(e.to_string()))
    }
}
