//! One layer's steps on a team of threads.
//!
//! Thread `t` owns a fixed contiguous run of spheres. A step is two phases and two spinning
//! barriers:
//!
//! - spheres: the kicks, the drift, gravity and the plates for the spheres it owns, and their
//!   largest displacement since the last rebuild;
//! - pairs: it walks, in list order, the pairs that touch a sphere it owns and can touch yet
//!   (its own sieve, `md::sieve`), computes each force from any sphere's state, and adds it
//!   to its own spheres only.
//!
//! A pair between two threads' spheres is computed by both (the same bits), which costs less
//! than a per-pair buffer and a second pass to gather it; each sphere still receives its pair
//! forces in increasing pair order, the serial order. When a displacement calls for it, the
//! team rebuilds the list: the checks, the wrap and the cell search of its own rows by every
//! thread, the binning and the concatenation by thread 0. The work per sphere and per pair is
//! the serial step's, element for element, and every sum has the serial order: the trajectory
//! is bit-identical for any thread count.
//!
//! Why not rayon: its fork-join parks idle workers, and waking them costs 20-30 us per region
//! on this class of machine, as much as a whole step of 10^4 spheres; the team is started once
//! per [`MdSystem::run_steps`] and spins between phases (see [`super::super::barrier`]).
//!
//! The threads share the arrays through raw pointers ([`View`]): in each phase a thread writes
//! only what it owns and reads only what nobody writes in that phase, and the barriers order
//! the phases. Thread 0 alone touches the system as a whole, and only while the others wait.
//! This is the workspace's one module allowed `unsafe` (docs/ARCHITECTURE.md says why).

#![allow(unsafe_code)]

use super::{MdError, MdSystem, StateCheck, plates_at, wrap};
use crate::md::barrier::{AbortOnPanic, Barrier};
use crate::md::kernels::{
    DriftConst, Kin, Law, Spheres, Travel, Width, add_pair, drift_blocks, pair_accel,
    touching_pairs,
};
use crate::md::neighbour::Pairs;
use crate::md::sieve::{ListView, Sieve};
use std::cell::UnsafeCell;
use std::ops::Range;
use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

/// The per-sphere arrays, in the order of [`View::sphere`].
const X: usize = 0;
const VX: usize = 3;
const WX: usize = 6;
const AX: usize = 9;
const BX: usize = 12;
const PVX: usize = 15;
const QWX: usize = 18;
const ARRAYS: usize = 21;

/// Where the arrays of a step are, taken while thread 0 holds the system alone.
#[derive(Clone, Copy)]
struct View {
    n: usize,
    sphere: [*mut f64; ARRAYS],
    origin: [*mut f64; 3],
    pairs: usize,
    pair_i: *const u32,
    pair_j: *const u32,
    shift_x: *const f64,
    shift_y: *const f64,
}

impl View {
    fn of(s: &mut MdSystem) -> View {
        let nl = &mut s.nl;
        View {
            n: s.x.len(),
            sphere: [
                s.x.as_mut_ptr(),
                s.y.as_mut_ptr(),
                s.z.as_mut_ptr(),
                s.vx.as_mut_ptr(),
                s.vy.as_mut_ptr(),
                s.vz.as_mut_ptr(),
                s.wx.as_mut_ptr(),
                s.wy.as_mut_ptr(),
                s.wz.as_mut_ptr(),
                s.ax.as_mut_ptr(),
                s.ay.as_mut_ptr(),
                s.az.as_mut_ptr(),
                s.bx.as_mut_ptr(),
                s.by.as_mut_ptr(),
                s.bz.as_mut_ptr(),
                s.pvx.as_mut_ptr(),
                s.pvy.as_mut_ptr(),
                s.pvz.as_mut_ptr(),
                s.qwx.as_mut_ptr(),
                s.qwy.as_mut_ptr(),
                s.qwz.as_mut_ptr(),
            ],
            origin: [nl.x0.as_mut_ptr(), nl.y0.as_mut_ptr(), nl.z0.as_mut_ptr()],
            pairs: nl.pairs.len(),
            pair_i: nl.pairs.i.as_ptr(),
            pair_j: nl.pairs.j.as_ptr(),
            shift_x: nl.pairs.sx.as_ptr(),
            shift_y: nl.pairs.sy.as_ptr(),
        }
    }

