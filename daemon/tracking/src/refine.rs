//! The per-feature pixel work of the locator: a window of the frame around a feature, the
//! integer-mask centroid, the neighbour-corrected soft-mask centroid and the moments.
//!
//! Every kernel reads a [`Patch`], a square window of `raw - background` about a feature,
//! whole vector lanes wide: the frame itself where the window lies inside it, a padded
//! copy where it crosses the edge. Pixel coordinates inside it are small numbers, so the
//! kernels work in `f32` (exact to well below 1e-3 px), row by row, eight lanes at a time
//! ([`super::lanes`]). Results depend only on the feature and the frame, never on
//! threads.

use super::lanes::{self, Copied, IOTA, InFrame, LANES, Ramp};
use rayon::prelude::*;
use wide::f32x8;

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

/// A `(2 half + 1)`-row window of `raw - background` centred on an integer pixel, rows a
/// whole number of lanes wide (the frame's own next pixels, which the kernels give no
/// weight). Inside the frame the kernels read the frame in place; a window that crosses
/// its edge is copied, with 0 past the edge.
#[derive(Debug, Clone, Default)]
pub(super) struct Patch<'f> {
    half: usize,
    /// Row width: `2 half + 1` rounded up to whole lanes.
    stride: usize,
    /// Frame coordinates of the patch's pixel (0, 0).
    ox: i64,
    oy: i64,
    /// The frame, when the window lies inside it.
    inside: Option<InFrame<'f>>,
    /// Otherwise the copy, rows `stride` apart.
    data: Vec<f32>,
    /// The window's columns and rows that lie in the frame, `[first, end)` each.
    cols_in: (usize, usize),
    rows_in: (usize, usize),
}

impl<'f> Patch<'f> {
    pub fn new(half: usize) -> Self {
        let stride = (2 * half + 1).div_ceil(LANES) * LANES;
        Patch {
            half,
            stride,
            ox: 0,
            oy: 0,
            inside: None,
            data: vec![0.0; stride * (2 * half + 1)],
            cols_in: (0, stride),
            rows_in: (0, 2 * half + 1),
        }
    }

    /// Whether the window crosses the frame's edge (then it is a copy, 0 past the edge).
    pub fn crosses_edge(&self) -> bool {
        self.inside.is_none()
    }

    fn rows(&self) -> usize {
        2 * self.half + 1
    }

    #[cfg(test)]
    fn row(&self, r: usize) -> &[f32] {
        assert!(
            self.inside.is_none(),
            "a window inside the frame is not copied"
        );
        &self.data[r * self.stride..(r + 1) * self.stride]
    }

    /// Places the window centred on `(cx, cy)`.
    pub fn load(&mut self, f: &Frame<'f>, cx: i64, cy: i64) {
        let half = self.half as i64;
        self.ox = cx - half;
        self.oy = cy - half;
        let fits = |o: i64, n: usize, len: usize| o >= 0 && o as usize + n <= len;
        if fits(self.ox, self.stride, f.w) && fits(self.oy, self.rows(), f.h) {
            self.inside = Some(InFrame {
                px: f.px,
                base: self.oy as usize * f.w + self.ox as usize,
                w: f.w,
                bg: f.bg,
            });
            self.cols_in = (0, self.stride);
            self.rows_in = (0, self.rows());
        } else {
            self.copy(f);
        }
    }

    /// Copies the window placed at `(ox, oy)`, 0 past the frame's edges.
    fn copy(&mut self, f: &Frame<'f>) {
        self.inside = None;
        let s = self.stride;
        let within = |o: i64, n: usize, len: usize| {
            let a = (-o).clamp(0, n as i64) as usize;
            (a, (len as i64 - o).clamp(a as i64, n as i64) as usize)
        };
        self.cols_in = within(self.ox, s, f.w);
        self.rows_in = within(self.oy, self.rows(), f.h);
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
        let clamp = |v: i64, n: usize| v.clamp(0, n as i64 - 1) as usize;
        let (xa, xb) = (
            clamp(cx - half, f.w),
            clamp(cx - half + self.stride as i64 - 1, f.w),
        );
        let (ya, yb) = (clamp(cy - half, f.h), clamp(cy + half, f.h));
        // The rows' first and last pixels (the rows are 32 bytes at 15 px, so they span at
        // most two cache lines).
        for row in f.px[ya * f.w..(yb + 1) * f.w].chunks_exact(f.w) {
            lanes::prefetch(&row[xa]);
            lanes::prefetch(&row[xb]);
        }
    }

