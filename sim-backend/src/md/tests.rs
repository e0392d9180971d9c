//! Physics checks of the engine against analytic results, and its hard cases.

use super::branch::{BranchConfig, branch_states};
use super::collide::{CollisionKind, binary_collision};
use super::steady::measure_steady;
use super::*;
use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

const GAMMA: f64 = 12.5;

fn small(n: usize) -> MdParams {
    MdParams {
        n,
        ..MdParams::default()
    }
}

fn steps_per_cycle(s: &MdSystem) -> u64 {
    (1.0 / (s.drive().1 * s.dt())).round() as u64
}

/// Observed order of convergence from errors at dt, dt/2, dt/4.
fn orders(e: &[f64]) -> Vec<f64> {
    e.windows(2).map(|w| (w[0] / w[1]).abs().log2()).collect()
}

#[test]
fn restitution_and_contact_time_pair_and_wall() {
    for kind in [CollisionKind::Pair, CollisionKind::Wall] {
        let at = |div: f64| {
            binary_collision(
                &MdParams {
                    dt_divisor: div,
                    ..MdParams::default()
                },
                kind,
                128,
            )
            .unwrap()
        };
        let r = at(50.0);
        // The integrator's error at t_c/50 is O((pi/50)^2) relative.
        let bound = (std::f64::consts::PI / 50.0).powi(2);
        assert!(r.e_n.relative_error() < 0.1 * bound, "{kind:?} {r:?}");
        assert!(r.t_c.relative_error() < 0.1 * bound, "{kind:?} {r:?}");
        let runs: Vec<_> = [10.0, 20.0, 40.0].into_iter().map(at).collect();
        let de: Vec<f64> = runs
            .iter()
            .map(|r| r.e_n.measured - r.e_n.analytic)
            .collect();
        let dt: Vec<f64> = runs
            .iter()
            .map(|r| r.t_c.measured - r.t_c.analytic)
            .collect();
        for o in orders(&de).into_iter().chain(orders(&dt)) {
            assert!(
                (1.7..2.4).contains(&o),
                "{kind:?}: order {o} (e {de:?}, t {dt:?})"
            );
        }
    }
    // The two analytic laws differ: the plate contact is the softer one (reduced mass m).
    let c = MdParams::default().contact();
    assert!(c.t_c_wall > c.t_c_pair && c.e_n_wall > c.e_n_pair);
}

/// A sphere sliding onto the resting plate: the contact-point velocity u = vx - R wy decays as
/// exp(-3.5 gamma_s t) while in contact (rate gamma_s (1 + m R^2 / I), I = m sigma^2 / 10), so
/// after t_c,w: u = u0 e^{-lambda t_c}, vx drops by (u0 - u)/3.5, wy rises by
/// (5 gamma_s / sigma) u0 (1 - e^{-lambda t_c}) / lambda.
#[test]
fn oblique_wall_collision_tangential_decay() {
    let p = MdParams::default();
    let c = p.contact();
    let (vn, u0, r) = (0.1, 0.05, 0.5 * p.sigma);
    let lam = c.tangential_rate_wall;
    let decay = (-lam * c.t_c_wall).exp();
    let want_u = u0 * decay;
    let want_vx = u0 - (u0 - want_u) / 3.5;
    let want_wy = 5.0 * p.gamma_s / p.sigma * u0 * (1.0 - decay) / lam;
    let phases = 64;
    let (mut vx_m, mut wy_m) = (0.0, 0.0);
    for k in 0..phases {
        let theta = (k as f64 + 0.5) / phases as f64;
        let l = 8.0 * p.sigma;
        let mut s = MdSystem::from_state(
            &p,
            l,
            true,
            0.0,
            [vec![0.5 * l], vec![0.5 * l], vec![r + vn * theta * p.dt()]],
            [vec![u0], vec![0.0], vec![-vn]],
        )
        .unwrap();
        s.run_steps((1.5 * c.t_c_wall / p.dt()) as u64).unwrap();
        assert!(s.positions().2[0] > r, "still in contact");
        vx_m += s.velocities().0[0] / phases as f64;
        wy_m += s.spins().1[0] / phases as f64;
    }
    assert!(
        (vx_m / want_vx - 1.0).abs() < 2e-3,
        "vx {vx_m} want {want_vx}"
    );
    assert!(
        (wy_m / want_wy - 1.0).abs() < 2e-3,
        "wy {wy_m} want {want_wy}"
    );
    let u = vx_m - r * wy_m;
    assert!((u / want_u - 1.0).abs() < 5e-3, "u {u} want {want_u}");
}

