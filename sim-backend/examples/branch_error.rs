//! What branching realizations from one steady trajectory does to a relaxation curve and its
//! error, and what it saves: the measurement behind the MD scene's `[branching]` settings
//! (docs/MD.md, "Branched realizations").
//!
//! For one quench Gamma_0 -> Gamma_s, `--realizations` relaxations start from independent
//! layers (each driven at Gamma_0 from rest for `--warmup` cycles), and as many from branches
//! (chains of `--chain`, branches ceil(`--spacing` tau) cycles apart after a pilot of
//! `--pilot` cycles, each copy's velocities perturbed by 1e-9, as `kovacs_sim::prepared` does).
//! Each records T every millisecond for 10 ms before the quench and `--record` s after it,
//! averaged in 10 ms bins.
//!
//! It prints, per bin group: both ensembles' mean T (over the independent layers' mean in the
//! 10 ms before the quench) with standard errors and their
//! difference in combined errors; the correlation between realizations 1, 2 and 3 apart in a
//! chain (0 for independent layers), pooled over bins, with the design effect it implies for
//! the variance of an ensemble mean (1 + 2 sum_l (1 - l/K) rho_l: the factor by which the
//! naive error sigma/sqrt(N) understates the variance); and each method's CPU seconds per
//! realization.
//!
//! ```text
//! cargo run --release -p kovacs-sim --example branch_error -- \
//!     --gamma0 12.5 --gamma-s 5 --realizations 128 --chain 16 --spacing 4
//! ```

use kovacs_sim::Scene;
use kovacs_sim::md::branch::BranchChain;
use kovacs_sim::md::{MdError, MdParams, MdSystem};
use rayon::prelude::*;
use std::time::Instant;

struct Args {
    gamma0: f64,
    gamma_s: f64,
    realizations: usize,
    chain: usize,
    spacing: f64,
    pilot: usize,
    warmup: usize,
    record: f64,
    seed: u64,
}

fn parse() -> Args {
    let mut a = Args {
        gamma0: 12.5,
        gamma_s: 5.0,
        realizations: 128,
        chain: 16,
        spacing: 4.0,
        pilot: 1000,
        warmup: 2000,
        record: 0.3,
        seed: 1,
    };
    let argv: Vec<String> = std::env::args().skip(1).collect();
    for pair in argv.chunks(2) {
        let v = pair.get(1).map(String::as_str).unwrap_or("");
        let num = |what: &str| -> f64 {
            v.parse()
                .unwrap_or_else(|_| panic!("{what}: `{v}` is not a number"))
        };
        match pair[0].as_str() {
            "--gamma0" => a.gamma0 = num("--gamma0"),
            "--gamma-s" => a.gamma_s = num("--gamma-s"),
            "--realizations" => a.realizations = num("--realizations") as usize,
            "--chain" => a.chain = num("--chain") as usize,
            "--spacing" => a.spacing = num("--spacing"),
            "--pilot" => a.pilot = num("--pilot") as usize,
            "--warmup" => a.warmup = num("--warmup") as usize,
            "--record" => a.record = num("--record"),
            "--seed" => a.seed = num("--seed") as u64,
            other => panic!("unknown argument {other}"),
        }
    }
    assert!(
        a.chain >= 2 && a.realizations >= 2 * a.chain,
        "need 2+ chains of 2+"
    );
    a
}

/// T every millisecond, in 10 ms bin means: one bin before the quench to `gamma_s`, then
/// `record` s after it.
fn relax(mut sys: MdSystem, gamma_s: f64, record: f64) -> Result<Vec<f64>, MdError> {
    let f = sys.params().frequency;
    let per_ms = (1e-3 / sys.dt()).round() as u64;
    let frames = (record * 1e3).round() as usize;
    let mut bins = vec![0.0; 1 + frames / 10];
    for k in 0..bins.len() * 10 {
        if k == 10 {
            sys.set_drive(gamma_s, f)?;
        }
        sys.run_steps(per_ms)?;
        bins[k / 10] += sys.observables().t / 10.0;
    }
    Ok(bins)
}

fn independent(a: &Args, params: &MdParams) -> Result<Vec<Vec<f64>>, MdError> {
    (0..a.realizations)
        .into_par_iter()
        .map(|r| {
            let mut sys = MdSystem::new(params, a.seed * 1_000_003 + r as u64)?;
            let seconds = a.warmup as f64 / params.frequency;
            sys.set_drive(a.gamma0, params.frequency)?;
            sys.run_steps((seconds / sys.dt()).round() as u64)?;
            relax(sys, a.gamma_s, a.record)
        })
        .collect()
}

fn branched(a: &Args, params: &MdParams) -> Result<(Vec<Vec<f64>>, Vec<f64>), MdError> {
    let chains = a.realizations / a.chain;
    let per: Vec<(Vec<Vec<f64>>, f64)> = (0..chains)
        .into_par_iter()
        .map(|c| {
            let sys = MdSystem::new(params, a.seed * 7_000_003 + c as u64)?;
            let mut chain =
                BranchChain::start(sys, a.gamma0, params.frequency, a.pilot, a.spacing)?;
            let mut states = Vec::with_capacity(a.chain);
            for b in 0..a.chain {
                let mut s = chain.next_state()?;
                s.restart_clock();
                s.perturb_velocities(a.seed * 31 + (c * a.chain + b) as u64, 1e-9);
                states.push(s);
            }
            let curves = states
                .into_par_iter()
                .map(|s| relax(s, a.gamma_s, a.record))
                .collect::<Result<Vec<_>, _>>()?;
            Ok((curves, chain.tau_cycles))
        })
        .collect::<Result<_, MdError>>()?;
    let taus = per.iter().map(|p| p.1).collect();
    Ok((per.into_iter().flat_map(|p| p.0).collect(), taus))
}

