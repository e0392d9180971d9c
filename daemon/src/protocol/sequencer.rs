//! The five steps of Appendix C.
//!
//! 1. Steady states at Gamma_0 and Gamma_s.
//! 2. Steady states at every Gamma_w, giving T_s*(Gamma_w).
//! 3. N_r relaxations Gamma_0 -> Gamma_s, each from a freshly prepared steady state, averaged
//!    on a common time axis zeroed at each realization's located quench.
//! 4. The waiting times t_w where the averaged relaxation crosses T_s*(Gamma_w).
//! 5. For every Gamma_w, N_r Kovacs runs (Gamma_0 -> Gamma_s, then Gamma_w after t_w),
//!    averaged with time zeroed at the located switch to Gamma_w; the hump H_min, t_min and
//!    the kurtosis time t_m.
//!
//! Realizations are jobs on rigs from a [`RigPool`]: in parallel up to its capacity (fresh
//! simulated rigs), one after the other on the lab's one rig. Every job ends with its shaker
//! stopped, whatever happened; the recorder is flushed at every step boundary.
//!
//! A run with a [`Progress`] in its [`Ctx`] publishes where it is (step, realization, levels,
//! frames, curves, rows) without ever waiting on whoever watches, and waits at the boundary
//! after steps 1 to 4 while a pause is asked for; cancellation ends that wait like any other.

use super::config::Protocol;
use super::measure::{self, Series, SteadyValue};
use super::progress::Progress;
use crate::analysis::{AveragedCurve, Ensemble, crossing_time, hump, kurtosis_time};
use crate::recorder::{Recorder, Topic};
use crate::results::{Curves, KovacsCurves, KovacsEntry, Results, SteadyEntry, WaitingTime};
use kovacs_drivers::edges::EdgeError;
use kovacs_drivers::{Clock, DriverError, Gamma, Rig, RigKind, RigPool, RigTime, Shaker};
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::Arc;
use tokio::sync::Semaphore;
use tokio_util::sync::CancellationToken;

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Driver(#[from] DriverError),
    #[error("cannot locate {what} in the scope trace: {source}")]
    Locate { what: String, source: EdgeError },
    #[error(
        "no steady state at Gamma = {gamma} after {waited:.2} s (last relative drift between windows {relative_drift:.2e})"
    )]
    NotSteady {
        gamma: f64,
        waited: f64,
        relative_drift: f64,
    },
    #[error("level check failed at Gamma = {commanded}: {message}")]
    Level {
        commanded: f64,
        measured: f64,
        message: String,
    },
    #[error(
        "T_s*(Gamma_w = {gamma_w}) = {t_star:.4e} J is not crossed by the averaged relaxation \
         (T from {t_first:.4e} to {t_last:.4e} J): Gamma_w must give a steady temperature \
         between T_s and T_0, and relaxation.record must be long enough"
    )]
    NoCrossing {
        gamma_w: f64,
        t_star: f64,
        t_first: f64,
        t_last: f64,
    },
    #[error("the run was cancelled")]
    Cancelled,
    #[error("a realization task failed: {0}")]
    Task(String),
    #[error("internal error: {0}")]
    Internal(&'static str),
}

/// What every job of a run shares.
#[derive(Clone)]
pub struct Ctx {
    pub protocol: Arc<Protocol>,
    pub recorder: Recorder,
    pub cancel: CancellationToken,
    /// Scene or rig name, for the results.
    pub rig_name: String,
    /// Where watchers follow the run and pause it; `None` runs unobserved.
    pub progress: Option<Progress>,
}

impl Ctx {
    /// A context with no watcher.
    pub fn new(
        protocol: Arc<Protocol>,
        recorder: Recorder,
        cancel: CancellationToken,
        rig_name: String,
    ) -> Ctx {
        Ctx {
            protocol,
            recorder,
            cancel,
            rig_name,
            progress: None,
        }
    }

    fn step_started(&self, step: &str, index: u32, realizations: usize) {
        if let Some(p) = &self.progress {
            p.step_started(step, index, realizations as u32);
        }
    }

    /// A step boundary where a pause asked for takes effect.
    async fn pause_point(&self, after: &str) -> Result<(), RunError> {
        match &self.progress {
            Some(p) => p.gate(after, &self.cancel).await,
            None => Ok(()),
        }
    }
}

