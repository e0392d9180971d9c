//! The engine: state in structure-of-arrays, the contact law, and the integrator.
//!
//! # Integration
//!
//! Each step is a velocity Verlet whose force sees predicted velocities:
//!
//! 1. half kick `v(n+1/2) = v(n) + dt/2 a(n)` (and likewise the spin),
//! 2. drift `x(n+1) = x(n) + dt v(n+1/2)`,
//! 3. predict `v~(n+1) = v(n+1/2) + dt/2 a(n)` and evaluate `a(n+1) = a(x(n+1), v~(n+1), t(n+1))`,
//! 4. half kick `v(n+1) = v(n+1/2) + dt/2 a(n+1)`.
//!
//! For position-only forces this is velocity Verlet, second order and symplectic. With the
//! dashpots the force also depends on the velocity; the predictor `v~(n+1) = v(n) + dt a(n)` is
//! off the true `v(t + dt)` by O(dt^2), so `a(n+1)` is off by O(dt^2) and enters `v(n+1)` with a
//! weight dt/2: the local error stays O(dt^3) and the global error O(dt^2). Using `v(n+1/2)` in
//! the force instead (the common shortcut) would leave an O(dt) error in the force, and a
//! first-order restitution.
//!
//! Spheres need no orientation: the spin enters only through contact velocities, so only the
//! angular velocity is integrated.
//!
//! # Threads
//!
//! With one thread, pair forces are scattered straight onto both spheres in pair order. With
//! more, a team of threads shares each step ([`threaded`]): each thread adds to the spheres it
//! owns the forces of the pairs touching them, in the same increasing pair order, so the sums,
//! and the whole trajectory, are bit-identical for any thread count.

use super::MdError;
use super::kernels::{
    DriftConst, Kin, Law, Spheres, Travel, Width, add_pair, drift_blocks, new_accel, pair_accel,
    touching_pairs,
};
use super::neighbour::NeighbourList;
use super::params::{GRAVITY, MdParams};
use super::sieve::Sieve;
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use serde::Serialize;

mod threaded;

/// The most threads one layer may use.
pub const MAX_THREADS: usize = 64;

/// Spheres per thread below which a team costs more than it saves: a run of steps on fewer
/// stays on the calling thread (the trajectory is the same either way).
const MIN_SPHERES_PER_THREAD: usize = 512;

/// Sampled moments of the layer, SI.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Observables {
    /// Simulated time, s.
    pub time: f64,
    /// Horizontal temperature T = (m/2) <vx^2 + vy^2>, J.
    pub t: f64,
    /// Vertical temperature Tz = m <vz^2>, J.
    pub tz: f64,
    /// Horizontal kurtosis <(vx^2 + vy^2)^2> / <vx^2 + vy^2>^2 (2 for a 2D Gaussian); NaN when
    /// every sphere is at rest horizontally.
    pub k: f64,
}

/// Energies per system, J, for checks of conservation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Energy {
    pub translational: f64,
    pub rotational: f64,
    /// Elastic energy of the springs, (1/2) Y m overlap^2 per contact, walls included.
    pub elastic: f64,
}

impl Energy {
    pub fn total(&self) -> f64 {
        self.translational + self.rotational + self.elastic
    }
}

/// The plates' sinusoidal motion, with its phase taken from the step count.
#[derive(Debug, Clone, Copy)]
struct Drive {
    gamma: f64,
    frequency: f64,
    amplitude: f64,
    omega: f64,
    /// The phase at `step0`; the phase at step k is `phase0 + omega (k - step0) dt`.
    phase0: f64,
    step0: u64,
}

/// Precision the state is kept at between steps. The engine computes in f64 throughout;
/// [`Storage::F32Positions`] and [`Storage::F32State`] round the positions (and velocities and
/// spins) to the nearest f32 after every step, which is what storing them as f32 would do, so
/// that the error of a single-precision engine can be measured before one is written
/// (docs/MD.md, "Single precision"). Those two modes run on the calling thread only.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Storage {
    #[default]
    F64,
    F32Positions,
    F32State,
}

