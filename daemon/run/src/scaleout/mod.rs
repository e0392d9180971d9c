//! One run split over many machines, with results equal bit for bit to a single machine's.
//!
//! Step 4 needs the relaxation averaged over all realizations, so a run splits in two phases:
//!
//! 1. [`relaxation_phase`]: the relaxations (step 3) of a slice `A..B` of the realizations,
//!    and, in the slice that holds realization 0 only, the steady states of steps 1 and 2.
//!    Steps 1 and 2 are one steady state per level, not per realization; running them in
//!    every slice would repeat identical work (identical seeds) in each, and on a lab rig
//!    would cost real time. A [`RelaxationPart`] file holds the slice's series exactly.
//! 2. [`merge_relaxation`]: the slices in index order, the averaged relaxation and the
//!    waiting times of step 4, written as a [`Plan`].
//! 3. [`kovacs_phase`]: the Kovacs runs (step 5) of a slice for every Gamma_w, from the plan,
//!    into a [`KovacsPart`].
//! 4. [`merge_kovacs`]: the final [`Results`].
//!
//! Every realization gets the seed of its index in the whole run (job g N_r + r of step 5 is
//! realization r of Gamma_w number g), and the merges add the series to the ensembles in index
//! order, as the single run does: the running means round identically, so every number of
//! `results.json` is the same bits.

pub mod exact;
pub mod phase;

use crate::context::Ctx;
use crate::error::RunError;
use crate::experiment::kovacs::{
    Assembly, SteadyStates, analyse_kovacs, assemble, kovacs_curves, kovacs_runs, relaxation_band,
    relaxation_curves, relaxation_runs, steady_steps, waiting_times,
};
use crate::protocol::{Protocol, ProtocolError};
use crate::results::{Results, WaitingTime};
use crate::series::Series;
use exact::{ExactSeries, ExactSteadyStates};
use kovacs_drivers::{RigKind, RigPool};
use serde::{Deserialize, Serialize};
use std::ops::Range;
use std::path::Path;
use std::sync::Arc;

pub const RELAXATION_FORMAT: &str = "kovacs-relaxation-part/1";
pub const PLAN_FORMAT: &str = "kovacs-plan/1";
pub const KOVACS_FORMAT: &str = "kovacs-kovacs-part/1";

#[derive(Debug, thiserror::Error)]
pub enum ScaleoutError {
    #[error("--realizations {0}: expected A..B with A < B (realizations A to B - 1)")]
    BadRange(String),
    #[error("realizations {start}..{end} exceed the protocol's {total}")]
    RangeBeyond { start: u32, end: u32, total: u32 },
    #[error("cannot read {path}: {message}")]
    Read { path: String, message: String },
    #[error("{path} is a {found} file, expected {expected}")]
    Format {
        path: String,
        found: String,
        expected: &'static str,
    },
    #[error("the parts disagree on {what}: {first} and {other} differ")]
    Mismatch {
        what: &'static str,
        first: String,
        other: String,
    },
    #[error("the parts do not cover realizations 0..{total} once each: {detail}")]
    Coverage { total: u32, detail: String },
    #[error("no part holds realization 0, which carries the steady states of steps 1 and 2")]
    NoSteady,
    #[error("no parts given")]
    NoParts,
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
    #[error(transparent)]
    Run(#[from] RunError),
}

/// Realizations `A..B`: A to B - 1, as in a Rust range.
pub fn parse_range(text: &str) -> Result<Range<u32>, ScaleoutError> {
    let bad = || ScaleoutError::BadRange(text.to_string());
    let (a, b) = text.split_once("..").ok_or_else(bad)?;
    let (a, b): (u32, u32) = (
        a.trim().parse().map_err(|_| bad())?,
        b.trim().parse().map_err(|_| bad())?,
    );
    if a >= b {
        return Err(bad());
    }
    Ok(a..b)
}

pub fn check_range(range: &Range<u32>, p: &Protocol) -> Result<(), ScaleoutError> {
    if range.end > p.realizations {
        return Err(ScaleoutError::RangeBeyond {
            start: range.start,
            end: range.end,
            total: p.realizations,
        });
    }
    Ok(())
}

/// What the inputs were: every part and the plan carry it, and merges refuse parts that differ.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Origin {
    pub protocol_toml: String,
    pub scene: String,
    pub scene_toml: String,
    pub software_version: String,
}

