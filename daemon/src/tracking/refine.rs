//! The per-feature pixel work of the locator: a window of the frame around a feature, the
//! integer-mask centroid, the neighbour-corrected soft-mask centroid and the moments.
//!
//! Every kernel reads a [`Patch`], a square window of `raw - background` copied once per
//! feature into rows padded to whole vector lanes. Pixel coordinates inside it are small
//! numbers, so the kernels work in `f32` (exact to well below 1e-3 px), over a block of
//! whole rows as one flat array with the pixels' coordinates beside it, eight lanes at a
//! time ([`super::lanes`]). Results depend only on the feature and the frame, never on
//! threads.

use super::lanes::{self, LANES, Ramp};
use rayon::prelude::*;

/// The soft mask of the centroids: a pixel at distance r from the centre weighs 1 inside
/// `outer - 1`, 0 outside `outer`, and in between falls linearly in r² (not in r: no square
/// root per pixel, and any radially symmetric weight centres a symmetric sphere alike). The
/// edge anti-aliased over a pixel keeps positions from locking to the pixel grid.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct SoftMask {
    outer: f32,
    ramp: Ramp,
}

impl SoftMask {
    pub fn new(outer: f32) -> Self {
        SoftMask {
            outer,
            ramp: Ramp {
                outer2: outer * outer,
                inv: 1.0 / (2.0 * outer - 1.0),
            },
        }
    }

    /// The weight at squared distance `r2`.
    #[inline]
    pub fn weight(&self, r2: f32) -> f32 {
        self.ramp.weight(r2)
    }
}

/// The raw frame as the refinement reads it.
pub(super) struct Frame<'a> {
    pub px: &'a [u16],
    pub w: usize,
    pub h: usize,
    pub bg: f32,
}

impl Frame<'_> {
    #[inline]
    pub fn val(&self, x: usize, y: usize) -> f32 {
        f32::from(self.px[y * self.w + x]) - self.bg
    }
}

/// A `(2 half + 1)`-row window of `raw - background` centred on an integer pixel, rows
/// padded to a whole number of lanes with the frame's own next pixels (or 0 past its edge);
/// the kernels give those no weight.
#[derive(Debug, Clone, Default)]
pub(super) struct Patch {
    half: usize,
    /// Row stride: `2 half + 1` rounded up to whole lanes.
    stride: usize,
    /// Frame coordinates of the patch's pixel (0, 0).
    ox: i64,
    oy: i64,
    data: Vec<f32>,
    /// The column and row coordinates of every pixel, row after row: the soft-mask loops
    /// run over a block of whole rows as one flat array, with no work per row.
    flat_x: Vec<f32>,
    flat_y: Vec<f32>,
}

impl Patch {
    pub fn new(half: usize) -> Self {
        let stride = (2 * half + 1).div_ceil(LANES) * LANES;
        Patch {
            half,
            stride,
            ox: 0,
            oy: 0,
            data: vec![0.0; stride * (2 * half + 1)],
            flat_x: (0..stride * (2 * half + 1))
                .map(|k| (k % stride) as f32)
                .collect(),
            flat_y: (0..stride * (2 * half + 1))
                .map(|k| (k / stride) as f32)
                .collect(),
        }
    }

    fn rows(&self) -> usize {
        2 * self.half + 1
    }

    #[cfg(test)]
    fn row(&self, r: usize) -> &[f32] {
        &self.data[r * self.stride..(r + 1) * self.stride]
    }

    /// Copies the window centred on `(cx, cy)`.
    pub fn load(&mut self, f: &Frame, cx: i64, cy: i64) {
        let (s, half) = (self.stride, self.half as i64);
        self.ox = cx - half;
        self.oy = cy - half;
        let inside_x = self.ox >= 0 && self.ox as usize + s <= f.w;
        for r in 0..self.rows() {
            let fy = self.oy + r as i64;
            let row = &mut self.data[r * s..(r + 1) * s];
            if fy < 0 || fy >= f.h as i64 {
                row.fill(0.0);
                continue;
            }
            let src = &f.px[fy as usize * f.w..(fy as usize + 1) * f.w];
            if inside_x {
                let src = &src[self.ox as usize..self.ox as usize + s];
                lanes::convert(src, row, f.bg);
            } else {
                for (k, d) in row.iter_mut().enumerate() {
                    let fx = self.ox + k as i64;
                    *d = if fx >= 0 && fx < f.w as i64 {
                        f32::from(src[fx as usize]) - f.bg
                    } else {
                        0.0
                    };
                }
            }
        }
    }

