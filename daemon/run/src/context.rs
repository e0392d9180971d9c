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

    /// A step boundary where a pause asked for takes effect.
    pub(crate) async fn pause_point(&self, after: &str) -> Result<(), RunError> {
        match &self.progress {
            Some(p) => p.gate(after, &self.cancel).await,
            None => Ok(()),
        }
    }

    /// Records the end of a step, tells the watchers, and flushes the recording so that a
    /// crash later loses nothing of it.
    pub(crate) async fn boundary(&self, step: &str, detail: String) -> Result<(), RunError> {
        #[derive(serde::Serialize)]
        struct StepEvent<'a> {
            step: &'a str,
            event: &'a str,
            detail: String,
        }
        tracing::info!("{step}: {detail}");
        if let Some(p) = &self.progress {
            p.step_done(step, &detail);
        }
        self.recorder
            .json(
                crate::recorder::Topic::ProtocolEvents,
                kovacs_drivers::RigTime::EPOCH,
                &StepEvent {
                    step,
                    event: "step-done",
                    detail,
                },
            )
            .await;
        self.recorder
            .flush()
            .await
            .map_err(|e| RunError::Recorder(e.to_string()))
    }
}
