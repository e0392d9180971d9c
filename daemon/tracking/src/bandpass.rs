//! The band-pass filter that finds spheres, and the local maxima of its output.
//!
//! A Gaussian of width `noise_sigma` (the camera noise scale) minus a boxcar mean of side
//! `box_size` (the background), both separable, with edges extended by the nearest pixel as
//! trackpy does. The image is filtered in bands of rows, each band with its own halo, so
//! the working set stays in cache and bands can be filtered in parallel: the boxcar is
//! summed exactly in integers and the Gaussian in a fixed order, so a band gives the same
//! values whichever other bands exist.

use super::lanes::load;
use wide::f32x8;

/// A filtered sample at least this far above the threshold and no smaller than its eight
/// neighbours: a candidate sphere centre, in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Peak {
    pub x: u32,
    pub y: u32,
    pub value: f32,
}

/// The filter's settings.
#[derive(Debug, Clone, PartialEq)]
pub struct Bandpass {
    /// The Gaussian's taps at distances 0, 1, ..., its radius (normalised over both sides).
    kernel: Vec<f32>,
    box_radius: usize,
    threshold: f32,
    /// What lies past the frame's edges: `None` extends the edge pixels (trackpy's rule);
    /// a value, the background, extends the frame with it, so that a sphere cut by the
    /// edge is a peak against the background like any other.
    pub edge: Option<u16>,
}

/// Padding of the rings' rows, samples: one cache line.
const ROW_PAD: usize = 16;

/// Rows per band: the halo (Gaussian and boxcar radii) costs little next to this.
pub const BAND_ROWS: usize = 64;

impl Bandpass {
    /// `noise_sigma` > 0 px, `box_size` odd; samples below `threshold` after subtraction
    /// are set to 0. The Gaussian is truncated at 3 sigma: the taps beyond hold 3e-4 of its
    /// weight, and at 1 px they would be two more of seven.
    pub fn new(noise_sigma: f64, box_size: usize, threshold: f64) -> Self {
        let radius = (3.0 * noise_sigma).round().max(1.0) as usize;
        let mut kernel: Vec<f64> = (0..=radius)
            .map(|d| (-((d * d) as f64) / (2.0 * noise_sigma * noise_sigma)).exp())
            .collect();
        let sum: f64 = 2.0 * kernel.iter().sum::<f64>() - kernel[0];
        kernel.iter_mut().for_each(|k| *k /= sum);
        Bandpass {
            kernel: kernel.into_iter().map(|k| k as f32).collect(),
            box_radius: box_size / 2,
            threshold: threshold as f32,
            edge: None,
        }
    }

    /// The rms of the filtered noise over that of white noise in the image (the boxcar's
    /// small share left out).
    pub fn noise_gain(&self) -> f32 {
        let k2: f32 = self.kernel.iter().map(|k| k * k).sum();
        2.0 * k2 - self.kernel[0] * self.kernel[0]
    }

    fn g_radius(&self) -> usize {
        self.kernel.len() - 1
    }

    /// Filters rows `y0..y1` of the `width x height` image `src` (one row beyond on each
    /// side for the maxima test) and appends to `out` the peaks at least `margin` px inside
    /// the image, in row-major order. `scratch` is reused between calls.
    #[allow(clippy::too_many_arguments)]
    pub fn peaks_in_band(
        &self,
        src: &[u16],
        width: usize,
        height: usize,
        y0: usize,
        y1: usize,
        margin: usize,
        scratch: &mut BandScratch,
        out: &mut Vec<Peak>,
    ) {
        self.band(src, width, height, y0, y1, margin, scratch, out, None);
    }

