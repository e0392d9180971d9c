//! `kovacsd md`: the MD engine on its own — steady states, throughput and the binary collision.
//!
//! With `--json` each command prints one line of JSON (the last line of its output), so that
//! scripts can read it without parsing the text form.

use anyhow::{Context, Result, bail};
use clap::{Args, Subcommand};
use kovacs_sim::Scene;
use kovacs_sim::md::collide::{CollisionKind, binary_collision};
use kovacs_sim::md::steady::{Estimate, MIN_SPAN_TAU, measure_ensemble, measure_steady_observed};
use kovacs_sim::md::system::MAX_THREADS;
use kovacs_sim::md::{MdParams, MdSystem, Storage};
use kovacs_sim::scene::ModelKind;
use serde::Serialize;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

/// The embedded MD scene: the paper's values, N = 1000.
const MD_SCENE: &str = include_str!("../../../sim-backend/scenes/md.toml");

#[derive(Args)]
pub struct MdArgs {
    #[command(subcommand)]
    pub command: MdCommand,
}

#[derive(Subcommand)]
pub enum MdCommand {
    /// Steady-state T, Tz and K at one Gamma, with standard errors.
    Steady(SteadyArgs),
    /// Atom-steps per second at one Gamma, after an untimed warm-up.
    Bench(BenchArgs),
    /// The binary collision's e_n and t_c against the contact law's analytic values.
    Collide(CollideArgs),
}

/// [`Storage`] on the command line.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum StorageArg {
    F64,
    F32Positions,
    F32State,
}

impl From<StorageArg> for Storage {
    fn from(s: StorageArg) -> Storage {
        match s {
            StorageArg::F64 => Storage::F64,
            StorageArg::F32Positions => Storage::F32Positions,
            StorageArg::F32State => Storage::F32State,
        }
    }
}

#[derive(Args)]
pub struct SteadyArgs {
    /// MD scene file; the embedded paper scene (N = 1000) by default.
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// Reduced drive acceleration Gamma = A omega^2 / g.
    #[arg(long)]
    pub gamma: f64,
    /// Drive cycles to run, the transient included.
    #[arg(long, default_value_t = 1000)]
    pub cycles: usize,
    /// Drive frequency, Hz; the scene's by default.
    #[arg(long)]
    pub frequency: Option<f64>,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Precision of the state between steps: `f64`, or rounded to f32 after every step
    /// (`f32-positions`, `f32-state`) to measure what a single-precision engine would give
    /// (one seed only; on one thread).
    #[arg(long, value_enum, default_value_t = StorageArg::F64)]
    pub storage: StorageArg,
    /// Independently prepared states, seeds `seed` to `seed + seeds - 1` (1 to 1000): their
    /// ensemble value carries the scatter between preparations, which one run cannot show.
    #[arg(long, default_value_t = 1)]
    pub seeds: u64,
    /// Worker threads (1 to 64): of the step for one seed, seeds at a time for several (the
    /// result does not depend on it).
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    #[arg(long)]
    pub json: bool,
}

#[derive(Args)]
pub struct BenchArgs {
    /// Spheres, at the paper's density and parameters.
    #[arg(long, default_value_t = 1000)]
    pub n: usize,
    #[arg(long, default_value_t = 12.5)]
    pub gamma: f64,
    /// Timed steps.
    #[arg(long, default_value_t = 20_000)]
    pub steps: u64,
    /// Threads of the layer's step (1 to 64; the trajectory does not depend on it).
    #[arg(long, default_value_t = 1)]
    pub threads: usize,
    /// Untimed drive cycles before the timed steps.
    #[arg(long, default_value_t = 100)]
    pub warmup_cycles: u64,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Verlet skin in diameters (0 to 1); the paper scene's 0.15 by default.
    #[arg(long)]
    pub skin: Option<f64>,
    /// The per-sphere pass at the build's baseline vectors (AVX2) even on an AVX-512 CPU.
    #[arg(long)]
    pub baseline_vectors: bool,
    /// Precision of the state between steps (see `md steady --storage`).
    #[arg(long, value_enum, default_value_t = StorageArg::F64)]
    pub storage: StorageArg,
    #[arg(long)]
    pub json: bool,
}

