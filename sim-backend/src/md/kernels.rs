//! The contact law and the per-sphere passes of a step: the arithmetic of the hot loops, kept
//! apart from the bookkeeping in [`super::system`]. Every function here is element-wise or per
//! pair, so that serial and threaded steps share it and give identical bits.

use super::sieve::ListView;

/// Contact-law constants per unit mass, hoisted out of the loops.
#[derive(Debug, Clone, Copy)]
pub(super) struct Law {
    pub(super) sigma: f64,
    pub(super) sigma2: f64,
    pub(super) radius: f64,
    pub(super) y: f64,
    pub(super) gn: f64,
    pub(super) gs: f64,
    /// Angular acceleration per unit (n x v_t): R gamma_s m / I = 5 gamma_s / sigma.
    pub(super) spin: f64,
}

/// Read-only view of what a pair force needs.
pub(super) struct Kin<'a> {
    pub(super) x: &'a [f64],
    pub(super) y: &'a [f64],
    pub(super) z: &'a [f64],
    pub(super) pvx: &'a [f64],
    pub(super) pvy: &'a [f64],
    pub(super) pvz: &'a [f64],
    pub(super) qwx: &'a [f64],
    pub(super) qwy: &'a [f64],
    pub(super) qwz: &'a [f64],
}

/// The pair law: acceleration of i (j gets its negative) and the angular acceleration both
/// spheres share, or `None` when apart.
///
/// n = (r_i - r_j)/r; contact-point velocity v_ij - R (w_i + w_j) x n; its tangential part v_t;
/// a_i = (Y (sigma - r) - gamma_n v_n) n - gamma_s v_t; the tangential force acts at -R n from
/// i and +R n from j, giving both the torque R gamma_s m (n x v_t).
#[inline(always)]
pub(super) fn pair_accel(
    law: &Law,
    k: &Kin,
    i: usize,
    j: usize,
    sx: f64,
    sy: f64,
) -> Option<[f64; 6]> {
    let dx = k.x[i] - k.x[j] + sx;
    let dy = k.y[i] - k.y[j] + sy;
    let dz = k.z[i] - k.z[j];
    let r2 = dx * dx + dy * dy + dz * dz;
    if r2 >= law.sigma2 {
        return None;
    }
    let r = r2.sqrt();
    let inv = 1.0 / r;
    let (nx, ny, nz) = (dx * inv, dy * inv, dz * inv);
    let rvx = k.pvx[i] - k.pvx[j];
    let rvy = k.pvy[i] - k.pvy[j];
    let rvz = k.pvz[i] - k.pvz[j];
    let vn = rvx * nx + rvy * ny + rvz * nz;
    let sx = k.qwx[i] + k.qwx[j];
    let sy = k.qwy[i] + k.qwy[j];
    let sz = k.qwz[i] + k.qwz[j];
    let vtx = rvx - vn * nx - law.radius * (sy * nz - sz * ny);
    let vty = rvy - vn * ny - law.radius * (sz * nx - sx * nz);
    let vtz = rvz - vn * nz - law.radius * (sx * ny - sy * nx);
    let f = law.y * (law.sigma - r) - law.gn * vn;
    Some([
        f * nx - law.gs * vtx,
        f * ny - law.gs * vty,
        f * nz - law.gs * vtz,
        law.spin * (ny * vtz - nz * vty),
        law.spin * (nz * vtx - nx * vtz),
        law.spin * (nx * vty - ny * vtx),
    ])
}