impl Origin {
    pub fn new(protocol: &Protocol, scene: &str, scene_toml: &str) -> Origin {
        Origin {
            protocol_toml: protocol.source.clone(),
            scene: scene.to_string(),
            scene_toml: scene_toml.to_string(),
            software_version: env!("CARGO_PKG_VERSION").to_string(),
        }
    }

    pub fn protocol(&self) -> Result<Protocol, ScaleoutError> {
        Ok(Protocol::from_toml(
            &self.protocol_toml,
            "the plan's protocol",
        )?)
    }

    fn same_as(&self, other: &Origin) -> Result<(), ScaleoutError> {
        let differ = |what, a: &str, b: &str| ScaleoutError::Mismatch {
            what,
            first: a.chars().take(60).collect(),
            other: b.chars().take(60).collect(),
        };
        if self.protocol_toml != other.protocol_toml {
            return Err(differ(
                "the protocol",
                &self.protocol_toml,
                &other.protocol_toml,
            ));
        }
        if self.scene_toml != other.scene_toml || self.scene != other.scene {
            return Err(differ("the scene", &self.scene, &other.scene));
        }
        if self.software_version != other.software_version {
            return Err(differ(
                "the software version",
                &self.software_version,
                &other.software_version,
            ));
        }
        Ok(())
    }
}

/// Phase 1 of a slice: its relaxations, and steps 1 and 2 when it holds realization 0.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RelaxationPart {
    pub format: String,
    pub origin: Origin,
    /// Realizations `[A, B)`.
    pub realizations: [u32; 2],
    pub steady: Option<ExactSteadyStates>,
    pub series: Vec<ExactSeries>,
    /// The recording of the slice.
    pub mcap: String,
}

/// What phase 2 runs from: steps 1 to 4 of the whole run.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Plan {
    pub format: String,
    pub origin: Origin,
    pub steady: ExactSteadyStates,
    /// Every realization's relaxation, in index order (the final merge averages them again).
    pub relaxation: Vec<ExactSeries>,
    /// Step 4, for whoever reads the file; phase 2 recomputes it from `relaxation`.
    pub waiting_times: Vec<WaitingTime>,
    /// FNV-1a digest of `relaxation` and `steady`, which every Kovacs part repeats.
    pub digest: String,
}

/// Phase 2 of a slice: per Gamma_w, the Kovacs series of its realizations.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct KovacsPart {
    pub format: String,
    pub origin: Origin,
    pub plan_digest: String,
    pub realizations: [u32; 2],
    pub groups: Vec<Vec<ExactSeries>>,
    pub mcap: String,
}

fn fnv1a(bytes: &[u8]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
    }
    format!("{h:016x}")
}

fn plan_digest(steady: &ExactSteadyStates, relaxation: &[ExactSeries]) -> String {
    let text = serde_json::to_vec(&(steady, relaxation)).expect("plain data serializes");
    fnv1a(&text)
}

/// Reads a part or plan file, checking its format.
pub fn read_file<T: serde::de::DeserializeOwned>(
    path: &Path,
    expected: &'static str,
) -> Result<T, ScaleoutError> {
    let read = |message: String| ScaleoutError::Read {
        path: path.display().to_string(),
        message,
    };
    let text = std::fs::read(path).map_err(|e| read(e.to_string()))?;
    let value: serde_json::Value =
        serde_json::from_slice(&text).map_err(|e| read(e.to_string()))?;
    let found = value["format"].as_str().unwrap_or("unknown").to_string();
    if found != expected {
        return Err(ScaleoutError::Format {
            path: path.display().to_string(),
            found,
            expected,
        });
    }
    serde_json::from_value(value).map_err(|e| read(e.to_string()))
}