    /// `(x, y)` in frame pixels, relative to the patch origin.
    fn local(&self, x: f64, y: f64) -> (f32, f32) {
        ((x - self.ox as f64) as f32, (y - self.oy as f64) as f32)
    }

    /// Rows a disc of radius `outer` about local `y` touches.
    fn rows_of(&self, y: f32, outer: f32) -> std::ops::Range<usize> {
        let a = (y - outer).ceil().max(0.0) as usize;
        let b = ((y + outer).floor().max(0.0) as usize).min(self.rows() - 1);
        a..b + 1
    }

    /// [`lanes::soft_sums`] about local `(x, y)`, with the moments' sums if `MOMENTS`.
    fn soft_sums<const MOMENTS: bool>(&self, x: f32, y: f32, mask: SoftMask) -> [f32; 6] {
        let (rows, groups) = (self.rows_of(y, mask.outer), self.stride / LANES);
        match &self.inside {
            Some(px) => lanes::soft_sums::<MOMENTS>(px, groups, rows, x, y, mask.ramp),
            None => lanes::soft_sums::<MOMENTS>(&self.copied(), groups, rows, x, y, mask.ramp),
        }
    }

    /// [`lanes::disc_sums`] over the integer disc of radius `r` about local `(x, y)`.
    fn disc_sums(&self, x: f32, y: f32, r: usize) -> [f32; 3] {
        let (rows, groups) = (self.rows_of(y, r as f32), self.stride / LANES);
        let r2 = (r * r) as f32;
        match &self.inside {
            Some(px) => lanes::disc_sums(px, groups, rows, x, y, r2),
            None => lanes::disc_sums(&self.copied(), groups, rows, x, y, r2),
        }
    }