    /// [`Self::peaks_in_band`], also appending the filtered rows `y0..y1` to `keep`.
    ///
    /// Row by row, each pass reading rows the pass before has just written: the rows
    /// in flight (the Gaussian's rows, three filtered rows) are rings of a few rows that
    /// stay in L1/L2, where buffers for the whole band would not for wide images.
    #[allow(clippy::too_many_arguments)]
    fn band(
        &self,
        src: &[u16],
        width: usize,
        height: usize,
        y0: usize,
        y1: usize,
        margin: usize,
        s: &mut BandScratch,
        out: &mut Vec<Peak>,
        mut keep: Option<&mut Vec<f32>>,
    ) {
        let w = width;
        if w == 0 || height == 0 || y1 <= y0 {
            return;
        }
        let kernel = &self.kernel[..];
        let gr = self.g_radius();
        let n = 2 * gr + 1;
        let br = self.box_radius;
        // Past the edges: the edge's rows and columns repeated, or the constant `edge`.
        // (Taken out of the scratch while the rows are filtered, and put back after.)
        let mut edge_row = std::mem::take(&mut s.edge_row);
        let edge = self.edge;
        if let Some(v) = edge {
            edge_row.clear();
            edge_row.resize(w, v);
        }
        let (above, below): (&[u16], &[u16]) = match edge {
            Some(_) => (&edge_row[..w], &edge_row[..w]),
            None => (&src[..w], &src[(height - 1) * w..][..w]),
        };
        let row_of = |y: isize| -> &[u16] {
            if y < 0 {
                above
            } else if y >= height as isize {
                below
            } else {
                &src[y as usize * w..][..w]
            }
        };
        // Output rows y0-1 ..= y1, output row j being image row fa + j (edges extended); it
        // needs the horizontal Gaussians of image rows fa+j-gr ..= fa+j+gr, the ring slot of
        // image row fa-gr+i being i % n.
        let fa = y0 as isize - 1;
        let nf = y1 - y0 + 2;
        // Rows of the rings a cache line more than the image's apart: at 1024 px a row is
        // 4 KiB, and the nine rows the vertical taps read would all fall in the same sets
        // of the L1 cache (2 % of the filter's time).
        let ws = w + ROW_PAD;
        s.gh.resize(n * ws, 0.0);
        s.pad.resize(w + 2 * gr, 0.0);
        let hgauss_row = |s: &mut BandScratch, i: usize| {
            let row = row_of(fa - gr as isize + i as isize);
            let (left, right) = match edge {
                Some(v) => (v, v),
                None => (row[0], row[w - 1]),
            };
            s.pad[..gr].fill(f32::from(left));
            s.pad[gr + w..].fill(f32::from(right));
            for (p, &v) in s.pad[gr..gr + w].iter_mut().zip(row) {
                *p = f32::from(v);
            }
            let slot = i % n;
            hgauss(kernel, &s.pad, &mut s.gh[slot * ws..slot * ws + w]);
        };
        for i in 0..n - 1 {
            hgauss_row(s, i);
        }
        // The boxcar: column sums over 2 br + 1 rows, kept up to date row by row (padded by
        // br on each side for the edges), then sums along the row. All exact in integers,
        // so the order does not matter.
        s.cols.resize(w + 2 * br, 0);
        s.cols.fill(0);
        for i in 0..=2 * br {
            let row = row_of(fa - br as isize + i as isize);
            for (c, &v) in s.cols[br..br + w].iter_mut().zip(row) {
                *c += u32::from(v);
            }
        }
        // Filtered output row j in slot j % 3.
        s.bp.resize(3 * ws, 0.0);
        s.vmax.resize(w, 0.0);
        let inv_area = 1.0 / ((2 * br + 1) * (2 * br + 1)) as f32;
        let thr = self.threshold;
        // Peaks at least `margin` inside; row y is tested once output row y - fa + 1 exists.
        // A clamped halo row at the image edge repeats the edge row, which the margin keeps
        // out of the test.
        let xa = margin.max(1);
        let xb = w.saturating_sub(margin.max(1));
        let ya = y0.max(margin);
        let yb = y1.min(height.saturating_sub(margin));
        for j in 0..nf {
            hgauss_row(s, j + n - 1);
            if j > 0 {
                let add = row_of(fa + (j + br) as isize);
                let sub = row_of(fa + j as isize - br as isize - 1);
                let cols = &mut s.cols[br..br + w];
                for x in 0..w {
                    cols[x] = cols[x] + u32::from(add[x]) - u32::from(sub[x]);
                }
            }
            let (first, last) = match edge {
                Some(v) => (
                    u32::from(v) * (2 * br + 1) as u32,
                    u32::from(v) * (2 * br + 1) as u32,
                ),
                None => (s.cols[br], s.cols[br + w - 1]),
            };
            s.cols[..br].fill(first);
            s.cols[br + w..].fill(last);
            quads(&s.cols, &mut s.quads);
            let slot = j % 3;
            vgauss_minus_box(
                kernel,
                &s.gh,
                j,
                ws,
                &mut s.taps,
                Boxcar {
                    cols: &s.cols,
                    quads: &s.quads,
                    n: 2 * br + 1,
                },
                inv_area,
                thr,
                &mut s.bp[slot * ws..slot * ws + w],
            );
            if let Some(keep) = keep.as_deref_mut()
                && (1..nf - 1).contains(&j)
            {
                keep.extend_from_slice(&s.bp[slot * ws..slot * ws + w]);
            }
            let y = fa + j as isize - 1;
            if j >= 2 && xa < xb && y >= ya as isize && y < yb as isize {
                let row = |j: usize| &s.bp[(j % 3) * ws..(j % 3) * ws + w];
                let (up, mid, dn) = (row(j - 2), row(j - 1), row(j));
                row_peaks(up, mid, dn, &mut s.vmax, xa, xb, y as u32, out);
            }
        }
        s.edge_row = edge_row;
    }
}

