//! The pixel loops of the refinement, eight pixels at a time.
//!
//! Each loop runs over the rows of a window of whole lane groups ([`Pixels`]: the frame
//! read in place, or a copy where the window crosses the frame's edge), with the terms of
//! each column computed once per call and those of each row once per row.
//! Written on `wide`'s eight-lane vectors, which become AVX2 and FMA instructions where the
//! build targets them (the project builds for x86-64-v3: `.cargo/config.toml`) and plain
//! arithmetic elsewhere: left to itself, the compiler vectorises these short loops by
//! spilling accumulators to the stack and shuffling lanes, at a third of the speed.

use std::ops::Range;
use wide::{f32x8, i32x8, u16x8};

/// Lanes per step: eight `f32` fill an AVX register.
pub(super) const LANES: usize = 8;

/// The soft-mask weight: 1 inside, 0 outside, linear in r² between (see `SoftMask`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct Ramp {
    /// The outer radius squared, px².
    pub outer2: f32,
    /// One over the ramp's width in r², 1/px².
    pub inv: f32,
}

impl Ramp {
    #[inline]
    pub fn weight(&self, r2: f32) -> f32 {
        ((self.outer2 - r2) * self.inv).clamp(0.0, 1.0)
    }
}

/// Eight samples from `k` on.
#[inline(always)]
pub(super) fn load(v: &[f32], k: usize) -> f32x8 {
    let a: [f32; LANES] = v[k..k + LANES].try_into().expect("eight lanes");
    f32x8::from(a)
}

/// The column offsets of a group's lanes.
pub(super) const IOTA: [f32; LANES] = [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0];

/// A window's pixels as the kernels read them: the `G` lane groups of row `r` from group
/// `g0` on (columns `8 g0 .. 8 (g0 + G)`), from one slice of the row, so that only one
/// bounds check guards them.
pub(super) trait Pixels {
    fn at<const G: usize>(&self, r: usize, g0: usize) -> [f32x8; G];
}

/// A window inside the frame, read in place as `raw - bg`: copying it first cost more
/// than the centroid passes that read it.
#[derive(Debug, Clone, Copy)]
pub(super) struct InFrame<'a> {
    pub px: &'a [u16],
    /// Index of the window's pixel (0, 0) in `px`.
    pub base: usize,
    /// The frame's row stride.
    pub w: usize,
    pub bg: f32,
}

impl Pixels for InFrame<'_> {
    #[inline(always)]
    fn at<const G: usize>(&self, r: usize, g0: usize) -> [f32x8; G] {
        let k = self.base + r * self.w + g0 * LANES;
        let row = &self.px[k..k + G * LANES];
        let bg = f32x8::splat(self.bg);
        std::array::from_fn(|g| {
            let a: [u16; LANES] = row[g * LANES..(g + 1) * LANES]
                .try_into()
                .expect("eight lanes");
            f32x8::from_i32x8(i32x8::from_u16x8(u16x8::from(a))) - bg
        })
    }
}

/// A window copied into rows `stride` apart (where it crosses the frame's edge).
#[derive(Debug, Clone, Copy)]
pub(super) struct Copied<'a> {
    pub data: &'a [f32],
    pub stride: usize,
}

impl Pixels for Copied<'_> {
    #[inline(always)]
    fn at<const G: usize>(&self, r: usize, g0: usize) -> [f32x8; G] {
        let k = r * self.stride + g0 * LANES;
        let row = &self.data[k..k + G * LANES];
        std::array::from_fn(|g| load(row, g * LANES))
    }
}

/// Lane groups a kernel holds its per-column terms for at once (in registers).
const CHUNK: usize = 4;

/// Calls `chunk::<G>(g0)` over `0..groups` in runs of at most [`CHUNK`] groups, `G`
/// known to the compiler so that each run's per-column terms stay in registers.
macro_rules! in_chunks {
    ($groups:expr, |$g0:ident, $n:ident| $body:expr) => {{
        let mut $g0 = 0;
        while $g0 < $groups {
            match $groups - $g0 {
                1 => {
                    const $n: usize = 1;
                    $body
                }
                2 => {
                    const $n: usize = 2;
                    $body
                }
                3 => {
                    const $n: usize = 3;
                    $body
                }
                _ => {
                    const $n: usize = CHUNK;
                    $body
                }
            }
        }
    }};
}