/// Two spheres meeting with a small sideways velocity: the tangential contact velocity decays
/// as exp(-7 gamma_s t), 2 gamma_s (1 + m R^2/I), both spheres spin up equally, and the pair's
/// momentum is unchanged. The normal turns by about (u0 t_c / sigma) during contact, so the
/// comparison holds to that order; the normal force's share along the first tangent, of
/// relative order vn t_c / sigma, is kept small with a slow approach.
#[test]
fn oblique_pair_collision_tangential_decay() {
    let p = MdParams::default();
    let c = p.contact();
    let (vn, u0) = (0.005, 0.0005);
    let want = u0 * (-c.tangential_rate_pair * c.t_c_pair).exp();
    let phases = 64;
    let mut u_m = 0.0;
    for k in 0..phases {
        let theta = (k as f64 + 0.5) / phases as f64;
        let l = 8.0 * p.sigma;
        let gap = vn * theta * p.dt();
        let mut s = MdSystem::from_state(
            &p,
            l,
            false,
            0.0,
            [
                vec![0.5 * (l - p.sigma - gap), 0.5 * (l + p.sigma + gap)],
                vec![0.5 * l; 2],
                vec![p.sigma; 2],
            ],
            [
                vec![0.5 * vn, -0.5 * vn],
                vec![0.5 * u0, -0.5 * u0],
                vec![0.0; 2],
            ],
        )
        .unwrap();
        s.run_steps((1.5 * c.t_c_pair / p.dt()) as u64).unwrap();
        let (vx, vy, _) = s.velocities();
        let (_, _, wz) = s.spins();
        assert_eq!(wz[0], wz[1]);
        assert!((vx[0] + vx[1]).abs() < 1e-15 && (vy[0] + vy[1]).abs() < 1e-15);
        // Contact-point velocity of 0 against 1 along y, with n = -x:
        // v_ij - R (w_i + w_j) x n has y part rv_y + R (w_i + w_j)_z.
        let vt = (vy[0] - vy[1]) + 0.5 * p.sigma * (wz[0] + wz[1]);
        u_m += vt / phases as f64;
    }
    assert!((u_m / want - 1.0).abs() < 1e-2, "u {u_m} want {want}");
}

fn free_gas(p: &MdParams, seed: u64, speed: f64) -> MdSystem {
    let mut s = MdSystem::new(p, seed).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    for v in [&mut s.vx, &mut s.vy, &mut s.vz] {
        for c in v.iter_mut() {
            *c = speed * Distribution::<f64>::sample(&StandardNormal, &mut rng);
        }
    }
    s.walls = false;
    s.gravity = 0.0;
    s.refresh().unwrap();
    s
}

#[test]
fn horizontal_momentum_conserved_to_round_off() {
    let mut s = free_gas(&small(128), 3, 0.05);
    let mom = |s: &MdSystem| {
        let (vx, vy, vz) = s.velocities();
        let sum = |v: &[f64]| v.iter().sum::<f64>();
        let abs = vx.iter().chain(vy).chain(vz).map(|v| v.abs()).sum::<f64>();
        ([sum(vx), sum(vy), sum(vz)], abs)
    };
    let (p0, scale) = mom(&s);
    s.run_steps(5000).unwrap();
    let (p1, _) = mom(&s);
    assert!(s.energy().translational < 0.9 * 128.0 * 0.5 * s.mass() * 3.0 * 0.05f64.powi(2));
    for k in 0..3 {
        assert!(
            (p1[k] - p0[k]).abs() < 1e-12 * scale,
            "{k}: {} -> {}",
            p0[k],
            p1[k]
        );
    }
}

#[test]
fn energy_conserved_without_damping() {
    let drift = |div: f64| {
        let p = MdParams {
            n: 128,
            gamma_n: 0.0,
            gamma_s: 0.0,
            dt_divisor: div,
            ..MdParams::default()
        };
        let mut s = free_gas(&p, 4, 0.05);
        let e0 = s.energy().total();
        let steps = (0.05 / s.dt()) as u64;
        let mut worst: f64 = 0.0;
        for _ in 0..50 {
            s.run_steps(steps / 50).unwrap();
            worst = worst.max((s.energy().total() / e0 - 1.0).abs());
        }
        worst
    };
    let (coarse, fine) = (drift(25.0), drift(50.0));
    assert!(fine < 1e-3, "drift {fine}");
    assert!(
        fine < 0.5 * coarse,
        "drift {coarse} at t_c/25, {fine} at t_c/50"
    );
}