/// A vibrated layer: spheres, plates, neighbour list and step counter.
#[derive(Debug, Clone)]
pub struct MdSystem {
    params: MdParams,
    law: Law,
    dt: f64,
    l: f64,
    h: f64,
    mass: f64,
    cutoff: f64,
    /// Plates present (off only for the free-space checks of conservation and collisions).
    pub(crate) walls: bool,
    pub(crate) gravity: f64,
    step: u64,
    drive: Drive,
    pub(crate) x: Vec<f64>,
    pub(crate) y: Vec<f64>,
    pub(crate) z: Vec<f64>,
    pub(crate) vx: Vec<f64>,
    pub(crate) vy: Vec<f64>,
    pub(crate) vz: Vec<f64>,
    pub(crate) wx: Vec<f64>,
    pub(crate) wy: Vec<f64>,
    pub(crate) wz: Vec<f64>,
    ax: Vec<f64>,
    ay: Vec<f64>,
    az: Vec<f64>,
    bx: Vec<f64>,
    by: Vec<f64>,
    bz: Vec<f64>,
    pvx: Vec<f64>,
    pvy: Vec<f64>,
    pvz: Vec<f64>,
    qwx: Vec<f64>,
    qwy: Vec<f64>,
    qwz: Vec<f64>,
    nl: NeighbourList,
    /// The listed pairs that can touch yet, for the serial step.
    sieve: Sieve,
    threads: usize,
    /// Spheres per thread from which a run of steps uses the team.
    team_from: usize,
    /// Vector width of the per-sphere pass.
    width: Width,
    storage: Storage,
    /// The serial step's bounds on how far the spheres of each block of the per-sphere pass
    /// have moved since the list's build.
    travel: Vec<Travel>,
    /// Scratch: the walked pairs that touch, of the serial step.
    touching: Vec<u32>,
}

/// FNV-1a over the bits of a few arrays.
fn fnv(arrays: &[&[f64]]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for a in arrays {
        for v in a.iter() {
            for b in v.to_bits().to_le_bytes() {
                h ^= b as u64;
                h = h.wrapping_mul(0x0000_0100_0000_01b3);
            }
        }
    }
    h
}

impl MdSystem {
    /// A layer of `params.n` spheres, undriven (Gamma = 0 at `params.frequency`).
    ///
    /// Placement: the sites of a centred-rectangular lattice that is as close to hexagonal as
    /// the square box allows (an even number of rows, alternate rows offset by half a spacing),
    /// N of them drawn at random, each jittered horizontally by at most half the spare spacing,
    /// at a uniform random height between the plates. No two spheres overlap, even in
    /// projection, so the layer starts without stored elastic energy. Velocities are a small
    /// isotropic Gaussian (rms sqrt(g sigma)/10 per component, zero net momentum): spheres
    /// placed at rest would only ever fall and bounce vertically and never meet, leaving the
    /// horizontal degrees of freedom empty. Spins start at zero. Refused when even the lattice
    /// puts centres closer than sigma.
    pub fn new(params: &MdParams, seed: u64) -> Result<MdSystem, MdError> {
        params.validate()?;
        let l = params.box_size();
        let n = params.n;
        let sigma = params.sigma;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let (rows, cols, spacing) = best_lattice(n, l);
        if spacing < sigma * (1.0 + 1e-9) {
            return Err(MdError::TooDense {
                rho_2d: params.rho_2d,
                n,
                spacing_over_sigma: spacing / sigma,
            });
        }
        let mut sites: Vec<usize> = (0..rows * cols).collect();
        sites.shuffle(&mut rng);
        sites.truncate(n);
        sites.sort_unstable();
        let (dx, dy) = (l / cols as f64, l / rows as f64);
        let jitter = 0.5 * (spacing - sigma) / std::f64::consts::SQRT_2 * 0.999;
        let h = params.gap();
        let r = 0.5 * sigma;
        let (mut x, mut y, mut z) = (Vec::new(), Vec::new(), Vec::new());
        for s in sites {
            let (row, col) = (s / cols, s % cols);
            let off = if row % 2 == 1 { 0.5 } else { 0.0 };
            let px = (col as f64 + 0.25 + off) * dx + jitter * (2.0 * rng.random::<f64>() - 1.0);
            let py = (row as f64 + 0.5) * dy + jitter * (2.0 * rng.random::<f64>() - 1.0);
            x.push(px.rem_euclid(l));
            y.push(py.rem_euclid(l));
            z.push(r + (h - 2.0 * r) * rng.random::<f64>());
        }
        let v0 = (GRAVITY * sigma).sqrt() / 10.0;
        let mut vel: [Vec<f64>; 3] = Default::default();
        for v in vel.iter_mut() {
            v.extend((0..n).map(|_| v0 * rng.sample::<f64, _>(StandardNormal)));
            let m = v.iter().sum::<f64>() / n as f64;
            v.iter_mut().for_each(|c| *c -= m);
        }
        MdSystem::from_state(params, l, true, GRAVITY, [x, y, z], vel)
    }

