//! How the error of a steady T falls with the averaging time and the number of independent
//! preparations, and what it costs: the table an operator chooses `steady.average` and
//! `steady.ensemble` from (BENCHMARKS.md, "Steady T against averaging time and preparations").
//!
//! For each Gamma, `--seeds` layers are prepared from the scene's initial state (one thread
//! each, `--threads` at a time) and run for `--cycles` cycles; the transient is cut per layer by
//! MSER (as `md steady` does). For each averaging length L, every layer's mean over its first L
//! kept cycles is one preparation's measurement: their scatter is the true error of one
//! preparation, set beside the error each states (`kovacs_rig::stats::estimate`) and chi^2 per
//! degree of freedom of the one about the other. Costs are each layer thread's time per cycle.
//!
//! ```text
//! cargo run --release -p kovacs-sim --example steady_error -- \
//!     --gamma 5,8.5,12.5 --seeds 12 --cycles 19000 --lengths 320,1000,4000,16000 --threads 2
//! ```

use kovacs_sim::Scene;
use kovacs_sim::md::MdSystem;
use kovacs_sim::md::steady::{
    Estimate, chi2_per_dof, estimate, mean, mser, sample_cycles, variance,
};
use std::time::Instant;

struct Args {
    gammas: Vec<f64>,
    seeds: u64,
    cycles: usize,
    lengths: Vec<usize>,
    threads: usize,
}

fn list<T: std::str::FromStr>(s: &str, what: &str) -> Vec<T> {
    s.split(',')
        .map(|v| {
            v.trim()
                .parse()
                .unwrap_or_else(|_| panic!("{what}: `{v}` is not a number"))
        })
        .collect()
}

fn parse() -> Args {
    let mut a = Args {
        gammas: vec![5.0, 12.5],
        seeds: 12,
        cycles: 20_000,
        lengths: vec![320, 1000, 4000, 16_000],
        threads: 2,
    };
    let argv: Vec<String> = std::env::args().skip(1).collect();
    for pair in argv.chunks(2) {
        let v = pair.get(1).map(String::as_str).unwrap_or("");
        match pair[0].as_str() {
            "--gamma" => a.gammas = list(v, "--gamma"),
            "--seeds" => a.seeds = list(v, "--seeds")[0],
            "--cycles" => a.cycles = list(v, "--cycles")[0],
            "--lengths" => a.lengths = list(v, "--lengths"),
            "--threads" => a.threads = list(v, "--threads")[0],
            other => panic!("unknown argument {other}"),
        }
    }
    assert!(a.seeds >= 3, "--seeds: at least 3, for a scatter");
    assert!((1..=64).contains(&a.threads), "--threads: 1 to 64");
    a
}

/// One layer: its per-cycle T after the MSER cut, the cut, and its thread's seconds per cycle.
fn layer(scene: &Scene, gamma: f64, seed: u64, cycles: usize) -> (Vec<f64>, usize, f64) {
    let p = &scene.md;
    let start = Instant::now();
    let mut sys = MdSystem::new(p, seed).expect("the embedded scene is valid");
    sys.set_threads(1).expect("one thread");
    let [t, tz, k] = sample_cycles(&mut sys, gamma, p.frequency, cycles).expect("steady run");
    let per_cycle = start.elapsed().as_secs_f64() / cycles as f64;
    let d = mser(&t).max(mser(&tz)).max(mser(&k));
    (t[d..].to_vec(), d, per_cycle)
}

fn main() {
    let a = parse();
    let scene = Scene::from_toml(include_str!("../scenes/md.toml"), "md").expect("scene");
    println!(
        "| Gamma | L (cycles) | L (s) | layers | scatter of one preparation | its own error (mean) | L / tau | chi^2/dof | cut (cycles, mean) | CPU s per preparation | k for 1 % | k for 0.3 % |"
    );
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for &gamma in &a.gammas {
        let seeds: Vec<u64> = (1..=a.seeds).collect();
        let mut layers = Vec::new();
        for batch in seeds.chunks(a.threads) {
            let out: Vec<_> = std::thread::scope(|s| {
                let hs: Vec<_> = batch
                    .iter()
                    .map(|&seed| {
                        let scene = &scene;
                        s.spawn(move || layer(scene, gamma, seed, a.cycles))
                    })
                    .collect();
                hs.into_iter().map(|h| h.join().expect("layer")).collect()
            });
            layers.extend(out);
        }
        let cut = layers.iter().map(|l| l.1 as f64).sum::<f64>() / layers.len() as f64;
        let per_cycle = layers.iter().map(|l| l.2).sum::<f64>() / layers.len() as f64;
        for &len in &a.lengths {
            let members: Vec<Estimate> = layers
                .iter()
                .filter(|l| l.0.len() >= len)
                .map(|l| estimate(&l.0[..len]))
                .collect();
            if members.len() < 3 {
                println!(
                    "| {gamma} | {len} | - | {} | (runs too short) |",
                    members.len()
                );
                continue;
            }
            let values: Vec<f64> = members.iter().map(|m| m.value).collect();
            let centre = mean(&values);
            let scatter = variance(&values).sqrt() / centre;
            let stated = members.iter().map(|m| m.stderr).sum::<f64>() / members.len() as f64;
            let chi2 = chi2_per_dof(&members).unwrap_or(f64::NAN);
            let span = members.iter().map(|m| m.span_tau).sum::<f64>() / members.len() as f64;
            let cost = per_cycle * (cut + len as f64);
            let k = |target: f64| (scatter / target).powi(2).ceil().max(1.0);
            println!(
                "| {gamma} | {len} | {:.2} | {} | {:.2} % | {:.2} % | {span:.0} | {chi2:.2} | {cut:.0} | {cost:.2} | {} | {} |",
                len as f64 / scene.md.frequency,
                members.len(),
                100.0 * scatter,
                100.0 * stated / centre,
                k(0.01),
                k(0.003),
            );
        }
    }
}