/// One realization's work.
#[derive(Debug, Clone, Copy)]
enum Job {
    Steady { role: &'static str, gamma: Gamma },
    Relaxation,
    Kovacs { gamma_w: Gamma, t_w: f64 },
}

#[derive(Debug)]
enum Output {
    Steady(SteadyValue),
    Series(Series),
}

impl Job {
    fn step(&self) -> &'static str {
        match self {
            Job::Steady {
                role: "gamma_w", ..
            } => "2-steady-gamma_w",
            Job::Steady { .. } => "1-steady",
            Job::Relaxation => "3-relaxation",
            Job::Kovacs { .. } => "5-kovacs",
        }
    }

    async fn run<K: RigKind>(
        self,
        rig: &mut Rig<K>,
        ctx: &Ctx,
        realization: u32,
    ) -> Result<Output, RunError> {
        let p = &ctx.protocol;
        let step = self.step();
        match self {
            Job::Steady { gamma, .. } => Ok(Output::Steady(
                measure::measure_steady(rig, ctx, step, realization, gamma).await?,
            )),
            Job::Relaxation => Ok(Output::Series(
                measure::record_switches(
                    rig,
                    ctx,
                    step,
                    realization,
                    &[(0.0, p.gamma_s)],
                    p.relaxation.pre,
                    p.relaxation.record,
                )
                .await?,
            )),
            Job::Kovacs { gamma_w, t_w } => Ok(Output::Series(
                measure::record_switches(
                    rig,
                    ctx,
                    step,
                    realization,
                    &[(0.0, p.gamma_s), (t_w, gamma_w)],
                    p.relaxation.pre,
                    p.kovacs.record,
                )
                .await?,
            )),
        }
    }
}

#[derive(Serialize)]
struct StepEvent<'a> {
    step: &'a str,
    event: &'a str,
    detail: String,
}

#[derive(Serialize)]
struct StopRecord {
    realization: u32,
    step: &'static str,
    running: bool,
}