    /// A system with the given positions and velocities (at rest spinning), box and setup.
    pub(crate) fn from_state(
        params: &MdParams,
        l: f64,
        walls: bool,
        gravity: f64,
        pos: [Vec<f64>; 3],
        vel: [Vec<f64>; 3],
    ) -> Result<MdSystem, MdError> {
        params.validate()?;
        let n = pos[0].len();
        let sigma = params.sigma;
        let cutoff = sigma * (1.0 + params.skin_over_sigma);
        if NeighbourList::cells_for(l, cutoff).is_none() {
            return Err(MdError::BoxTooSmall {
                box_over_sigma: l / sigma,
                min_over_sigma: 3.0 * cutoff / sigma,
            });
        }
        let law = Law {
            sigma,
            sigma2: sigma * sigma,
            radius: 0.5 * sigma,
            y: params.stiffness,
            gn: params.gamma_n,
            gs: params.gamma_s,
            spin: 5.0 * params.gamma_s / sigma,
        };
        let omega = 2.0 * std::f64::consts::PI * params.frequency;
        let [x, y, z] = pos;
        let [vx, vy, vz] = vel;
        let zeros = vec![0.0; n];
        let mut s = MdSystem {
            params: *params,
            law,
            dt: params.dt(),
            l,
            h: params.gap(),
            mass: params.mass(),
            cutoff,
            walls,
            gravity,
            step: 0,
            drive: Drive {
                gamma: 0.0,
                frequency: params.frequency,
                amplitude: 0.0,
                omega,
                phase0: 0.0,
                step0: 0,
            },
            x,
            y,
            z,
            vx,
            vy,
            vz,
            wx: zeros.clone(),
            wy: zeros.clone(),
            wz: zeros.clone(),
            ax: zeros.clone(),
            ay: zeros.clone(),
            az: zeros.clone(),
            bx: zeros.clone(),
            by: zeros.clone(),
            bz: zeros.clone(),
            pvx: zeros.clone(),
            pvy: zeros.clone(),
            pvz: zeros.clone(),
            qwx: zeros.clone(),
            qwy: zeros.clone(),
            qwz: zeros,
            nl: NeighbourList::default(),
            sieve: Sieve::default(),
            threads: 1,
            team_from: MIN_SPHERES_PER_THREAD,
            width: Width::detect(),
            storage: Storage::F64,
            travel: Vec::new(),
            touching: Vec::new(),
        };
        s.refresh()?;
        Ok(s)
    }

    /// Recomputes list and forces from the current positions and velocities, as after an edit
    /// of the state.
    pub(crate) fn refresh(&mut self) -> Result<(), MdError> {
        self.pvx.copy_from_slice(&self.vx);
        self.pvy.copy_from_slice(&self.vy);
        self.pvz.copy_from_slice(&self.vz);
        self.qwx.copy_from_slice(&self.wx);
        self.qwy.copy_from_slice(&self.wy);
        self.qwz.copy_from_slice(&self.wz);
        let (zb, zt, w) = self.plates(self.step);
        let c = DriftConst {
            law: self.law,
            walls: self.walls,
            g: self.gravity,
            dt: self.dt,
            hdt: 0.5 * self.dt,
            fused: false,
            zb,
            zt,
            w,
            half_skin: self.half_skin(),
            slack: self.slack(),
        };
        new_accel(
            &c,
            &self.z,
            [&self.pvx, &self.pvy, &self.pvz],
            [&self.qwx, &self.qwy],
            [&mut self.ax, &mut self.ay, &mut self.az],
            [&mut self.bx, &mut self.by, &mut self.bz],
        );
        self.rebuild()?;
        self.pair_forces(0.0);
        Ok(())
    }

