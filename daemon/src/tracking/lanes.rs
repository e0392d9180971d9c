//! The pixel loops of the refinement, eight pixels at a time.
//!
//! Each loop runs over a flat block of whole patch rows with the pixels' column and row
//! coordinates beside them (`xs`, `ys`), all of a length that is a multiple of [`LANES`].
//! Written on `wide`'s eight-lane vectors, which become AVX2 and FMA instructions where the
//! build targets them (the project builds for x86-64-v3: `.cargo/config.toml`) and plain
//! arithmetic elsewhere: left to itself, the compiler vectorises these short loops by
//! spilling accumulators to the stack and shuffling lanes, at a third of the speed.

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

    #[inline]
    fn weights(&self, r2: f32x8) -> f32x8 {
        let w = (f32x8::splat(self.outer2) - r2) * f32x8::splat(self.inv);
        w.fast_max(f32x8::ZERO).fast_min(f32x8::ONE)
    }
}

/// Eight samples from `k` on.
#[inline(always)]
pub(super) fn load(v: &[f32], k: usize) -> f32x8 {
    let a: [f32; LANES] = v[k..k + LANES].try_into().expect("eight lanes");
    f32x8::from(a)
}

/// Offsets of the whole lanes of the shortest of three slices.
fn steps(a: &[f32], b: &[f32], c: &[f32]) -> std::iter::StepBy<std::ops::Range<usize>> {
    let n = a.len().min(b.len()).min(c.len()) / LANES * LANES;
    (0..n).step_by(LANES)
}

/// `(sum w v, sum w v dx, sum w v dy)` about `(x, y)`, with `w` the ramp's weight.
pub(super) fn soft_sums(vs: &[f32], xs: &[f32], ys: &[f32], x: f32, y: f32, m: Ramp) -> [f32; 3] {
    let (px, py) = (f32x8::splat(x), f32x8::splat(y));
    let [mut s, mut sx, mut sy] = [f32x8::ZERO; 3];
    for k in steps(vs, xs, ys) {
        let dx = load(xs, k) - px;
        let dy = load(ys, k) - py;
        let wv = m.weights(dx.mul_add(dx, dy * dy)) * load(vs, k);
        s += wv;
        sx = wv.mul_add(dx, sx);
        sy = wv.mul_add(dy, sy);
    }
    [s, sx, sy].map(f32x8::reduce_add)
}

/// [`soft_sums`] and the moments' sums in one pass: `(sum w v, sum w v dx, sum w v dy,
/// sum w v r², sum w v (dx² - dy²), sum w v 2 dx dy)` about `(x, y)`.
pub(super) fn soft_and_moment_sums(
    vs: &[f32],
    xs: &[f32],
    ys: &[f32],
    x: f32,
    y: f32,
    m: Ramp,
) -> [f32; 6] {
    let (px, py) = (f32x8::splat(x), f32x8::splat(y));
    let mut acc = [f32x8::ZERO; 6];
    for k in steps(vs, xs, ys) {
        let dx = load(xs, k) - px;
        let dy = load(ys, k) - py;
        // The weights as `soft_sums` computes them, to the last bit: the same centroid.
        let (xx, yy) = (dx * dx, dy * dy);
        let r2 = dx.mul_add(dx, yy);
        let wv = m.weights(r2) * load(vs, k);
        acc[0] += wv;
        acc[1] = wv.mul_add(dx, acc[1]);
        acc[2] = wv.mul_add(dy, acc[2]);
        acc[3] = wv.mul_add(r2, acc[3]);
        acc[4] = wv.mul_add(xx - yy, acc[4]);
        acc[5] = wv.mul_add((dx + dx) * dy, acc[5]);
    }
    acc.map(f32x8::reduce_add)
}

/// `(sum v+, sum v+ dx, sum v+ dy)` over the pixels with `dx² + dy² <= r2` about the
/// integer centre `(x, y)`, with `v+ = max(v, 0)`.
pub(super) fn disc_sums(vs: &[f32], xs: &[f32], ys: &[f32], x: f32, y: f32, r2: f32) -> [f32; 3] {
    let (px, py, lim) = (f32x8::splat(x), f32x8::splat(y), f32x8::splat(r2));
    let [mut s, mut sx, mut sy] = [f32x8::ZERO; 3];
    for k in steps(vs, xs, ys) {
        let dx = load(xs, k) - px;
        let dy = load(ys, k) - py;
        let inside = dx.mul_add(dx, dy * dy).simd_le(lim);
        let v = load(vs, k).fast_max(f32x8::ZERO) & inside;
        s += v;
        sx = v.mul_add(dx, sx);
        sy = v.mul_add(dy, sy);
    }
    [s, sx, sy].map(f32x8::reduce_add)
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

    /// Coordinates, values and the direct f64 sums over a 3-lane, 5-row block.
    fn block() -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let (w, h) = (3 * LANES, 5);
        let xs = (0..w * h).map(|k| (k % w) as f32).collect();
        let ys = (0..w * h).map(|k| (k / w) as f32).collect();
        let vs = (0..w * h)
            .map(|k| ((k * 7919) % 613) as f32 - 150.0)
            .collect();
        (vs, xs, ys)
    }

    #[test]
    fn the_lane_sums_equal_direct_sums() {
        let (vs, xs, ys) = block();
        let m = Ramp {
            outer2: 36.0,
            inv: 1.0 / 11.0,
        };
        let (x, y) = (9.3f32, 2.4f32);
        let (mut e, mut em, mut ed) = ([0.0f64; 3], [0.0f64; 4], [0.0f64; 3]);
        for k in 0..vs.len() {
            let (dx, dy, v) = (xs[k] - x, ys[k] - y, f64::from(vs[k]));
            let r2 = dx * dx + dy * dy;
            let wv = f64::from(m.weight(r2)) * v;
            let (dx, dy) = (f64::from(dx), f64::from(dy));
            e[0] += wv;
            e[1] += wv * dx;
            e[2] += wv * dy;
            em[0] += wv;
            em[1] += wv * (dx * dx + dy * dy);
            em[2] += wv * (dx * dx - dy * dy);
            em[3] += wv * 2.0 * dx * dy;
            // The integer disc about (9, 2), radius 3.
            let (ix, iy) = (f64::from(xs[k]) - 9.0, f64::from(ys[k]) - 2.0);
            if ix * ix + iy * iy <= 9.0 {
                ed[0] += v.max(0.0);
                ed[1] += v.max(0.0) * ix;
                ed[2] += v.max(0.0) * iy;
            }
        }
        let close = |a: &[f32], b: &[f64]| {
            a.iter()
                .zip(b)
                .all(|(&a, &b)| (f64::from(a) - b).abs() <= 1e-4 * b.abs().max(1e3))
        };
        let s = soft_sums(&vs, &xs, &ys, x, y, m);
        assert!(close(&s, &e), "{s:?} {e:?}");
        let both = soft_and_moment_sums(&vs, &xs, &ys, x, y, m);
        assert!(close(&both[..3], &e), "{both:?} {e:?}");
        let mo = [both[0], both[3], both[4], both[5]];
        assert!(close(&mo, &em), "{mo:?} {em:?}");
        let d = disc_sums(&vs, &xs, &ys, 9.0, 2.0, 9.0);
        assert!(close(&d, &ed), "{d:?} {ed:?}");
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
