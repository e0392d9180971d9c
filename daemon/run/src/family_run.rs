//! `kovacsd run` of the step-down and manifold kinds: the family of relaxations on the rig,
//! recorded like a Kovacs run, analysed, and written as `results.json` with a `"kind"` field.

use crate::protocol::family::{FamilyProtocol, run_family};
use crate::protocol::kinds::ProtocolKind;
use crate::protocol::manifold::ManifoldResults;
use crate::protocol::stepdown::StepDownResults;
use crate::recorder::{Recorder, RecordingSummary, RunInfo, Topic};
use crate::runner::{Outcome, RigSpec, RunnerError, Target, write_atomically};
use kovacs_drivers::RigTime;
use kovacs_drivers::lab::Lab;
use kovacs_sim::Sim;
use serde::Serialize;
use std::path::PathBuf;
use std::sync::Arc;
use tokio_util::sync::CancellationToken;

/// The results of either kind.
#[derive(Debug, Clone, Serialize)]
#[serde(untagged)]
pub enum FamilyResults {
    StepDown(Box<StepDownResults>),
    Manifold(Box<ManifoldResults>),
}

impl FamilyResults {
    pub fn table(&self) -> String {
        match self {
            FamilyResults::StepDown(r) => r.table(),
            FamilyResults::Manifold(r) => r.table(),
        }
    }

    fn set_ids(&mut self, run_id: &str, mcap: &str) {
        let (id, m) = match self {
            FamilyResults::StepDown(r) => (&mut r.run_id, &mut r.mcap),
            FamilyResults::Manifold(r) => (&mut r.run_id, &mut r.mcap),
        };
        *id = run_id.to_string();
        *m = mcap.to_string();
    }
}

/// What [`execute_family`] did.
#[derive(Debug)]
pub struct FamilyReport {
    pub outcome: Outcome,
    pub error: Option<String>,
    pub results: Option<FamilyResults>,
    pub recording: RecordingSummary,
}

/// Runs a step-down or manifold protocol on `target`, recording to `mcap` and writing
/// `results` when it finishes; the shakers end stopped on every way out.
pub async fn execute_family(
    target: &Target,
    rig: &RigSpec,
    id: &str,
    protocol: Arc<FamilyProtocol>,
    mcap: PathBuf,
    results: PathBuf,
    cancel: CancellationToken,
) -> Result<FamilyReport, RunnerError> {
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
    tracing::info!(
        "run {id}: {} protocol {} on {}, recording to {}",
        protocol.kind.as_str(),
        protocol.name,
        rig.name(),
        mcap.display()
    );
    let name = rig.name().to_string();
    let data = match target {
        Target::Sim(pool) => {
            run_family::<Sim, _>(
                pool.clone(),
                protocol.clone(),
                recorder.clone(),
                cancel,
                name.clone(),
            )
            .await
        }
        Target::Lab(pool) => {
            run_family::<Lab, _>(
                pool.clone(),
                protocol.clone(),
                recorder.clone(),
                cancel,
                name.clone(),
            )
            .await
        }
    };
    let analysed: Result<FamilyResults, String> = match data {
        Err(e) => Err(e.to_string()),
        Ok(data) => match protocol.kind {
            ProtocolKind::StepDown => StepDownResults::of(&protocol, &name, data)
                .map(|r| FamilyResults::StepDown(Box::new(r)))
                .map_err(|e| e.to_string()),
            ProtocolKind::Manifold => ManifoldResults::of(&protocol, &name, data)
                .map(|r| FamilyResults::Manifold(Box::new(r)))
                .map_err(|e| e.to_string()),
            ProtocolKind::Kovacs => Err("a Kovacs protocol is run by runner::execute".into()),
        },
    };
    let outcome = match &analysed {
        Ok(_) => Outcome::Finished,
        Err(e) if e == "the run was cancelled" => Outcome::Aborted,
        Err(_) => Outcome::Failed,
    };
    let error = analysed.as_ref().err().cloned();
    if let Some(e) = &error {
        tracing::error!("run {}: {e}", outcome.as_str());
    }
    recorder
        .json(
            Topic::ProtocolEvents,
            RigTime::EPOCH,
            &serde_json::json!({
                "step": "run",
                "event": outcome.as_str(),
                "detail": error.clone().unwrap_or_default(),
            }),
        )
        .await;
    let mut results_out = analysed.ok();
    if let Some(r) = &mut results_out {
        r.set_ids(id, &mcap.display().to_string());
        recorder
            .json(Topic::AnalysisResults, RigTime::EPOCH, r)
            .await;
    }
    let recording = recorder.finish().await?;
    if let Some(r) = &results_out {
        write_atomically(&results, serde_json::to_string_pretty(r)?.as_bytes())?;
    }
    Ok(FamilyReport {
        outcome,
        error,
        results: results_out,
        recording,
    })
}