    /// Uses `threads` threads for each run of steps (1: the calling thread only; at most
    /// [`MAX_THREADS`]). The trajectory does not depend on it.
    pub fn set_threads(&mut self, threads: usize) -> Result<(), MdError> {
        if !(1..=MAX_THREADS).contains(&threads) {
            return Err(MdError::Threads {
                threads,
                message: format!("a layer runs on 1 to {MAX_THREADS} threads"),
            });
        }
        self.threads = threads;
        Ok(())
    }

    /// Runs every multi-threaded run of steps on the team, however few the spheres, so that
    /// small test layers exercise it.
    #[cfg(test)]
    pub(crate) fn always_team(&mut self) {
        self.team_from = 0;
    }

    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Keeps the per-sphere pass at the build's baseline vectors even where the CPU has
    /// AVX-512 (`false`, for the comparison of both; the trajectory is the same), or lets it
    /// use them again (`true`). Returns whether the wide pass is now in use.
    pub fn set_wide_vectors(&mut self, on: bool) -> bool {
        self.width = if on { Width::detect() } else { Width::Baseline };
        self.width != Width::Baseline
    }

    /// Drives both plates as z = A sin(phase) with Gamma = A omega^2 / g from the next step on.
    /// The phase carries on continuously from its value at the current step, so a change of
    /// frequency never jumps the plates; a change of Gamma moves them to the new amplitude at
    /// that phase, as a shaker switching level instantly would.
    pub fn set_drive(&mut self, gamma: f64, frequency_hz: f64) -> Result<(), MdError> {
        let bad = |reason| {
            Err(MdError::InvalidDrive {
                gamma,
                frequency_hz,
                reason,
            })
        };
        if !(gamma.is_finite() && gamma >= 0.0) {
            return bad("Gamma must be finite and >= 0");
        }
        if !(frequency_hz.is_finite() && frequency_hz > 0.0) {
            return bad("frequency must be finite and > 0");
        }
        if 1.0 / (frequency_hz * self.dt) < 20.0 {
            return bad("a drive period must span at least 20 time steps");
        }
        let phase = self.phase(self.step).rem_euclid(2.0 * std::f64::consts::PI);
        let omega = 2.0 * std::f64::consts::PI * frequency_hz;
        self.drive = Drive {
            gamma,
            frequency: frequency_hz,
            amplitude: gamma * GRAVITY / (omega * omega),
            omega,
            phase0: phase,
            step0: self.step,
        };
        Ok(())
    }

    fn phase(&self, step: u64) -> f64 {
        phase_at(&self.drive, self.dt, step)
    }

    /// Bottom plate height, top plate height and plate velocity at a step.
    fn plates(&self, step: u64) -> (f64, f64, f64) {
        plates_at(&self.drive, self.h, self.dt, step)
    }

    /// Bottom plate height and velocity now.
    pub fn plate(&self) -> (f64, f64) {
        let (zb, _, w) = self.plates(self.step);
        (zb, w)
    }

    pub fn drive(&self) -> (f64, f64) {
        (self.drive.gamma, self.drive.frequency)
    }

    /// Advances `n` steps. Stops with the step and sphere at the first non-finite state, a
    /// sphere through a plate, or one moving more than sigma/10 per step.
    pub fn run_steps(&mut self, n: u64) -> Result<(), MdError> {
        if self.threads > 1
            && self.n() >= self.team_from * self.threads
            && self.storage == Storage::F64
        {
            return self.run_steps_threaded(n);
        }
        // Whatever happened to the state between runs, the first step checks exactly.
        self.travel.clear();
        for s in 0..n {
            self.step_once(s > 0)?;
        }
        if n > 0 {
            self.final_kick();
        }
        Ok(())
    }

