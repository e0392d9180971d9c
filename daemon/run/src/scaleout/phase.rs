//! A phase of a split run as an experiment of the one executor: one recording per slice, the
//! slice's part file as its output.

use super::{
    KovacsPart, Origin, Plan, RelaxationPart, ScaleoutError, check_range, kovacs_phase,
    relaxation_phase,
};
use crate::context::Ctx;
use crate::error::RunError;
use crate::executor::Experiment;
use crate::protocol::{Acquisition, Protocol};
use crate::results::WaitingTime;
use kovacs_drivers::{RigKind, RigPool};
use serde::Serialize;
use std::ops::Range;
use std::path::Path;
use std::sync::Arc;

/// The two phases of a split run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    Relaxation,
    Kovacs,
}

impl Phase {
    pub fn as_str(self) -> &'static str {
        match self {
            Phase::Relaxation => "relaxation",
            Phase::Kovacs => "kovacs",
        }
    }

    pub fn file_name(self) -> &'static str {
        match self {
            Phase::Relaxation => "relaxation-part.json",
            Phase::Kovacs => "kovacs-part.json",
        }
    }
}

/// A slice's part file.
#[derive(Debug, Clone, Serialize)]
#[serde(untagged)]
pub enum Part {
    Relaxation(Box<RelaxationPart>),
    Kovacs(Box<KovacsPart>),
}

/// One phase of realizations `range`, checked against its protocol (and plan) before anything
/// runs.
#[derive(Debug, Clone)]
pub struct PhaseRun {
    protocol: Arc<Protocol>,
    range: Range<u32>,
    origin: Origin,
    /// The plan and its waiting times, for [`Phase::Kovacs`].
    plan: Option<(Plan, Vec<WaitingTime>)>,
}

impl PhaseRun {
    /// Phase 1 (steps 1 to 3) of realizations `range` on the rig named `scene`.
    pub fn relaxation(
        protocol: Arc<Protocol>,
        range: Range<u32>,
        scene: &str,
        scene_toml: &str,
    ) -> Result<PhaseRun, ScaleoutError> {
        check_range(&range, &protocol)?;
        Ok(PhaseRun {
            origin: Origin::new(&protocol, scene, scene_toml),
            protocol,
            range,
            plan: None,
        })
    }

    /// Phase 2 (step 5) of realizations `range` from `plan`, which must come from the same
    /// protocol and rig.
    pub fn kovacs(
        protocol: Arc<Protocol>,
        range: Range<u32>,
        plan: Plan,
        scene: &str,
        scene_toml: &str,
    ) -> Result<PhaseRun, ScaleoutError> {
        let (planned, _, waiting) = plan.unpack()?;
        if planned.source != protocol.source {
            return Err(ScaleoutError::Mismatch {
                what: "the protocol of the plan and of the run",
                first: planned.name,
                other: protocol.name.clone(),
            });
        }
        if plan.origin.scene_toml != scene_toml || plan.origin.scene != scene {
            return Err(ScaleoutError::Mismatch {
                what: "the rig of the plan and of the run (give the same --scene or --rig)",
                first: plan.origin.scene.clone(),
                other: scene.to_string(),
            });
        }
        check_range(&range, &protocol)?;
        Ok(PhaseRun {
            origin: plan.origin.clone(),
            protocol,
            range,
            plan: Some((plan, waiting)),
        })
    }

    pub fn phase(&self) -> Phase {
        match self.plan {
            None => Phase::Relaxation,
            Some(_) => Phase::Kovacs,
        }
    }

    pub fn range(&self) -> Range<u32> {
        self.range.clone()
    }
}

impl Experiment for PhaseRun {
    type Output = Part;

    fn name(&self) -> &str {
        &self.protocol.name
    }

    fn source(&self) -> &str {
        &self.protocol.source
    }

    fn describe(&self) -> String {
        format!(
            "phase {} of protocol {}, realizations {}..{}",
            self.phase().as_str(),
            self.protocol.name,
            self.range.start,
            self.range.end
        )
    }

    fn acquisition(&self) -> Acquisition {
        self.protocol.acquisition()
    }

    fn seed(&self) -> u64 {
        self.protocol.seed
    }

    async fn run<K: RigKind, P: RigPool<K> + 'static>(
        &self,
        pool: Arc<P>,
        ctx: Ctx,
    ) -> Result<Part, RunError> {
        let p = &self.protocol;
        Ok(match &self.plan {
            None => Part::Relaxation(Box::new(
                relaxation_phase::<K, P>(pool, ctx, p, self.origin.clone(), self.range()).await?,
            )),
            Some((plan, waiting)) => Part::Kovacs(Box::new(
                kovacs_phase::<K, P>(pool, ctx, p, plan, waiting, self.range()).await?,
            )),
        })
    }

    fn end_step(&self) -> String {
        format!("phase-{}", self.phase().as_str())
    }

    fn end_detail(&self, error: Option<&RunError>) -> String {
        format!(
            "realizations {}..{}{}",
            self.range.start,
            self.range.end,
            error.map(|e| format!(": {e}")).unwrap_or_default()
        )
    }

    fn stamp(&self, output: &mut Part, _run_id: &str, mcap: &Path) {
        let m = mcap.display().to_string();
        match output {
            Part::Relaxation(p) => p.mcap = m,
            Part::Kovacs(p) => p.mcap = m,
        }
    }

    /// A part is not a result: the merge makes results from all of them.
    fn results_message(&self, _output: &Part) -> Option<serde_json::Value> {
        None
    }

    fn file_bytes(&self, output: &Part) -> Result<Vec<u8>, serde_json::Error> {
        serde_json::to_vec(output)
    }
}