    /// Array `k`'s spheres `r`, to write.
    ///
    /// # Safety
    /// No other live reference may overlap: the caller owns `r` in this phase.
    #[allow(clippy::mut_from_ref)]
    unsafe fn own(&self, k: usize, r: &Range<usize>) -> &mut [f64] {
        unsafe { std::slice::from_raw_parts_mut(self.sphere[k].add(r.start), r.len()) }
    }

    /// Three consecutive arrays from `k`, spheres `r`, to write.
    ///
    /// # Safety
    /// As [`View::own`].
    #[allow(clippy::mut_from_ref)]
    unsafe fn own3(&self, k: usize, r: &Range<usize>) -> [&mut [f64]; 3] {
        unsafe { [self.own(k, r), self.own(k + 1, r), self.own(k + 2, r)] }
    }

    /// The origin (positions at the last rebuild) of spheres `r`, to write.
    ///
    /// # Safety
    /// As [`View::own`].
    #[allow(clippy::mut_from_ref)]
    unsafe fn origin3(&self, r: &Range<usize>) -> [&mut [f64]; 3] {
        self.origin
            .map(|p| unsafe { std::slice::from_raw_parts_mut(p.add(r.start), r.len()) })
    }

    /// Array `k` whole, to read.
    ///
    /// # Safety
    /// Nobody may write array `k` in this phase.
    unsafe fn all(&self, k: usize) -> &[f64] {
        unsafe { std::slice::from_raw_parts(self.sphere[k], self.n) }
    }

    /// The list and its origin, for the sieve; `build` names the list.
    ///
    /// # Safety
    /// Nobody may write the list or the origin while the view lives.
    unsafe fn list(&self, build: u64) -> ListView<'_> {
        let [x0, y0, z0] = self
            .origin
            .map(|p| unsafe { std::slice::from_raw_parts(p as *const f64, self.n) });
        unsafe {
            ListView {
                build,
                i: std::slice::from_raw_parts(self.pair_i, self.pairs),
                j: std::slice::from_raw_parts(self.pair_j, self.pairs),
                sx: std::slice::from_raw_parts(self.shift_x, self.pairs),
                sy: std::slice::from_raw_parts(self.shift_y, self.pairs),
                x0,
                y0,
                z0,
            }
        }
    }

    /// The listed pairs whose first or second sphere is in `r`, in list order.
    ///
    /// # Safety
    /// Nobody may write the list in this phase.
    unsafe fn touching(&self, r: &Range<usize>, out: &mut Vec<u32>) {
        let (pi, pj) = unsafe {
            (
                std::slice::from_raw_parts(self.pair_i, self.pairs),
                std::slice::from_raw_parts(self.pair_j, self.pairs),
            )
        };
        out.clear();
        let (lo, hi) = (r.start as u32, r.end as u32);
        for (p, (&i, &j)) in pi.iter().zip(pj).enumerate() {
            if (lo..hi).contains(&i) || (lo..hi).contains(&j) {
                out.push(p as u32);
            }
        }
    }
}

/// What the team shares. `Sync` because of the phase discipline described in the module docs.
struct Shared {
    /// Thread 0's only while the others wait at a barrier, or everyone's to read while nobody
    /// writes.
    sys: *mut MdSystem,
    /// Written by thread 0 while the others wait; copied by each after the barrier.
    view: UnsafeCell<View>,
    barrier: Barrier,
    /// Each thread's largest squared displacement of the step, as bits.
    maxd2: Vec<AtomicU64>,
    /// Each thread's first refused sphere at a rebuild.
    refused: Vec<Mutex<Option<MdError>>>,
    /// Each thread's cell rows' pairs at a rebuild.
    found: Vec<Mutex<Pairs>>,
    /// Set by a thread whose share of a rebuild failed.
    failed: AtomicBool,
}