    /// One step up to the force evaluation; `fused` first completes the previous step's final
    /// half kick in the same pass (the same two additions, so the result is bitwise that of
    /// separate passes).
    fn step_once(&mut self, fused: bool) -> Result<(), MdError> {
        let next = self.step + 1;
        let (zb, zt, w) = self.plates(next);
        let c = DriftConst {
            law: self.law,
            walls: self.walls,
            g: self.gravity,
            dt: self.dt,
            hdt: 0.5 * self.dt,
            fused,
            zb,
            zt,
            w,
            half_skin: self.half_skin(),
            slack: self.slack(),
        };
        let maxd2 = drift_blocks(
            self.width,
            &c,
            Spheres {
                pos: [&mut self.x, &mut self.y, &mut self.z],
                vel: [&mut self.vx, &mut self.vy, &mut self.vz],
                spin: [&mut self.wx, &mut self.wy, &mut self.wz],
                acc: [&mut self.ax, &mut self.ay, &mut self.az],
                ang: [&mut self.bx, &mut self.by, &mut self.bz],
                pvel: [&mut self.pvx, &mut self.pvy, &mut self.pvz],
                pspin: [&mut self.qwx, &mut self.qwy, &mut self.qwz],
                origin: [&self.nl.x0, &self.nl.y0, &self.nl.z0],
            },
            &mut self.travel,
        );
        self.step = next;
        if self.storage != Storage::F64 {
            self.round_state();
        }
        let half_skin = self.half_skin();
        let displacement = if maxd2 > half_skin * half_skin {
            self.rebuild()?;
            self.travel.fill(Travel::at_origin());
            0.0
        } else {
            maxd2.sqrt()
        };
        self.pair_forces(displacement);
        Ok(())
    }

    /// How far a sphere may move from its place at the list's build before the list is rebuilt.
    fn half_skin(&self) -> f64 {
        0.5 * (self.cutoff - self.law.sigma)
    }

    /// The rounding of x += dt v a step, bounded: four units in the last place of the largest
    /// coordinate a sphere can have between wraps (the box side plus the skin, or the height).
    fn slack(&self) -> f64 {
        4.0 * f64::EPSILON * (self.l + self.h + self.cutoff)
    }

    /// Rounds what [`Storage`] says is kept in f32: positions, then also the half-step
    /// velocities and spins and the predicted ones the forces use.
    fn round_state(&mut self) {
        let round = |a: &mut [f64]| a.iter_mut().for_each(|v| *v = *v as f32 as f64);
        for a in [&mut self.x, &mut self.y, &mut self.z] {
            round(a);
        }
        if self.storage == Storage::F32State {
            for a in self.motion() {
                round(a);
            }
            for a in [
                &mut self.pvx,
                &mut self.pvy,
                &mut self.pvz,
                &mut self.qwx,
                &mut self.qwy,
                &mut self.qwz,
            ] {
                round(a);
            }
        }
    }

    /// The linear and angular velocities, x y z each.
    fn motion(&mut self) -> [&mut Vec<f64>; 6] {
        [
            &mut self.vx,
            &mut self.vy,
            &mut self.vz,
            &mut self.wx,
            &mut self.wy,
            &mut self.wz,
        ]
    }

    /// Keeps the state at `storage`'s precision between steps from now on (an experiment:
    /// see [`Storage`]).
    pub fn set_storage(&mut self, storage: Storage) {
        self.storage = storage;
    }

    fn final_kick(&mut self) {
        let hdt = 0.5 * self.dt;
        let pairs = [
            (&mut self.vx, &self.ax),
            (&mut self.vy, &self.ay),
            (&mut self.vz, &self.az),
            (&mut self.wx, &self.bx),
            (&mut self.wy, &self.by),
            (&mut self.wz, &self.bz),
        ];
        for (v, a) in pairs {
            for (v, a) in v.iter_mut().zip(a.iter()) {
                *v += hdt * a;
            }
        }
    }