fn mean_se(curves: &[Vec<f64>], b: usize) -> (f64, f64) {
    let n = curves.len() as f64;
    let m = curves.iter().map(|c| c[b]).sum::<f64>() / n;
    let v = curves.iter().map(|c| (c[b] - m).powi(2)).sum::<f64>() / (n - 1.0);
    (m, (v / n).sqrt())
}

/// Correlation of realizations `lag` apart within chains of `k`, pooled over `bins`.
fn lag_correlation(
    curves: &[Vec<f64>],
    k: usize,
    lag: usize,
    bins: std::ops::Range<usize>,
) -> (f64, f64) {
    let (mut sum, mut pairs) = (0.0, 0usize);
    for b in bins.clone() {
        let (m, se) = mean_se(curves, b);
        let sd = se * (curves.len() as f64).sqrt();
        for chain in curves.chunks(k) {
            for w in 0..chain.len().saturating_sub(lag) {
                sum += (chain[w][b] - m) * (chain[w + lag][b] - m) / (sd * sd);
                pairs += 1;
            }
        }
    }
    let per_bin = pairs / bins.len().max(1);
    // Bins of one realization are correlated over tens of ms: the pooled estimate's error is
    // that of the pairs of one bin, over the bin groups' count of independent looks (one per
    // 50 ms, about the decorrelation of T here).
    let looks = (bins.len() as f64 / 5.0).max(1.0);
    (sum / pairs as f64, 1.0 / (per_bin as f64 * looks).sqrt())
}

fn main() -> Result<(), MdError> {
    let a = parse();
    let scene = Scene::load(std::path::Path::new(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/scenes/md.toml"
    )))
    .expect("the MD scene");
    let params = scene.md;
    println!(
        "Gamma_0 {} -> Gamma_s {}, N = {}, {} realizations each; chains of {}, spacing {} tau, pilot {} cycles; independent warm-up {} cycles",
        a.gamma0, a.gamma_s, params.n, a.realizations, a.chain, a.spacing, a.pilot, a.warmup
    );
    let t = Instant::now();
    let ind = independent(&a, &params)?;
    let wall_ind = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let (br, taus) = branched(&a, &params)?;
    let wall_br = t.elapsed().as_secs_f64();
    let threads = rayon::current_num_threads() as f64;
    println!(
        "tau of the chains' pilots (cycles): {}",
        taus.iter()
            .map(|t| format!("{t:.0}"))
            .collect::<Vec<_>>()
            .join(" ")
    );
    println!(
        "CPU s per realization (wall x {threads} threads / realizations): independent {:.3}, branched {:.3}",
        wall_ind * threads / a.realizations as f64,
        wall_br * threads / a.realizations as f64
    );
    // Every T relative to the independent layers' mean before the quench, so that a
    // fluctuation shared by branches stays in their curves.
    let t0 = mean_se(&ind, 0).0;
    let scale = |c: Vec<Vec<f64>>| -> Vec<Vec<f64>> {
        c.into_iter()
            .map(|r| r.into_iter().map(|v| v / t0).collect())
            .collect()
    };
    let (ind, br) = (scale(ind), scale(br));
    let bins = ind[0].len();
    println!("| t after quench (ms) | independent T/T0 | branched T/T0 | diff / sigma |");
    println!("|---|---:|---:|---:|");
    let groups = [(0, 1), (1, 2), (2, 4), (4, 7), (7, 13), (13, bins.min(31))];
    let mut chi2 = 0.0;
    for &(lo, hi) in groups.iter().filter(|g| g.1 > g.0 && g.1 <= bins) {
        let avg = |c: &[Vec<f64>]| -> Vec<Vec<f64>> {
            c.iter()
                .map(|r| vec![r[lo..hi].iter().sum::<f64>() / (hi - lo) as f64])
                .collect()
        };
        let (mi, si) = mean_se(&avg(&ind), 0);
        let (mb, sb) = mean_se(&avg(&br), 0);
        let z = (mb - mi) / (si * si + sb * sb).sqrt();
        chi2 += z * z;
        println!(
            "| {}-{} | {mi:.5} ± {si:.5} | {mb:.5} ± {sb:.5} | {z:+.2} |",
            lo as i64 * 10 - 10,
            hi as i64 * 10 - 10
        );
    }
    println!(
        "chi^2 of the differences over the {} groups: {chi2:.2}",
        groups.len()
    );
    for (span, range) in [
        ("before the quench", 0..1),
        ("first 50 ms", 1..bins.min(6)),
        ("whole record", 1..bins),
    ] {
        for (name, set) in [("independent", &ind), ("branched", &br)] {
            let mut deff = 1.0;
            let mut line = String::new();
            for lag in 1..=3 {
                let (rho, se) = lag_correlation(set, a.chain, lag, range.clone());
                deff += 2.0 * (1.0 - lag as f64 / a.chain as f64) * rho;
                line += &format!("rho_{lag} {rho:+.3} ± {se:.3}  ");
            }
            println!("{span:>17}, {name:>11}: {line} design effect {deff:.2}");
        }
    }
    Ok(())
}