    fn copied(&self) -> Copied<'_> {
        Copied {
            data: &self.data,
            stride: self.stride,
        }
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
    // Offsets of the mask centre from the patch centre, at most 2 px (the patch holds it).
    let (mut mx, mut my) = (0i64, 0i64);
    let mut result = (x0 as f64, y0 as f64, 0.0);
    for _ in 0..10 {
        let (cx, cy) = (c + mx, c + my);
        let [s, sx, sy] = p.disc_sums(cx as f32, cy as f32, rmi);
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
    /// A neighbour's light in the soft mask, by the square of the distance `d` of its
    /// centre from the mask's: at `d² = k PAIR_STEP2`, `pairs[k]` holds the integral `m`
    /// of `w(|p|) P(|p - D|)`, that `l` of `w(|p|) P(|p - D|) (p . D) / d²` (the lever
    /// over `d`, so a correction needs no square root and no division), and each one's
    /// step to the next entry, for the linear interpolation: `[m, dm, l, dl]`. Integrals,
    /// not pixel sums, so that one table serves every sub-pixel placement: the pixel sums
    /// of the same model differ from them by the aliasing of two edges a pixel wide on a
    /// small overlap, at most about 1 % of a sphere's own light at contact (see the test
    /// below), and that averages out over placements.
    pairs: Vec<[f32; 4]>,
    /// The light at distance 0: the profile's own light in the mask. A feature's light in the
    /// mask over this is its scale.
    own: f32,
}

/// Step of the neighbour tables in squared distance, px²: 0.11 px in distance at
/// contact (9.5 px), finer beyond, where the overlap is small.
const PAIR_STEP2: f32 = 2.0;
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
    /// 3 px inside the frame's `closest` pair distance on. Only features centred within
    /// `interior` (`[lo, hi]` per axis: their masks in the frame) are averaged.
    #[allow(clippy::too_many_arguments)]
    pub fn estimate<'n>(
        f: &Frame,
        pos: &[[f64; 2]],
        nbrs: impl Fn(usize) -> &'n [u32] + Sync,
        extent: f32,
        mask: SoftMask,
        closest: f32,
        interior: ([f64; 2], [f64; 2]),
        prior: Option<(&Profile, &[f32])>,
    ) -> Profile {
        let nbins = (extent / PROFILE_BIN).ceil() as usize + 2;
        let e = f64::from(extent);
        // Features whose mask lies in the frame (the others' positions start biased by
        // the cut), evenly spaced in their order, all of them in a frame with fewer; the
        // others only where there is none.
        let (lo, hi) = interior;
        let mut whole: Vec<usize> = (0..pos.len())
            .filter(|&i| (0..2).all(|a| pos[i][a] >= lo[a] && pos[i][a] <= hi[a]))
            .collect();
        if whole.is_empty() {
            whole = (0..pos.len()).collect();
        }
        let k = whole.len().min(PROFILE_FEATURES);
        let picked: Vec<usize> = (0..k).map(|j| whole[j * whole.len() / k]).collect();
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
                    // Eight columns at a time for the distances and the Voronoi test; the
                    // pixels that pass are averaged one by one.
                    let dx0 = (xa as f64 - x) as f32;
                    let ext2 = f32x8::splat(extent * extent);
                    for py in ya..=yb {
                        let dy = (py as f64 - y) as f32;
                        let dyy = f32x8::splat(dy * dy);
                        for c in (xa..=xb).step_by(LANES) {
                            let dx = f32x8::from(IOTA) + f32x8::splat((c - xa) as f32 + dx0);
                            let r2 = dx.mul_add(dx, dyy);
                            let cols = f32x8::from(IOTA).simd_lt(f32x8::splat((xb + 1 - c) as f32));
                            let r = r2.sqrt();
                            let lim = (r + f32x8::ONE) * (r + f32x8::ONE);
                            let mut own = cols & r2.simd_lt(ext2);
                            for &(qx, qy, _) in &near {
                                let (ex, ey) = (dx - f32x8::splat(qx), f32x8::splat(dy - qy));
                                own &= ex.mul_add(ex, ey * ey).simd_gt(lim);
                            }
                            let mut bits = own.to_bitmask();
                            if bits == 0 {
                                continue;
                            }
                            let (dxs, rs) = (dx.to_array(), r.to_array());
                            while bits != 0 {
                                let l = bits.trailing_zeros() as usize;
                                bits &= bits - 1;
                                let mut v = f.val(c + l, py);
                                if let Some((p, _)) = prior {
                                    for &(qx, qy, sj) in &near {
                                        v -=
                                            sj * p.at_r2((dxs[l] - qx).powi(2) + (dy - qy).powi(2));
                                    }
                                }
                                // Round to the nearest bin (r >= 0).
                                let k = (rs[l] * (1.0 / PROFILE_BIN) + 0.5) as usize;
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
            pairs: Vec::new(),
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
        let nd = ((outer + ext).powi(2) / PAIR_STEP2).ceil() as usize + 2;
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
            (
                m as f32,
                if d > 0.0 {
                    (l / f64::from(d)) as f32
                } else {
                    0.0
                },
            )
        };
        let own = integrals(0.0).0;
        let closest2 = (closest - 3.0).max(0.0).powi(2);
        let k_lo = ((closest2 / PAIR_STEP2) as usize).min(nd - 2);
        // Each distance on its own (in parallel inside the locator's pool): the same values
        // on any number of threads.
        let mut table: Vec<(f32, f32)> = (k_lo..nd)
            .into_par_iter()
            .map(|k| integrals((k as f32 * PAIR_STEP2).sqrt()))
            .collect();
        *table.last_mut().expect("at least two distances") = (0.0, 0.0);
        let mut values = vec![table[0]; k_lo];
        values.extend(table);
        self.own = own;
        self.pairs = values
            .iter()
            .zip(values.iter().skip(1).chain(values.last()))
            .map(|(&(m0, l0), &(m1, l1))| [m0, m1 - m0, l0, l1 - l0])
            .collect();
    }

    /// The neighbour tables at squared distance `d2` >= 0: (light in the mask, its lever
    /// along the direction to the neighbour over the distance), both 0 from
    /// [`Self::pair_reach2`] on (the table's last entry), so a caller needs no test.
    #[inline]
    fn pair(&self, d2: f32) -> (f32, f32) {
        let t = (d2 * (1.0 / PAIR_STEP2)).min((self.pairs.len() - 1) as f32);
        let k = t as usize;
        let fr = t - k as f32;
        let [m, dm, l, dl] = self.pairs[k];
        (fr.mul_add(dm, m), fr.mul_add(dl, l))
    }

    /// Squared distance beyond which a neighbour's light does not reach the mask, px².
    fn pair_reach2(&self) -> f32 {
        (self.pairs.len() - 1) as f32 * PAIR_STEP2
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
        let reach2 = self.profile.pair_reach2();
        let far = (reach2.sqrt() + std::f32::consts::SQRT_2).powi(2);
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
        if p.crosses_edge() {
            // Towards an edge the window crosses, as far as the bounds: the pixels of the
            // mask in the frame stay in the window, and the start of a disc cut by the edge
            // (its integer-mask centroid) lies inward by up to 2 px.
            let ((lo_x, hi_x), (lo_y, hi_y)) = ((lo_x, hi_x), (lo_y, hi_y));
            let (cols, rows) = (p.cols_in, p.rows_in);
            let spans = (
                (
                    if cols.0 > 0 { lx.min(lo_x) } else { lo_x },
                    if cols.1 < p.stride {
                        hx.max(hi_x)
                    } else {
                        hi_x
                    },
                ),
                (
                    if rows.0 > 0 { ly.min(lo_y) } else { lo_y },
                    if rows.1 < p.rows() {
                        hy.max(hi_y)
                    } else {
                        hi_y
                    },
                ),
            );
            return self.centroid_cut(p, (x0, y0), spans, near, tolerance, with_moments);
        }
        let (mut x, mut y) = (x0, y0);
        let mut last = (0.0f32, 0.0f32);
        let mut mass = 0.0f32;
        let mut raw = None;
        for _ in 0..6 {
            // The neighbours' modelled light in the mask (their scale times the profile):
            // it does not depend on the pixel sums, so it is summed apart and taken off
            // after them, and the two chains of additions overlap.
            let (mut cs, mut cx, mut cy) = (0.0f32, 0.0f32, 0.0f32);
            for &(qx, qy, sj) in near.iter() {
                let (dx, dy) = (qx - x, qy - y);
                let d2 = dx * dx + dy * dy;
                let (m, l) = self.profile.pair(d2);
                // A neighbour on the centre itself has no direction: left out.
                let sj = if d2 > 0.0 { sj } else { 0.0 };
                let k = sj * l;
                cs = sj.mul_add(m, cs);
                cx = k.mul_add(dx, cx);
                cy = k.mul_add(dy, cy);
            }
            let sums = if with_moments {
                let sums = p.soft_sums::<true>(x, y, self.mask);
                raw = Some(sums);
                sums
            } else {
                p.soft_sums::<false>(x, y, self.mask)
            };
            let (s, sx, sy) = (sums[0] - cs, sums[1] - cx, sums[2] - cy);
            if s <= 0.0 {
                break;
            }
            mass = s;
            let inv = 1.0 / s;
            let (ox, oy) = (sx * inv, sy * inv);
            // The iteration contracts the error by a steady factor (see `aitken_jump`).
            let (jx, jy) = (
                aitken_jump(ox, last.0, tolerance),
                aitken_jump(oy, last.1, tolerance),
            );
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
            raw.map(shape),
        )
    }
}

impl Corrected<'_> {
    /// [`Self::centroid`] for a window that crosses the frame's edge, where the mask may
    /// be cut: over the mask's pixels inside the frame only, the neighbours' light summed
    /// pixel by pixel (the tables hold whole masks), and the centre moved until the
    /// centroid of the light less the neighbours' equals that of the profile centred there
    /// over the same pixels. A disc cut by the edge has its centroid inward of its centre;
    /// so has the model's, by as much. The scale is the light over the model's on those
    /// pixels, so the neighbours subtract the whole sphere. The moments are those of the
    /// light in the frame (neighbours' included, as in [`Self::centroid`]) with the part
    /// of the mask past the edge filled in by the scaled profile: a sphere cut by the edge
    /// then weighs and measures as a whole one.
    fn centroid_cut(
        &self,
        p: &Patch,
        (x0, y0): (f32, f32),
        ((lo_x, hi_x), (lo_y, hi_y)): ((f32, f32), (f32, f32)),
        near: &[(f32, f32, f32)],
        tolerance: f32,
        with_moments: bool,
    ) -> ([f64; 2], f32, Option<(f64, f64, f64)>) {
        let prof = self.profile;
        // Converged in every sweep, not only the last: these are few, and their error,
        // contracting slowly, would otherwise feed their neighbours.
        let tolerance = tolerance.min(CUT_TOLERANCE);
        let s = p.stride;
        let (c0, c1) = p.cols_in;
        let (r0, r1) = p.rows_in;
        // The neighbours' modelled light on each pixel in the frame: fixed while the
        // centre moves.
        let mut light = vec![0.0f32; s * p.rows()];
        if !near.is_empty() {
            for r in r0..r1 {
                for c in c0..c1 {
                    let (px, py) = (c as f32, r as f32);
                    light[r * s + c] = near
                        .iter()
                        .map(|&(qx, qy, sj)| sj * prof.at_r2((px - qx).powi(2) + (py - qy).powi(2)))
                        .sum();
                }
            }
        }
        let rows = |y: f32| {
            let rr = p.rows_of(y, self.mask.outer);
            rr.start.max(r0)..rr.end.min(r1)
        };
        let (mut x, mut y) = (x0, y0);
        let mut last = (0.0f32, 0.0f32);
        let mut scale = 1.0f32;
        for _ in 0..CUT_PASSES {
            // Light less the neighbours', and the profile centred at (x, y), over the
            // mask's pixels in the frame.
            let mut acc = [0.0f64; 6];
            for r in rows(y) {
                let dy = r as f32 - y;
                for c in c0..c1 {
                    let dx = c as f32 - x;
                    let r2 = dx * dx + dy * dy;
                    let w = self.mask.weight(r2);
                    if w <= 0.0 {
                        continue;
                    }
                    let v = f64::from(w * (p.data[r * s + c] - light[r * s + c]));
                    let m = f64::from(w * prof.at_r2(r2));
                    let (dx, dy) = (f64::from(dx), f64::from(dy));
                    acc[0] += v;
                    acc[1] += v * dx;
                    acc[2] += v * dy;
                    acc[3] += m;
                    acc[4] += m * dx;
                    acc[5] += m * dy;
                }
            }
            if acc[0] <= 0.0 || acc[3] <= 0.0 {
                break;
            }
            scale = (acc[0] / acc[3]) as f32;
            let ox = (acc[1] / acc[0] - acc[4] / acc[3]) as f32;
            let oy = (acc[2] / acc[0] - acc[5] / acc[3]) as f32;
            // The error contracts by a steady factor here too (near a half, where the edge
            // cuts the disc): the same jump to the limit.
            let (jx, jy) = (
                aitken_jump(ox, last.0, tolerance),
                aitken_jump(oy, last.1, tolerance),
            );
            last = (ox, oy);
            x = (x + jx).clamp(lo_x, hi_x);
            y = (y + jy).clamp(lo_y, hi_y);
            if ox.abs() < tolerance && oy.abs() < tolerance {
                break;
            }
        }
        let shape_of = || {
            let mut sums = [0.0f32; 6];
            let rr = p.rows_of(y, self.mask.outer);
            for r in rr {
                let dy = r as f32 - y;
                let in_r = (r0..r1).contains(&r);
                for c in 0..s {
                    let dx = c as f32 - x;
                    let r2 = dx * dx + dy * dy;
                    let w = self.mask.weight(r2);
                    if w <= 0.0 {
                        continue;
                    }
                    let v = if in_r && (c0..c1).contains(&c) {
                        p.data[r * s + c]
                    } else {
                        scale * prof.at_r2(r2)
                    };
                    let wv = w * v;
                    for (t, term) in sums
                        .iter_mut()
                        .zip([1.0, dx, dy, dx * dx, dy * dy, dx * dy])
                    {
                        *t += wv * term;
                    }
                }
            }
            shape(sums)
        };
        (
            [p.ox as f64 + f64::from(x), p.oy as f64 + f64::from(y)],
            scale,
            with_moments.then(shape_of),
        )
    }
}