#[derive(Args)]
pub struct CollideArgs {
    /// A sphere on the resting plate instead of two spheres head on.
    #[arg(long)]
    pub wall: bool,
    /// MD scene file for the contact parameters; the embedded paper scene by default.
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// dt = t_c / divisor; the scene's by default.
    #[arg(long)]
    pub dt_divisor: Option<f64>,
    /// Contact phases within a step averaged over.
    #[arg(long, default_value_t = 128)]
    pub phases: usize,
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: MdArgs) -> Result<ExitCode> {
    match args.command {
        MdCommand::Steady(a) => steady(a),
        MdCommand::Bench(a) => bench(a),
        MdCommand::Collide(a) => collide(a),
    }
}

fn md_params(scene: Option<&PathBuf>) -> Result<MdParams> {
    let scene = match scene {
        Some(path) => Scene::load(path)?,
        None => Scene::from_toml(MD_SCENE, "md (embedded)")?,
    };
    if scene.model != ModelKind::Md {
        bail!("scene `{}` is not an MD scene (model = \"md\")", scene.name);
    }
    Ok(scene.md)
}

/// Refuses a thread count outside 1 to [`MAX_THREADS`] before anything runs.
fn check_threads(threads: usize) -> Result<()> {
    if !(1..=MAX_THREADS).contains(&threads) {
        bail!("--threads must be in [1, {MAX_THREADS}], got {threads}");
    }
    Ok(())
}

fn steady(a: SteadyArgs) -> Result<ExitCode> {
    if !(1..=1000).contains(&a.seeds) {
        bail!("--seeds must be in [1, 1000], got {}", a.seeds);
    }
    check_threads(a.threads)?;
    if a.seeds > 1 {
        if a.storage != StorageArg::F64 {
            bail!("--storage other than f64 takes one seed (--seeds 1)");
        }
        return steady_ensemble(a);
    }
    let p = md_params(a.scene.as_ref())?;
    let frequency = a.frequency.unwrap_or(p.frequency);
    let mut sys = MdSystem::new(&p, a.seed)?;
    sys.set_threads(a.threads)?;
    sys.set_storage(a.storage.into());
    let mut counter = crate::progress_cli::Counter::new("md steady: cycles", a.cycles as u64);
    let r = measure_steady_observed(&mut sys, a.gamma, frequency, a.cycles, &mut |c| {
        counter.set(c as u64)
    })
    .context("steady-state measurement failed")?;
    drop(counter);
    if a.json {
        crate::outln!("{}", serde_json::to_string(&r)?)?;
        return Ok(ExitCode::SUCCESS);
    }
    let pm = |e: Estimate| {
        format!(
            "{:.6e} ± {:.2e} (tau {:.0} cycles, {:.0} tau kept)",
            e.value, e.stderr, e.tau, e.span_tau
        )
    };
    crate::outln!(
        "MD steady state: Gamma = {}, f = {} Hz, N = {}, {} cycles ({} discarded as transient)",
        r.gamma,
        r.frequency,
        r.n,
        r.cycles,
        r.discarded_cycles
    )?;
    crate::outln!(
        "T  = {} J   = {} m (A omega)^2",
        pm(r.si.t),
        pm(r.reduced.t)
    )?;
    crate::outln!(
        "Tz = {} J   = {} m (A omega)^2",
        pm(r.si.tz),
        pm(r.reduced.tz)
    )?;
    crate::outln!("K  = {}", pm(r.si.k))?;
    let short = [("T", r.si.t), ("Tz", r.si.tz), ("K", r.si.k)]
        .into_iter()
        .filter(|(_, e)| e.span_tau < MIN_SPAN_TAU)
        .map(|(name, _)| name)
        .collect::<Vec<_>>();
    if !short.is_empty() {
        crate::outln!(
            "warning: {} kept under {MIN_SPAN_TAU} correlation times: the error is itself \
             uncertain (tau is estimated to a few tens of % at best); run more cycles",
            short.join(", ")
        )?;
    }
    Ok(ExitCode::SUCCESS)
}

