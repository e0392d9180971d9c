//! The band-pass filter that finds spheres, and the local maxima of its output.
//!
//! A Gaussian of width `noise_sigma` (the camera noise scale) minus a boxcar mean of side
//! `box_size` (the background), both separable, with edges extended by the nearest pixel as
//! trackpy does. The image is filtered in bands of rows, each band with its own halo, so
//! the working set stays in cache and bands can be filtered in parallel: the boxcar is
//! summed exactly in integers and the Gaussian in a fixed order, so a band gives the same
//! values whichever other bands exist.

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
    kernel: Vec<f32>,
    box_radius: usize,
    threshold: f32,
}

/// Rows per band: the halo (Gaussian and boxcar radii) costs little next to this.
pub const BAND_ROWS: usize = 64;

impl Bandpass {
    /// `noise_sigma` > 0 px (kernel truncated at 4 sigma), `box_size` odd; samples below
    /// `threshold` after subtraction are set to 0.
    pub fn new(noise_sigma: f64, box_size: usize, threshold: f64) -> Self {
        let radius = (4.0 * noise_sigma).round().max(1.0) as usize;
        let mut kernel: Vec<f64> = (0..=2 * radius)
            .map(|i| {
                let d = i as f64 - radius as f64;
                (-d * d / (2.0 * noise_sigma * noise_sigma)).exp()
            })
            .collect();
        let sum: f64 = kernel.iter().sum();
        kernel.iter_mut().for_each(|k| *k /= sum);
        Bandpass {
            kernel: kernel.into_iter().map(|k| k as f32).collect(),
            box_radius: box_size / 2,
            threshold: threshold as f32,
        }
    }

    /// The rms of the filtered noise over that of white noise in the image (the boxcar's
    /// small share left out).
    pub fn noise_gain(&self) -> f32 {
        self.kernel.iter().map(|k| k * k).sum()
    }

    fn g_radius(&self) -> usize {
        self.kernel.len() / 2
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
        let w = width;
        let gr = self.g_radius();
        let br = self.box_radius;
        let clamp_row = |y: isize| y.clamp(0, height as isize - 1) as usize;
        // Rows of the filtered output we need: y0-1 ..= y1 (exclusive y1+1), clamped.
        let fa = y0 as isize - 1;
        let fb = y1 as isize + 1;
        let nf = (fb - fa) as usize;
        let s = scratch;
        // Horizontal Gaussian of rows fa-gr .. fb+gr.
        let ng = nf + 2 * gr;
        s.gh.resize(ng * w, 0.0);
        s.pad.resize(w + 2 * gr.max(br) + 2, 0.0);
        for i in 0..ng {
            let row = &src[clamp_row(fa - gr as isize + i as isize) * w..][..w];
            self.hgauss(row, &mut s.pad, &mut s.gh[i * w..(i + 1) * w]);
        }
        // Horizontal box sums of rows fa-br .. fb+br, exact in integers.
        let nb = nf + 2 * br;
        s.bh.resize(nb * w, 0);
        for i in 0..nb {
            let row = &src[clamp_row(fa - br as isize + i as isize) * w..][..w];
            hbox(row, br, &mut s.bh[i * w..(i + 1) * w]);
        }
        // Vertical passes, then the band-passed rows.
        s.bp.resize(nf * w, 0.0);
        s.acc.resize(w, 0);
        s.acc.fill(0);
        for i in 0..=2 * br {
            let r = &s.bh[i * w..(i + 1) * w];
            s.acc.iter_mut().zip(r).for_each(|(a, &b)| *a += b);
        }
        let inv_area = 1.0 / ((2 * br + 1) * (2 * br + 1)) as f32;
        let thr = self.threshold;
        s.col.resize(w, 0.0);
        for j in 0..nf {
            if j > 0 {
                let (add, sub) = (j + 2 * br, j - 1);
                let (lo, hi) = s.bh.split_at(add * w);
                let sub = &lo[sub * w..(sub + 1) * w];
                let add = &hi[..w];
                for ((a, &p), &m) in s.acc.iter_mut().zip(add).zip(sub) {
                    *a = *a + p - m;
                }
            }
            s.col.fill(0.0);
            for (k, &g) in self.kernel.iter().enumerate() {
                let r = &s.gh[(j + k) * w..(j + k + 1) * w];
                s.col.iter_mut().zip(r).for_each(|(c, &v)| *c += g * v);
            }
            let out_row = &mut s.bp[j * w..(j + 1) * w];
            for ((o, &c), &a) in out_row.iter_mut().zip(&s.col).zip(&s.acc) {
                let v = c - a as f32 * inv_area;
                *o = if v >= thr { v } else { 0.0 };
            }
        }
        // Rows of the band in output-row coordinates: y -> j = y - fa. A clamped halo row
        // at the image edge repeats the edge row, which the margin keeps out of the test.
        let xa = margin.max(1);
        let xb = w.saturating_sub(margin.max(1));
        let ya = y0.max(margin);
        let yb = y1.min(height.saturating_sub(margin));
        // Row maxima over three columns, then a sample is a peak when it equals the 3x3
        // maximum (flat tops give several, which the separation test merges).
        s.hmax.resize(nf * w, 0.0);
        for j in 0..nf {
            let r = &s.bp[j * w..(j + 1) * w];
            let o = &mut s.hmax[j * w..(j + 1) * w];
            o[0] = r[0].max(r[1]);
            o[w - 1] = r[w - 2].max(r[w - 1]);
            for x in 1..w - 1 {
                o[x] = r[x - 1].max(r[x]).max(r[x + 1]);
            }
        }
        for y in ya..yb {
            let j = (y as isize - fa) as usize;
            let mid = &s.bp[j * w..(j + 1) * w];
            let (up, m3, dn) = (
                &s.hmax[(j - 1) * w..j * w],
                &s.hmax[j * w..(j + 1) * w],
                &s.hmax[(j + 1) * w..(j + 2) * w],
            );
            for x in xa..xb {
                let v = mid[x];
                if v > 0.0 && v >= up[x].max(m3[x]).max(dn[x]) {
                    out.push(Peak {
                        x: x as u32,
                        y: y as u32,
                        value: v,
                    });
                }
            }
        }
    }