    /// Checks the state, wraps positions into the box and rebuilds the neighbour list.
    fn rebuild(&mut self) -> Result<(), MdError> {
        let (zb, zt, _) = self.plates(self.step);
        let check = StateCheck {
            step: self.step,
            walls: self.walls,
            zb,
            zt,
            vmax2: (0.1 * self.law.sigma / self.dt).powi(2),
        };
        if let Some(e) = check.first_refused(
            0,
            [&self.x, &self.y, &self.z],
            [&self.vx, &self.vy, &self.vz],
            [&self.wx, &self.wy, &self.wz],
        ) {
            return Err(e);
        }
        wrap(&mut self.x, &mut self.y, self.l);
        self.nl
            .build(&self.x, &self.y, &self.z, self.l, self.cutoff);
        Ok(())
    }

    /// Adds the pair forces to the accelerations already holding gravity and the plates, in
    /// pair order; `displacement`: the largest of any sphere since the list's build, from
    /// which the sieve leaves out the pairs that cannot touch yet.
    fn pair_forces(&mut self, displacement: f64) {
        let law = self.law;
        let half_skin = self.half_skin();
        // Every array cut to one length n, so that one check of i and j against n lets the
        // compiler drop the eighteen bounds checks of a pair.
        let n = self.x.len();
        let kin = Kin {
            x: &self.x[..n],
            y: &self.y[..n],
            z: &self.z[..n],
            pvx: &self.pvx[..n],
            pvy: &self.pvy[..n],
            pvz: &self.pvz[..n],
            qwx: &self.qwx[..n],
            qwy: &self.qwy[..n],
            qwz: &self.qwz[..n],
        };
        let nl = &self.nl;
        let mut acc = [&mut self.ax[..n], &mut self.ay[..n], &mut self.az[..n]];
        let mut ang = [&mut self.bx[..n], &mut self.by[..n], &mut self.bz[..n]];
        let np = nl.pairs.i.len();
        let (pi, pj) = (&nl.pairs.i[..np], &nl.pairs.j[..np]);
        let (psx, psy) = (&nl.pairs.sx[..np], &nl.pairs.sy[..np]);
        let list = nl.view();
        let walk = self
            .sieve
            .pairs(&list, None, law.sigma, half_skin, displacement);
        // The pairs that touch first, by distance alone; then the law for those few.
        let touching = &mut self.touching;
        touching_pairs(&list, [kin.x, kin.y, kin.z], law.sigma2, walk, touching);
        for &p in touching.iter() {
            let p = p as usize;
            let (i, j) = (pi[p] as usize, pj[p] as usize);
            assert!(i < n && j < n, "pair {p} names a sphere beyond {n}");
            if let Some(f) = pair_accel(&law, &kin, i, j, psx[p], psy[p]) {
                add_pair(&mut acc, &mut ang, i, &f, true);
                add_pair(&mut acc, &mut ang, j, &f, false);
            }
        }
    }

    /// Starts the clock again at step 0 with the plates where they are, their phase carried
    /// over: a layer branched from a long trajectory becomes a new rig's layer at that rig's
    /// time 0 (the world's clock is the engine's step count).
    pub fn restart_clock(&mut self) {
        let phase = self.phase(self.step).rem_euclid(2.0 * std::f64::consts::PI);
        self.drive.phase0 = phase;
        self.drive.step0 = 0;
        self.step = 0;
    }

    /// Scales every linear and angular velocity by 1 + `relative` xi, xi standard normal from
    /// `seed`: copies of one state perturbed with different seeds part ways (the layer is
    /// chaotic: a relative 1e-9 grows to the thermal scale within a few tens of collisions
    /// per sphere), while the macrostate (T, Tz, K) moves by about `relative`.
    pub fn perturb_velocities(&mut self, seed: u64, relative: f64) {
        use rand::SeedableRng;
        use rand_distr::{Distribution, StandardNormal};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        for v in self.motion() {
            for e in v.iter_mut() {
                let xi: f64 = StandardNormal.sample(&mut rng);
                *e *= 1.0 + relative * xi;
            }
        }
    }