/// Columns summed together: eight AVX2 registers of independent sums, enough to hide the
/// latency of the additions, each of which waits for the one before in its lane.
const BLOCK: usize = 64;
/// Then one register at a time, then single columns for the rest of the row.
const LANES: usize = 8;

/// `out[x] = k0 pad[x + r] + sum_k k_k (pad[x + r - k] + pad[x + r + k])` with `r` the
/// kernel's radius: the symmetric kernel folded, one product per pair of taps, summed in
/// the order of `k` whatever the block, so the values do not depend on the width.
fn hgauss(kernel: &[f32], pad: &[f32], out: &mut [f32]) {
    let x = hgauss_blocks::<BLOCK>(kernel, pad, out, 0);
    let x = hgauss_blocks::<LANES>(kernel, pad, out, x);
    hgauss_blocks::<1>(kernel, pad, out, x);
}

fn hgauss_blocks<const N: usize>(
    kernel: &[f32],
    pad: &[f32],
    out: &mut [f32],
    mut x: usize,
) -> usize {
    let r = kernel.len() - 1;
    while x + N <= out.len() {
        let c: &[f32; N] = pad[x + r..x + r + N].try_into().unwrap();
        let mut acc = c.map(|v| v * kernel[0]);
        for (k, &g) in kernel.iter().enumerate().skip(1) {
            let p: &[f32; N] = pad[x + r - k..x + r - k + N].try_into().unwrap();
            let q: &[f32; N] = pad[x + r + k..x + r + k + N].try_into().unwrap();
            for l in 0..N {
                acc[l] += (p[l] + q[l]) * g;
            }
        }
        out[x..x + N].copy_from_slice(&acc);
        x += N;
    }
    x
}

/// Output row `j`: the vertical Gaussian over the ring `gh` (image row `j + i` of the
/// window in slot `(j + i) % (2 r + 1)`), folded and summed as in [`hgauss`], minus the
/// boxcar mean (the sums `bx` times `inv_area`), set to 0 below `thr`.
#[allow(clippy::too_many_arguments)]
fn vgauss_minus_box(
    kernel: &[f32],
    gh: &[f32],
    j: usize,
    ws: usize,
    taps: &mut Vec<usize>,
    bx: Boxcar,
    inv_area: f32,
    thr: f32,
    out: &mut [f32],
) {
    // Where each row of the window starts in the ring (rows `ws` apart), once per row: a
    // division per tap and block costs 4 % of the filter.
    let n = 2 * kernel.len() - 1;
    taps.clear();
    taps.extend((0..n).map(|i| (j + i) % n * ws));
    let x = vgauss_blocks::<BLOCK>(kernel, gh, taps, bx, inv_area, thr, out, 0);
    let x = vgauss_blocks::<LANES>(kernel, gh, taps, bx, inv_area, thr, out, x);
    vgauss_blocks::<1>(kernel, gh, taps, bx, inv_area, thr, out, x);
}