#[test]
fn same_seed_same_digest_and_thread_count_does_not_matter() {
    let p = small(700);
    let run = |seed: u64, threads: usize| {
        let mut s = MdSystem::new(&p, seed).unwrap();
        s.set_threads(threads).unwrap();
        s.always_team();
        s.set_drive(GAMMA, p.frequency).unwrap();
        s.run_steps(600).unwrap();
        s.digest()
    };
    let a = run(11, 1);
    assert_eq!(a, run(11, 1));
    assert_ne!(a, run(12, 1));
    assert_eq!(a, run(11, 2));
    assert_eq!(a, run(11, 3));
    // Switching the thread count mid-run, and runs of a single step, change nothing either.
    let mut s = MdSystem::new(&p, 11).unwrap();
    s.always_team();
    s.set_drive(GAMMA, p.frequency).unwrap();
    s.run_steps(250).unwrap();
    s.set_threads(2).unwrap();
    s.run_steps(240).unwrap();
    for _ in 0..10 {
        s.run_steps(1).unwrap();
    }
    s.set_threads(1).unwrap();
    s.run_steps(100).unwrap();
    assert_eq!(a, s.digest());
    assert!(s.set_threads(0).is_err() && s.set_threads(65).is_err());
}

/// The per-sphere pass in blocks (`kernels::BLOCK` spheres, each with its own travel bound)
/// gives the bits of any other cut: three blocks on one thread, two on each of two threads,
/// one on each of three, and a run of single steps (a fresh bound, checked exactly, each).
#[test]
fn blocks_of_the_per_sphere_pass_do_not_change_the_trajectory() {
    let p = small(2500);
    let run = |threads: usize, chunk: u64| {
        let mut s = MdSystem::new(&p, 5).unwrap();
        s.set_threads(threads).unwrap();
        s.always_team();
        s.set_drive(GAMMA, p.frequency).unwrap();
        for _ in 0..900 / chunk {
            s.run_steps(chunk).unwrap();
        }
        (s.digest(), s.neighbour_stats().1)
    };
    let (one, builds) = run(1, 900);
    assert!(
        builds >= 5,
        "{builds} rebuilds: the bounds were not tested against one"
    );
    assert_eq!(one, run(2, 900).0);
    assert_eq!(one, run(3, 900).0);
    assert_eq!(one, run(1, 1).0);
}

/// The per-sphere pass at AVX-512 and at the baseline vectors gives the same bits, on one
/// thread and on the team (where the CPU has no AVX-512 both runs are the baseline's, and the
/// test says so rather than passing silently).
#[test]
fn vector_width_does_not_change_the_trajectory() {
    let p = small(700);
    let run = |threads: usize, wide: bool| {
        let mut s = MdSystem::new(&p, 21).unwrap();
        s.set_threads(threads).unwrap();
        s.always_team();
        let used = s.set_wide_vectors(wide);
        s.set_drive(GAMMA, p.frequency).unwrap();
        s.run_steps(600).unwrap();
        (s.digest(), used)
    };
    let (base, used) = run(1, false);
    assert!(!used);
    let (wide, has_avx512) = run(1, true);
    if !has_avx512 {
        eprintln!("no AVX-512 on this CPU: only the baseline width ran");
    }
    assert_eq!(base, wide);
    assert_eq!(base, run(2, true).0);
    assert_eq!(base, run(2, false).0);
}