    /// Asks the cache for the frame's lines that [`Self::load`] at `(cx, cy)` will read,
    /// and returns at once: the lines arrive while the feature before is refined. The
    /// frame (2 MB at 1024 px) does not stay in a core's own cache, and without this each
    /// load waits for its rows.
    pub fn prefetch(&self, f: &Frame, cx: i64, cy: i64) {
        let half = self.half as i64;
        let xa = (cx - half).clamp(0, f.w as i64 - 1) as usize;
        let xb = (cx - half + self.stride as i64 - 1).clamp(0, f.w as i64 - 1) as usize;
        for r in 0..self.rows() as i64 {
            let fy = (cy - half + r).clamp(0, f.h as i64 - 1) as usize;
            lanes::prefetch(&f.px[fy * f.w + xa]);
            lanes::prefetch(&f.px[fy * f.w + xb]);
        }
    }

    /// `(x, y)` in frame pixels, relative to the patch origin.
    fn local(&self, x: f64, y: f64) -> (f32, f32) {
        ((x - self.ox as f64) as f32, (y - self.oy as f64) as f32)
    }

    /// Rows a disc of radius `outer` about local `y` touches.
    fn rows_of(&self, y: f32, outer: f32) -> std::ops::RangeInclusive<usize> {
        let a = (y - outer).ceil().max(0.0) as usize;
        let b = ((y + outer).floor().max(0.0) as usize).min(self.rows() - 1);
        a..=b
    }

    /// The flat block of whole rows a disc of radius `outer` about local `y` touches: the
    /// pixels, and their column and row coordinates.
    fn block(&self, y: f32, outer: f32) -> (&[f32], &[f32], &[f32]) {
        let rows = self.rows_of(y, outer);
        let range = rows.start() * self.stride..(rows.end() + 1) * self.stride;
        (
            &self.data[range.clone()],
            &self.flat_x[range.clone()],
            &self.flat_y[range],
        )
    }

    /// [`Self::soft_sums`], and the sums of [`moments`] at the same centre.
    fn soft_and_moment_sums(&self, x: f32, y: f32, mask: SoftMask) -> [f32; 6] {
        let (vs, xs, ys) = self.block(y, mask.outer);
        lanes::soft_and_moment_sums(vs, xs, ys, x, y, mask.ramp)
    }

    /// Soft-mask sums about local `(x, y)`: `(sum w v, sum w v dx, sum w v dy)`.
    fn soft_sums(&self, x: f32, y: f32, mask: SoftMask) -> (f32, f32, f32) {
        let (vs, xs, ys) = self.block(y, mask.outer);
        let [s, sx, sy] = lanes::soft_sums(vs, xs, ys, x, y, mask.ramp);
        (s, sx, sy)
    }
}