    /// Simulated time, s: the step count times dt.
    pub fn time(&self) -> f64 {
        self.step as f64 * self.dt
    }

    pub fn step_count(&self) -> u64 {
        self.step
    }

    pub fn dt(&self) -> f64 {
        self.dt
    }

    pub fn params(&self) -> &MdParams {
        &self.params
    }

    /// T, Tz and K from the velocities at the current step (not half-step ones).
    pub fn observables(&self) -> Observables {
        let n = self.n() as f64;
        let (mut s2, mut s4, mut sz) = (0.0, 0.0, 0.0);
        for i in 0..self.n() {
            let v2 = self.vx[i] * self.vx[i] + self.vy[i] * self.vy[i];
            s2 += v2;
            s4 += v2 * v2;
            sz += self.vz[i] * self.vz[i];
        }
        let m2 = s2 / n;
        Observables {
            time: self.time(),
            t: 0.5 * self.mass * m2,
            tz: self.mass * sz / n,
            k: if m2 > 0.0 {
                (s4 / n) / (m2 * m2)
            } else {
                f64::NAN
            },
        }
    }

    /// Kinetic and elastic energies now (brute force over the neighbour list: for checks only).
    pub fn energy(&self) -> Energy {
        let m = self.mass;
        let inertia = m * self.law.sigma * self.law.sigma / 10.0;
        let mut e = Energy {
            translational: 0.0,
            rotational: 0.0,
            elastic: 0.0,
        };
        for i in 0..self.n() {
            e.translational +=
                0.5 * m * (self.vx[i].powi(2) + self.vy[i].powi(2) + self.vz[i].powi(2));
            e.rotational +=
                0.5 * inertia * (self.wx[i].powi(2) + self.wy[i].powi(2) + self.wz[i].powi(2));
        }
        let y = self.law.y * m;
        for p in 0..self.nl.len() {
            let (i, j) = (self.nl.pairs.i[p] as usize, self.nl.pairs.j[p] as usize);
            let dx = self.x[i] - self.x[j] + self.nl.pairs.sx[p];
            let dy = self.y[i] - self.y[j] + self.nl.pairs.sy[p];
            let dz = self.z[i] - self.z[j];
            let r = (dx * dx + dy * dy + dz * dz).sqrt();
            if r < self.law.sigma {
                e.elastic += 0.5 * y * (self.law.sigma - r).powi(2);
            }
        }
        if self.walls {
            let (zb, zt, _) = self.plates(self.step);
            for &z in &self.z {
                let r = self.law.radius;
                e.elastic +=
                    0.5 * y * ((r - (z - zb)).max(0.0).powi(2) + (r - (zt - z)).max(0.0).powi(2));
            }
        }
        e
    }

    /// A hash of the bits of positions, velocities and spins: equal digests, equal states.
    pub fn digest(&self) -> u64 {
        fnv(&[
            &self.x, &self.y, &self.z, &self.vx, &self.vy, &self.vz, &self.wx, &self.wy, &self.wz,
        ])
    }

    /// Positions, m. Wrapped into [0, L) at each neighbour rebuild; in between a coordinate may
    /// lie up to skin/2 outside.
    pub fn positions(&self) -> (&[f64], &[f64], &[f64]) {
        (&self.x, &self.y, &self.z)
    }

    /// Velocities at the current step, m/s.
    pub fn velocities(&self) -> (&[f64], &[f64], &[f64]) {
        (&self.vx, &self.vy, &self.vz)
    }

    /// Angular velocities, rad/s.
    pub fn spins(&self) -> (&[f64], &[f64], &[f64]) {
        (&self.wx, &self.wy, &self.wz)
    }

    pub fn box_size(&self) -> f64 {
        self.l
    }

    pub fn n(&self) -> usize {
        self.x.len()
    }

    pub fn mass(&self) -> f64 {
        self.mass
    }