/// The f32 storage modes keep the positions exactly representable in f32 after every run,
/// leave the velocities of `F32Positions` in f64, part from the f64 trajectory, and refuse the team (the rounding
/// runs on the calling thread).
#[test]
fn f32_storage_rounds_what_it_names() {
    use super::Storage;
    let p = small(700);
    let run = |storage: Storage, threads: usize| {
        let mut s = MdSystem::new(&p, 3).unwrap();
        s.set_threads(threads).unwrap();
        s.always_team();
        s.set_storage(storage);
        s.set_drive(GAMMA, p.frequency).unwrap();
        s.run_steps(300).unwrap();
        s
    };
    let in_f32 = |a: &[f64]| a.iter().all(|&v| v as f32 as f64 == v);
    let exact = run(Storage::F64, 1);
    let pos = run(Storage::F32Positions, 1);
    let state = run(Storage::F32State, 1);
    let (x, y, z) = pos.positions();
    assert!(in_f32(x) && in_f32(y) && in_f32(z));
    assert!(!in_f32(pos.velocities().0), "velocities stay f64");
    // (Velocities end a run with the final half kick, in f64 like the accelerations.)
    assert!(in_f32(state.positions().0));
    assert_ne!(exact.digest(), pos.digest());
    assert_ne!(pos.digest(), state.digest());
    assert_eq!(pos.digest(), run(Storage::F32Positions, 2).digest());
}

/// A sphere thrown too fast is refused at the same step, naming the same sphere, on any
/// thread count, and the team's threads all stop.
#[test]
fn a_blow_up_is_the_same_error_on_every_thread_count() {
    let p = small(700);
    let run = |threads: usize| {
        let mut s = MdSystem::new(&p, 5).unwrap();
        s.set_threads(threads).unwrap();
        s.always_team();
        s.set_drive(GAMMA, p.frequency).unwrap();
        s.run_steps(100).unwrap();
        s.vx[613] = 0.2 * p.sigma / s.dt();
        let e = s.run_steps(100).unwrap_err();
        (e.to_string(), s.step_count())
    };
    let (serial, step) = run(1);
    assert!(serial.contains("613"), "{serial}");
    assert!(step < 200, "stopped at step {step}");
    assert_eq!(run(2), (serial.clone(), step));
    assert_eq!(run(3), (serial, step));
}

#[test]
fn run_steps_split_does_not_change_the_trajectory() {
    let p = small(64);
    let mut a = MdSystem::new(&p, 1).unwrap();
    let mut b = a.clone();
    a.set_drive(GAMMA, p.frequency).unwrap();
    b.set_drive(GAMMA, p.frequency).unwrap();
    a.run_steps(300).unwrap();
    for _ in 0..3 {
        b.run_steps(100).unwrap();
    }
    assert_eq!(a.digest(), b.digest());
    assert_eq!(a.time(), 300.0 * a.dt());
}

/// The plates' phase comes from the step count: after 10^5 steps the bottom plate is where
/// A sin(omega t) says, and a frequency change leaves it in place.
#[test]
fn drive_phase_exact_and_continuous() {
    let p = small(16);
    let mut s = MdSystem::new(&p, 1).unwrap();
    s.set_drive(GAMMA, p.frequency).unwrap();
    s.run_steps(100_000).unwrap();
    let omega = 2.0 * std::f64::consts::PI * p.frequency;
    let amp = GAMMA * GRAVITY / (omega * omega);
    let want = amp * (omega * s.time()).sin();
    assert!(
        (s.plate().0 - want).abs() < 1e-9 * amp,
        "{} vs {want}",
        s.plate().0
    );
    // Same amplitude at 500 Hz: Gamma scales with the frequency squared.
    let before = s.plate().0;
    s.set_drive(GAMMA * (500.0 / p.frequency).powi(2), 500.0)
        .unwrap();
    assert!((s.plate().0 - before).abs() < 1e-12 * amp);
    assert!(matches!(
        s.set_drive(GAMMA, 1.0 / (5.0 * s.dt())),
        Err(MdError::InvalidDrive { .. })
    ));
    assert!(s.set_drive(-1.0, 100.0).is_err());
}

#[test]
fn kurtosis_of_gaussian_velocities_is_two() {
    let mut s = MdSystem::new(&small(2000), 2).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
    let sd = 0.03;
    for v in [&mut s.vx, &mut s.vy, &mut s.vz] {
        for c in v.iter_mut() {
            *c = sd * Distribution::<f64>::sample(&StandardNormal, &mut rng);
        }
    }
    let o = s.observables();
    assert!((o.k - 2.0).abs() < 0.15, "K {}", o.k);
    assert!((o.t / (s.mass() * sd * sd) - 1.0).abs() < 0.06, "T {}", o.t);
    assert!(
        (o.tz / (s.mass() * sd * sd) - 1.0).abs() < 0.08,
        "Tz {}",
        o.tz
    );
}