/// trackpy's `refine_com` on `raw - background` (negative samples count as 0), starting at
/// the peak `(cx, cy)` the patch is centred on: the centroid over the integer disc of
/// radius `rmi` about an integer centre, moved by whole pixels while the offset exceeds
/// 0.5 px (at most 10 moves, and at most 2 px from the peak, so a touching neighbour cannot
/// draw it onto itself, nor closer than `m` to the frame's edges). Returns `(x, y, mass)`.
pub(super) fn integer_centroid(p: &Patch, rmi: usize, f: &Frame, m: i64) -> (f64, f64, f64) {
    let c = p.half as i64;
    let (x0, y0) = (p.ox + c, p.oy + c);
    let (wmax, hmax) = (f.w as i64 - 1 - m, f.h as i64 - 1 - m);
    let r2 = (rmi * rmi) as f32;
    // Offsets of the mask centre from the patch centre, at most 2 px (the patch holds it).
    let (mut mx, mut my) = (0i64, 0i64);
    let mut result = (x0 as f64, y0 as f64, 0.0);
    for _ in 0..10 {
        let (cx, cy) = (c + mx, c + my);
        let (vs, xs, ys) = p.block(cy as f32, rmi as f32);
        let (fx, fy) = (cx as f32, cy as f32);
        let [s, sx, sy] = lanes::disc_sums(vs, xs, ys, fx, fy, r2);
        let (cx, cy) = (x0 + mx, y0 + my);
        if s <= 0.0 {
            return (cx as f64, cy as f64, 0.0);
        }
        let (ox, oy) = (f64::from(sx / s), f64::from(sy / s));
        result = (cx as f64 + ox, cy as f64 + oy, f64::from(s));
        if ox.abs() <= 0.5 && oy.abs() <= 0.5 {
            break;
        }
        let nx = (cx + ox.round() as i64)
            .clamp(m, wmax)
            .clamp(x0 - 2, x0 + 2);
        let ny = (cy + oy.round() as i64)
            .clamp(m, hmax)
            .clamp(y0 - 2, y0 + 2);
        if (nx, ny) == (cx, cy) {
            break;
        }
        (mx, my) = (nx - x0, ny - y0);
    }
    result
}

/// The mean radial profile of `raw - background` about a sphere, measured on the frame
/// itself, so that it fits discs, Gaussian spots or whatever the lighting makes. Kept as a
/// table over r², so that evaluating it needs no square root.
pub(super) struct Profile {
    inv_bin2: f32,
    by_r2: Vec<f32>,
    /// Past this (px²) the profile is 0.
    extent2: f32,
    /// A neighbour's light in the soft mask, by the distance `d` of its centre from the
    /// mask's: `mass[k]` is the integral of `w(|p|) P(|p - D|)` and `lever[k]` that of
    /// `w(|p|) P(|p - D|) (p . D / d)`, at `d = k * PAIR_STEP`. Integrals, not pixel sums,
    /// so that one table serves every sub-pixel placement: the pixel sums of the same model
    /// differ from them by the aliasing of two edges a pixel wide on a small overlap, at
    /// most about 1 % of a sphere's own light at contact (see the test below), and that
    /// averages out over placements.
    mass: Vec<f32>,
    lever: Vec<f32>,
    /// `mass` at distance 0: the profile's own light in the mask. A feature's light in the
    /// mask over this is its scale.
    own: f32,
}

/// Distance step of the neighbour tables, px.
const PAIR_STEP: f32 = 0.125;
/// Sample spacing of the integrals behind them, px.
const PAIR_SAMPLE: f32 = 1.0 / 3.0;

/// Radial bins of the estimate, px; bins of the r² table, px².
const PROFILE_BIN: f32 = 0.25;
const PROFILE_BIN2: f32 = 0.125;

/// Features the profile is averaged over: each 0.25 px bin from r = 1 px on holds more
/// than a hundred pixels; 150 features cost 0.8 ms more per lab frame (of two estimates)
/// for the same rms error.
const PROFILE_FEATURES: usize = 75;