    fn hgauss(&self, row: &[u16], pad: &mut [f32], out: &mut [f32]) {
        let w = row.len();
        let gr = self.g_radius();
        let pad = &mut pad[..w + 2 * gr];
        let (first, last) = (f32::from(row[0]), f32::from(row[w - 1]));
        pad[..gr].fill(first);
        for (p, &v) in pad[gr..gr + w].iter_mut().zip(row) {
            *p = f32::from(v);
        }
        pad[gr + w..].fill(last);
        out.fill(0.0);
        for (k, &g) in self.kernel.iter().enumerate() {
            let src = &pad[k..k + w];
            out.iter_mut().zip(src).for_each(|(o, &v)| *o += g * v);
        }
    }
}

/// Horizontal running sums of `2 br + 1` samples, edges extended.
fn hbox(row: &[u16], br: usize, out: &mut [u32]) {
    let w = row.len() as isize;
    let at = |i: isize| u32::from(row[i.clamp(0, w - 1) as usize]);
    let br = br as isize;
    let mut s: u32 = (-br..=br).map(at).sum();
    out[0] = s;
    // Clamped indices only where the window leaves the row.
    let lo = (br + 1).min(w);
    let hi = (w - br).max(lo);
    for x in 1..lo {
        s = s + at(x + br) - at(x - br - 1);
        out[x as usize] = s;
    }
    for x in lo..hi {
        let (xa, xb) = ((x + br) as usize, (x - br - 1) as usize);
        s = s + u32::from(row[xa]) - u32::from(row[xb]);
        out[x as usize] = s;
    }
    for x in hi.max(1)..w {
        s = s + at(x + br) - at(x - br - 1);
        out[x as usize] = s;
    }
}

/// Buffers one band needs, reused across bands and frames.
#[derive(Debug, Default, Clone)]
pub struct BandScratch {
    gh: Vec<f32>,
    bh: Vec<u32>,
    bp: Vec<f32>,
    acc: Vec<u32>,
    col: Vec<f32>,
    pad: Vec<f32>,
    hmax: Vec<f32>,
}

/// The band-passed image itself, for inspection and tests (the locator never stores it).
pub fn filtered(bp: &Bandpass, src: &[u16], width: usize, height: usize) -> Vec<f32> {
    let mut scratch = BandScratch::default();
    let mut out = Vec::with_capacity(width * height);
    let mut peaks = Vec::new();
    for y0 in (0..height).step_by(BAND_ROWS) {
        let y1 = (y0 + BAND_ROWS).min(height);
        bp.peaks_in_band(src, width, height, y0, y1, 0, &mut scratch, &mut peaks);
        out.extend_from_slice(&scratch.bp[width..(y1 - y0 + 1) * width]);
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
        let mut out = vec![0.0f32; w * h];
        for y in 0..h as isize {
            for x in 0..w as isize {
                let mut g = 0.0;
                for (i, &ki) in bp.kernel.iter().enumerate() {
                    for (j, &kj) in bp.kernel.iter().enumerate() {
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
}