#[test]
fn time_step_above_the_limit_is_refused() {
    let p = MdParams {
        dt_divisor: 3.0,
        ..small(64)
    };
    let e = MdSystem::new(&p, 1).unwrap_err();
    assert!(matches!(e, MdError::TimeStepTooLarge { .. }));
    assert!(e.to_string().contains("stability limit"), "{e}");
}

#[test]
fn too_dense_and_too_small_are_refused() {
    let e = MdSystem::new(
        &MdParams {
            rho_2d: 0.98,
            ..small(100)
        },
        1,
    )
    .unwrap_err();
    assert!(matches!(e, MdError::TooDense { .. }), "{e}");
    let e = MdSystem::new(&small(4), 1).unwrap_err();
    assert!(matches!(e, MdError::BoxTooSmall { .. }), "{e}");
}

/// Bounded and inside the plates over a drive run.
fn assert_sane(s: &MdSystem, vmax: f64) {
    let (zb, _) = s.plate();
    let h = s.params().gap();
    for (&z, (&vx, (&vy, &vz))) in s.positions().2.iter().zip(
        s.velocities()
            .0
            .iter()
            .zip(s.velocities().1.iter().zip(s.velocities().2)),
    ) {
        assert!(z > zb && z < zb + h);
        assert!(vx.hypot(vy).hypot(vz) < vmax);
    }
}

#[test]
fn gamma_25_stays_between_the_plates() {
    let mut s = MdSystem::new(&small(32), 5).unwrap();
    s.set_drive(25.0, s.params().frequency).unwrap();
    let spc = steps_per_cycle(&s);
    for _ in 0..20 {
        s.run_steps(10 * spc).unwrap();
        // Ten times the plates' peak speed bounds any sphere.
        assert_sane(
            &s,
            10.0 * 25.0 * GRAVITY / (2.0 * std::f64::consts::PI * 643.217),
        );
    }
    assert!(s.observables().t > 0.0 && s.energy().total().is_finite());
}

#[test]
fn dense_layer_rho_085_runs() {
    let mut s = MdSystem::new(
        &MdParams {
            rho_2d: 0.85,
            ..small(100)
        },
        6,
    )
    .unwrap();
    s.set_drive(GAMMA, s.params().frequency).unwrap();
    let spc = steps_per_cycle(&s);
    s.run_steps(50 * spc).unwrap();
    assert_sane(&s, 1.0);
    assert!(s.observables().t > 0.0);
}

fn max_overlap(s: &MdSystem) -> f64 {
    let (x, y, z) = s.positions();
    let l = s.box_size();
    let mut worst: f64 = 0.0;
    for i in 0..s.n() {
        for j in i + 1..s.n() {
            let mut dx = x[i] - x[j];
            let mut dy = y[i] - y[j];
            dx -= l * (dx / l).round();
            dy -= l * (dy / l).round();
            let r = (dx * dx + dy * dy + (z[i] - z[j]).powi(2)).sqrt();
            worst = worst.max(s.params().sigma - r);
        }
    }
    worst
}

#[test]
fn initial_overlaps_resolve() {
    let p = small(64);
    let mut s = MdSystem::new(&p, 8).unwrap();
    // Push eight spheres 0.3 sigma into their neighbours.
    for i in 0..8 {
        let j = i + 8;
        s.x[j] = s.x[i] + 0.7 * p.sigma;
        s.y[j] = s.y[i];
        s.z[j] = s.z[i];
    }
    s.refresh().unwrap();
    assert!(max_overlap(&s) > 0.29 * p.sigma);
    s.set_drive(GAMMA, p.frequency).unwrap();
    s.run_steps(50 * steps_per_cycle(&s)).unwrap();
    assert!(
        max_overlap(&s) < 0.05 * p.sigma,
        "{}",
        max_overlap(&s) / p.sigma
    );
    assert_sane(&s, 1.0);
}

/// 10^6 steps of a small layer: no NaN, nobody through a plate, energy bounded.
#[test]
fn million_steps_stay_finite_and_bounded() {
    long_run(1_000_000);
}

fn long_run(steps: u64) {
    let mut s = MdSystem::new(&small(16), 10).unwrap();
    s.set_drive(GAMMA, s.params().frequency).unwrap();
    let chunk = steps / 20;
    let mut ke_max: f64 = 0.0;
    for _ in 0..20 {
        s.run_steps(chunk).unwrap();
        ke_max = ke_max.max(s.energy().translational);
        assert_sane(&s, 1.0);
    }
    // Energy per sphere below that of moving at ten times the plates' peak speed.
    let v = 10.0 * GAMMA * GRAVITY / (2.0 * std::f64::consts::PI * 643.217);
    assert!(ke_max < 16.0 * 0.5 * s.mass() * v * v, "{ke_max}");
}