/// Soft-mask sums over rows `rows` of a window `groups` lane groups wide, about local
/// `(x, y)`, with `w` the ramp's weight: `[sum w v, sum w v dx, sum w v dy]`, and with
/// `MOMENTS` also `[sum w v dx², sum w v dy², sum w v dx dy]` (else zeros).
///
/// Row by row: a column's `dx`, `dx²` and its share of the weight are computed once per
/// call, a row's `dy` once per row, and the `dy` sums come from each row's total. The
/// centroid and the moments come from one kernel, so the fused pass gives the centroid
/// of the plain one to the last bit.
pub(super) fn soft_sums<const MOMENTS: bool>(
    px: &impl Pixels,
    groups: usize,
    rows: Range<usize>,
    x: f32,
    y: f32,
    m: Ramp,
) -> [f32; 6] {
    let mut tot = [f32x8::ZERO; 6];
    in_chunks!(groups, |g0, G| {
        soft_chunk::<MOMENTS, G>(px, g0, rows.clone(), x, y, m, &mut tot);
        g0 += G;
    });
    let mut sums = [0.0; 6];
    for (s, t) in sums.iter_mut().zip(&tot).take(if MOMENTS { 6 } else { 3 }) {
        *s = t.reduce_add();
    }
    sums
}

#[inline(always)]
fn soft_chunk<const MOMENTS: bool, const G: usize>(
    px: &impl Pixels,
    g0: usize,
    rows: Range<usize>,
    x: f32,
    y: f32,
    m: Ramp,
    tot: &mut [f32x8; 6],
) {
    let inv = f32x8::splat(m.inv);
    let (mut dx, mut dxx, mut a) = ([f32x8::ZERO; G], [f32x8::ZERO; G], [f32x8::ZERO; G]);
    for k in 0..G {
        dx[k] = f32x8::from(IOTA) + f32x8::splat(((g0 + k) * LANES) as f32 - x);
        dxx[k] = dx[k] * dx[k];
        a[k] = (f32x8::splat(m.outer2) - dxx[k]) * inv;
    }
    for r in rows {
        let dy = r as f32 - y;
        let b = f32x8::splat(dy * dy * m.inv);
        let v = px.at::<G>(r, g0);
        let wv: [f32x8; G] =
            std::array::from_fn(|k| (a[k] - b).fast_max(f32x8::ZERO).fast_min(f32x8::ONE) * v[k]);
        // From the first group's terms, not from 0: an addition of 0 is not free in
        // floating point (it turns -0 into 0), so the compiler keeps it.
        let (mut s, mut sx) = (wv[0], wv[0] * dx[0]);
        let mut sxx = if MOMENTS { wv[0] * dxx[0] } else { f32x8::ZERO };
        for k in 1..G {
            s += wv[k];
            sx = wv[k].mul_add(dx[k], sx);
            if MOMENTS {
                sxx = wv[k].mul_add(dxx[k], sxx);
            }
        }
        let dy = f32x8::splat(dy);
        tot[0] += s;
        tot[1] += sx;
        tot[2] = s.mul_add(dy, tot[2]);
        if MOMENTS {
            tot[3] += sxx;
            tot[4] = (s * dy).mul_add(dy, tot[4]);
            tot[5] = sx.mul_add(dy, tot[5]);
        }
    }
}

/// `[sum v+, sum v+ dx, sum v+ dy]` over the pixels of rows `rows` with `dx² + dy² <= r2`
/// about the integer centre `(x, y)`, with `v+ = max(v, 0)`.
pub(super) fn disc_sums(
    px: &impl Pixels,
    groups: usize,
    rows: Range<usize>,
    x: f32,
    y: f32,
    r2: f32,
) -> [f32; 3] {
    let mut tot = [f32x8::ZERO; 3];
    in_chunks!(groups, |g0, G| {
        disc_chunk::<G>(px, g0, rows.clone(), x, y, r2, &mut tot);
        g0 += G;
    });
    tot.map(f32x8::reduce_add)
}

#[inline(always)]
fn disc_chunk<const G: usize>(
    px: &impl Pixels,
    g0: usize,
    rows: Range<usize>,
    x: f32,
    y: f32,
    r2: f32,
    tot: &mut [f32x8; 3],
) {
    let (mut dx, mut dxx) = ([f32x8::ZERO; G], [f32x8::ZERO; G]);
    for k in 0..G {
        dx[k] = f32x8::from(IOTA) + f32x8::splat(((g0 + k) * LANES) as f32 - x);
        dxx[k] = dx[k] * dx[k];
    }
    for r in rows {
        let dy = r as f32 - y;
        let lim = f32x8::splat(r2 - dy * dy);
        let vs = px.at::<G>(r, g0);
        let v: [f32x8; G] =
            std::array::from_fn(|k| vs[k].fast_max(f32x8::ZERO) & dxx[k].simd_le(lim));
        let (mut s, mut sx) = (v[0], v[0] * dx[0]);
        for k in 1..G {
            s += v[k];
            sx = v[k].mul_add(dx[k], sx);
        }
        tot[0] += s;
        tot[1] += sx;
        tot[2] = s.mul_add(f32x8::splat(dy), tot[2]);
    }
}

/// `dst = src - bg` as `f32`, over the whole lanes of the shorter.
pub(super) fn convert(src: &[u16], dst: &mut [f32], bg: f32) {
    let b = f32x8::splat(bg);
    let n = src.len().min(dst.len()) / LANES * LANES;
    for k in (0..n).step_by(LANES) {
        let a: [u16; LANES] = src[k..k + LANES].try_into().expect("eight lanes");
        let f = f32x8::from_i32x8(i32x8::from_u16x8(u16x8::from(a))) - b;
        dst[k..k + LANES].copy_from_slice(&f.to_array());
    }
}