unsafe impl Sync for Shared {}

/// Spheres (or cell rows) `t` owns: the n/threads share, its start a multiple of `align` so
/// that vector loops start aligned; the partition changes only the grouping, never an
/// element's arithmetic.
fn share(n: usize, t: usize, threads: usize, align: usize) -> Range<usize> {
    let edge = |k: usize| {
        if k == threads {
            n
        } else {
            (n * k / threads) / align * align
        }
    };
    edge(t)..edge(t + 1)
}

/// What every thread needs to run a step and a rebuild.
#[derive(Clone, Copy)]
struct Consts {
    threads: usize,
    start: u64,
    steps: u64,
    base: DriftConst,
    half_skin2: f64,
    l: f64,
    cutoff: f64,
    h: f64,
    vmax2: f64,
    width: Width,
}

impl MdSystem {
    /// [`MdSystem::run_steps`] on `self.threads` threads.
    pub(super) fn run_steps_threaded(&mut self, steps: u64) -> Result<(), MdError> {
        let threads = self.threads;
        let dt = self.dt;
        let k = Consts {
            threads,
            start: self.step,
            steps,
            base: DriftConst {
                law: self.law,
                walls: self.walls,
                g: self.gravity,
                dt,
                hdt: 0.5 * dt,
                fused: false,
                zb: 0.0,
                zt: 0.0,
                w: 0.0,
                half_skin: self.half_skin(),
                slack: self.slack(),
            },
            half_skin2: self.half_skin().powi(2),
            l: self.l,
            cutoff: self.cutoff,
            h: self.h,
            vmax2: (0.1 * self.law.sigma / dt).powi(2),
            width: self.width,
        };
        let drive = self.drive;
        let view = View::of(self);
        let shared = Shared {
            sys: self,
            view: UnsafeCell::new(view),
            barrier: Barrier::new(threads),
            maxd2: (0..threads).map(|_| AtomicU64::new(0)).collect(),
            refused: (0..threads).map(|_| Mutex::new(None)).collect(),
            found: (0..threads).map(|_| Mutex::new(Pairs::default())).collect(),
            failed: AtomicBool::new(false),
        };
        // A reference to the whole, so that the closure captures `Shared` (which is `Sync`)
        // and not its fields one by one.
        let shared = &shared;
        let worker = move |t: usize| -> Result<(), MdError> {
            let _guard = AbortOnPanic(&shared.barrier);
            let wait = || shared.barrier.wait();
            // SAFETY (every block below): the phase discipline of the module docs.
            let mut v = unsafe { *shared.view.get() };
            let r = share(v.n, t, k.threads, 8);
            let mut touching = Vec::new();
            unsafe { v.touching(&r, &mut touching) };
            // This thread's pairs that can touch yet (as the serial step's sieve, over its
            // own pairs); `build` counts the team's rebuilds in this run.
            let mut sieve = Sieve::default();
            let mut build = 0u64;
            // This thread's bounds (a block each) on how far its spheres have moved since the
            // build: any figure over half the skin is exact, so the rebuilds fall where the
            // serial step's do.
            let mut travel = Vec::new();
            let mut contacts = Vec::new();
            for s in 0..k.steps {
                let step = k.start + s + 1;
                let (zb, zt, w) = plates_at(&drive, k.h, k.base.dt, step);
                let c = DriftConst {
                    fused: s > 0,
                    zb,
                    zt,
                    w,
                    ..k.base
                };
                let d = unsafe {
                    drift_blocks(
                        k.width,
                        &c,
                        Spheres {
                            pos: v.own3(X, &r),
                            vel: v.own3(VX, &r),
                            spin: v.own3(WX, &r),
                            acc: v.own3(AX, &r),
                            ang: v.own3(BX, &r),
                            pvel: v.own3(PVX, &r),
                            pspin: v.own3(QWX, &r),
                            origin: v.origin3(&r).map(|a| &*a),
                        },
                        &mut travel,
                    )
                };
                shared.maxd2[t].store(d.to_bits(), Ordering::Relaxed);
                if !wait() {
                    return Ok(());
                }
                let m = shared
                    .maxd2
                    .iter()
                    .map(|a| f64::from_bits(a.load(Ordering::Relaxed)))
                    .fold(0.0, f64::max);
                let mut displacement = m.sqrt();
                if m > k.half_skin2 {
                    let check = StateCheck {
                        step,
                        walls: k.base.walls,
                        zb,
                        zt,
                        vmax2: k.vmax2,
                    };
                    match rebuild(shared, &k, t, &r, &check, &mut v, &mut touching) {
                        Rebuilt::Yes => {}
                        Rebuilt::Stop => return Ok(()),
                        Rebuilt::Refused(e) => return Err(e),
                    }
                    build += 1;
                    displacement = 0.0;
                    travel.fill(Travel::at_origin());
                }
                unsafe {
                    let list = v.list(build);
                    let walk = sieve.pairs(
                        &list,
                        Some(&touching),
                        k.base.law.sigma,
                        k.base.half_skin,
                        displacement,
                    );
                    own_pairs(&v, &r, &list, walk, &k.base.law, &mut contacts)
                };
                if !wait() {
                    return Ok(());
                }
            }
            unsafe {
                for a in 0..6 {
                    let (vel, acc) = (v.own(VX + a, &r), v.own(AX + a, &r));
                    for (vi, ai) in vel.iter_mut().zip(acc.iter()) {
                        *vi += k.base.hdt * ai;
                    }
                }
            }
            Ok(())
        };
        let outcome = std::thread::scope(|s| {
            for t in 1..threads {
                s.spawn(move || worker(t));
            }
            worker(0)
        });
        // The scope has joined every thread: the system is this thread's again.
        self.step = match &outcome {
            Ok(()) => k.start + steps,
            Err(MdError::NonFinite { step, .. } | MdError::BlowUp { step, .. }) => *step,
            Err(_) => self.step,
        };
        outcome
    }
}