/// Passes of the centroid of a mask cut by the frame's edge, at most: its error contracts
/// by about a half per pass where the edge cuts the disc, against a few tenths inside.
const CUT_PASSES: usize = 24;
/// The tolerance of those passes, px, in every sweep; a step below it ends them.
const CUT_TOLERANCE: f32 = 2e-3;

/// Mass, radius of gyration and eccentricity of `raw - background` in the soft mask of
/// radius `outer` about `(x, y)`, which lies within 1/2 px of the patch centre.
pub(super) fn moments(p: &Patch, x: f64, y: f64, mask: SoftMask) -> (f64, f64, f64) {
    let (x, y) = p.local(x, y);
    shape(p.soft_sums::<true>(x, y, mask))
}

/// Mass, radius of gyration and eccentricity from the soft-mask sums `[sum w v, _, _,
/// sum w v dx², sum w v dy², sum w v dx dy]`.
fn shape(sums: [f32; 6]) -> (f64, f64, f64) {
    let [s, _, _, xx, yy, xy] = sums.map(f64::from);
    let (r2s, ec, es) = (xx + yy, xx - yy, 2.0 * xy);
    if s <= 0.0 || r2s <= 0.0 {
        return (s, 0.0, 0.0);
    }
    (s, (r2s / s).max(0.0).sqrt(), ec.hypot(es) / r2s)
}

