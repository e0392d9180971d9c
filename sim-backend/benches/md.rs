//! MD engine benchmark: atom-steps per second at N = 1000 and 10000 on 1 and 2 threads, and a
//! time-step sweep (t_c/10 … t_c/200) of the restitution error and the steady T at Gamma = 12.5
//! against cost.
//!
//! `cargo bench -p kovacs-sim --bench md` (about 3–4 minutes on 2 cores); `-- quick` for a
//! smoke run.

use kovacs_sim::md::collide::{CollisionKind, binary_collision};
use kovacs_sim::md::steady::measure_steady;
use kovacs_sim::md::{MdParams, MdSystem};
use std::time::Instant;

const GAMMA: f64 = 12.5;

fn throughput(n: usize, threads: usize, steps: u64, skin: f64) -> (f64, f64, Stats) {
    let p = MdParams {
        n,
        skin_over_sigma: skin,
        ..MdParams::default()
    };
    let mut s = MdSystem::new(&p, 1).unwrap();
    s.set_threads(threads).unwrap();
    s.set_drive(GAMMA, p.frequency).unwrap();
    // Warm-up into the driven state, not timed.
    s.run_steps(100 * 111).unwrap();
    let (_, builds0) = s.neighbour_stats();
    let t0 = Instant::now();
    s.run_steps(steps).unwrap();
    let secs = t0.elapsed().as_secs_f64();
    let (pairs, builds) = s.neighbour_stats();
    let stats = Stats {
        pairs_per_sphere: pairs as f64 / n as f64,
        contacts_per_sphere: s.contacts() as f64 / n as f64,
        steps_per_rebuild: steps as f64 / (builds - builds0).max(1) as f64,
    };
    (n as f64 * steps as f64 / secs, secs, stats)
}

struct Stats {
    pairs_per_sphere: f64,
    contacts_per_sphere: f64,
    steps_per_rebuild: f64,
}

fn main() {
    let quick = std::env::args().any(|a| a == "quick");
    println!("# MD throughput at Gamma = {GAMMA} (atom-steps/s, after 100 untimed cycles)");
    println!(
        "{:>6} {:>7} {:>14} {:>8} {:>11} {:>13} {:>13}",
        "N", "threads", "atom-steps/s", "seconds", "pairs/sph", "contacts/sph", "steps/rebuild"
    );
    for n in [1000, 10000] {
        for threads in [1, 2] {
            let steps = if quick { 200 } else { 40_000_000 / n as u64 };
            let (rate, secs, st) =
                throughput(n, threads, steps, MdParams::default().skin_over_sigma);
            println!(
                "{n:>6} {threads:>7} {rate:>14.4e} {secs:>8.2} {:>11.3} {:>13.4} {:>13.1}",
                st.pairs_per_sphere, st.contacts_per_sphere, st.steps_per_rebuild
            );
        }
    }

    println!();
    println!("# Verlet skin at N = 10000, one thread");
    println!(
        "{:>6} {:>14} {:>11} {:>13}",
        "skin", "atom-steps/s", "pairs/sph", "steps/rebuild"
    );
    for skin in [0.05, 0.1, 0.15, 0.25, 0.4] {
        let steps = if quick { 200 } else { 4000 };
        let (rate, _, st) = throughput(10000, 1, steps, skin);
        println!(
            "{skin:>6} {rate:>14.4e} {:>11.3} {:>13.1}",
            st.pairs_per_sphere, st.steps_per_rebuild
        );
    }

    println!();
    println!(
        "# dt sweep: e_n error (pair, wall; 128 contact phases) and steady T at Gamma = {GAMMA}"
    );
    println!("# (N = 256, 200 + 4000 cycles from one seed; T against the finest dt)");
    let divisors = [10.0, 20.0, 50.0, 100.0, 200.0];
    let cycles = if quick { 64 } else { 4000 };
    let mut rows = Vec::new();
    for &div in &divisors {
        let p = MdParams {
            n: 256,
            dt_divisor: div,
            ..MdParams::default()
        };
        let pair = binary_collision(&p, CollisionKind::Pair, 128).unwrap();
        let wall = binary_collision(&p, CollisionKind::Wall, 128).unwrap();
        let mut s = MdSystem::new(&p, 7).unwrap();
        s.set_drive(GAMMA, p.frequency).unwrap();
        let t0 = Instant::now();
        s.run_steps((200.0 / (p.frequency * s.dt())) as u64)
            .unwrap();
        let r = measure_steady(&mut s, GAMMA, p.frequency, cycles).unwrap();
        let secs = t0.elapsed().as_secs_f64();
        rows.push((div, pair, wall, r, secs));
    }
    let finest = rows.last().unwrap().3.si.t.value;
    println!(
        "{:>8} {:>11} {:>11} {:>12} {:>10} {:>9} {:>8}",
        "t_c/dt", "de_n pair", "de_n wall", "T (J)", "T/T_fine-1", "+-", "seconds"
    );
    for (div, pair, wall, r, secs) in rows {
        println!(
            "{:>8} {:>11.3e} {:>11.3e} {:>12.5e} {:>10.2e} {:>9.1e} {:>8.2}",
            div,
            pair.e_n.measured - pair.e_n.analytic,
            wall.e_n.measured - wall.e_n.analytic,
            r.si.t.value,
            r.si.t.value / finest - 1.0,
            r.si.t.stderr / finest,
            secs
        );
    }
}
