//! The one place that spawns realizations.
//!
//! Every protocol kind hands its realizations to [`run_jobs`] as a list of [`Job`]s. Each job
//! gets a rig from the pool (in parallel up to the pool's capacity: fresh simulated rigs, or
//! the lab's one rig in turn), runs raced against the run's cancellation, and always ends with
//! its shaker stopped and the stop recorded in one shape ([`ShakerStop`]). The first failure
//! cancels the others.
//!
//! Outputs come back in the order of the list, never in the order jobs finished, and every
//! job's seed is a function of (protocol seed, stream, group, index) alone: whatever the pool's
//! capacity, every realization sees the same randomness and every average adds the same
//! numbers in the same order, so results are the same bits for any `--jobs`.

use crate::context::Ctx;
use crate::error::RunError;
use crate::measure;
use crate::recorder::{ShakerStop, Topic};
use crate::series::{Series, SteadyValue};
use kovacs_drivers::{Clock, Gamma, Rig, RigKind, RigPool, Shaker, SteadyStart};
use std::future::Future;
use std::sync::Arc;
use tokio::sync::Semaphore;

/// What one realization does on the rig it was lent.
pub trait Work<K: RigKind>: Send + Sync + 'static {
    type Output: Send + 'static;

    /// Runs on `rig`, which the scheduler stops afterwards whatever this returns. `prepared`:
    /// the rig's layer is already steady at the level of [`Work::starts_steady_at`].
    fn run<'a>(
        &'a self,
        rig: &'a mut Rig<K>,
        ctx: &'a Ctx,
        step: &'static str,
        index: u32,
        prepared: bool,
    ) -> impl Future<Output = Result<Self::Output, RunError>> + Send + 'a;

    /// The level whose steady state this work prepares first, if it starts with one: the
    /// pool is asked for a rig for it ([`RigPool::acquire_prepared`]).
    fn starts_steady_at(&self) -> Option<Gamma> {
        None
    }
}

/// The measurements protocols are made of.
#[derive(Debug, Clone, PartialEq)]
pub enum Realization {
    /// A steady state at `gamma`: detected, then averaged (steps 1 and 2; a family's Gamma_s).
    Steady { gamma: Gamma },
    /// From a freshly prepared steady state at `from`, `pre` seconds recorded, then each
    /// `(delay, gamma)` switch `delay` seconds after the previous one, and `post` seconds after
    /// the last (step 3 and every family curve: one switch; step 5: two).
    Record {
        from: Gamma,
        switches: Vec<(f64, Gamma)>,
        pre: f64,
        post: f64,
    },
}

/// What a [`Realization`] measured.
#[derive(Debug, Clone, PartialEq)]
pub enum Measured {
    Steady(SteadyValue),
    Series(Series),
}

impl Measured {
    pub fn steady(self) -> Result<SteadyValue, RunError> {
        match self {
            Measured::Steady(s) => Ok(s),
            Measured::Series(_) => Err(RunError::Internal("a steady job gave a series")),
        }
    }

    /// The series a recording job gave, by reference.
    pub fn series_ref(&self) -> Option<&Series> {
        match self {
            Measured::Series(s) => Some(s),
            Measured::Steady(_) => None,
        }
    }

    pub fn series(self) -> Result<Series, RunError> {
        match self {
            Measured::Series(s) => Ok(s),
            Measured::Steady(_) => Err(RunError::Internal("a recording job gave a steady value")),
        }
    }
}

impl<K: RigKind> Work<K> for Realization {
    type Output = Measured;

    /// Recordings start from a freshly prepared steady state; steady jobs do not ask for a
    /// prepared layer: their ensembles measure the scatter between independent preparations,
    /// which layers branched from one trajectory would share (docs/PROTOCOLS.md).
    fn starts_steady_at(&self) -> Option<Gamma> {
        match self {
            Realization::Record { from, .. } => Some(*from),
            Realization::Steady { .. } => None,
        }
    }

    async fn run(
        &self,
        rig: &mut Rig<K>,
        ctx: &Ctx,
        step: &'static str,
        index: u32,
        prepared: bool,
    ) -> Result<Measured, RunError> {
        Ok(match self {
            Realization::Steady { gamma } => {
                Measured::Steady(measure::measure_steady(rig, ctx, step, index, *gamma).await?)
            }
            Realization::Record {
                from,
                switches,
                pre,
                post,
            } => Measured::Series(
                measure::record_switches(
                    rig, ctx, step, index, *from, prepared, switches, *pre, *post,
                )
                .await?,
            ),
        })
    }
}