/// One axis's step of a centroid iteration whose error contracts by a steady factor
/// q = o / prev (the share of the sphere's light the mask edge leaves out): from two steps,
/// the jump to the limit o / (1 - q) = o prev / (prev - o), where the two steps say that q is
/// steady and well inside (0, 1); else the plain step `o`. Tested without dividing: the
/// divisions were the pass's longest chain.
#[inline]
fn aitken_jump(o: f32, prev: f32, tolerance: f32) -> f32 {
    let (a, b) = (o.abs(), prev.abs());
    if b > tolerance && o * prev > 0.0 && a > 0.05 * b && a < 0.9 * b {
        o * prev / (prev - o)
    } else {
        o
    }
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
        let prof = Profile::estimate(
            &f,
            &[[20.0, 20.0]],
            |_| &[],
            7.5,
            mask,
            9.0,
            ([0.0; 2], [40.0; 2]),
            None,
        );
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
        assert!(p.inside.is_some(), "read in place");
        let (x, y, outer) = (20.3f32, 18.6f32, 6.0f32);
        let mask = SoftMask::new(outer);
        let [s, sx, sy, ..] = p.soft_sums::<false>(x - 13.0, y - 12.0, mask);
        // The same window copied gives the same sums to the last bit.
        p.copy(&f);
        assert_eq!(
            p.soft_sums::<false>(x - 13.0, y - 12.0, mask),
            [s, sx, sy, 0.0, 0.0, 0.0]
        );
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
        let prof = Profile::estimate(
            &f,
            &pos,
            |_| &[],
            7.5,
            mask,
            9.0,
            ([0.0; 2], [96.0; 2]),
            None,
        );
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
            let (tm, tl) = prof.pair(d * d);
            let tl = tl * d;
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
