//! A phase of a split run, as `kovacsd run --phase` carries it out: one MCAP recording per
//! slice, the slice's part file beside it, every shaker stopped on every way out.

use super::{
    KovacsPart, Origin, Plan, RelaxationPart, ScaleoutError, kovacs_phase, relaxation_phase,
};
use crate::protocol::{Ctx, Protocol, RunError};
use crate::recorder::{Recorder, RecorderError, RecordingSummary, RunInfo, Topic};
use crate::runner::{RigSpec, Target};
use kovacs_drivers::RigTime;
use kovacs_drivers::lab::Lab;
use kovacs_sim::Sim;
use std::ops::Range;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use tokio_util::sync::CancellationToken;

/// The two phases of a split run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    Relaxation,
    Kovacs,
}

impl Phase {
    pub fn file_name(self) -> &'static str {
        match self {
            Phase::Relaxation => "relaxation-part.json",
            Phase::Kovacs => "kovacs-part.json",
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum PhaseError {
    #[error(transparent)]
    Scaleout(#[from] ScaleoutError),
    #[error(transparent)]
    Recorder(#[from] RecorderError),
    #[error("cannot write {path}: {message}")]
    Write { path: String, message: String },
}

/// What a phase did.
#[derive(Debug)]
pub struct PhaseReport {
    /// The part file, when the phase finished.
    pub part: Option<PathBuf>,
    /// Why it did not.
    pub error: Option<ScaleoutError>,
    pub recording: RecordingSummary,
}

/// Runs one phase of realizations `range` on `target`, recording to `out/<id>.mcap` and
/// writing the part to `out/<phase>-part.json`. `plan` is required for [`Phase::Kovacs`].
#[allow(clippy::too_many_arguments)]
pub async fn execute_phase(
    target: &Target,
    rig: &RigSpec,
    protocol: Arc<Protocol>,
    phase: Phase,
    plan: Option<&Plan>,
    range: Range<u32>,
    out: &Path,
    id: &str,
    cancel: CancellationToken,
) -> Result<PhaseReport, PhaseError> {
    let mcap = out.join(format!("{id}.mcap"));
    let recorder = Recorder::create(
        &mcap,
        &RunInfo {
            run_id: id.to_string(),
            protocol_name: protocol.name.clone(),
            protocol_toml: protocol.source.clone(),
            scene_name: rig.name().to_string(),
            scene_toml: rig.source().to_string(),
            software_version: env!("CARGO_PKG_VERSION").to_string(),
        },
    )?;
    let ctx = Ctx::new(
        protocol.clone(),
        recorder.clone(),
        cancel,
        rig.name().to_string(),
    );
    let origin = Origin::new(&protocol, rig.name(), rig.source());
    let outcome: Result<serde_json::Value, ScaleoutError> = match (phase, plan) {
        (Phase::Relaxation, _) => {
            let part: Result<RelaxationPart, ScaleoutError> = match target {
                Target::Sim(pool) => {
                    relaxation_phase::<Sim, _>(pool.clone(), ctx, origin, range.clone()).await
                }
                Target::Lab(pool) => {
                    relaxation_phase::<Lab, _>(pool.clone(), ctx, origin, range.clone()).await
                }
            };
            part.map(|mut p| {
                p.mcap = mcap.display().to_string();
                serde_json::to_value(p).expect("plain data")
            })
        }
        (Phase::Kovacs, Some(plan)) => {
            let part: Result<KovacsPart, ScaleoutError> = match target {
                Target::Sim(pool) => {
                    kovacs_phase::<Sim, _>(pool.clone(), ctx, plan, range.clone()).await
                }
                Target::Lab(pool) => {
                    kovacs_phase::<Lab, _>(pool.clone(), ctx, plan, range.clone()).await
                }
            };
            part.map(|mut p| {
                p.mcap = mcap.display().to_string();
                serde_json::to_value(p).expect("plain data")
            })
        }
        (Phase::Kovacs, None) => Err(ScaleoutError::Run(RunError::Internal(
            "the Kovacs phase needs a plan",
        ))),
    };
    let status = match &outcome {
        Ok(_) => "finished",
        Err(ScaleoutError::Run(RunError::Cancelled)) => "aborted",
        Err(_) => "failed",
    };
    recorder
        .json(
            Topic::ProtocolEvents,
            RigTime::EPOCH,
            &serde_json::json!({
                "step": format!("phase-{}", match phase { Phase::Relaxation => "relaxation", Phase::Kovacs => "kovacs" }),
                "event": status,
                "detail": format!("realizations {}..{}{}", range.start, range.end,
                    outcome.as_ref().err().map(|e| format!(": {e}")).unwrap_or_default()),
            }),
        )
        .await;
    let recording = recorder.finish().await?;
    match outcome {
        Ok(value) => {
            let path = out.join(phase.file_name());
            let bytes = serde_json::to_vec(&value).expect("plain data");
            crate::runner::write_atomically(&path, &bytes).map_err(|e| PhaseError::Write {
                path: path.display().to_string(),
                message: e.to_string(),
            })?;
            Ok(PhaseReport {
                part: Some(path),
                error: None,
                recording,
            })
        }
        Err(e) => Ok(PhaseReport {
            part: None,
            error: Some(e),
            recording,
        }),
    }
}