/// One realization to run: its work, the step it belongs to, and what fixes its seed.
#[derive(Debug, Clone)]
pub struct Job<W> {
    pub step: &'static str,
    /// Keeps the seeds of different steps (and protocol kinds) apart.
    pub stream: u64,
    /// Keeps the seeds of different curves of one step apart (the Gamma_w of step 5).
    pub group: u64,
    /// The realization's number in its step of the whole run, also on a slice of it.
    pub index: u32,
    pub work: W,
}

/// A deterministic, well-mixed seed for every (stream, group, realization), so a rerun with
/// the same protocol seed reproduces every realization, whatever the order jobs ran in.
pub fn seed_of(base: u64, stream: u64, group: u64, realization: u64) -> u64 {
    let mut z = base
        ^ stream.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ group.rotate_left(21)
        ^ realization.rotate_left(42);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Runs `jobs` as realizations on rigs from `pool`, in parallel up to its capacity, and
/// returns their outputs in the order of `jobs`. The first failure cancels the others and is
/// returned (a real failure wins over the cancellations it caused).
pub async fn run_jobs<K, P, W>(
    pool: &Arc<P>,
    ctx: &Ctx,
    jobs: Vec<Job<W>>,
) -> Result<Vec<W::Output>, RunError>
where
    K: RigKind,
    P: RigPool<K> + 'static,
    W: Work<K>,
{
    run_jobs_observed(pool, ctx, jobs, |_, _| {}).await
}

/// [`run_jobs`], calling `done(i, output)` as each job `i` (its place in `jobs`) succeeds, in
/// the order they finish: what a live view of the step builds its running averages from.
/// The outputs returned are the same, in job order.
pub async fn run_jobs_observed<K, P, W>(
    pool: &Arc<P>,
    ctx: &Ctx,
    jobs: Vec<Job<W>>,
    mut done_with: impl FnMut(usize, &W::Output),
) -> Result<Vec<W::Output>, RunError>
where
    K: RigKind,
    P: RigPool<K> + 'static,
    W: Work<K>,
{
    let permits = Arc::new(Semaphore::new(pool.capacity().max(1)));
    let cancel = ctx.cancel.child_token();
    let total = jobs.len();
    let mut set = tokio::task::JoinSet::new();
    for (i, job) in jobs.into_iter().enumerate() {
        let (pool, permits) = (pool.clone(), permits.clone());
        let mut job_ctx = ctx.clone();
        job_ctx.cancel = cancel.clone();
        set.spawn(async move {
            let _permit = permits.acquire_owned().await;
            if let Some(p) = &job_ctx.progress {
                p.realization_started(job.index);
            }
            let r = realization::<K, P, W>(&pool, &job_ctx, &job).await;
            if let Some(p) = &job_ctx.progress {
                p.realization_done(job.step, job.index);
            }
            (i, job.step, r)
        });
    }
    let mut outputs: Vec<Option<W::Output>> = (0..total).map(|_| None).collect();
    let mut first_error = None;
    let mut done = 0usize;
    while let Some(joined) = set.join_next().await {
        match joined {
            Ok((i, step, Ok(out))) => {
                done_with(i, &out);
                outputs[i] = Some(out);
                done += 1;
                if total >= 10 && done.is_multiple_of(total / 10) {
                    tracing::info!("{step}: {done}/{total} realizations");
                }
            }
            Ok((_, _, Err(e))) => {
                cancel.cancel();
                // A real failure wins over the cancellations it caused, and a shaker whose
                // state is unknown over everything: the operator must hear of it.
                let replaces = match (&first_error, &e) {
                    (None, _) | (Some(RunError::Cancelled), _) => true,
                    (Some(RunError::ShakerUnknown { .. }), _) => false,
                    (_, RunError::ShakerUnknown { .. }) => true,
                    _ => false,
                };
                if replaces {
                    first_error = Some(e);
                }
            }
            Err(e) => {
                cancel.cancel();
                if first_error.is_none() || matches!(first_error, Some(RunError::Cancelled)) {
                    first_error = Some(RunError::Task(e.to_string()));
                }
            }
        }
    }
    if let Some(e) = first_error {
        return Err(e);
    }
    outputs
        .into_iter()
        .map(|o| o.ok_or(RunError::Internal("a job gave no output")))
        .collect()
}

/// The job's rig: a prepared one where the job starts from a steady state, for the family of
/// its step and curve, numbered by its index (never by the order jobs ask in).
async fn acquire<K, P, W>(
    pool: &Arc<P>,
    ctx: &Ctx,
    job: &Job<W>,
    seed: u64,
) -> Result<(Rig<K>, bool), kovacs_drivers::DriverError>
where
    K: RigKind,
    P: RigPool<K> + 'static,
    W: Work<K>,
{
    match job.work.starts_steady_at() {
        Some(gamma) => {
            let start = SteadyStart {
                gamma,
                frequency: ctx.acquisition.frequency,
                family: seed_of(ctx.seed, job.stream, job.group, u64::MAX),
                index: u64::from(job.index),
            };
            pool.acquire_prepared(seed, &start).await
        }
        None => Ok((pool.acquire(seed).await?, false)),
    }
}

/// Runs one job on a rig from the pool and always stops the shaker afterwards.
async fn realization<K, P, W>(pool: &Arc<P>, ctx: &Ctx, job: &Job<W>) -> Result<W::Output, RunError>
where
    K: RigKind,
    P: RigPool<K> + 'static,
    W: Work<K>,
{
    let seed = seed_of(ctx.seed, job.stream, job.group, u64::from(job.index));
    // Cancellation first, before and after the rig is ours: once one job has failed, no
    // other may command a level on a rig that is just free again.
    let (mut rig, prepared) = tokio::select! {
        biased;
        _ = ctx.cancel.cancelled() => return Err(RunError::Cancelled),
        r = acquire(pool, ctx, job, seed) => r?,
    };
    if ctx.cancel.is_cancelled() {
        pool.release(rig).await;
        return Err(RunError::Cancelled);
    }
    let result = tokio::select! {
        biased;
        _ = ctx.cancel.cancelled() => Err(RunError::Cancelled),
        r = job.work.run(&mut rig, ctx, job.step, job.index, prepared) => r,
    };
    let stopped = rig.shaker.stop().await;
    let now = rig.clock.now();
    let running = rig.shaker.status().await.ok().map(|s| s.running);
    ctx.recorder
        .json(
            Topic::ShakerStatus,
            now,
            &ShakerStop {
                rig: ctx.rig_name.clone(),
                step: job.step.to_string(),
                event: ShakerStop::STOPPED.to_string(),
                realization: Some(job.index),
                accepted: stopped.is_ok(),
                running,
                error: stopped.as_ref().err().map(|e| e.to_string()),
            },
        )
        .await;
    pool.release(rig).await;
    match (result, stopped) {
        (Ok(out), Ok(())) => Ok(out),
        (Ok(_), Err(stop)) => Err(RunError::ShakerUnknown { stop, cause: None }),
        (Err(cause), Ok(())) => Err(cause),
        (Err(cause), Err(stop)) => Err(RunError::ShakerUnknown {
            stop,
            cause: Some(Box::new(cause)),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{StubKind, StubPool, context, stop_records};

    /// A stand-in for a measurement: a number drawn from the rig's seed, after a number of
    /// yields that depends on it, so jobs finish out of order on a pool of many rigs. Each
    /// holds its rig for a few milliseconds of wall time too, as a measurement does, so that
    /// a loaded machine cannot run a pool of many rigs one job at a time.
    struct Draw {
        fail: Option<u32>,
    }

    impl Work<StubKind> for Draw {
        type Output = (u32, u64);

        async fn run(
            &self,
            rig: &mut Rig<StubKind>,
            _ctx: &Ctx,
            _step: &'static str,
            index: u32,
            _prepared: bool,
        ) -> Result<(u32, u64), RunError> {
            rig.shaker.drive();
            for _ in 0..rig.shaker.seed % 13 {
                tokio::task::yield_now().await;
            }
            tokio::time::sleep(std::time::Duration::from_millis(5 + rig.shaker.seed % 5)).await;
            if self.fail == Some(index) {
                return Err(RunError::Analysis(format!("job {index} failed")));
            }
            Ok((index, rig.shaker.seed.rotate_left(7) ^ 0x5555))
        }
    }

    fn jobs(n: u32, fail: Option<u32>) -> Vec<Job<Draw>> {
        (0..n)
            .map(|i| Job {
                step: "3-relaxation",
                stream: 3,
                group: u64::from(i % 2),
                index: i,
                work: Draw { fail },
            })
            .collect()
    }

    async fn outputs(capacity: usize) -> (Vec<(u32, u64)>, usize) {
        let pool = Arc::new(StubPool::new(capacity));
        let (ctx, path) = context("sched", None);
        let out = run_jobs(&pool, &ctx, jobs(24, None)).await.unwrap();
        ctx.recorder.clone().finish().await.unwrap();
        let stops = stop_records(&path);
        assert_eq!(stops.len(), 24, "one stop record per realization");
        assert!(
            stops
                .iter()
                .all(|s| s["running"] == false && s["accepted"] == true)
        );
        assert!(pool.all_stopped(), "every rig went back stopped");
        assert!(pool.max_held() <= capacity);
        (out, pool.max_held())
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 4)]
    async fn capacity_one_and_eight_give_the_same_outputs_in_job_order() {
        let (one, held_one) = outputs(1).await;
        let (eight, held_eight) = outputs(8).await;
        assert_eq!(held_one, 1);
        assert!(held_eight > 1, "a pool of 8 runs jobs in parallel");
        assert_eq!(one, eight);
        let order: Vec<u32> = one.iter().map(|o| o.0).collect();
        assert_eq!(order, (0..24).collect::<Vec<_>>());
        // Seeds differ between jobs, so the outputs are not all one number.
        let mut values: Vec<u64> = one.iter().map(|o| o.1).collect();
        values.dedup();
        assert_eq!(values.len(), 24);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 4)]
    async fn a_failure_is_returned_and_every_shaker_still_stops() {
        let pool = Arc::new(StubPool::new(4));
        let (ctx, path) = context("fail", None);
        let e = run_jobs(&pool, &ctx, jobs(16, Some(5))).await.unwrap_err();
        assert!(
            matches!(&e, RunError::Analysis(m) if m == "job 5 failed"),
            "{e}"
        );
        ctx.recorder.clone().finish().await.unwrap();
        assert!(pool.all_stopped());
        assert!(stop_records(&path).iter().all(|s| s["running"] == false));
    }

    /// A failure whose stop was not confirmed says so first, whatever else failed.
    #[tokio::test(flavor = "multi_thread", worker_threads = 4)]
    async fn an_unconfirmed_stop_is_the_error_the_run_reports() {
        let pool = Arc::new(StubPool::new(2));
        pool.fail_stops();
        let (ctx, path) = context("unknown", None);
        let e = run_jobs(&pool, &ctx, jobs(4, Some(1))).await.unwrap_err();
        let text = e.to_string();
        assert!(
            matches!(&e, RunError::ShakerUnknown { .. })
                && text.starts_with(
                    "shaker: shaker state unknown: the controller did not confirm stop"
                ),
            "{text}"
        );
        assert_eq!(e.instrument(), Some(kovacs_drivers::Instrument::Shaker));
        ctx.recorder.clone().finish().await.unwrap();
        let stops = stop_records(&path);
        assert!(!stops.is_empty() && stops.iter().all(|s| s["accepted"] == false));
        assert!(stops.iter().all(|s| {
            s["error"]
                .as_str()
                .unwrap()
                .contains("shaker state unknown")
        }));
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 4)]
    async fn cancelling_the_run_ends_it_as_cancelled() {
        let pool = Arc::new(StubPool::new(2));
        let (ctx, _path) = context("cancel", None);
        ctx.cancel.cancel();
        let e = run_jobs(&pool, &ctx, jobs(6, None)).await.unwrap_err();
        assert!(matches!(e, RunError::Cancelled), "{e}");
        assert!(pool.all_stopped());
    }

    #[test]
    fn seeds_depend_on_every_coordinate() {
        let s = seed_of(1, 3, 0, 0);
        assert_ne!(s, seed_of(2, 3, 0, 0));
        assert_ne!(s, seed_of(1, 5, 0, 0));
        assert_ne!(s, seed_of(1, 3, 1, 0));
        assert_ne!(s, seed_of(1, 3, 0, 1));
        assert_eq!(s, seed_of(1, 3, 0, 0));
    }
}