/// A deterministic, well-mixed seed for every (step, group, realization), so a rerun with the
/// same protocol seed reproduces every realization, whatever the order jobs ran in.
fn seed_of(base: u64, step: u64, group: u64, realization: u64) -> u64 {
    let mut z = base
        ^ step.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ group.rotate_left(21)
        ^ realization.rotate_left(42);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Runs one job on a rig from the pool and always stops the shaker afterwards.
async fn realization<K, P>(
    pool: Arc<P>,
    ctx: Ctx,
    job: Job,
    seed: u64,
    index: u32,
) -> Result<Output, RunError>
where
    K: RigKind,
    P: RigPool<K> + 'static,
{
    let mut rig = tokio::select! {
        r = pool.acquire(seed) => r?,
        _ = ctx.cancel.cancelled() => return Err(RunError::Cancelled),
    };
    let result = tokio::select! {
        r = job.run(&mut rig, &ctx, index) => r,
        _ = ctx.cancel.cancelled() => Err(RunError::Cancelled),
    };
    let stopped = rig.shaker.stop().await;
    let now = rig.clock.now();
    let running = match rig.shaker.status().await {
        Ok(s) => s.running,
        Err(_) => true,
    };
    ctx.recorder
        .json(
            Topic::ShakerStatus,
            now,
            &StopRecord {
                realization: index,
                step: job.step(),
                running,
            },
        )
        .await;
    pool.release(rig).await;
    let out = result?;
    stopped?;
    Ok(out)
}

/// Runs `jobs` (with their group numbers) as realizations, in parallel up to the pool's
/// capacity. The first failure cancels the others and is returned.
async fn run_jobs<K, P>(
    pool: &Arc<P>,
    ctx: &Ctx,
    step_no: u64,
    jobs: Vec<(u64, Job)>,
) -> Result<Vec<Output>, RunError>
where
    K: RigKind,
    P: RigPool<K> + 'static,
{
    let permits = Arc::new(Semaphore::new(pool.capacity()));
    let cancel = ctx.cancel.child_token();
    let total = jobs.len();
    let mut set = tokio::task::JoinSet::new();
    for (i, (group, job)) in jobs.into_iter().enumerate() {
        let (pool, permits) = (pool.clone(), permits.clone());
        let mut job_ctx = ctx.clone();
        job_ctx.cancel = cancel.clone();
        let seed = seed_of(ctx.protocol.seed, step_no, group, i as u64);
        set.spawn(async move {
            let _permit = permits.acquire_owned().await;
            let progress = job_ctx.progress.clone();
            if let Some(p) = &progress {
                p.realization_started(i as u32);
            }
            let r = realization::<K, P>(pool, job_ctx, job, seed, i as u32).await;
            if let Some(p) = &progress {
                p.realization_done(job.step(), i as u32);
            }
            (i, r)
        });
    }
    let mut outputs: Vec<Option<Output>> = (0..total).map(|_| None).collect();
    let mut first_error = None;
    let mut done = 0usize;
    while let Some(joined) = set.join_next().await {
        match joined {
            Ok((i, Ok(out))) => {
                outputs[i] = Some(out);
                done += 1;
                if total >= 10 && done.is_multiple_of(total / 10) {
                    tracing::info!("step {step_no}: {done}/{total} realizations");
                }
            }
            Ok((_, Err(e))) => {
                cancel.cancel();
                if first_error.is_none() || matches!(first_error, Some(RunError::Cancelled)) {
                    first_error = Some(e);
                }
            }
            Err(e) => {
                cancel.cancel();
                first_error.get_or_insert(RunError::Task(e.to_string()));
            }
        }
    }
    if let Some(e) = first_error {
        return Err(e);
    }
    Ok(outputs
        .into_iter()
        .map(|o| o.expect("every job done"))
        .collect())
}

fn steady_of(o: &Output) -> &SteadyValue {
    match o {
        Output::Steady(s) => s,
        Output::Series(_) => unreachable!("steady jobs give steady values"),
    }
}

fn series_of(o: Output) -> Series {
    match o {
        Output::Series(s) => s,
        Output::Steady(_) => unreachable!("recording jobs give series"),
    }
}

/// Averages series on the grid t_k = k / fps from `t_start` to `t_end`.
fn average(
    series: &[Series],
    fps: f64,
    t_start: f64,
    t_end: f64,
) -> BTreeMap<String, AveragedCurve> {
    let dt = 1.0 / fps;
    let k0 = (t_start / dt).ceil();
    let len = ((t_end / dt).floor() - k0 + 1.0).max(0.0) as usize;
    let mut e = Ensemble::new(k0 * dt, dt, len, 3);
    for s in series {
        e.add(&s.t, &[&s.temperature, &s.tz, &s.kurtosis]);
    }
    let mut out = BTreeMap::new();
    for (c, name) in ["T", "Tz", "K"].iter().enumerate() {
        let curve = e.curve(c);
        if !curve.t.is_empty() {
            out.insert(name.to_string(), curve);
        }
    }
    out
}

#[derive(Serialize)]
struct CurveRecord<'a> {
    name: String,
    curve: &'a AveragedCurve,
}

async fn boundary(ctx: &Ctx, at: RigTime, step: &str, detail: String) -> Result<(), RunError> {
    tracing::info!("{step}: {detail}");
    if let Some(p) = &ctx.progress {
        p.step_done(step, &detail);
    }
    ctx.recorder
        .json(
            Topic::ProtocolEvents,
            at,
            &StepEvent {
                step,
                event: "step-done",
                detail,
            },
        )
        .await;
    ctx.recorder
        .flush()
        .await
        .map_err(|e| RunError::Task(format!("recorder: {e}")))
}

