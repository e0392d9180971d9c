//! The experiments: what each protocol kind does with the scheduler's realizations, and what
//! it makes of them.
//!
//! - [`kovacs`]: the five steps of Appendix C.
//! - [`family`]: a family of relaxations, analysed as a step-down (Fig. 4a) or a manifold
//!   (Fig. 4b).
//!
//! A protocol of any kind ([`AnyProtocol`]) is an [`Experiment`] for the one executor, with
//! [`AnyResults`] as its output; a split run's phases are experiments of their own
//! (`crate::scaleout::phase`).

pub mod family;
pub mod kovacs;

use crate::context::Ctx;
use crate::error::RunError;
use crate::executor::Experiment;
use crate::protocol::manifold::ManifoldResults;
use crate::protocol::stepdown::StepDownResults;
use crate::protocol::{Acquisition, AnyProtocol, ProtocolKind};
use crate::results::Results;
use kovacs_drivers::{RigKind, RigPool};
use serde::Serialize;
use std::path::Path;
use std::sync::Arc;

/// The results of a protocol of any kind, as `results.json` holds them (the step-down and
/// manifold files say their `kind`; a Kovacs file has none, as it always had). Read back
/// typed with [`AnyResults::from_json`].
#[derive(Debug, Clone, Serialize)]
#[serde(untagged)]
pub enum AnyResults {
    StepDown(Box<StepDownResults>),
    Manifold(Box<ManifoldResults>),
    Kovacs(Box<Results>),
}

impl AnyResults {
    /// A `results.json` of any kind, read by its `kind`; a missing field is named in the
    /// error, a value of the wrong type placed by line and column.
    pub fn from_json(text: &str) -> Result<AnyResults, serde_json::Error> {
        #[derive(serde::Deserialize)]
        struct Kind {
            kind: Option<String>,
        }
        Ok(match serde_json::from_str::<Kind>(text)?.kind.as_deref() {
            Some("step-down") => AnyResults::StepDown(Box::new(serde_json::from_str(text)?)),
            Some("manifold") => AnyResults::Manifold(Box::new(serde_json::from_str(text)?)),
            _ => AnyResults::Kovacs(Box::new(serde_json::from_str(text)?)),
        })
    }

    /// The table `kovacsd run` prints.
    pub fn table(&self) -> String {
        match self {
            AnyResults::Kovacs(r) => r.table(),
            AnyResults::StepDown(r) => r.table(),
            AnyResults::Manifold(r) => r.table(),
        }
    }

    pub fn kind(&self) -> ProtocolKind {
        match self {
            AnyResults::Kovacs(_) => ProtocolKind::Kovacs,
            AnyResults::StepDown(_) => ProtocolKind::StepDown,
            AnyResults::Manifold(_) => ProtocolKind::Manifold,
        }
    }

    fn set_ids(&mut self, run_id: &str, mcap: &str) {
        let (id, m) = match self {
            AnyResults::Kovacs(r) => (&mut r.run_id, &mut r.mcap),
            AnyResults::StepDown(r) => (&mut r.run_id, &mut r.mcap),
            AnyResults::Manifold(r) => (&mut r.run_id, &mut r.mcap),
        };
        *id = run_id.to_string();
        *m = mcap.to_string();
    }
}

impl Experiment for AnyProtocol {
    type Output = AnyResults;

    fn name(&self) -> &str {
        AnyProtocol::name(self)
    }

    fn source(&self) -> &str {
        AnyProtocol::source(self)
    }

    fn describe(&self) -> String {
        format!("{} protocol {}", self.kind().as_str(), self.name())
    }

    fn acquisition(&self) -> Acquisition {
        match self {
            AnyProtocol::Kovacs(p) => p.acquisition(),
            AnyProtocol::Family(f) => f.acquisition(),
        }
    }

    fn seed(&self) -> u64 {
        match self {
            AnyProtocol::Kovacs(p) => p.seed,
            AnyProtocol::Family(f) => f.seed,
        }
    }

    async fn run<K: RigKind, P: RigPool<K> + 'static>(
        &self,
        pool: Arc<P>,
        ctx: Ctx,
    ) -> Result<AnyResults, RunError> {
        match self {
            AnyProtocol::Kovacs(p) => Ok(AnyResults::Kovacs(Box::new(
                kovacs::run_kovacs::<K, P>(pool, ctx, p).await?,
            ))),
            AnyProtocol::Family(f) => {
                let data = family::run_family::<K, P>(pool, &ctx, f).await?;
                let analysis = |e: &dyn std::fmt::Display| RunError::Analysis(e.to_string());
                Ok(match f.kind {
                    ProtocolKind::StepDown => AnyResults::StepDown(Box::new(
                        StepDownResults::of(f, &ctx.rig_name, data).map_err(|e| analysis(&e))?,
                    )),
                    ProtocolKind::Manifold => AnyResults::Manifold(Box::new(
                        ManifoldResults::of(f, &ctx.rig_name, data).map_err(|e| analysis(&e))?,
                    )),
                    ProtocolKind::Kovacs => {
                        return Err(RunError::Internal("a family protocol of kind kovacs"));
                    }
                })
            }
        }
    }

    fn stamp(&self, output: &mut AnyResults, run_id: &str, mcap: &Path) {
        output.set_ids(run_id, &mcap.display().to_string());
    }

    fn results_message(&self, output: &AnyResults) -> Option<serde_json::Value> {
        match output {
            AnyResults::Kovacs(r) => serde_json::to_value(&r.kovacs).ok(),
            other => serde_json::to_value(other).ok(),
        }
    }

    fn file_bytes(&self, output: &AnyResults) -> Result<Vec<u8>, serde_json::Error> {
        serde_json::to_vec_pretty(output)
    }
}