/// Phase 1 of realizations `range` on rigs from `pool`.
pub async fn relaxation_phase<K, P>(
    pool: Arc<P>,
    ctx: Ctx,
    protocol: &Protocol,
    origin: Origin,
    range: Range<u32>,
) -> Result<RelaxationPart, RunError>
where
    K: RigKind,
    P: RigPool<K> + 'static,
{
    let steady = if range.start == 0 {
        Some(ExactSteadyStates::from(
            &steady_steps::<K, P>(&pool, &ctx, protocol).await?,
        ))
    } else {
        None
    };
    tracing::info!(
        "step 3/5: relaxations {}..{} of {}",
        range.start,
        range.end,
        protocol.realizations
    );
    let series = relaxation_runs::<K, P>(&pool, &ctx, protocol, range.clone()).await?;
    Ok(RelaxationPart {
        format: RELAXATION_FORMAT.into(),
        origin,
        realizations: [range.start, range.end],
        steady,
        series: series.iter().map(ExactSeries::from).collect(),
        mcap: String::new(),
    })
}

/// Sorts slices by their first realization and checks that they cover 0..total once each.
fn in_order<T>(
    mut parts: Vec<T>,
    range: impl Fn(&T) -> [u32; 2],
    total: u32,
) -> Result<Vec<T>, ScaleoutError> {
    parts.sort_by_key(|p| range(p)[0]);
    let mut next = 0;
    for p in &parts {
        let [a, b] = range(p);
        if a != next {
            return Err(ScaleoutError::Coverage {
                total,
                detail: if a < next {
                    format!("realization {a} is in two parts")
                } else {
                    format!("realizations {next}..{a} are missing")
                },
            });
        }
        next = b;
    }
    if next != total {
        return Err(ScaleoutError::Coverage {
            total,
            detail: format!("realizations {next}..{total} are missing"),
        });
    }
    Ok(parts)
}

/// Merges phase-1 parts into the plan: steps 1 to 4 of the whole run.
pub fn merge_relaxation(parts: Vec<RelaxationPart>) -> Result<Plan, ScaleoutError> {
    let origin = parts.first().ok_or(ScaleoutError::NoParts)?.origin.clone();
    for p in &parts {
        origin.same_as(&p.origin)?;
        if p.series.len() as u32 != p.realizations[1] - p.realizations[0] {
            return Err(ScaleoutError::Coverage {
                total: p.realizations[1],
                detail: format!(
                    "part {}..{} holds {} series",
                    p.realizations[0],
                    p.realizations[1],
                    p.series.len()
                ),
            });
        }
    }
    let protocol = origin.protocol()?;
    let parts = in_order(parts, |p| p.realizations, protocol.realizations)?;
    let steady = parts[0].steady.clone().ok_or(ScaleoutError::NoSteady)?;
    let relaxation: Vec<ExactSeries> = parts.into_iter().flat_map(|p| p.series).collect();
    let series: Vec<Series> = relaxation.iter().map(Series::from).collect();
    let states = SteadyStates::from(&steady);
    let waiting = waiting_of(&protocol, &series, &states)?;
    Ok(Plan {
        format: PLAN_FORMAT.into(),
        digest: plan_digest(&steady, &relaxation),
        origin,
        steady,
        relaxation,
        waiting_times: waiting,
    })
}

fn waiting_of(
    p: &Protocol,
    relaxation: &[Series],
    steady: &SteadyStates,
) -> Result<Vec<WaitingTime>, ScaleoutError> {
    let curves = relaxation_curves(p, relaxation);
    let t = curves
        .get("T")
        .ok_or(RunError::Internal("no relaxation curve"))?;
    Ok(waiting_times(t, &steady.gamma_w)?)
}

impl Plan {
    /// The protocol, steady states and waiting times phase 2 runs with, recomputed from the
    /// relaxations, and checked against the digest.
    pub fn unpack(&self) -> Result<(Protocol, SteadyStates, Vec<WaitingTime>), ScaleoutError> {
        let digest = plan_digest(&self.steady, &self.relaxation);
        if digest != self.digest {
            return Err(ScaleoutError::Mismatch {
                what: "the plan's digest",
                first: self.digest.clone(),
                other: digest,
            });
        }
        let protocol = self.origin.protocol()?;
        let steady = SteadyStates::from(&self.steady);
        let series: Vec<Series> = self.relaxation.iter().map(Series::from).collect();
        let waiting = waiting_of(&protocol, &series, &steady)?;
        Ok((protocol, steady, waiting))
    }
}

