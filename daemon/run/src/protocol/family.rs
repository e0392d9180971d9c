//! A family of relaxations: for each of several Gamma_0, N_r realizations of a quench from a
//! freshly prepared steady state at Gamma_0 to one Gamma_s, averaged on a common time axis
//! zeroed at each realization's located quench; and the steady state at Gamma_s they relax to.
//!
//! It is the experiment behind both Fig. 4 panels: [`super::stepdown`] collapses the T curves
//! by time shifts (Fig. 4a), [`super::manifold`] plots Tz against T (Fig. 4b). Each
//! realization is [`measure::record_switches`] with one switch, as step 3 of the Kovacs
//! protocol, on a fresh rig from the pool.

use super::config::{
    KovacsRecord, KurtosisCriterion, Protocol, ProtocolError, RelaxationRecord, SteadyCriteria,
};
use super::kinds::ProtocolKind;
use super::measure::{self, Series, SteadyValue};
use super::sequencer::{self, Ctx, RunError, average};
use crate::analysis::AveragedCurve;
use crate::recorder::{Recorder, Topic};
use kovacs_drivers::{Clock, Gamma, Hertz, Rig, RigKind, RigPool, RigTime, Shaker};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use tokio::sync::Semaphore;
use tokio_util::sync::CancellationToken;

/// What the step-down collapse fits (see [`super::stepdown::collapse`]).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CollapseCriteria {
    /// Seconds after the quench left out of every curve: the kinetic transient, which no time
    /// shift can collapse.
    pub skip: f64,
    /// Smallest T/T_s - 1 fitted: below it the logarithm is dominated by the uncertainty of
    /// T_s itself.
    pub floor: f64,
    /// ...and a point is fitted only while T/T_s - 1 exceeds this many standard errors (of the
    /// curve and of T_s together).
    pub noise_z: f64,
}

impl Default for CollapseCriteria {
    fn default() -> Self {
        CollapseCriteria {
            skip: 0.0,
            floor: 1e-3,
            noise_z: 3.0,
        }
    }
}

/// How the manifold's spread is measured (see [`super::manifold::manifold`]).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TransientCriteria {
    /// Seconds after the quench that count as the transient: the fast (kinetic) mode's
    /// lifetime, after which Tz should be a function of T alone.
    pub skip: f64,
    /// Bins in ln(T/T_s) over which the curves are compared.
    pub bins: u32,
}