impl Profile {
    /// Averages, over up to [`PROFILE_FEATURES`] features spread over the frame, the pixels
    /// within `extent` that lie in their own feature's Voronoi cell by a 1 px margin, so
    /// neighbours' light hardly enters, less what enters as a `prior` estimate models it
    /// (with the features' scales); then tabulates the neighbours' light in `mask`, from
    /// 3 px inside the frame's `closest` pair distance on.
    #[allow(clippy::too_many_arguments)]
    pub fn estimate<'n>(
        f: &Frame,
        pos: &[[f64; 2]],
        nbrs: impl Fn(usize) -> &'n [u32] + Sync,
        extent: f32,
        mask: SoftMask,
        closest: f32,
        prior: Option<(&Profile, &[f32])>,
    ) -> Profile {
        let nbins = (extent / PROFILE_BIN).ceil() as usize + 2;
        let e = f64::from(extent);
        let step = pos.len().div_ceil(PROFILE_FEATURES).max(1);
        let picked: Vec<usize> = (0..pos.len()).step_by(step).collect();
        // Fixed groups of features, summed in order: the same sums on any number of threads.
        let groups: Vec<(Vec<f64>, Vec<u32>)> = picked
            .par_chunks(16)
            .map(|group| {
                let mut sum = vec![0.0f64; nbins];
                let mut cnt = vec![0u32; nbins];
                let mut near: Vec<(f32, f32, f32)> = Vec::new();
                for &i in group {
                    let [x, y] = pos[i];
                    let xa = (x - e).ceil().max(0.0) as usize;
                    let xb = ((x + e).floor().max(0.0) as usize).min(f.w - 1);
                    let ya = (y - e).ceil().max(0.0) as usize;
                    let yb = ((y + e).floor().max(0.0) as usize).min(f.h - 1);
                    near.clear();
                    near.extend(nbrs(i).iter().map(|&j| {
                        let q = pos[j as usize];
                        let sj = prior.map_or(0.0, |p| p.1[j as usize]);
                        ((q[0] - x) as f32, (q[1] - y) as f32, sj)
                    }));
                    for py in ya..=yb {
                        let dy = (py as f64 - y) as f32;
                        for px in xa..=xb {
                            let dx = (px as f64 - x) as f32;
                            let r2 = dx * dx + dy * dy;
                            if r2 >= extent * extent {
                                continue;
                            }
                            let r = r2.sqrt();
                            let lim = (r + 1.0) * (r + 1.0);
                            let own = near
                                .iter()
                                .all(|&(qx, qy, _)| (dx - qx).powi(2) + (dy - qy).powi(2) > lim);
                            if own {
                                let mut v = f.val(px, py);
                                if let Some((p, _)) = prior {
                                    for &(qx, qy, sj) in &near {
                                        v -= sj * p.at_r2((dx - qx).powi(2) + (dy - qy).powi(2));
                                    }
                                }
                                let k = (r / PROFILE_BIN).round() as usize;
                                sum[k] += f64::from(v);
                                cnt[k] += 1;
                            }
                        }
                    }
                }
                (sum, cnt)
            })
            .collect();
        let mut sum = vec![0.0f64; nbins];
        let mut cnt = vec![0u32; nbins];
        for (gs, gc) in &groups {
            sum.iter_mut().zip(gs).for_each(|(a, b)| *a += b);
            cnt.iter_mut().zip(gc).for_each(|(a, b)| *a += b);
        }
        let mut radial: Vec<f32> = sum
            .iter()
            .zip(&cnt)
            .map(|(&s, &c)| {
                if c > 0 {
                    (s / f64::from(c)) as f32
                } else {
                    f32::NAN
                }
            })
            .collect();
        // Bins no pixel fell in take the previous bin's value; the profile ends at 0.
        let mut last = 0.0;
        for v in radial.iter_mut() {
            if v.is_nan() {
                *v = last;
            }
            last = *v;
        }
        let nr = radial.len();
        radial[nr - 1] = 0.0;
        let at_r = |r: f32| {
            let t = r / PROFILE_BIN;
            let k = (t as usize).min(nr - 2);
            let fr = (t - k as f32).min(1.0);
            radial[k] + fr * (radial[k + 1] - radial[k])
        };
        let extent2 = extent * extent;
        let n2 = (extent2 / PROFILE_BIN2).ceil() as usize + 2;
        let by_r2 = (0..n2)
            .map(|k| {
                let r2 = k as f32 * PROFILE_BIN2;
                if r2 >= extent2 { 0.0 } else { at_r(r2.sqrt()) }
            })
            .collect();
        let mut profile = Profile {
            inv_bin2: 1.0 / PROFILE_BIN2,
            by_r2,
            extent2,
            mass: Vec::new(),
            lever: Vec::new(),
            own: 0.0,
        };
        profile.tabulate_pairs(mask, closest);
        profile
    }

    /// Fills the neighbour tables for a soft mask of radius `outer`, by the midpoint rule
    /// on a [`PAIR_SAMPLE`] grid over the mask, from 3 px inside the `closest` neighbour
    /// distance of the frame on (the short distances cost the most: every sample sees the
    /// neighbour; below that the table holds its first value).
    fn tabulate_pairs(&mut self, mask: SoftMask, closest: f32) {
        let outer = mask.outer;
        // A grid of `2 half` samples a side, centred on the mask, over it.
        let half = (outer / PAIR_SAMPLE).ceil() as usize;
        let at = |a: usize| (a as f32 + 0.5 - half as f32) * PAIR_SAMPLE;
        let h2 = PAIR_SAMPLE * PAIR_SAMPLE;
        // The mask's samples: (x, |p|², weight * area). With the neighbour on the x axis
        // the integrands are even in y, so only the samples at y > 0, twice over.
        let samples: Vec<(f32, f32, f32)> = (0..2 * half)
            .flat_map(|a| (half..2 * half).map(move |b| (a, b)))
            .filter_map(|(a, b)| {
                let (x, y) = (at(a), at(b));
                let r2 = x * x + y * y;
                let wgt = mask.weight(r2);
                (wgt > 0.0).then_some((x, r2, 2.0 * wgt * h2))
            })
            .collect();
        let ext = self.extent();
        let nd = ((outer + ext) / PAIR_STEP).ceil() as usize + 2;
        // With the neighbour at (d, 0) only samples with x > d - extent see its light:
        // sorted by decreasing x, each distance stops at the first that cannot.
        let mut samples = samples;
        samples.sort_by(|a, b| b.0.total_cmp(&a.0));
        let integrals = |d: f32| {
            let (mut m, mut l) = (0.0f64, 0.0f64);
            for &(x, r2, wa) in samples.iter().take_while(|s| s.0 > d - ext) {
                let v = wa * self.at_r2(r2 - 2.0 * x * d + d * d);
                m += f64::from(v);
                l += f64::from(v * x);
            }
            (m as f32, l as f32)
        };
        let own = integrals(0.0).0;
        let k_lo = (((closest - 3.0).max(0.0) / PAIR_STEP) as usize).min(nd - 2);
        // Each distance on its own (in parallel inside the locator's pool): the same values
        // on any number of threads.
        let table: Vec<(f32, f32)> = (k_lo..nd)
            .into_par_iter()
            .map(|k| integrals(k as f32 * PAIR_STEP))
            .collect();
        let (mut mass, mut lever) = (vec![table[0].0; k_lo], vec![table[0].1; k_lo]);
        mass.extend(table.iter().map(|t| t.0));
        lever.extend(table.iter().map(|t| t.1));
        self.own = own;
        self.mass = mass;
        self.lever = lever;
        *self.mass.last_mut().expect("at least two distances") = 0.0;
        *self.lever.last_mut().expect("at least two distances") = 0.0;
    }

    /// The neighbour tables at distance `d`: (light in the mask, its lever along the
    /// direction to the neighbour).
    #[inline]
    fn pair(&self, d: f32) -> (f32, f32) {
        let t = d * (1.0 / PAIR_STEP);
        let k = (t as usize).min(self.mass.len() - 2);
        let fr = (t - k as f32).min(1.0);
        let (m0, m1) = (self.mass[k], self.mass[k + 1]);
        let (l0, l1) = (self.lever[k], self.lever[k + 1]);
        (m0 + fr * (m1 - m0), l0 + fr * (l1 - l0))
    }

    /// Distance beyond which a neighbour's light does not reach the mask, px.
    fn pair_reach(&self) -> f32 {
        (self.mass.len() - 1) as f32 * PAIR_STEP
    }

    #[inline]
    fn at_r2(&self, r2: f32) -> f32 {
        if r2 >= self.extent2 {
            return 0.0;
        }
        let t = r2 * self.inv_bin2;
        let k = t as usize;
        let fr = t - k as f32;
        let (a, b) = (self.by_r2[k], self.by_r2[k + 1]);
        a + fr * (b - a)
    }

    pub fn extent(&self) -> f32 {
        self.extent2.sqrt()
    }
}