#[allow(clippy::too_many_arguments)]
fn vgauss_blocks<const N: usize>(
    kernel: &[f32],
    gh: &[f32],
    taps: &[usize],
    bx: Boxcar,
    inv_area: f32,
    thr: f32,
    out: &mut [f32],
    mut x: usize,
) -> usize {
    let r = kernel.len() - 1;
    let w = out.len();
    while x + N <= w {
        let row = |i: usize| -> &[f32; N] { gh[taps[i] + x..taps[i] + x + N].try_into().unwrap() };
        let mut acc = row(r).map(|v| v * kernel[0]);
        for (k, &g) in kernel.iter().enumerate().skip(1) {
            let (p, q) = (row(r - k), row(r + k));
            for l in 0..N {
                acc[l] += (p[l] + q[l]) * g;
            }
        }
        let b = bx.sums::<N>(x);
        let o: &mut [f32; N] = (&mut out[x..x + N]).try_into().unwrap();
        for l in 0..N {
            // Box sums stay far below 2^31, and the signed conversion is one instruction.
            let v = acc[l] - b[l] as i32 as f32 * inv_area;
            o[l] = if v >= thr { v } else { 0.0 };
        }
        x += N;
    }
    x
}

/// `quads[x] = cols[x] + ... + cols[x + 3]`: the boxcar's building block.
fn quads(cols: &[u32], quads: &mut Vec<u32>) {
    let n = cols.len().saturating_sub(3);
    quads.resize(n, 0);
    if n == 0 {
        return;
    }
    // Slices of one length, so the loop runs without bounds checks, eight lanes wide.
    let (a, b, c, d) = (
        &cols[..n],
        &cols[1..n + 1],
        &cols[2..n + 2],
        &cols[3..n + 3],
    );
    for x in 0..n {
        quads[x] = a[x] + b[x] + c[x] + d[x];
    }
}

/// The boxcar's sums along a row: of `n` consecutive column sums from `x` on, as `n / 4`
/// sums of four from [`quads`] and the rest from `cols`. Read where the filter needs them,
/// so no row of box sums is stored and read back (sums of 2, 4, 8 and 16 by doubling,
/// each pass storing its row, cost 4 % more of the band-pass's instructions).
#[derive(Clone, Copy)]
struct Boxcar<'a> {
    cols: &'a [u32],
    quads: &'a [u32],
    n: usize,
}

impl Boxcar<'_> {
    #[inline(always)]
    fn sums<const N: usize>(&self, x: usize) -> [u32; N] {
        let mut b = [0u32; N];
        let whole = self.n / 4;
        for i in 0..whole {
            let q: &[u32; N] = self.quads[x + 4 * i..x + 4 * i + N].try_into().unwrap();
            for l in 0..N {
                b[l] += q[l];
            }
        }
        for r in 4 * whole..self.n {
            let c: &[u32; N] = self.cols[x + r..x + r + N].try_into().unwrap();
            for l in 0..N {
                b[l] += c[l];
            }
        }
        b
    }
}

/// `a.max(b)` without the NaN handling, which the filtered values never need: one
/// instruction per eight lanes.
#[inline(always)]
fn max(a: f32, b: f32) -> f32 {
    if a > b { a } else { b }
}

/// Appends the samples of `mid` at `xa..xb` that are > 0 and no smaller than their eight
/// neighbours (flat tops give several, which the locator's separation test merges).
#[allow(clippy::too_many_arguments)]
fn row_peaks(
    up: &[f32],
    mid: &[f32],
    dn: &[f32],
    vmax: &mut [f32],
    xa: usize,
    xb: usize,
    y: u32,
    out: &mut Vec<Peak>,
) {
    // The column maxima of the three rows, then each sample against its three columns.
    let mut k = xa - 1;
    while k + LANES <= xb + 1 {
        let m = load(up, k).fast_max(load(mid, k)).fast_max(load(dn, k));
        vmax[k..k + LANES].copy_from_slice(&m.to_array());
        k += LANES;
    }
    for k in k..xb + 1 {
        vmax[k] = max(max(up[k], mid[k]), dn[k]);
    }
    let mut push = |x: usize| {
        out.push(Peak {
            x: x as u32,
            y,
            value: mid[x],
        })
    };
    let mut x0 = xa;
    // Most chunks hold no peak: one vector test, then only the lanes that passed.
    while x0 + LANES <= xb {
        let v = load(mid, x0);
        let m = load(vmax, x0 - 1)
            .fast_max(load(vmax, x0))
            .fast_max(load(vmax, x0 + 1));
        let mut bits = (v.simd_gt(f32x8::ZERO) & v.simd_ge(m)).to_bitmask();
        while bits != 0 {
            push(x0 + bits.trailing_zeros() as usize);
            bits &= bits - 1;
        }
        x0 += LANES;
    }
    for x in x0..xb {
        let v = mid[x];
        if v > 0.0 && v >= max(max(vmax[x - 1], vmax[x]), vmax[x + 1]) {
            push(x);
        }
    }
}