fn steady_ensemble(a: SteadyArgs) -> Result<ExitCode> {
    let p = md_params(a.scene.as_ref())?;
    let frequency = a.frequency.unwrap_or(p.frequency);
    let seeds: Vec<u64> = (0..a.seeds).map(|k| a.seed + k).collect();
    let counter = std::sync::Mutex::new(crate::progress_cli::Counter::new(
        "md steady: cycles over all seeds",
        a.cycles as u64 * a.seeds,
    ));
    let r = measure_ensemble(&p, &seeds, a.gamma, frequency, a.cycles, a.threads, &|c| {
        if let Ok(mut c0) = counter.lock() {
            c0.set(c as u64);
        }
    })
    .context("steady-state measurement failed")?;
    drop(counter);
    if a.json {
        crate::outln!("{}", serde_json::to_string(&r)?)?;
        return Ok(ExitCode::SUCCESS);
    }
    let pm = |e: Estimate| format!("{:.5e} ± {:.1e} (tau {:>4.0})", e.value, e.stderr, e.tau);
    crate::outln!(
        "MD steady states: Gamma = {}, f = {} Hz, N = {}, {} cycles per seed, {} seeds",
        r.gamma,
        r.frequency,
        r.n,
        r.cycles,
        r.seeds.len()
    )?;
    crate::outln!(
        "seed  discarded  T / m(A omega)^2                 Tz / m(A omega)^2                K"
    )?;
    for (seed, m) in r.seeds.iter().zip(&r.members) {
        crate::outln!(
            "{seed:>4}  {:>9}  {}  {}  {}",
            m.discarded_cycles,
            pm(m.reduced.t),
            pm(m.reduced.tz),
            pm(m.si.k)
        )?;
    }
    crate::outln!(
        "ensemble         {}  {}  {}",
        pm(r.reduced.t),
        pm(r.reduced.tz),
        pm(r.si.k)
    )?;
    crate::outln!(
        "T  = {:.6e} ± {:.2e} J,  Tz = {:.6e} ± {:.2e} J  (ensemble errors: the larger of the \
         members' errors combined and their scatter / sqrt({}))",
        r.si.t.value,
        r.si.t.stderr,
        r.si.tz.value,
        r.si.tz.stderr,
        r.seeds.len()
    )?;
    let chi = |c: Option<f64>| c.map_or("-".to_string(), |c| format!("{c:.2}"));
    crate::outln!(
        "chi^2/dof of the seeds about their weighted mean: T {}, Tz {}, K {}",
        chi(r.chi2_per_dof.t),
        chi(r.chi2_per_dof.tz),
        chi(r.chi2_per_dof.k)
    )?;
    let beyond: Vec<&str> = [
        ("T", r.chi2_per_dof.t),
        ("Tz", r.chi2_per_dof.tz),
        ("K", r.chi2_per_dof.k),
    ]
    .into_iter()
    .filter(|(_, c)| c.is_some_and(|c| c > 2.0))
    .map(|(n, _)| n)
    .collect();
    if !beyond.is_empty() {
        crate::outln!(
            "warning: the seeds' {} scatter beyond their single-run errors: the layer wanders \
             more slowly than one run resolves, and only the ensemble error holds it",
            beyond.join(", ")
        )?;
    }
    Ok(ExitCode::SUCCESS)
}

#[derive(Serialize)]
struct BenchReport {
    n: usize,
    gamma: f64,
    steps: u64,
    threads: usize,
    skin: f64,
    /// The per-sphere pass ran at AVX-512.
    avx512: bool,
    seconds: f64,
    atom_steps_per_second: f64,
    /// Timed steps per neighbour-list rebuild.
    steps_per_rebuild: f64,
}

fn bench(a: BenchArgs) -> Result<ExitCode> {
    check_threads(a.threads)?;
    let defaults = MdParams::default();
    let p = MdParams {
        n: a.n,
        skin_over_sigma: a.skin.unwrap_or(defaults.skin_over_sigma),
        ..defaults
    };
    let mut sys = MdSystem::new(&p, a.seed)?;
    sys.set_threads(a.threads)?;
    let avx512 = sys.set_wide_vectors(!a.baseline_vectors);
    sys.set_storage(a.storage.into());
    sys.set_drive(a.gamma, p.frequency)?;
    let per_cycle = (1.0 / (p.frequency * sys.dt())).round() as u64;
    sys.run_steps(a.warmup_cycles * per_cycle)?;
    // Timed in a hundred chunks, which the fused half kicks make the same steps as one run.
    let mut counter = crate::progress_cli::Counter::new("md bench: steps", a.steps);
    let chunk = a.steps.div_ceil(100).max(1);
    let builds0 = sys.neighbour_stats().1;
    let t0 = Instant::now();
    let mut done = 0;
    while done < a.steps {
        let n = chunk.min(a.steps - done);
        sys.run_steps(n)?;
        done += n;
        counter.set(done);
    }
    let seconds = t0.elapsed().as_secs_f64();
    let builds = sys.neighbour_stats().1 - builds0;
    drop(counter);
    let r = BenchReport {
        n: a.n,
        gamma: a.gamma,
        steps: a.steps,
        threads: sys.threads(),
        skin: p.skin_over_sigma,
        avx512,
        seconds,
        atom_steps_per_second: a.n as f64 * a.steps as f64 / seconds,
        steps_per_rebuild: a.steps as f64 / builds.max(1) as f64,
    };
    if a.json {
        crate::outln!("{}", serde_json::to_string(&r)?)?;
    } else {
        crate::outln!(
            "N = {}, Gamma = {}, skin {}, {} steps on {} thread(s): {:.3} s, {:.4e} atom-steps/s, \
             {:.0} steps per rebuild",
            r.n,
            r.gamma,
            r.skin,
            r.steps,
            r.threads,
            r.seconds,
            r.atom_steps_per_second,
            r.steps_per_rebuild
        )?;
    }
    Ok(ExitCode::SUCCESS)
}