/// Steps below this many tolerances end the centroid iteration (see its loop).
const STEP_MARGIN: f32 = 3.0;

/// What the corrected centroid needs besides the patch.
pub(super) struct Corrected<'a> {
    pub profile: &'a Profile,
    pub mask: SoftMask,
    /// Frame coordinates a centre must stay within: `[lo, hi]` per axis.
    pub bounds: ([f64; 2], [f64; 2]),
}

impl Corrected<'_> {
    /// The soft-mask centroid of `raw - background` less the neighbours' modelled light
    /// (their scale times the profile, at their positions `nbrs`), starting at `start`
    /// (within 1/2 px of the patch centre), iterated until a step is below `tolerance` px,
    /// at most 1 px from `start`. Returns the position and the feature's own scale (its
    /// light in the mask over the profile's), for its neighbours' next sweep; and with
    /// `with_moments`, [`moments`] about the centre of the last pass (a step of a few
    /// tolerances before the position returned, which moves them by its square: the
    /// same pass gives both, where a pass of their own at the end cost 6 % of the
    /// sweeps).
    pub fn centroid(
        &self,
        p: &Patch,
        start: [f64; 2],
        nbrs: impl Iterator<Item = ([f64; 2], f32)>,
        near: &mut Vec<(f32, f32, f32)>,
        tolerance: f32,
        with_moments: bool,
    ) -> ([f64; 2], f32, Option<(f64, f64, f64)>) {
        let (x0, y0) = p.local(start[0], start[1]);
        // Neighbours whose light can reach the mask wherever it moves (1 px per axis).
        let reach = self.profile.pair_reach();
        let reach2 = reach * reach;
        let far = (reach + std::f32::consts::SQRT_2).powi(2);
        near.clear();
        near.extend(nbrs.filter_map(|(q, sj)| {
            let (qx, qy) = p.local(q[0], q[1]);
            ((qx - x0).powi(2) + (qy - y0).powi(2) < far).then_some((qx, qy, sj))
        }));
        let (lx, ly) = p.local(self.bounds.0[0], self.bounds.0[1]);
        let (hx, hy) = p.local(self.bounds.1[0], self.bounds.1[1]);
        // Within 1 px of the start and inside the bounds, or at the bound nearest a start
        // more than 1 px outside them (a sphere cut by the frame's edge can draw the
        // integer mask there).
        let span = |l: f32, h: f32, v: f32| {
            let lo = l.max(v - 1.0).min(h);
            (lo, h.min(v + 1.0).max(lo))
        };
        let ((lo_x, hi_x), (lo_y, hi_y)) = (span(lx, hx, x0), span(ly, hy, y0));
        let (mut x, mut y) = (x0, y0);
        let mut last = (0.0f32, 0.0f32);
        let mut mass = 0.0f32;
        let mut raw = None;
        for _ in 0..6 {
            let (mut s, mut sx, mut sy) = if with_moments {
                let sums = p.soft_and_moment_sums(x, y, self.mask);
                raw = Some(sums);
                (sums[0], sums[1], sums[2])
            } else {
                p.soft_sums(x, y, self.mask)
            };
            // Less the neighbours' modelled light (their scale times the profile).
            for &(qx, qy, sj) in near.iter() {
                let (dx, dy) = (qx - x, qy - y);
                let d2 = dx * dx + dy * dy;
                if d2 >= reach2 || d2 <= 0.0 {
                    continue;
                }
                let d = d2.sqrt();
                let (m, l) = self.profile.pair(d);
                let k = sj * l / d;
                s -= sj * m;
                sx -= k * dx;
                sy -= k * dy;
            }
            if s <= 0.0 {
                break;
            }
            mass = s;
            let (ox, oy) = (sx / s, sy / s);
            // The iteration contracts the error by a steady factor q per axis (the share
            // of the sphere's light the mask edge leaves out): from two steps, jump to the
            // limit.
            let jump = |o: f32, prev: f32| {
                let q = o / prev;
                if prev.abs() > tolerance && (0.05..0.9).contains(&q) {
                    o / (1.0 - q)
                } else {
                    o
                }
            };
            let (jx, jy) = (jump(ox, last.0), jump(oy, last.1));
            last = (ox, oy);
            x = (x + jx).clamp(lo_x, hi_x);
            y = (y + jy).clamp(lo_y, hi_y);
            // The step just taken leaves an error of about q times itself, with q a few
            // tenths at most: a step below STEP_MARGIN tolerances leaves one below the
            // tolerance, without another pass to confirm it.
            if ox.abs() < STEP_MARGIN * tolerance && oy.abs() < STEP_MARGIN * tolerance {
                break;
            }
        }
        let own = self.profile.own;
        let scale = if own > 0.0 { mass / own } else { 1.0 };
        (
            [p.ox as f64 + f64::from(x), p.oy as f64 + f64::from(y)],
            scale,
            raw.map(|s| shape([s[0], s[3], s[4], s[5]])),
        )
    }
}