/// Appends to `out` the pairs of `walk` (pair numbers of `list`, in order) that touch at
/// positions `[x, y, z]`: the test of [`pair_accel`] on the same bits, so that the law then
/// runs only for these.
///
/// A function of its own so that its few pointers stay in registers: inside the force loop,
/// with the law's eighteen arrays live, they were reloaded from the stack for every pair.
/// (Slower, measured: vector gathers of the distances, eight pairs at a time, 0.86 times the
/// step; a branch-free append, 0.98.)
#[inline(never)]
pub(super) fn touching_pairs(
    list: &ListView,
    [x, y, z]: [&[f64]; 3],
    sigma2: f64,
    walk: &[u32],
    out: &mut Vec<u32>,
) {
    let n = x.len().min(y.len()).min(z.len());
    let np = list
        .i
        .len()
        .min(list.j.len())
        .min(list.sx.len())
        .min(list.sy.len());
    let (x, y, z) = (&x[..n], &y[..n], &z[..n]);
    let (pi, pj, sx, sy) = (&list.i[..np], &list.j[..np], &list.sx[..np], &list.sy[..np]);
    out.clear();
    out.reserve(walk.len());
    for &p in walk {
        let k = p as usize;
        let (i, j) = (pi[k] as usize, pj[k] as usize);
        let dx = x[i] - x[j] + sx[k];
        let dy = y[i] - y[j] + sy[k];
        let dz = z[i] - z[j];
        if dx * dx + dy * dy + dz * dz < sigma2 {
            out.push(p);
        }
    }
}

/// Adds a pair's force `f` (from [`pair_accel`]) to sphere `k`: the linear part with its sign
/// for the pair's `first` sphere, its negative for the second; the angular part to both.
#[inline(always)]
pub(super) fn add_pair(
    [ax, ay, az]: &mut [&mut [f64]; 3],
    [bx, by, bz]: &mut [&mut [f64]; 3],
    k: usize,
    f: &[f64; 6],
    first: bool,
) {
    if first {
        ax[k] += f[0];
        ay[k] += f[1];
        az[k] += f[2];
    } else {
        ax[k] -= f[0];
        ay[k] -= f[1];
        az[k] -= f[2];
    }
    bx[k] += f[3];
    by[k] += f[4];
    bz[k] += f[5];
}

/// What the per-sphere pass of a step needs besides the arrays.
#[derive(Debug, Clone, Copy)]
pub(super) struct DriftConst {
    pub(super) law: Law,
    pub(super) walls: bool,
    pub(super) g: f64,
    pub(super) dt: f64,
    pub(super) hdt: f64,
    pub(super) fused: bool,
    pub(super) zb: f64,
    pub(super) zt: f64,
    pub(super) w: f64,
    /// Half the skin: a run of spheres whose [`Travel`] bound stays below it needs no exact
    /// displacement check.
    pub(super) half_skin: f64,
    /// Added to a step's reach for the rounding of x += dt v: a few units in the last place
    /// of the largest coordinate.
    pub(super) slack: f64,
}

/// How far a run of spheres may have moved since the list's build, as an upper bound kept
/// between exact checks: each step adds dt times a bound on the fastest speed (from the
/// largest |v| per component, which the kicks find in passing), and only when the sum passes
/// half the skin are the positions compared with the build's. The exact check reads six
/// arrays (a fifth of the pass); the bound is a few vector maxima in loops already running.
/// Rebuilds happen at the same steps: a bound below half the skin proves no rebuild is due,
/// and any figure above it is exact.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct Travel {
    /// `None`: unknown (a fresh run, or after a non-finite state); the next step checks.
    bound: Option<f64>,
}

impl Travel {
    /// Every sphere at its place at the build (right after one).
    pub(super) fn at_origin() -> Travel {
        Travel { bound: Some(0.0) }
    }
}