/// Phase 2 of realizations `range`: their Kovacs runs for every Gamma_w of the plan.
pub async fn kovacs_phase<K, P>(
    pool: Arc<P>,
    ctx: Ctx,
    protocol: &Protocol,
    plan: &Plan,
    waiting: &[WaitingTime],
    range: Range<u32>,
) -> Result<KovacsPart, RunError>
where
    K: RigKind,
    P: RigPool<K> + 'static,
{
    tracing::info!(
        "step 5/5: Kovacs runs {}..{} for {} Gamma_w",
        range.start,
        range.end,
        waiting.len()
    );
    let groups = kovacs_runs::<K, P>(&pool, &ctx, protocol, waiting, range.clone()).await?;
    Ok(KovacsPart {
        format: KOVACS_FORMAT.into(),
        origin: plan.origin.clone(),
        plan_digest: plan.digest.clone(),
        realizations: [range.start, range.end],
        groups: groups
            .iter()
            .map(|g| g.iter().map(ExactSeries::from).collect())
            .collect(),
        mcap: String::new(),
    })
}

/// Merges the plan and the phase-2 parts into the results of the whole run.
pub fn merge_kovacs(plan: &Plan, parts: Vec<KovacsPart>) -> Result<Results, ScaleoutError> {
    if parts.is_empty() {
        return Err(ScaleoutError::NoParts);
    }
    let (protocol, steady, waiting) = plan.unpack()?;
    for p in &parts {
        plan.origin.same_as(&p.origin)?;
        if p.plan_digest != plan.digest {
            return Err(ScaleoutError::Mismatch {
                what: "the plan",
                first: plan.digest.clone(),
                other: p.plan_digest.clone(),
            });
        }
        let len = (p.realizations[1] - p.realizations[0]) as usize;
        if p.groups.len() != waiting.len() || p.groups.iter().any(|g| g.len() != len) {
            return Err(ScaleoutError::Coverage {
                total: protocol.realizations,
                detail: format!(
                    "part {}..{} does not hold {len} series for each of {} Gamma_w",
                    p.realizations[0],
                    p.realizations[1],
                    waiting.len()
                ),
            });
        }
    }
    let parts = in_order(parts, |p| p.realizations, protocol.realizations)?;
    let relax: Vec<Series> = plan.relaxation.iter().map(Series::from).collect();
    let relaxation = relaxation_curves(&protocol, &relax);
    let band = relaxation_band(&protocol, &relax, &relaxation);
    drop(relax);
    let mut kovacs = Vec::with_capacity(waiting.len());
    let mut curves = Vec::with_capacity(waiting.len());
    for (g, w) in waiting.iter().enumerate() {
        let group: Vec<Series> = parts
            .iter()
            .flat_map(|p| p.groups[g].iter().map(Series::from))
            .collect();
        let a = analyse_kovacs(&protocol, g, w, &steady.gamma_w[g], &group)?;
        kovacs.push(a.entry.clone());
        curves.push(kovacs_curves(a));
    }
    Ok(assemble(Assembly {
        protocol: &protocol,
        rig_name: &plan.origin.scene,
        steady: &steady,
        waiting,
        relaxation,
        relaxation_band: band,
        kovacs,
        kovacs_curves: curves,
    }))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_parse_as_half_open() {
        assert_eq!(parse_range("2..5").unwrap(), 2..5);
        assert!(parse_range("5..5").is_err());
        assert!(parse_range("5").is_err());
        assert!(parse_range("a..3").is_err());
    }

    #[test]
    fn slices_must_cover_once() {
        let r = |v: &[[u32; 2]]| in_order(v.to_vec(), |x| *x, 6).map(|v| v.len());
        assert_eq!(r(&[[3, 6], [0, 3]]).unwrap(), 2);
        assert!(r(&[[0, 3], [2, 6]]).is_err());
        assert!(r(&[[0, 3], [4, 6]]).is_err());
        assert!(r(&[[0, 3]]).is_err());
    }
}