/// Below Gamma = 1 the plates never throw a sphere: the layer cools to rest on the bottom
/// plate, every centre at R above it less the static sag g/Y, plus the forced oscillation of a
/// sphere on its contact spring driven through the plate (natural frequency sqrt(Y), damping
/// ratio gamma_n / (2 sqrt Y)): relative amplitude A r^2 / sqrt((1 - r^2)^2 + (2 zeta r)^2),
/// r = omega / sqrt(Y). The drive (643 Hz) sits near that contact resonance (503 Hz): the
/// relative motion is 1.55 Gamma times the sag, and at Gamma = 0.5 small hops once started
/// persist, so the check is made at Gamma = 0.2.
#[test]
fn layer_settles_on_the_bottom_plate_below_gamma_one() {
    let p = small(32);
    let mut s = MdSystem::new(&p, 12).unwrap();
    s.set_drive(GAMMA, p.frequency).unwrap();
    let spc = steps_per_cycle(&s);
    s.run_steps(50 * spc).unwrap();
    let hot = s.observables();
    let gamma = 0.2;
    s.set_drive(gamma, p.frequency).unwrap();
    s.run_steps(4000 * spc).unwrap();
    let cold = s.observables();
    let omega = 2.0 * std::f64::consts::PI * p.frequency;
    let amp = gamma * GRAVITY / (omega * omega);
    let r = omega / p.stiffness.sqrt();
    let zeta = p.gamma_n / (2.0 * p.stiffness.sqrt());
    let rel = amp * r * r / ((1.0 - r * r).powi(2) + (2.0 * zeta * r).powi(2)).sqrt();
    let abs = amp * (1.0 + (2.0 * zeta * r).powi(2)).sqrt()
        / ((1.0 - r * r).powi(2) + (2.0 * zeta * r).powi(2)).sqrt();
    // Resting spheres move with amplitude `abs`: Tz tends to m (abs omega)^2 / 2.
    let riding = 0.5 * s.mass() * (abs * omega).powi(2);
    assert!(cold.t < 1e-3 * hot.t, "{hot:?} -> {cold:?}");
    assert!(
        cold.tz < 1.2 * riding,
        "{hot:?} -> {cold:?}, riding {riding:e}"
    );
    let (zb, _) = s.plate();
    let sag = GRAVITY / p.stiffness;
    for &z in s.positions().2 {
        let d = z - (zb + 0.5 * p.sigma - sag);
        assert!(
            d.abs() < 1.05 * rel + 1e-3 * sag,
            "z - rest = {d:e} (sag {sag:e}, {rel:e})"
        );
    }
}

#[test]
fn steady_measurement_reports_consistent_estimates() {
    let p = small(64);
    let mut s = MdSystem::new(&p, 13).unwrap();
    let r = measure_steady(&mut s, GAMMA, p.frequency, 300).unwrap();
    assert!(r.discarded_cycles <= 150);
    for e in [r.si.t, r.si.tz, r.si.k] {
        assert!(
            e.value > 0.0 && e.stderr > 0.0 && e.stderr < 0.2 * e.value,
            "{r:?}"
        );
    }
    let unit = super::steady::reduced_unit(s.mass(), GAMMA, p.frequency);
    assert!((r.reduced.t.value * unit / r.si.t.value - 1.0).abs() < 1e-12);
    // Energy goes in vertically: the vertical temperature leads.
    assert!(r.si.tz.value > r.si.t.value);
    assert!(measure_steady(&mut s, GAMMA, p.frequency, 10).is_err());
}