    /// Sphere-sphere contacts now (a diagnostic: a pass over the neighbour list).
    pub fn contacts(&self) -> usize {
        (0..self.nl.len())
            .filter(|&p| {
                let (i, j) = (self.nl.pairs.i[p] as usize, self.nl.pairs.j[p] as usize);
                let dx = self.x[i] - self.x[j] + self.nl.pairs.sx[p];
                let dy = self.y[i] - self.y[j] + self.nl.pairs.sy[p];
                let dz = self.z[i] - self.z[j];
                dx * dx + dy * dy + dz * dz < self.law.sigma2
            })
            .count()
    }

    /// Pairs in the neighbour list now, and the rebuilds so far (for tuning the skin).
    pub fn neighbour_stats(&self) -> (usize, u64) {
        (self.nl.len(), self.nl.builds)
    }
}

/// What a rebuild refuses: a non-finite state, a centre through a plate, a sphere moving more
/// than sigma/10 per step.
#[derive(Debug, Clone, Copy)]
struct StateCheck {
    step: u64,
    walls: bool,
    zb: f64,
    zt: f64,
    vmax2: f64,
}

impl StateCheck {
    /// The refusal of the first refused sphere among these, numbered from `first`.
    fn first_refused(
        &self,
        first: usize,
        [x, y, z]: [&[f64]; 3],
        [vx, vy, vz]: [&[f64]; 3],
        [wx, wy, wz]: [&[f64]; 3],
    ) -> Option<MdError> {
        for i in 0..x.len() {
            let particle = first + i;
            let finite = [x[i], y[i], z[i], vx[i], vy[i], vz[i], wx[i], wy[i], wz[i]]
                .iter()
                .all(|v| v.is_finite());
            if !finite {
                return Some(MdError::NonFinite {
                    step: self.step,
                    particle,
                });
            }
            if self.walls && !(z[i] > self.zb && z[i] < self.zt) {
                return Some(MdError::BlowUp {
                    step: self.step,
                    particle,
                    reason: "its centre crossed a plate",
                });
            }
            if vx[i].powi(2) + vy[i].powi(2) + vz[i].powi(2) > self.vmax2 {
                return Some(MdError::BlowUp {
                    step: self.step,
                    particle,
                    reason: "it moves more than sigma/10 per step",
                });
            }
        }
        None
    }
}

/// Wraps horizontal coordinates (finite, checked) into [0, l).
fn wrap(x: &mut [f64], y: &mut [f64], l: f64) {
    for c in x.iter_mut().chain(y.iter_mut()) {
        if *c < 0.0 {
            *c += l;
        } else if *c >= l {
            *c -= l;
        }
        if !(0.0..l).contains(c) {
            *c = c.rem_euclid(l);
        }
    }
}

/// The drive's phase at a step.
fn phase_at(drive: &Drive, dt: f64, step: u64) -> f64 {
    drive.phase0 + drive.omega * ((step - drive.step0) as f64 * dt)
}

/// Bottom plate height, top plate height (the bottom's plus the gap `h`) and plate velocity at
/// a step.
fn plates_at(drive: &Drive, h: f64, dt: f64, step: u64) -> (f64, f64, f64) {
    let (s, c) = phase_at(drive, dt, step).sin_cos();
    let zb = drive.amplitude * s;
    (zb, zb + h, drive.amplitude * drive.omega * c)
}

/// Rows (even), columns and nearest-site distance of the most open centred-rectangular lattice
/// with at least `n` sites in a square of side `l`.
fn best_lattice(n: usize, l: f64) -> (usize, usize, f64) {
    let mut best = (2, n.div_ceil(2).max(1), 0.0);
    let mut rows = 2;
    while rows <= 2 * n + 2 {
        let cols = n.div_ceil(rows).max(1);
        let (dx, dy) = (l / cols as f64, l / rows as f64);
        // Same-row neighbours dx apart, next-row ones offset by dx/2, same column 2dy apart.
        let d = dx.min((0.25 * dx * dx + dy * dy).sqrt()).min(2.0 * dy);
        if d > best.2 {
            best = (rows, cols, d);
        }
        rows += 2;
    }
    best
}