/// Asks for the cache line holding `v`, without waiting for it (a no-op off x86-64).
#[inline(always)]
pub(super) fn prefetch<T>(v: &T) {
    #[cfg(target_arch = "x86_64")]
    safe_arch::prefetch_t0(v);
    #[cfg(not(target_arch = "x86_64"))]
    let _ = v;
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Values over a window five lane groups wide (a whole chunk and one more) and 7 rows.
    fn block() -> (Vec<f32>, usize, usize) {
        let (w, h) = (5 * LANES, 7);
        let vs = (0..w * h)
            .map(|k| ((k * 7919) % 613) as f32 - 150.0)
            .collect();
        (vs, w, h)
    }

    #[test]
    fn the_lane_sums_equal_direct_sums() {
        let (vs, w, h) = block();
        let px = Copied {
            data: &vs,
            stride: w,
        };
        let m = Ramp {
            outer2: 36.0,
            inv: 1.0 / 11.0,
        };
        let close = |a: &[f32], b: &[f64]| {
            a.iter()
                .zip(b)
                .all(|(&a, &b)| (f64::from(a) - b).abs() <= 1e-4 * b.abs().max(1e3))
        };
        // Centres in the first and in the last chunk, all rows and a few.
        for (x, y, rows) in [(9.3f32, 2.4f32, 0..h), (33.6, 4.1, 1..6), (20.0, 3.5, 2..3)] {
            let (mut e, mut ed) = ([0.0f64; 6], [0.0f64; 3]);
            for r in rows.clone() {
                for c in 0..w {
                    let (dx, dy, v) = (c as f32 - x, r as f32 - y, f64::from(vs[r * w + c]));
                    let wv = f64::from(m.weight(dx * dx + dy * dy)) * v;
                    let (dx, dy) = (f64::from(dx), f64::from(dy));
                    for (t, term) in e.iter_mut().zip([1.0, dx, dy, dx * dx, dy * dy, dx * dy]) {
                        *t += wv * term;
                    }
                    // The integer disc about (round x, round y), radius 3.
                    let (ix, iy) = (
                        c as f64 - f64::from(x.round()),
                        r as f64 - f64::from(y.round()),
                    );
                    if ix * ix + iy * iy <= 9.0 {
                        ed[0] += v.max(0.0);
                        ed[1] += v.max(0.0) * ix;
                        ed[2] += v.max(0.0) * iy;
                    }
                }
            }
            let plain = soft_sums::<false>(&px, 5, rows.clone(), x, y, m);
            assert!(close(&plain[..3], &e[..3]), "{plain:?} {e:?}");
            assert_eq!(plain[3..], [0.0; 3]);
            let both = soft_sums::<true>(&px, 5, rows.clone(), x, y, m);
            assert!(close(&both, &e), "{both:?} {e:?}");
            // The fused pass gives the plain one's centroid sums to the last bit.
            assert_eq!(both[..3], plain[..3]);
            let d = disc_sums(&px, 5, rows, x.round(), y.round(), 9.0);
            assert!(close(&d, &ed), "{d:?} {ed:?}");
        }
    }

    #[test]
    fn the_frame_in_place_reads_as_its_copy() {
        let (w, h) = (37, 9);
        let raw: Vec<u16> = (0..w * h).map(|k| ((k * 7919) % 4001) as u16).collect();
        let (ox, oy, gw, rows, bg) = (3, 2, 2 * LANES, 5, 1000.5);
        let mut copy = vec![0.0f32; gw * rows];
        for r in 0..rows {
            let src = &raw[(oy + r) * w + ox..][..gw];
            convert(src, &mut copy[r * gw..(r + 1) * gw], bg);
        }
        let inside = InFrame {
            px: &raw,
            base: oy * w + ox,
            w,
            bg,
        };
        let copied = Copied {
            data: &copy,
            stride: gw,
        };
        for r in 0..rows {
            let (a, b) = (inside.at::<2>(r, 0), copied.at::<2>(r, 0));
            assert_eq!(a.map(|v| v.to_array()), b.map(|v| v.to_array()));
            assert_eq!(inside.at::<1>(r, 1)[0].to_array(), b[1].to_array());
        }
    }

    #[test]
    fn conversion_subtracts_the_background_in_whole_lanes() {
        let src: Vec<u16> = (0..20).map(|k| 1000 + 3 * k).collect();
        let mut dst = vec![-1.0f32; 20];
        convert(&src, &mut dst, 1000.5);
        for k in 0..16 {
            assert_eq!(dst[k], f32::from(src[k]) - 1000.5);
        }
        // The partial lane past 16 is left alone.
        assert!(dst[16..].iter().all(|&v| v == -1.0));
    }
}