/// Mass, radius of gyration and eccentricity of `raw - background` in the soft mask of
/// radius `outer` about `(x, y)`, which lies within 1/2 px of the patch centre.
pub(super) fn moments(p: &Patch, x: f64, y: f64, mask: SoftMask) -> (f64, f64, f64) {
    let (x, y) = p.local(x, y);
    let (vs, xs, ys) = p.block(y, mask.outer);
    let sums = lanes::soft_and_moment_sums(vs, xs, ys, x, y, mask.ramp);
    shape([sums[0], sums[3], sums[4], sums[5]])
}

/// Mass, radius of gyration and eccentricity from `(sum w v, sum w v r², sum w v (dx² -
/// dy²), sum w v 2 dx dy)`.
fn shape(sums: [f32; 4]) -> (f64, f64, f64) {
    let [s, r2s, ec, es] = sums.map(f64::from);
    if s <= 0.0 || r2s <= 0.0 {
        return (s, 0.0, 0.0);
    }
    (s, (r2s / s).max(0.0).sqrt(), ec.hypot(es) / r2s)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn frame_of(px: &[u16], w: usize, h: usize, bg: f32) -> Frame<'_> {
        Frame { px, w, h, bg }
    }

    #[test]
    fn patch_pads_past_the_frame_edges_with_zero() {
        let (w, h) = (12, 10);
        let px: Vec<u16> = (0..w * h).map(|i| i as u16 + 10).collect();
        let f = frame_of(&px, w, h, 10.0);
        let mut p = Patch::new(3);
        p.load(&f, 1, 1);
        // Pixel (0, 0) of the frame is patch (2, 2); rows and columns before it are 0.
        assert_eq!(p.row(0), &[0.0; 8]);
        assert_eq!(p.row(2)[..3], [0.0, 0.0, 0.0]);
        assert_eq!(p.row(2)[2..6], [0.0, 1.0, 2.0, 3.0]);
        assert_eq!(p.row(3)[2], 12.0);
        // Near the right edge, past column 11 is 0 again.
        p.load(&f, 10, 5);
        assert_eq!(p.row(3)[..8], [67.0, 68.0, 69.0, 70.0, 71.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn a_start_more_than_a_pixel_outside_the_bounds_ends_on_the_bound() {
        let (w, h) = (40, 40);
        let px: Vec<u16> = (0..w * h).map(|i| 100 + (i % 7) as u16).collect();
        let f = frame_of(&px, w, h, 100.0);
        let mask = SoftMask::new(6.0);
        let prof = Profile::estimate(&f, &[[20.0, 20.0]], |_| &[], 7.5, mask, 9.0, None);
        let kernel = Corrected {
            profile: &prof,
            mask,
            bounds: ([6.0, 6.0], [33.0, 33.0]),
        };
        let mut p = Patch::new(7);
        for (start, axis, bound) in [([4.6f64, 20.0], 0, 6.0), ([20.0, 35.2], 1, 33.0)] {
            p.load(&f, start[0].round() as i64, start[1].round() as i64);
            let (q, ..) =
                kernel.centroid(&p, start, std::iter::empty(), &mut Vec::new(), 1e-3, false);
            assert_eq!(q[axis], bound, "{start:?} -> {q:?}");
        }
    }

    #[test]
    fn soft_sums_match_a_direct_sum() {
        let (w, h) = (40, 40);
        let px: Vec<u16> = (0..w * h)
            .map(|i| ((i * 7919 + (i / w) * 104_729) % 1001) as u16)
            .collect();
        let f = frame_of(&px, w, h, 100.0);
        let mut p = Patch::new(7);
        p.load(&f, 20, 19);
        let (x, y, outer) = (20.3f32, 18.6f32, 6.0f32);
        let mask = SoftMask::new(outer);
        let (s, sx, sy) = p.soft_sums(x - 13.0, y - 12.0, mask);
        let (mut es, mut esx, mut esy) = (0.0f64, 0.0f64, 0.0f64);
        for py in 0..h {
            for qx in 0..w {
                let (dx, dy) = (qx as f64 - f64::from(x), py as f64 - f64::from(y));
                let (o2, r2) = (f64::from(outer).powi(2), dx * dx + dy * dy);
                let wgt = ((o2 - r2) / (2.0 * f64::from(outer) - 1.0)).clamp(0.0, 1.0);
                let v = wgt * f64::from(f.val(qx, py));
                es += v;
                esx += v * dx;
                esy += v * dy;
            }
        }
        assert!((f64::from(s) - es).abs() < 1e-4 * es.abs(), "{s} {es}");
        assert!((f64::from(sx) - esx).abs() < 1e-3 * es.abs(), "{sx} {esx}");
        assert!((f64::from(sy) - esy).abs() < 1e-3 * es.abs(), "{sy} {esy}");
    }

    /// The neighbour tables are integrals; the centroid subtracts them from pixel sums.
    /// Over random sub-pixel placements of mask and neighbour they must agree with the
    /// pixel sums of the same profile to well below the light's noise.
    #[test]
    fn neighbour_tables_equal_pixel_sums_at_any_sub_pixel_placement() {
        use kovacs_sim::render::{RenderConfig, Renderer};
        let r = Renderer::new(RenderConfig {
            width: 96,
            height: 96,
            gain: 0.0,
            read_noise: 0.0,
            ..RenderConfig::default()
        })
        .unwrap();
        let (xs, ys) = (vec![24.3, 70.6, 25.1, 71.2], vec![23.7, 24.2, 71.9, 70.4]);
        let img = r.render(&xs, &ys, 0);
        let f = frame_of(&img.pixels, 96, 96, 200.0);
        let pos: Vec<[f64; 2]> = xs.iter().zip(&ys).map(|(&x, &y)| [x, y]).collect();
        let mask = SoftMask::new(6.0);
        let prof = Profile::estimate(&f, &pos, |_| &[], 7.5, mask, 9.0, None);
        let own = prof.own;
        let mut rng = 12345u64;
        let mut uniform = || {
            rng = rng
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (rng >> 40) as f32 / (1u64 << 24) as f32
        };
        let (mut worst_m, mut worst_l) = (0.0f32, 0.0f32);
        for _ in 0..200 {
            let (x, y) = (uniform(), uniform());
            let d = 9.0 + 4.0 * uniform();
            let a = std::f32::consts::TAU * uniform();
            let (qx, qy) = (x + d * a.cos(), y + d * a.sin());
            let (mut m, mut l) = (0.0f64, 0.0f64);
            for py in -8..=8 {
                for px in -8..=8 {
                    let (dx, dy) = (px as f32 - x, py as f32 - y);
                    let w = mask.weight(dx * dx + dy * dy);
                    let v = w * prof.at_r2((px as f32 - qx).powi(2) + (py as f32 - qy).powi(2));
                    m += f64::from(v);
                    l += f64::from(v * (dx * a.cos() + dy * a.sin()));
                }
            }
            let (tm, tl) = prof.pair(d);
            worst_m = worst_m.max((tm - m as f32).abs() / own);
            worst_l = worst_l.max((tl - l as f32).abs() / own);
        }
        // Relative to the feature's own light: a lever error of 1e-2 of it moves a centroid
        // by 1e-2 px, the worst single placement at contact; it averages out over
        // placements (docs/TRACKING.md quotes these figures).
        eprintln!("worst over placements: light {worst_m:.2e}, lever {worst_l:.2e}");
        assert!(
            worst_m < 2.5e-3 && worst_l < 1.5e-2,
            "mass {worst_m}, lever {worst_l}"
        );
        assert!(own > 1e4, "{own}");
    }
}