enum Rebuilt {
    Yes,
    /// Another thread refused or failed: stop without an error of one's own.
    Stop,
    /// Thread 0's report of the first refused sphere.
    Refused(MdError),
}

/// Thread `t`'s part of a rebuild at the step `check` names; every thread calls it at the
/// same step, and comes back with the new list in `v` and its own pairs in `touching`.
#[allow(clippy::too_many_arguments)]
fn rebuild(
    shared: &Shared,
    k: &Consts,
    t: usize,
    r: &Range<usize>,
    check: &StateCheck,
    v: &mut View,
    touching: &mut Vec<u32>,
) -> Rebuilt {
    let wait = || shared.barrier.wait();
    // SAFETY (every block below): the phase discipline of the module docs.
    let own_refusal = unsafe {
        let part = |a: usize| std::slice::from_raw_parts(v.sphere[a].add(r.start), r.len());
        check.first_refused(
            r.start,
            [part(X), part(X + 1), part(X + 2)],
            [part(VX), part(VX + 1), part(VX + 2)],
            [part(WX), part(WX + 1), part(WX + 2)],
        )
    };
    if own_refusal.is_some() {
        shared.failed.store(true, Ordering::Relaxed);
    }
    *shared.refused[t].lock().unwrap_or_else(|e| e.into_inner()) = own_refusal;
    if !wait() {
        return Rebuilt::Stop;
    }
    if shared.failed.load(Ordering::Relaxed) {
        if t != 0 {
            return Rebuilt::Stop;
        }
        // The lowest-numbered refused sphere is in the lowest thread that refused one.
        let first = shared
            .refused
            .iter()
            .find_map(|m| m.lock().unwrap_or_else(|e| e.into_inner()).clone());
        return first.map_or(Rebuilt::Stop, Rebuilt::Refused);
    }
    unsafe {
        let [x, y, z] = v.own3(X, r);
        wrap(x, y, k.l);
        let [x0, y0, z0] = v.origin3(r);
        x0.copy_from_slice(x);
        y0.copy_from_slice(y);
        z0.copy_from_slice(z);
    }
    if !wait() {
        return Rebuilt::Stop;
    }
    if t == 0 {
        let sys = unsafe { &mut *shared.sys };
        sys.nl.bin(&sys.x, &sys.y, &sys.z, k.l, k.cutoff);
    }
    if !wait() {
        return Rebuilt::Stop;
    }
    {
        let sys = unsafe { &*shared.sys };
        let rows = share(sys.nl.rows(), t, k.threads, 1);
        let mut found = shared.found[t].lock().unwrap_or_else(|e| e.into_inner());
        found.clear();
        sys.nl.search(rows, k.l, k.cutoff, &mut found);
    }
    if !wait() {
        return Rebuilt::Stop;
    }
    if t == 0 {
        let sys = unsafe { &mut *shared.sys };
        sys.nl.pairs.clear();
        for part in &shared.found {
            sys.nl
                .pairs
                .extend(&part.lock().unwrap_or_else(|e| e.into_inner()));
        }
        sys.nl.finish();
        unsafe { *shared.view.get() = View::of(sys) };
    }
    if !wait() {
        return Rebuilt::Stop;
    }
    *v = unsafe { *shared.view.get() };
    unsafe { v.touching(r, touching) };
    Rebuilt::Yes
}