impl Default for TransientCriteria {
    fn default() -> Self {
        TransientCriteria {
            skip: 0.0,
            bins: 40,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFamily {
    kind: String,
    name: String,
    #[serde(default)]
    description: String,
    frequency: f64,
    gamma_0: Vec<f64>,
    gamma_s: f64,
    realizations: u32,
    camera_fps: f64,
    #[serde(default = "default_seed")]
    seed: u64,
    steady: SteadyCriteria,
    relaxation: RelaxationRecord,
    collapse: Option<CollapseCriteria>,
    transient: Option<TransientCriteria>,
}

fn default_seed() -> u64 {
    1
}

/// A validated step-down or manifold protocol.
#[derive(Debug, Clone, Serialize)]
pub struct FamilyProtocol {
    pub kind: ProtocolKind,
    pub name: String,
    pub description: String,
    pub frequency: Hertz,
    /// The initial levels, in file order.
    pub gamma_0: Vec<Gamma>,
    pub gamma_s: Gamma,
    pub realizations: u32,
    pub camera_fps: Hertz,
    pub seed: u64,
    pub steady: SteadyCriteria,
    pub relaxation: RelaxationRecord,
    pub collapse: CollapseCriteria,
    pub transient: TransientCriteria,
    #[serde(skip)]
    pub source: String,
}

impl FamilyProtocol {
    pub fn load(path: &Path) -> Result<FamilyProtocol, ProtocolError> {
        let text = std::fs::read_to_string(path).map_err(|source| ProtocolError::Io {
            path: path.display().to_string(),
            source,
        })?;
        FamilyProtocol::from_toml(&text, &path.display().to_string())
    }

    pub fn from_toml(text: &str, origin: &str) -> Result<FamilyProtocol, ProtocolError> {
        let raw: RawFamily = toml::from_str(text).map_err(|e| ProtocolError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        let mut p = validate(raw, origin)?;
        p.source = text.to_string();
        Ok(p)
    }

    /// The Kovacs-protocol view that [`measure`] reads: the same steady criteria, camera and
    /// records, with `gamma_0` the level this realization starts from.
    pub fn as_protocol(&self, gamma_0: Gamma) -> Protocol {
        Protocol {
            name: self.name.clone(),
            description: self.description.clone(),
            frequency: self.frequency,
            gamma_0,
            gamma_s: self.gamma_s,
            gamma_w: Vec::new(),
            realizations: self.realizations,
            camera_fps: self.camera_fps,
            seed: self.seed,
            steady: self.steady,
            relaxation: self.relaxation,
            kovacs: KovacsRecord {
                record: self.relaxation.record,
            },
            kurtosis: KurtosisCriterion::default(),
            source: self.source.clone(),
        }
    }
}

fn validate(raw: RawFamily, origin: &str) -> Result<FamilyProtocol, ProtocolError> {
    let bad = |field: &str, message: String| ProtocolError::Invalid {
        origin: origin.to_string(),
        field: field.to_string(),
        message,
    };
    let kind = match raw.kind.as_str() {
        "step-down" => ProtocolKind::StepDown,
        "manifold" => ProtocolKind::Manifold,
        other => {
            return Err(bad(
                "kind",
                format!("= \"{other}\": this file format is for step-down and manifold"),
            ));
        }
    };
    let gamma = |field: &str, v: f64| {
        Gamma::new(v).map_err(|_| bad(field, format!("must be a finite Gamma >= 0, got {v}")))
    };
    let positive = |field: &str, v: f64| {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(bad(field, format!("must be finite and > 0, got {v}")))
        }
    };
    let non_negative = |field: &str, v: f64| {
        if v.is_finite() && v >= 0.0 {
            Ok(v)
        } else {
            Err(bad(field, format!("must be finite and >= 0, got {v}")))
        }
    };
    let frequency = Hertz::new(raw.frequency).map_err(|_| {
        bad(
            "frequency",
            format!("must be finite and > 0 Hz, got {}", raw.frequency),
        )
    })?;
    let camera_fps = Hertz::new(raw.camera_fps).map_err(|_| {
        bad(
            "camera_fps",
            format!("must be finite and > 0, got {}", raw.camera_fps),
        )
    })?;
    let gamma_s = gamma("gamma_s", raw.gamma_s)?;
    let min_curves = if kind == ProtocolKind::StepDown { 2 } else { 1 };
    if raw.gamma_0.len() < min_curves {
        return Err(bad(
            "gamma_0",
            format!("must list at least {min_curves} levels to compare"),
        ));
    }
    let mut gamma_0 = Vec::with_capacity(raw.gamma_0.len());
    for (i, &g) in raw.gamma_0.iter().enumerate() {
        let field = format!("gamma_0[{i}]");
        let g = gamma(&field, g)?;
        if g == gamma_s {
            return Err(bad(&field, format!("= {} equals gamma_s", g.value())));
        }
        if kind == ProtocolKind::StepDown && g < gamma_s {
            return Err(bad(
                &field,
                format!(
                    "= {} is below gamma_s = {}: a step-down quenches downwards",
                    g.value(),
                    raw.gamma_s
                ),
            ));
        }
        if gamma_0.contains(&g) {
            return Err(bad(&field, format!("= {} is listed twice", g.value())));
        }
        gamma_0.push(g);
    }
    if raw.realizations == 0 {
        return Err(bad("realizations", "must be at least 1".into()));
    }
    let s = raw.steady;
    positive("steady.window", s.window)?;
    positive("steady.rel_tol", s.rel_tol)?;
    positive("steady.z", s.z)?;
    positive("steady.max_wait", s.max_wait)?;
    positive("steady.average", s.average)?;
    positive("steady.level_tolerance", s.level_tolerance)?;
    if s.consecutive == 0 {
        return Err(bad("steady.consecutive", "must be at least 1".into()));
    }
    if s.level_cycles == 0 {
        return Err(bad("steady.level_cycles", "must be at least 1".into()));
    }
    if s.window < 10.0 / raw.camera_fps {
        return Err(bad(
            "steady.window",
            format!("= {} s holds fewer than 10 frames at camera_fps", s.window),
        ));
    }
    positive("relaxation.pre", raw.relaxation.pre)?;
    positive("relaxation.record", raw.relaxation.record)?;
    let collapse = match (kind, raw.collapse) {
        (ProtocolKind::Manifold, Some(_)) => {
            return Err(bad(
                "collapse",
                "belongs to step-down protocols; a manifold protocol has [transient]".into(),
            ));
        }
        (_, c) => c.unwrap_or_default(),
    };
    let transient = match (kind, raw.transient) {
        (ProtocolKind::StepDown, Some(_)) => {
            return Err(bad(
                "transient",
                "belongs to manifold protocols; a step-down protocol has [collapse]".into(),
            ));
        }
        (_, t) => t.unwrap_or_default(),
    };
    non_negative("collapse.skip", collapse.skip)?;
    positive("collapse.floor", collapse.floor)?;
    non_negative("collapse.noise_z", collapse.noise_z)?;
    if collapse.skip >= raw.relaxation.record {
        return Err(bad(
            "collapse.skip",
            format!(
                "= {} s leaves nothing of relaxation.record = {} s",
                collapse.skip, raw.relaxation.record
            ),
        ));
    }
    non_negative("transient.skip", transient.skip)?;
    if transient.skip >= raw.relaxation.record {
        return Err(bad(
            "transient.skip",
            format!(
                "= {} s leaves nothing of relaxation.record = {} s",
                transient.skip, raw.relaxation.record
            ),
        ));
    }
    if transient.bins < 2 {
        return Err(bad("transient.bins", "must be at least 2".into()));
    }
    Ok(FamilyProtocol {
        kind,
        name: raw.name,
        description: raw.description,
        frequency,
        gamma_0,
        gamma_s,
        realizations: raw.realizations,
        camera_fps,
        seed: raw.seed,
        steady: s,
        relaxation: raw.relaxation,
        collapse,
        transient,
        source: String::new(),
    })
}

/// The averaged relaxation from one Gamma_0.
#[derive(Debug, Clone, Serialize)]
pub struct FamilyCurve {
    pub gamma_0: f64,
    /// The mean T over the `pre` seconds before the quench: the steady T at Gamma_0.
    #[serde(rename = "T_0")]
    pub t_0: f64,
    /// The same for Tz, where the frames carry it.
    #[serde(rename = "Tz_0")]
    pub tz_0: Option<f64>,
    pub realizations: u32,
    /// "T" and, where measured, "Tz" and "K", against t from the located quench.
    pub curves: BTreeMap<String, AveragedCurve>,
}

/// What a family run measured.
#[derive(Debug, Clone)]
pub struct FamilyData {
    /// The steady state at Gamma_s.
    pub steady_s: SteadyValue,
    /// In the protocol's order of Gamma_0.
    pub curves: Vec<FamilyCurve>,
}

#[derive(Debug)]
enum Output {
    Steady(SteadyValue),
    Series(Series),
}

/// The seed of realization `realization` of curve `group`: the Kovacs sequencer's mixer, on a
/// step number of its own so the streams never meet the Kovacs protocol's.
fn seed_of(base: u64, group: u64, realization: u64) -> u64 {
    sequencer::seed_of(base, 0xF00D, group, realization)
}

/// One realization on a rig from the pool; the shaker is stopped whatever happened.
async fn job<K, P>(
    pool: Arc<P>,
    ctx: Ctx,
    gamma: Option<Gamma>,
    seed: u64,
    index: u32,
) -> Result<Output, RunError>
where
    K: RigKind,
    P: RigPool<K> + 'static,
{
    let mut rig: Rig<K> = tokio::select! {
        r = pool.acquire(seed) => r?,
        _ = ctx.cancel.cancelled() => return Err(RunError::Cancelled),
    };
    let p = ctx.protocol.clone();
    let work = async {
        match gamma {
            Some(g) => Ok(Output::Steady(
                measure::measure_steady(&mut rig, &ctx, "1-steady", index, g).await?,
            )),
            None => Ok(Output::Series(
                measure::record_switches(
                    &mut rig,
                    &ctx,
                    "3-relaxation",
                    index,
                    &[(0.0, p.gamma_s)],
                    p.relaxation.pre,
                    p.relaxation.record,
                )
                .await?,
            )),
        }
    };
    let result = tokio::select! {
        r = work => r,
        _ = ctx.cancel.cancelled() => Err(RunError::Cancelled),
    };
    let stopped = rig.shaker.stop().await;
    let now = rig.clock.now();
    ctx.recorder
        .json(
            Topic::ShakerStatus,
            now,
            &serde_json::json!({ "realization": index, "stopped": stopped.is_ok() }),
        )
        .await;
    pool.release(rig).await;
    let out = result?;
    stopped?;
    Ok(out)
}

fn mean_before_zero(curve: Option<&AveragedCurve>) -> Option<f64> {
    let c = curve?;
    let v: Vec<f64> =
        c.t.iter()
            .zip(&c.mean)
            .filter(|(t, _)| **t < 0.0)
            .map(|(_, m)| *m)
            .collect();
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Runs the family on rigs from `pool`: the steady state at Gamma_s and every realization of
/// every curve, in parallel up to the pool's capacity. The first failure cancels the rest.
pub async fn run_family<K, P>(
    pool: Arc<P>,
    family: Arc<FamilyProtocol>,
    recorder: Recorder,
    cancel: CancellationToken,
    rig_name: String,
) -> Result<FamilyData, RunError>
where
    K: RigKind,
    P: RigPool<K> + 'static,
{
    let n = family.realizations;
    let child = cancel.child_token();
    let permits = Arc::new(Semaphore::new(pool.capacity().max(1)));
    let ctx_for = |gamma_0: Gamma| {
        Ctx::new(
            Arc::new(family.as_protocol(gamma_0)),
            recorder.clone(),
            child.clone(),
            rig_name.clone(),
        )
    };
    tracing::info!(
        "{}: steady state at Gamma_s = {} and {} curves of {n} realizations",
        family.kind.as_str(),
        family.gamma_s.value(),
        family.gamma_0.len()
    );
    // (curve index or usize::MAX for the steady state, output)
    let mut set = tokio::task::JoinSet::new();
    let mut spawn = |group: usize, ctx: Ctx, gamma: Option<Gamma>, r: u32| {
        let (pool, permits) = (pool.clone(), permits.clone());
        let seed = seed_of(family.seed, group as u64, u64::from(r));
        set.spawn(async move {
            let _permit = permits.acquire_owned().await;
            (group, job::<K, P>(pool, ctx, gamma, seed, r).await)
        });
    };
    spawn(
        usize::MAX,
        ctx_for(family.gamma_0[0]),
        Some(family.gamma_s),
        0,
    );
    for (g, &gamma_0) in family.gamma_0.iter().enumerate() {
        for r in 0..n {
            spawn(g, ctx_for(gamma_0), None, r);
        }
    }
    let total = family.gamma_0.len() * n as usize;
    let mut steady_s = None;
    let mut series: Vec<Vec<Series>> = vec![Vec::new(); family.gamma_0.len()];
    let mut first_error: Option<RunError> = None;
    let mut done = 0usize;
    while let Some(joined) = set.join_next().await {
        match joined {
            Ok((_, Ok(Output::Steady(s)))) => steady_s = Some(s),
            Ok((g, Ok(Output::Series(s)))) => {
                series[g].push(s);
                done += 1;
                if total >= 10 && done.is_multiple_of(total / 10) {
                    tracing::info!("{done}/{total} realizations");
                }
            }
            Ok((_, Err(e))) => {
                child.cancel();
                if first_error.is_none() || matches!(first_error, Some(RunError::Cancelled)) {
                    first_error = Some(e);
                }
            }
            Err(e) => {
                child.cancel();
                first_error.get_or_insert(RunError::Task(e.to_string()));
            }
        }
    }
    if let Some(e) = first_error {
        return Err(e);
    }
    let steady_s = steady_s.ok_or(RunError::Internal("no steady state at Gamma_s"))?;
    let fps = family.camera_fps.value();
    let mut curves = Vec::with_capacity(series.len());
    for (g, group) in series.iter().enumerate() {
        let named = average(group, fps, -family.relaxation.pre, family.relaxation.record);
        for (name, curve) in &named {
            recorder
                .json(
                    Topic::AnalysisCurve,
                    RigTime::EPOCH,
                    &serde_json::json!({
                        "name": format!("relaxation/{}/{name}", family.gamma_0[g].value()),
                        "curve": curve,
                    }),
                )
                .await;
        }
        curves.push(FamilyCurve {
            gamma_0: family.gamma_0[g].value(),
            t_0: mean_before_zero(named.get("T")).unwrap_or(f64::NAN),
            tz_0: mean_before_zero(named.get("Tz")),
            realizations: group.len() as u32,
            curves: named,
        });
    }
    recorder
        .flush()
        .await
        .map_err(|e| RunError::Task(format!("recorder: {e}")))?;
    Ok(FamilyData { steady_s, curves })
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) const STEP_DOWN: &str = r#"
kind = "step-down"
name = "t"
frequency = 643.217
gamma_0 = [12.5, 11.5]
gamma_s = 5.0
realizations = 2
camera_fps = 1000.0
[steady]
window = 0.05
rel_tol = 0.02
z = 3.0
consecutive = 3
max_wait = 10.0
average = 0.5
level_cycles = 64
level_tolerance = 0.05
[relaxation]
pre = 0.02
record = 1.0
[collapse]
skip = 0.05
floor = 0.02
noise_z = 3.0
"#;

    fn err(text: &str) -> String {
        FamilyProtocol::from_toml(text, "t")
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn the_md_protocol_files_read() {
        let p = FamilyProtocol::from_toml(
            include_str!("../../../../protocols/md-stepdown.toml"),
            "md-stepdown",
        )
        .unwrap();
        assert_eq!(p.kind, ProtocolKind::StepDown);
        assert_eq!(p.gamma_0.len(), 7);
        let p = FamilyProtocol::from_toml(
            include_str!("../../../../protocols/md-manifold.toml"),
            "md-manifold",
        )
        .unwrap();
        assert_eq!(p.kind, ProtocolKind::Manifold);
        assert_eq!(p.gamma_0.len(), 11);
        let k = Protocol::from_toml(
            include_str!("../../../../protocols/paper-md.toml"),
            "paper-md",
        )
        .unwrap();
        assert_eq!(k.gamma_w.len(), 7);
    }

    #[test]
    fn a_valid_file_reads() {
        let p = FamilyProtocol::from_toml(STEP_DOWN, "t").unwrap();
        assert_eq!(p.kind, ProtocolKind::StepDown);
        assert_eq!(p.gamma_0.len(), 2);
        assert_eq!(p.collapse.skip, 0.05);
        let q = p.as_protocol(p.gamma_0[1]);
        assert_eq!(q.gamma_0.value(), 11.5);
        assert_eq!(q.steady, p.steady);
    }

    #[test]
    fn bad_fields_are_named() {
        let e = err(&STEP_DOWN.replace("gamma_0 = [12.5, 11.5]", "gamma_0 = [12.5, 4.5]"));
        assert!(e.contains("`gamma_0[1]`") && e.contains("below"), "{e}");
        let e = err(&STEP_DOWN.replace("gamma_0 = [12.5, 11.5]", "gamma_0 = [12.5]"));
        assert!(e.contains("`gamma_0`"), "{e}");
        let e = err(&STEP_DOWN.replace("gamma_0 = [12.5, 11.5]", "gamma_0 = [12.5, 12.5]"));
        assert!(e.contains("`gamma_0[1]`") && e.contains("twice"), "{e}");
        let e = err(&STEP_DOWN.replace("skip = 0.05", "skip = 2.0"));
        assert!(e.contains("`collapse.skip`"), "{e}");
        let e = err(&STEP_DOWN.replace("floor = 0.02", "floor = -1"));
        assert!(e.contains("`collapse.floor`"), "{e}");
        let e = err(&STEP_DOWN.replace("noise_z = 3.0", "noise = 3.0"));
        assert!(e.contains("noise"), "{e}");
        let e = err(&STEP_DOWN.replace("[collapse]", "[transient]"));
        assert!(e.contains("skip") || e.contains("`transient`"), "{e}");
        let e = err(&STEP_DOWN.replace("\"step-down\"", "\"kovacs\""));
        assert!(e.contains("`kind`"), "{e}");
        let manifold = STEP_DOWN
            .replace("\"step-down\"", "\"manifold\"")
            .replace("[12.5, 11.5]", "[2.5, 12.5]");
        let e = err(&manifold);
        assert!(e.contains("`collapse`"), "{e}");
        let manifold = manifold.replace(
            "[collapse]\nskip = 0.05\nfloor = 0.02\nnoise_z = 3.0",
            "[transient]\nskip = 0.05\nbins = 1",
        );
        let e = err(&manifold);
        assert!(e.contains("`transient.bins`"), "{e}");
        let ok = manifold.replace("bins = 1", "bins = 30");
        let p = FamilyProtocol::from_toml(&ok, "t").unwrap();
        assert_eq!(p.kind, ProtocolKind::Manifold);
        assert_eq!(p.transient.bins, 30);
        let e = err(&ok.replace("[2.5, 12.5]", "[2.5, 5.0]"));
        assert!(e.contains("`gamma_0[1]`") && e.contains("equals"), "{e}");
    }
}