/// Buffers one band needs, reused across bands and frames.
#[derive(Debug, Default, Clone)]
pub struct BandScratch {
    gh: Vec<f32>,
    pad: Vec<f32>,
    cols: Vec<u32>,
    quads: Vec<u32>,
    bp: Vec<f32>,
    vmax: Vec<f32>,
    taps: Vec<usize>,
    /// A row of [`Bandpass::edge`], for the rows past the frame's edges.
    edge_row: Vec<u16>,
}

/// The band-passed image itself, for inspection and tests (the locator never stores it).
pub fn filtered(bp: &Bandpass, src: &[u16], width: usize, height: usize) -> Vec<f32> {
    let mut scratch = BandScratch::default();
    let mut out = Vec::with_capacity(width * height);
    let mut peaks = Vec::new();
    for y0 in (0..height).step_by(BAND_ROWS) {
        let y1 = (y0 + BAND_ROWS).min(height);
        bp.band(
            src,
            width,
            height,
            y0,
            y1,
            0,
            &mut scratch,
            &mut peaks,
            Some(&mut out),
        );
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The same filter written the slow way: full-image passes, clamped indices.
    fn reference(bp: &Bandpass, src: &[u16], w: usize, h: usize) -> Vec<f32> {
        let at = |x: isize, y: isize| {
            f64::from(
                src[y.clamp(0, h as isize - 1) as usize * w + x.clamp(0, w as isize - 1) as usize],
            )
        };
        let gr = bp.g_radius() as isize;
        let br = bp.box_radius as isize;
        // The whole kernel, -gr ..= gr, from its half.
        let full: Vec<f32> = (-gr..=gr).map(|d| bp.kernel[d.unsigned_abs()]).collect();
        let mut out = vec![0.0f32; w * h];
        for y in 0..h as isize {
            for x in 0..w as isize {
                let mut g = 0.0;
                for (i, &ki) in full.iter().enumerate() {
                    for (j, &kj) in full.iter().enumerate() {
                        g += f64::from(ki)
                            * f64::from(kj)
                            * at(x + j as isize - gr, y + i as isize - gr);
                    }
                }
                let mut b = 0.0;
                for dy in -br..=br {
                    for dx in -br..=br {
                        b += at(x + dx, y + dy);
                    }
                }
                let v = g - b / ((2 * br + 1) * (2 * br + 1)) as f64;
                out[y as usize * w + x as usize] = if v >= f64::from(bp.threshold) {
                    v as f32
                } else {
                    0.0
                };
            }
        }
        out
    }

    #[test]
    fn banded_filter_equals_the_direct_one() {
        let (w, h) = (37, 150);
        let src: Vec<u16> = (0..w * h)
            .map(|i| ((i * 7919 + (i / w) * 104_729) % 4001) as u16)
            .collect();
        let bp = Bandpass::new(1.0, 9, 1.0);
        let fast = filtered(&bp, &src, w, h);
        let slow = reference(&bp, &src, w, h);
        for (i, (a, b)) in fast.iter().zip(&slow).enumerate() {
            assert!(
                (a - b).abs() < 2e-3 * b.abs().max(1.0),
                "pixel {i}: {a} vs {b}"
            );
        }
    }

    #[test]
    fn box_sums_equal_direct_sums_for_every_odd_width() {
        let mut q = Vec::new();
        for n in (1..=45).step_by(2) {
            for w in [1, 7, 8, 9, 70] {
                let cols: Vec<u32> = (0..w + n - 1).map(|i| (i * 7919 % 1013) as u32).collect();
                quads(&cols, &mut q);
                let bx = Boxcar {
                    cols: &cols,
                    quads: &q,
                    n,
                };
                let direct: Vec<u32> = (0..w).map(|x| cols[x..x + n].iter().sum()).collect();
                let one: Vec<u32> = (0..w).map(|x| bx.sums::<1>(x)[0]).collect();
                assert_eq!(one, direct, "n {n}, w {w}");
                for x in 0..w.saturating_sub(7) {
                    assert_eq!(bx.sums::<8>(x)[..], direct[x..x + 8], "n {n}, w {w}, x {x}");
                }
            }
        }
    }

    #[test]
    fn finds_one_peak_per_bright_spot_inside_the_margin() {
        let (w, h) = (40, 30);
        let mut src = vec![100u16; w * h];
        for &(x, y) in &[(10usize, 10usize), (30, 20), (2, 2)] {
            for dy in 0..3 {
                for dx in 0..3 {
                    src[(y + dy - 1) * w + x + dx - 1] = 1000;
                }
            }
            src[y * w + x] = 1200;
        }
        let bp = Bandpass::new(1.0, 11, 1.0);
        let mut peaks = Vec::new();
        bp.peaks_in_band(&src, w, h, 0, h, 4, &mut BandScratch::default(), &mut peaks);
        let at: Vec<(u32, u32)> = peaks.iter().map(|p| (p.x, p.y)).collect();
        assert_eq!(at, vec![(10, 10), (30, 20)]);
    }
    /// Peaks the plain way from the whole filtered image.
    fn reference_peaks(f: &[f32], w: usize, h: usize, margin: usize) -> Vec<(u32, u32)> {
        let m = margin.max(1);
        let mut out = Vec::new();
        for y in m..h.saturating_sub(m) {
            for x in m..w.saturating_sub(m) {
                let v = f[y * w + x];
                let top = (y - 1..=y + 1)
                    .flat_map(|yy| (x - 1..=x + 1).map(move |xx| f[yy * w + xx]))
                    .fold(f32::MIN, f32::max);
                if v > 0.0 && v >= top {
                    out.push((x as u32, y as u32));
                }
            }
        }
        out
    }

    fn test_image(w: usize, h: usize) -> Vec<u16> {
        (0..w * h)
            .map(|i| ((i * 7919 + (i / w) * 104_729) % 4001) as u16)
            .collect()
    }

    fn peaks_in_bands(
        bp: &Bandpass,
        src: &[u16],
        w: usize,
        h: usize,
        rows: usize,
        margin: usize,
    ) -> Vec<Peak> {
        let mut scratch = BandScratch::default();
        let mut peaks = Vec::new();
        for y0 in (0..h).step_by(rows) {
            let y1 = (y0 + rows).min(h);
            bp.peaks_in_band(src, w, h, y0, y1, margin, &mut scratch, &mut peaks);
        }
        peaks
    }

    /// Widths around the eight-lane chunks, tiny images and images shorter than a band or
    /// than the boxcar: the filter still matches the direct one, the peaks match the plain
    /// search, and they do not depend on how the rows are split into bands.
    #[test]
    fn odd_sizes_and_any_banding_give_the_same_filter_and_peaks() {
        let bp = Bandpass::new(1.0, 9, 1.0);
        for &(w, h) in &[
            (5, 5),
            (6, 9),
            (7, 3),
            (8, 10),
            (9, 70),
            (10, 1),
            (15, 40),
            (16, 64),
            (17, 65),
            (33, 12),
            (1, 6),
            (2, 2),
        ] {
            let src = test_image(w, h);
            let fast = filtered(&bp, &src, w, h);
            let slow = reference(&bp, &src, w, h);
            for (i, (a, b)) in fast.iter().zip(&slow).enumerate() {
                assert!(
                    (a - b).abs() < 2e-3 * b.abs().max(1.0),
                    "{w}x{h} pixel {i}: {a} vs {b}"
                );
            }
            for margin in [1, 2] {
                let whole = peaks_in_bands(&bp, &src, w, h, h, margin);
                let at: Vec<(u32, u32)> = whole.iter().map(|p| (p.x, p.y)).collect();
                assert_eq!(at, reference_peaks(&fast, w, h, margin), "{w}x{h}");
                for rows in [1, 3, 7, BAND_ROWS] {
                    assert_eq!(
                        peaks_in_bands(&bp, &src, w, h, rows, margin),
                        whole,
                        "{w}x{h}, bands of {rows}"
                    );
                }
            }
        }
    }
}