/// An ensemble is its members, each the single measurement of its seed, combined: three
/// seeds on two threads give three distinct members whose mean is the ensemble's value.
#[test]
fn an_ensemble_is_its_seeds_measured_alone_and_combined() {
    use super::steady::measure_ensemble;
    let p = small(64);
    let counted = std::sync::atomic::AtomicUsize::new(0);
    let e = measure_ensemble(&p, &[13, 14, 15], GAMMA, p.frequency, 128, 2, &|c| {
        counted.fetch_max(c, std::sync::atomic::Ordering::Relaxed);
    })
    .unwrap();
    assert_eq!(e.members.len(), 3);
    assert_eq!(counted.into_inner(), 3 * 128);
    let alone =
        measure_steady(&mut MdSystem::new(&p, 13).unwrap(), GAMMA, p.frequency, 128).unwrap();
    assert_eq!(
        e.members[0], alone,
        "a member is its seed's own measurement"
    );
    assert_ne!(e.members[0].si.t.value, e.members[1].si.t.value);
    let mean = e.members.iter().map(|m| m.si.t.value).sum::<f64>() / 3.0;
    assert!((e.si.t.value / mean - 1.0).abs() < 1e-12);
    assert!(e.chi2_per_dof.t.is_some_and(|c| c >= 0.0));
    assert!(measure_ensemble(&p, &[], GAMMA, p.frequency, 128, 2, &|_| {}).is_err());
}

/// Branches k tau apart have uncorrelated T: the lag-one correlation of successive branches'
/// T is within 2.5 standard errors (1/sqrt(M)) of zero.
#[test]
fn branched_states_are_decorrelated() {
    let p = small(32);
    let s = MdSystem::new(&p, 14).unwrap();
    let cfg = BranchConfig {
        gamma: GAMMA,
        frequency: p.frequency,
        pilot_cycles: 400,
        spacing_factor: 4.0,
        count: 40,
    };
    let b = branch_states(s, &cfg).unwrap();
    assert!(
        b.tau_cycles >= 0.5 && b.spacing_cycles >= 2,
        "{} {}",
        b.tau_cycles,
        b.spacing_cycles
    );
    let t: Vec<f64> = b.states.iter().map(|s| s.observables().t).collect();
    let m = t.iter().sum::<f64>() / t.len() as f64;
    let c0: f64 = t.iter().map(|v| (v - m).powi(2)).sum();
    let c1: f64 = t.windows(2).map(|w| (w[0] - m) * (w[1] - m)).sum();
    let rho = c1 / c0;
    assert!(
        rho.abs() < 2.5 / (t.len() as f64).sqrt(),
        "lag-1 correlation {rho}"
    );
    // They are distinct states of one trajectory.
    assert_ne!(b.states[0].digest(), b.states[1].digest());
    // Control: one cycle apart, the same trajectory's T is strongly correlated, so the check
    // above can tell.
    let mut s = b.states[0].clone();
    let [t, _, _] = super::steady::sample_cycles(&mut s, GAMMA, p.frequency, 200).unwrap();
    let m = t.iter().sum::<f64>() / t.len() as f64;
    let c0: f64 = t.iter().map(|v| (v - m).powi(2)).sum();
    let c1: f64 = t.windows(2).map(|w| (w[0] - m) * (w[1] - m)).sum();
    assert!(c1 / c0 > 0.5, "lag-1 correlation at one cycle {}", c1 / c0);
}

#[test]
fn replicas_depend_on_their_seed_alone() {
    let p = small(32);
    let f = |mut s: MdSystem| {
        s.set_drive(GAMMA, 643.217)?;
        s.run_steps(500)?;
        Ok(s.digest())
    };
    let a: Vec<u64> = super::branch::run_replicas(&p, &[1, 2, 3], f)
        .into_iter()
        .map(|r| r.unwrap())
        .collect();
    let b = super::branch::run_replicas(&p, &[3], f)
        .pop()
        .unwrap()
        .unwrap();
    assert_eq!(a[2], b);
    assert_ne!(a[0], a[1]);
}

#[test]
fn md_scenes_parse_with_paper_values() {
    use crate::scene::{ModelKind, Scene};
    for (text, name, n) in [
        (include_str!("../../scenes/md.toml"), "md", 1000),
        (include_str!("../../scenes/md-small.toml"), "md-small", 96),
    ] {
        let s = Scene::from_toml(text, name).unwrap();
        assert_eq!(s.model, ModelKind::Md);
        let want = MdParams {
            n,
            ..MdParams::default()
        };
        assert_eq!(s.md, want, "{name}");
    }
    let bad =
        include_str!("../../scenes/md-small.toml").replace("dt_divisor = 50", "dt_divisor = 2");
    let e = Scene::from_toml(&bad, "t").unwrap_err().to_string();
    assert!(e.contains("md") && e.contains("dt_divisor"), "{e}");
}