/// Adds to spheres `r` the forces of the pairs `walk` of `list` (those of theirs that can
/// touch yet), in list order; `contacts` is scratch for the ones that touch.
///
/// # Safety
/// The caller owns spheres `r` of the accelerations; nobody writes positions, predicted
/// velocities or the list.
unsafe fn own_pairs(
    v: &View,
    r: &Range<usize>,
    list: &ListView,
    walk: &[u32],
    law: &Law,
    contacts: &mut Vec<u32>,
) {
    let kin = unsafe {
        Kin {
            x: v.all(X),
            y: v.all(X + 1),
            z: v.all(X + 2),
            pvx: v.all(PVX),
            pvy: v.all(PVX + 1),
            pvz: v.all(PVX + 2),
            qwx: v.all(QWX),
            qwy: v.all(QWX + 1),
            qwz: v.all(QWX + 2),
        }
    };
    let (pi, pj, sx, sy) = (list.i, list.j, list.sx, list.sy);
    // As the serial step: the pairs that touch by distance first, then their law.
    touching_pairs(list, [kin.x, kin.y, kin.z], law.sigma2, walk, contacts);
    let mut acc = unsafe { v.own3(AX, r) };
    let mut ang = unsafe { v.own3(BX, r) };
    let own = |s: usize| r.contains(&s).then(|| s - r.start);
    for &p in contacts.iter() {
        let p = p as usize;
        let (i, j) = (pi[p] as usize, pj[p] as usize);
        if let Some(f) = pair_accel(law, &kin, i, j, sx[p], sy[p]) {
            if let Some(i) = own(i) {
                add_pair(&mut acc, &mut ang, i, &f, true);
            }
            if let Some(j) = own(j) {
                add_pair(&mut acc, &mut ang, j, &f, false);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::share;

    #[test]
    fn shares_tile_the_range_with_aligned_starts() {
        for n in [0, 1, 7, 8, 9, 1000, 10_001] {
            for threads in 1..=5 {
                let mut next = 0;
                for t in 0..threads {
                    let r = share(n, t, threads, 8);
                    assert_eq!(r.start, next, "n {n} threads {threads}");
                    assert!(r.start.is_multiple_of(8) && r.start <= r.end);
                    next = r.end;
                }
                assert_eq!(next, n);
            }
        }
    }
}