/// The whole Kovacs protocol on rigs from `pool`.
pub async fn run_kovacs<K, P>(pool: Arc<P>, ctx: Ctx) -> Result<Results, RunError>
where
    K: RigKind,
    P: RigPool<K> + 'static,
{
    let p = ctx.protocol.clone();
    let n = p.realizations;
    let t0 = RigTime::EPOCH;

    // Step 1.
    tracing::info!(
        "step 1/5: steady states at Gamma_0 = {} and Gamma_s = {}",
        p.gamma_0.value(),
        p.gamma_s.value()
    );
    ctx.step_started("1-steady", 1, 2);
    let outs = run_jobs::<K, P>(
        &pool,
        &ctx,
        1,
        vec![
            (
                0,
                Job::Steady {
                    role: "gamma_0",
                    gamma: p.gamma_0,
                },
            ),
            (
                1,
                Job::Steady {
                    role: "gamma_s",
                    gamma: p.gamma_s,
                },
            ),
        ],
    )
    .await?;
    let (steady_0, steady_s) = (*steady_of(&outs[0]), *steady_of(&outs[1]));
    boundary(
        &ctx,
        t0,
        "1-steady",
        format!(
            "T_0 = {:.4e} J, T_s = {:.4e} J",
            steady_0.temperature, steady_s.temperature
        ),
    )
    .await?;
    ctx.pause_point("1-steady").await?;

    // Step 2.
    tracing::info!(
        "step 2/5: steady states at {} values of Gamma_w",
        p.gamma_w.len()
    );
    let jobs = p
        .gamma_w
        .iter()
        .enumerate()
        .map(|(g, &gamma)| {
            (
                g as u64,
                Job::Steady {
                    role: "gamma_w",
                    gamma,
                },
            )
        })
        .collect();
    ctx.step_started("2-steady-gamma_w", 2, p.gamma_w.len());
    let outs = run_jobs::<K, P>(&pool, &ctx, 2, jobs).await?;
    let steady_w: Vec<SteadyValue> = outs.iter().map(|o| *steady_of(o)).collect();
    boundary(
        &ctx,
        t0,
        "2-steady-gamma_w",
        format!("{} steady states", steady_w.len()),
    )
    .await?;
    ctx.pause_point("2-steady-gamma_w").await?;

    // Step 3.
    tracing::info!("step 3/5: {n} relaxations Gamma_0 -> Gamma_s");
    ctx.step_started("3-relaxation", 3, n as usize);
    let jobs = (0..n).map(|_| (0, Job::Relaxation)).collect();
    let relax: Vec<Series> = run_jobs::<K, P>(&pool, &ctx, 3, jobs)
        .await?
        .into_iter()
        .map(series_of)
        .collect();
    let fps = p.camera_fps.value();
    let relaxation = average(&relax, fps, -p.relaxation.pre, p.relaxation.record);
    for (name, curve) in &relaxation {
        ctx.recorder
            .json(
                Topic::AnalysisCurve,
                t0,
                &CurveRecord {
                    name: format!("relaxation/{name}"),
                    curve,
                },
            )
            .await;
    }
    if let (Some(progress), Some(t)) = (&ctx.progress, relaxation.get("T")) {
        progress.relaxation(t);
    }
    boundary(
        &ctx,
        t0,
        "3-relaxation",
        format!("{n} realizations averaged"),
    )
    .await?;
    ctx.pause_point("3-relaxation").await?;

    // Step 4.
    ctx.step_started("4-waiting-times", 4, 0);
    let t_curve = relaxation
        .get("T")
        .ok_or(RunError::Internal("no relaxation curve"))?;
    let mut waiting = Vec::with_capacity(p.gamma_w.len());
    for s in &steady_w {
        let t_w = crossing_time(t_curve, s.temperature, 0.0).ok_or(RunError::NoCrossing {
            gamma_w: s.gamma,
            t_star: s.temperature,
            t_first: t_curve.mean.first().copied().unwrap_or(f64::NAN),
            t_last: t_curve.mean.last().copied().unwrap_or(f64::NAN),
        })?;
        waiting.push(WaitingTime {
            gamma_w: s.gamma,
            t_w,
            t_s_star: s.temperature,
        });
    }
    for w in &waiting {
        ctx.recorder.json(Topic::AnalysisResults, t0, w).await;
    }
    if let Some(progress) = &ctx.progress {
        progress.waiting_times(&waiting);
    }
    boundary(
        &ctx,
        t0,
        "4-waiting-times",
        format!("{} waiting times", waiting.len()),
    )
    .await?;
    ctx.pause_point("4-waiting-times").await?;

    // Step 5.
    tracing::info!(
        "step 5/5: {} Kovacs runs of {n} realizations",
        waiting.len()
    );
    ctx.step_started("5-kovacs", 5, waiting.len() * n as usize);
    let mut jobs = Vec::new();
    for (g, w) in waiting.iter().enumerate() {
        let gamma_w = p.gamma_w[g];
        for _ in 0..n {
            jobs.push((
                g as u64,
                Job::Kovacs {
                    gamma_w,
                    t_w: w.t_w,
                },
            ));
        }
    }
    let mut series: Vec<Series> = run_jobs::<K, P>(&pool, &ctx, 5, jobs)
        .await?
        .into_iter()
        .map(series_of)
        .collect();
    let mut kovacs = Vec::with_capacity(waiting.len());
    let mut kovacs_curves = Vec::with_capacity(waiting.len());
    for (g, w) in waiting.iter().enumerate().rev() {
        let group: Vec<Series> = series.split_off(g * n as usize);
        let curves = average(&group, fps, -p.relaxation.pre.min(w.t_w), p.kovacs.record);
        let t = curves
            .get("T")
            .ok_or(RunError::Internal("no Kovacs curve"))?;
        let h = hump(t, w.t_s_star).ok_or(RunError::Internal("empty Kovacs curve"))?;
        let steady_k = steady_w[g].kurtosis;
        let t_m = match (curves.get("K"), steady_k) {
            (Some(k), Some(ks)) => kurtosis_time(k, ks, p.kurtosis.band),
            _ => None,
        };
        let at_switch = t.at(0.0).unwrap_or(f64::NAN);
        let located: Vec<f64> = group
            .iter()
            .filter_map(Series::span_between_switches)
            .collect();
        let entry = KovacsEntry {
            gamma_w: w.gamma_w,
            t_w: w.t_w,
            t_w_located: located.iter().sum::<f64>() / located.len().max(1) as f64,
            t_s_star: w.t_s_star,
            t_at_switch: at_switch,
            switch_mismatch: at_switch / w.t_s_star - 1.0,
            switch_tolerance: switch_tolerance(&p),
            h_min: h.h_min,
            h_min_err: h.h_min_err,
            t_min: h.t_min,
            t_m,
            h_end: t.mean.last().map_or(f64::NAN, |&x| x / w.t_s_star - 1.0),
            realizations: group.len() as u32,
        };
        if entry.switch_mismatch.abs() > entry.switch_tolerance {
            // Not an error: the curve is still what the rig did. But its hump is not the
            // Kovacs hump of a switch at T = T_s*, and whoever reads the table must know.
            tracing::warn!(
                "Gamma_w = {}: T(t_w)/T_s* - 1 = {:.2e} is beyond the tolerance {:.1e} \
                 (a slow ramp or latency shifts the switch; check ramps and t_w_located)",
                entry.gamma_w,
                entry.switch_mismatch,
                entry.switch_tolerance
            );
        }
        ctx.recorder.json(Topic::AnalysisResults, t0, &entry).await;
        let mut named = BTreeMap::new();
        for (name, curve) in curves {
            ctx.recorder
                .json(
                    Topic::AnalysisCurve,
                    t0,
                    &CurveRecord {
                        name: format!("kovacs/{}/{name}", w.gamma_w),
                        curve: &curve,
                    },
                )
                .await;
            named.insert(name, curve);
        }
        if let Some(t) = named.remove("T") {
            let h_curve = AveragedCurve {
                mean: t.mean.iter().map(|x| x / w.t_s_star - 1.0).collect(),
                stderr: t.stderr.iter().map(|x| x / w.t_s_star).collect(),
                ..t.clone()
            };
            if let Some(progress) = &ctx.progress {
                progress.kovacs(g, &entry, &h_curve);
            }
            named.insert("T".into(), t);
            named.insert("H".into(), h_curve);
        }
        kovacs.push(entry);
        kovacs_curves.push(KovacsCurves {
            gamma_w: w.gamma_w,
            curves: named,
        });
    }
    kovacs.reverse();
    kovacs_curves.reverse();
    boundary(
        &ctx,
        t0,
        "5-kovacs",
        format!("{} Kovacs curves", kovacs.len()),
    )
    .await?;

    let mut steady = vec![
        SteadyEntry::new("gamma_0", &steady_0),
        SteadyEntry::new("gamma_s", &steady_s),
    ];
    steady.extend(steady_w.iter().map(|s| SteadyEntry::new("gamma_w", s)));
    Ok(Results {
        run_id: String::new(),
        mcap: String::new(),
        units: crate::results::units(),
        protocol: p.name.clone(),
        scene: ctx.rig_name.clone(),
        software_version: env!("CARGO_PKG_VERSION").to_string(),
        realizations: n,
        steady,
        waiting_times: waiting,
        kovacs,
        curves: Curves {
            relaxation,
            kovacs: kovacs_curves,
        },
    })
}

/// How far T(t_w) may sit from T_s*: the steady-state criterion bounds both the steady values
/// and the prepared initial states to a few `rel_tol`.
pub fn switch_tolerance(p: &Protocol) -> f64 {
    3.0 * p.steady.rel_tol
}