/// One run of spheres' arrays for the per-sphere pass, x y z each: positions, velocities,
/// spins, accelerations, angular accelerations, predicted velocities and spins, and the
/// positions at the list's last build.
pub(super) struct Spheres<'a> {
    pub(super) pos: [&'a mut [f64]; 3],
    pub(super) vel: [&'a mut [f64]; 3],
    pub(super) spin: [&'a mut [f64]; 3],
    pub(super) acc: [&'a mut [f64]; 3],
    pub(super) ang: [&'a mut [f64]; 3],
    pub(super) pvel: [&'a mut [f64]; 3],
    pub(super) pspin: [&'a mut [f64]; 3],
    pub(super) origin: [&'a [f64]; 3],
}

/// Half kick(s), drift, predicted velocities, and the new accelerations started with gravity
/// and the plates, for one run of spheres. Returns the square of a bound on the largest
/// displacement since the last rebuild (the bound kept in `travel`, or the exact largest
/// when that bound passes half the skin: any figure above half the skin is exact), infinite
/// if any coordinate is not finite.
///
/// Written as short element-wise passes over a few arrays each, free of branches, so that they
/// vectorise; each element sees the same operations in the same order whatever the chunking.
#[inline(always)]
pub(super) fn drift_chunk(c: &DriftConst, arrays: Spheres, travel: &mut Travel) -> f64 {
    let Spheres {
        pos: [x, y, z],
        vel: [vx, vy, vz],
        spin: [wx, wy, wz],
        acc: [ax, ay, az],
        ang: [bx, by, bz],
        pvel: [pvx, pvy, pvz],
        pspin: [qwx, qwy, qwz],
        origin,
    } = arrays;
    let speed = [
        kick(c, vx, ax, pvx, Some(&mut *x)),
        kick(c, vy, ay, pvy, Some(&mut *y)),
        kick(c, vz, az, pvz, Some(&mut *z)),
    ];
    kick(c, wx, bx, qwx, None);
    kick(c, wy, by, qwy, None);
    kick(c, wz, bz, qwz, None);
    new_accel(
        c,
        z,
        [pvx, pvy, pvz],
        [qwx, qwy],
        [ax, ay, az],
        [bx, by, bz],
    );
    // |v| <= sqrt(sum of the components' largest squares); a NaN fails the comparison below.
    let vmax = speed
        .iter()
        .map(|&m| f64::from_bits(m as u64).powi(2))
        .sum::<f64>()
        .sqrt();
    if let Some(b) = travel.bound {
        let reach = b + c.dt * vmax * (1.0 + 1e-9) + c.slack;
        if reach <= c.half_skin {
            travel.bound = Some(reach);
            return reach * reach;
        }
    }
    let d2 = max_displacement([x, y, z], origin);
    travel.bound = d2.is_finite().then(|| d2.sqrt() * (1.0 + 1e-15));
    d2
}

impl<'a> Spheres<'a> {
    fn len(&self) -> usize {
        self.pos[0].len()
    }

    /// The first `mid` spheres and the rest.
    fn split_at(self, mid: usize) -> (Spheres<'a>, Spheres<'a>) {
        fn three(a: [&mut [f64]; 3], mid: usize) -> ([&mut [f64]; 3], [&mut [f64]; 3]) {
            let [(a0, b0), (a1, b1), (a2, b2)] = a.map(|v| v.split_at_mut(mid));
            ([a0, a1, a2], [b0, b1, b2])
        }
        let (pos, pos_) = three(self.pos, mid);
        let (vel, vel_) = three(self.vel, mid);
        let (spin, spin_) = three(self.spin, mid);
        let (acc, acc_) = three(self.acc, mid);
        let (ang, ang_) = three(self.ang, mid);
        let (pvel, pvel_) = three(self.pvel, mid);
        let (pspin, pspin_) = three(self.pspin, mid);
        let [(o0, p0), (o1, p1), (o2, p2)] = self.origin.map(|v| v.split_at(mid));
        (
            Spheres {
                pos,
                vel,
                spin,
                acc,
                ang,
                pvel,
                pspin,
                origin: [o0, o1, o2],
            },
            Spheres {
                pos: pos_,
                vel: vel_,
                spin: spin_,
                acc: acc_,
                ang: ang_,
                pvel: pvel_,
                pspin: pspin_,
                origin: [p0, p1, p2],
            },
        )
    }
}

/// Spheres per block of the per-sphere pass: a block's 24 arrays (192 kB) stay in the second
/// level cache from the pass's first loop to its last, where a whole layer of 10^4 spheres
/// (1.9 MB) would stream from the third level once per loop (1.04-1.07 times the step at
/// N = 10^4; the same at N = 1000, one block).
pub(super) const BLOCK: usize = 1024;

/// [`drift`] over `arrays` block by block ([`BLOCK`]), `travel` holding a bound for each
/// block (set to unknown if the block count changed). Returns the largest of the blocks'
/// figures: any figure above half the skin is exact, as [`drift_chunk`]'s.
pub(super) fn drift_blocks(
    width: Width,
    c: &DriftConst,
    mut arrays: Spheres,
    travel: &mut Vec<Travel>,
) -> f64 {
    let blocks = arrays.len().div_ceil(BLOCK).max(1);
    if travel.len() != blocks {
        travel.clear();
        travel.resize(blocks, Travel::default());
    }
    let mut top = 0.0f64;
    for t in travel.iter_mut() {
        let mid = BLOCK.min(arrays.len());
        let (block, rest) = arrays.split_at(mid);
        arrays = rest;
        let d = drift(width, c, block, t);
        // A NaN (never returned: non-finite states read as infinite) would win too.
        if d > top || d.is_nan() {
            top = d;
        }
    }
    top
}

/// Which vector width the per-sphere pass runs at: the build's baseline (x86-64-v3, four
/// doubles), or AVX-512 (eight) where the CPU has it. The pass is element-wise, IEEE
/// arithmetic without fused multiply-adds either way, so both give the same bits (tested).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Width {
    Baseline,
    #[cfg(target_arch = "x86_64")]
    Avx512,
}

impl Width {
    /// The widest this CPU runs.
    pub(super) fn detect() -> Width {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512vl")
            && std::arch::is_x86_feature_detected!("avx512dq")
        {
            return Width::Avx512;
        }
        Width::Baseline
    }
}

/// [`drift_chunk`] at `width`.
#[inline]
pub(super) fn drift(width: Width, c: &DriftConst, arrays: Spheres, travel: &mut Travel) -> f64 {
    match width {
        Width::Baseline => drift_chunk(c, arrays, travel),
        // SAFETY: `Width::Avx512` is made only by `Width::detect`, on a CPU that has the
        // features `drift_avx512` is compiled for: calling it is then defined.
        #[cfg(target_arch = "x86_64")]
        #[allow(unsafe_code)]
        Width::Avx512 => unsafe { drift_avx512(c, arrays, travel) },
    }
}

/// The same pass compiled for AVX-512: eight lanes and mask registers for the plates' selects,
/// full width on the cores that have it (docs/MD.md, "Performance notes").
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl,avx512dq")]
fn drift_avx512(c: &DriftConst, arrays: Spheres, travel: &mut Travel) -> f64 {
    drift_chunk(c, arrays, travel)
}

/// v += dt/2 a (twice when fused), x += dt v, predicted v~ = v + dt/2 a. With `x`, returns
/// the largest |v| moved with, as bits (an integer maximum, which vectorises; a NaN lies above
/// every number); without, 0.
#[inline(always)]
pub(super) fn kick(
    c: &DriftConst,
    v: &mut [f64],
    a: &[f64],
    pred: &mut [f64],
    x: Option<&mut [f64]>,
) -> i64 {
    let n = v.len();
    let (a, pred) = (&a[..n], &mut pred[..n]);
    let (hdt, dt) = (c.hdt, c.dt);
    // One pass per component (each loop monomorphic, so it vectorises) instead of one per
    // update: the arrays stream through the cache once.
    match (x, c.fused) {
        (Some(x), true) => {
            let x = &mut x[..n];
            let mut top = 0i64;
            for i in 0..n {
                let vi = (v[i] + hdt * a[i]) + hdt * a[i];
                v[i] = vi;
                pred[i] = vi + hdt * a[i];
                x[i] += dt * vi;
                top = top.max(vi.abs().to_bits() as i64);
            }
            top
        }
        (Some(x), false) => {
            let x = &mut x[..n];
            let mut top = 0i64;
            for i in 0..n {
                let vi = v[i] + hdt * a[i];
                v[i] = vi;
                pred[i] = vi + hdt * a[i];
                x[i] += dt * vi;
                top = top.max(vi.abs().to_bits() as i64);
            }
            top
        }
        (None, true) => {
            for i in 0..n {
                let vi = (v[i] + hdt * a[i]) + hdt * a[i];
                v[i] = vi;
                pred[i] = vi + hdt * a[i];
            }
            0
        }
        (None, false) => {
            for i in 0..n {
                let vi = v[i] + hdt * a[i];
                v[i] = vi;
                pred[i] = vi + hdt * a[i];
            }
            0
        }
    }
}

/// Accelerations of gravity and the plates at the predicted velocities (the plates' law: the
/// pair law with the sphere's own mass, the plate's velocity in v_n, the contact point R below
/// the centre for the bottom plate, n = +z, and above it for the top one, n = -z).
#[inline(always)]
pub(super) fn new_accel(
    c: &DriftConst,
    z: &[f64],
    [pvx, pvy, pvz]: [&[f64]; 3],
    [qwx, qwy]: [&[f64]; 2],
    [ax, ay, az]: [&mut [f64]; 3],
    [bx, by, bz]: [&mut [f64]; 3],
) {
    let n = z.len();
    let (pvx, pvy, pvz, qwx, qwy) = (&pvx[..n], &pvy[..n], &pvz[..n], &qwx[..n], &qwy[..n]);
    let (ax, ay, az, bx, by, bz) = (
        &mut ax[..n],
        &mut ay[..n],
        &mut az[..n],
        &mut bx[..n],
        &mut by[..n],
        &mut bz[..n],
    );
    bz.fill(0.0);
    if !c.walls {
        ax.fill(0.0);
        ay.fill(0.0);
        az.fill(-c.g);
        bx.fill(0.0);
        by.fill(0.0);
        return;
    }
    let Law {
        radius: r,
        y,
        gn,
        gs,
        spin,
        ..
    } = c.law;
    for i in 0..n {
        let ob = r - (z[i] - c.zb);
        let ot = r - (c.zt - z[i]);
        let (inb, intop) = (ob > 0.0, ot > 0.0);
        let rel = pvz[i] - c.w;
        // Bottom: v_c = (vx - R wy, vy + R wx); top: (vx + R wy, vy - R wx).
        let (bxv, byv) = (pvx[i] - r * qwy[i], pvy[i] + r * qwx[i]);
        let (txv, tyv) = (pvx[i] + r * qwy[i], pvy[i] - r * qwx[i]);
        let fx = if inb { -(gs * bxv) } else { 0.0 };
        let fy = if inb { -(gs * byv) } else { 0.0 };
        let fz = if inb { y * ob - gn * rel } else { 0.0 };
        let sx = if inb { -(spin * byv) } else { 0.0 };
        let sy = if inb { spin * bxv } else { 0.0 };
        ax[i] = if intop { fx - gs * txv } else { fx };
        ay[i] = if intop { fy - gs * tyv } else { fy };
        az[i] = (if intop { fz - (y * ot + gn * rel) } else { fz }) - c.g;
        bx[i] = if intop { sx + spin * tyv } else { sx };
        by[i] = if intop { sy - spin * txv } else { sy };
    }
}

/// Largest squared displacement from `origin`; infinite when a coordinate is not finite.
///
/// The maximum is taken over the distances' bit patterns as unsigned integers: for the
/// non-negative doubles a sum of squares gives, that order is the numbers' order, an infinite
/// distance lies above every finite one and a NaN (of either sign) above that, so one integer
/// maximum, which compiles to full-width vector code, finds both the largest distance (the same
/// bits as a float maximum) and a non-finite state. (Float maxima with a separate finiteness
/// flag left the loop partly scalar: a fifth of the per-sphere pass.)
#[inline(always)]
pub(super) fn max_displacement([x, y, z]: [&mut [f64]; 3], [x0, y0, z0]: [&[f64]; 3]) -> f64 {
    let n = x.len();
    let (x, y, z, x0, y0, z0) = (&x[..n], &y[..n], &z[..n], &x0[..n], &y0[..n], &z0[..n]);
    let mut top = 0u64;
    for i in 0..n {
        let (dx, dy, dz) = (x[i] - x0[i], y[i] - y0[i], z[i] - z0[i]);
        top = top.max((dx * dx + dy * dy + dz * dz).to_bits());
    }
    if top >= f64::INFINITY.to_bits() {
        f64::INFINITY
    } else {
        f64::from_bits(top)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(x: &[f64], y: &[f64], z: &[f64]) -> f64 {
        let zero = vec![0.0; x.len()];
        let (mut x, mut y, mut z) = (x.to_vec(), y.to_vec(), z.to_vec());
        max_displacement([&mut x, &mut y, &mut z], [&zero, &zero, &zero])
    }

    /// The integer maximum over bit patterns is the float maximum, over any length (the
    /// vector body and its scalar tail), and any non-finite coordinate, anywhere, reads as
    /// infinite.
    #[test]
    fn largest_displacement_and_non_finite_states() {
        for n in [1, 7, 8, 9, 33] {
            let x: Vec<f64> = (0..n).map(|i| ((i * 37) % 11) as f64 * 1e-3).collect();
            let y: Vec<f64> = (0..n).map(|i| -(((i * 13) % 5) as f64) * 2e-3).collect();
            let z = vec![1e-4; n];
            let expect = (0..n)
                .map(|i| x[i] * x[i] + y[i] * y[i] + z[i] * z[i])
                .fold(0.0, f64::max);
            assert_eq!(run(&x, &y, &z), expect, "n = {n}");
            for bad in [f64::NAN, -f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e200] {
                for at in [0, n / 2, n - 1] {
                    let mut x = x.clone();
                    x[at] = bad;
                    assert_eq!(run(&x, &y, &z), f64::INFINITY, "n = {n}, {bad} at {at}");
                }
            }
        }
        assert_eq!(run(&[], &[], &[]), 0.0);
    }

    /// A run of spheres' arrays, owned: x y z of each of [`Spheres`]' eight.
    struct Owned([Vec<f64>; 24]);

    impl Owned {
        fn view(&mut self) -> Spheres<'_> {
            let mut it = self.0.iter_mut().map(|v| v.as_mut_slice());
            let mut three = || [(); 3].map(|_| it.next().expect("24 arrays"));
            let (pos, vel, spin, acc, ang, pvel, pspin) = (
                three(),
                three(),
                three(),
                three(),
                three(),
                three(),
                three(),
            );
            let origin = three().map(|a| &*a);
            Spheres {
                pos,
                vel,
                spin,
                acc,
                ang,
                pvel,
                pspin,
                origin,
            }
        }

        fn exact(&mut self) -> f64 {
            let Spheres { pos, origin, .. } = self.view();
            max_displacement(pos, origin)
        }
    }

    /// The travel bound is never below the exact largest displacement, is exact whenever it
    /// says half the skin is passed (so rebuilds fall on the same steps), spares most exact
    /// checks, and reads a NaN velocity as infinite travel.
    #[test]
    fn travel_bound_covers_the_displacement_and_is_exact_past_half_the_skin() {
        let n = 37;
        let law = Law {
            sigma: 1e-3,
            sigma2: 1e-6,
            radius: 5e-4,
            y: 1e8,
            gn: 1e3,
            gs: 1e2,
            spin: 1e5,
        };
        let c = DriftConst {
            law,
            walls: false,
            g: 9.81,
            dt: 1e-5,
            hdt: 5e-6,
            fused: true,
            zb: 0.0,
            zt: 1.6e-3,
            w: 0.0,
            half_skin: 7.5e-5,
            slack: 1e-18,
        };
        let mut s = Owned(std::array::from_fn(|k| {
            (0..n)
                .map(|i| match k {
                    // Velocities of either sign up to 0.2 m/s, the positions at the origin.
                    3..=5 => 0.2 * (((i * 7 + k * 13) % 17) as f64 / 8.0 - 1.0),
                    _ => 0.0,
                })
                .collect()
        }));
        let mut travel = Travel::at_origin();
        let (mut passed, mut checked) = (0, 0);
        for step in 0..400 {
            let said = drift_chunk(&c, s.view(), &mut travel);
            let exact = s.exact();
            assert!(said >= exact, "step {step}: {said} < {exact}");
            if said > c.half_skin * c.half_skin {
                assert_eq!(said, exact, "step {step}");
                passed += 1;
                // As after a rebuild: the origin moves to the positions.
                for k in 0..3 {
                    s.0[21 + k] = s.0[k].clone();
                }
                travel = Travel::at_origin();
            }
            if said == exact {
                checked += 1;
            }
        }
        assert!(passed >= 5, "half the skin passed {passed} times");
        assert!(checked < 200, "{checked} exact checks in 400 steps");
        s.0[4][3] = f64::NAN;
        assert_eq!(drift_chunk(&c, s.view(), &mut travel), f64::INFINITY);
    }
}