fn collide(a: CollideArgs) -> Result<ExitCode> {
    let mut p = md_params(a.scene.as_ref())?;
    if let Some(d) = a.dt_divisor {
        p.dt_divisor = d;
    }
    let kind = if a.wall {
        CollisionKind::Wall
    } else {
        CollisionKind::Pair
    };
    let r = binary_collision(&p, kind, a.phases)?;
    if a.json {
        crate::outln!("{}", serde_json::to_string(&r)?)?;
    } else {
        crate::outln!(
            "{} collision, dt = {:.6e} s (t_c/{}), {} contact phases:",
            if a.wall {
                "sphere-plate"
            } else {
                "sphere-sphere"
            },
            r.dt,
            p.dt_divisor,
            a.phases
        )?;
        crate::outln!(
            "e_n measured {:.9}  analytic {:.9}  (rel. error {:.2e})",
            r.e_n.measured,
            r.e_n.analytic,
            r.e_n.relative_error()
        )?;
        crate::outln!(
            "t_c measured {:.9e} s  analytic {:.9e} s  (rel. error {:.2e})",
            r.t_c.measured,
            r.t_c.analytic,
            r.t_c.relative_error()
        )?;
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(subcommand)]
        md: MdCommand,
    }

    #[test]
    fn arguments_parse() {
        let c = Cli::try_parse_from(["md", "steady", "--gamma", "12.5", "--cycles", "64"]).unwrap();
        assert!(matches!(
            c.md,
            MdCommand::Steady(SteadyArgs { cycles: 64, .. })
        ));
        let c = Cli::try_parse_from([
            "md",
            "bench",
            "--n",
            "100",
            "--gamma",
            "3",
            "--steps",
            "10",
            "--threads",
            "2",
            "--json",
        ])
        .unwrap();
        assert!(matches!(
            c.md,
            MdCommand::Bench(BenchArgs {
                n: 100,
                threads: 2,
                json: true,
                ..
            })
        ));
        let c = Cli::try_parse_from(["md", "collide", "--wall", "--json"]).unwrap();
        assert!(matches!(
            c.md,
            MdCommand::Collide(CollideArgs { wall: true, .. })
        ));
        assert!(
            Cli::try_parse_from(["md", "steady"]).is_err(),
            "--gamma is required"
        );
    }

    /// The JSON shapes that scripts read.
    #[test]
    fn json_shapes() {
        let p = md_params(Some(&PathBuf::from(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../sim-backend/scenes/md-small.toml"
        ))))
        .unwrap();
        let mut sys = MdSystem::new(&p, 1).unwrap();
        let r = kovacs_sim::md::steady::measure_steady(&mut sys, 12.5, p.frequency, 64).unwrap();
        let v = serde_json::to_value(r).unwrap();
        for key in ["gamma", "frequency", "n", "cycles", "discarded_cycles"] {
            assert!(v.get(key).is_some(), "{key}");
        }
        for m in ["T", "Tz", "K"] {
            assert!(
                v["si"][m]["value"].is_f64() && v["si"][m]["stderr"].is_f64(),
                "{m}"
            );
        }
        for m in ["T", "Tz"] {
            assert!(v["reduced"][m]["value"].is_f64(), "{m}");
        }
        let c = binary_collision(&p, CollisionKind::Wall, 4).unwrap();
        let v = serde_json::to_value(c).unwrap();
        assert_eq!(v["kind"], "wall");
        assert!(v["dt"].is_f64() && v["e_n"]["analytic"].is_f64() && v["t_c"]["measured"].is_f64());
        assert!(
            md_params(Some(&PathBuf::from(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../../sim-backend/scenes/kinetic.toml"
            ))))
            .is_err()
        );
    }
}
