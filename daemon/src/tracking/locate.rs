//! Finding spheres in one frame: band-pass, local maxima, centroid refinement, filters.
//!
//! 1. Candidates: peaks of the band-passed image ([`super::bandpass`]) at least `margin` px
//!    inside the frame, a fainter one dropped when a brighter one lies within half the
//!    separation.
//! 2. Integer-mask centroid, as trackpy's `refine_com`: the centroid of `raw - background`
//!    over a disc of radius `floor(mask_radius) - 1` around an integer centre, the mask
//!    moved by whole pixels while the offset exceeds 0.5 px (at most 10 moves, and at most
//!    2 px from the peak, so that a touching neighbour cannot draw it onto itself).
//!    Features that converged within `separation` of a heavier one are dropped.
//! 3. Sub-pixel centroid (three sweeps, [`super::refine`]): a soft mask with an
//!    anti-aliased edge is centred on the estimate itself, so a position does not lock to
//!    the pixel grid, and the light each neighbour adds to the mask (its scale times the
//!    frame's mean sphere profile, from tabulated integrals) is taken off the mask's sums.
//!    Neighbours sit at the previous sweep's positions; the last sweep iterates to
//!    1e-3 px. See `docs/TRACKING.md`.
//! 4. Filters on mass (integrated `raw - background` in the mask), size (radius of
//!    gyration) and eccentricity.

use super::bandpass::{BAND_ROWS, BandScratch, Bandpass, Peak};
use super::image::Image;
use super::refine::{Corrected, Frame, Patch, Profile, SoftMask, integer_centroid, moments};
use rayon::prelude::*;
use std::time::{Duration, Instant};

/// How spheres are found. Lengths in pixels.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LocateParams {
    /// Odd, a little more than a sphere's apparent diameter (11 for the lab's 9.5 px).
    pub diameter: usize,
    /// The least distance between two features; `diameter / 2` when `None` (centroids of touching spheres start closer than their true distance).
    pub separation: Option<f64>,
    /// Width (sigma) of the Gaussian noise filter.
    pub noise_size: f64,
    /// Side of the background boxcar (odd); `2 diameter - 1` when `None`.
    pub smoothing_size: Option<usize>,
    /// Band-passed samples below this are 0 (counts).
    pub threshold: f64,
    /// Least integrated brightness above the background.
    pub minmass: f64,
    /// Largest radius of gyration kept.
    pub maxsize: Option<f64>,
    /// Largest eccentricity kept (0 is round).
    pub max_ecc: Option<f64>,
    /// The background level in counts; the 20th percentile of a sample of the frame when
    /// `None`.
    pub background: Option<f64>,
    /// Radius of the centroid mask; `diameter / 2` when `None`.
    pub mask_radius: Option<f64>,
    /// Sweeps of the neighbour-corrected centroid (0: plain trackpy-like centroids).
    pub sweeps: usize,
    /// Threads for one frame (1: this thread; results do not depend on it).
    pub threads: usize,
}

impl Default for LocateParams {
    fn default() -> Self {
        LocateParams {
            diameter: 11,
            separation: None,
            noise_size: 1.0,
            smoothing_size: None,
            threshold: 1.0,
            minmass: 0.0,
            maxsize: None,
            max_ecc: None,
            background: None,
            mask_radius: None,
            sweeps: 3,
            threads: 1,
        }
    }
}

/// Why parameters or a frame are refused, naming the parameter.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LocateError {
    #[error("invalid {param}: {message}")]
    Param {
        param: &'static str,
        message: String,
    },
    #[error("frame of {width}x{height} px is smaller than the {need} px a feature needs")]
    TooSmall {
        width: usize,
        height: usize,
        need: usize,
    },
    #[error("cannot start {0} threads: {1}")]
    Threads(usize, String),
}

/// One located sphere. Positions in pixels, the centre of the top-left pixel at (0, 0), x
/// along columns.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Feature {
    pub x: f64,
    pub y: f64,
    /// Integrated brightness above the background in the mask, counts.
    pub mass: f64,
    /// Radius of gyration of that brightness, px.
    pub size: f64,
    /// Eccentricity, 0 for a round feature.
    pub ecc: f64,
    /// Peak value of the band-passed image.
    pub signal: f64,
}

/// Resolved parameters.
#[derive(Debug, Clone)]
struct Resolved {
    separation: f64,
    mask_radius: f64,
    margin: usize,
}

/// Locates spheres frame after frame, reusing its buffers.
pub struct Locator {
    params: LocateParams,
    resolved: Resolved,
    bandpass: Bandpass,
    scratch: Vec<BandScratch>,
    hist: Vec<u32>,
    pool: Option<rayon::ThreadPool>,
    timings: StageTimes,
}

/// Wall-clock time of each stage of one frame, for benchmarks.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StageTimes {
    /// Noise and background estimates, band-pass and candidate peaks.
    pub peaks: Duration,
    /// Integer-mask centroids and the separation test.
    pub coarse: Duration,
    /// Neighbour lists and profile estimates, all sweeps.
    pub neighbours: Duration,
    /// Each sweep of neighbour-corrected centroids.
    pub sweeps: Vec<Duration>,
    /// Moments and filters.
    pub moments: Duration,
}

impl std::fmt::Debug for Locator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Locator")
            .field("params", &self.params)
            .finish_non_exhaustive()
    }
}

impl Locator {
    pub fn new(params: LocateParams) -> Result<Self, LocateError> {
        let bad = |param, message: String| Err(LocateError::Param { param, message });
        let d = params.diameter;
        if d < 3 || d.is_multiple_of(2) {
            return bad("diameter", format!("{d}: must be odd and at least 3 px"));
        }
        let separation = params.separation.unwrap_or(0.5 * d as f64);
        if !(separation.is_finite() && separation >= 0.0) {
            return bad("separation", format!("{separation}: must be 0 or more"));
        }
        if !(params.noise_size.is_finite() && params.noise_size > 0.0) {
            return bad(
                "noise_size",
                format!("{}: must be positive", params.noise_size),
            );
        }
        let box_size = params.smoothing_size.unwrap_or(2 * d - 1);
        if box_size.is_multiple_of(2) || box_size < 3 {
            return bad(
                "smoothing_size",
                format!("{box_size}: must be odd and at least 3"),
            );
        }
        if (box_size as f64) <= 2.0 * params.noise_size {
            return bad(
                "smoothing_size",
                format!("{box_size}: must exceed twice noise_size"),
            );
        }
        let mask_radius = params.mask_radius.unwrap_or(d as f64 / 2.0);
        if !(mask_radius.is_finite() && mask_radius >= 1.0) {
            return bad("mask_radius", format!("{mask_radius}: must be at least 1"));
        }
        if !params.threshold.is_finite() || !params.minmass.is_finite() {
            return bad("threshold/minmass", "must be finite".into());
        }
        if params.threads == 0 {
            return bad("threads", "must be at least 1".into());
        }
        // A pool of its own even for one thread: the parallel iterators of the refinement
        // then run on exactly `threads` threads, never on the global pool.
        let pool = Some(
            rayon::ThreadPoolBuilder::new()
                .num_threads(params.threads)
                .build()
                .map_err(|e| LocateError::Threads(params.threads, e.to_string()))?,
        );
        Ok(Locator {
            bandpass: Bandpass::new(params.noise_size, box_size, params.threshold),
            resolved: Resolved {
                separation,
                mask_radius,
                margin: (mask_radius + 0.5).ceil() as usize,
            },
            params,
            scratch: Vec::new(),
            hist: Vec::new(),
            pool,
            timings: StageTimes::default(),
        })
    }

    pub fn params(&self) -> &LocateParams {
        &self.params
    }

    /// Features closer than this to an edge (their mask would leave the frame) are not
    /// reported, px.
    pub fn margin(&self) -> usize {
        self.resolved.margin
    }

    /// The features of one frame, in row-major order of their first candidate.
    pub fn locate(&mut self, img: &Image) -> Result<Vec<Feature>, LocateError> {
        let (w, h) = (img.width(), img.height());
        let need = 2 * self.resolved.margin + 3;
        if w < need || h < need {
            return Err(LocateError::TooSmall {
                width: w,
                height: h,
                need,
            });
        }
        let t0 = Instant::now();
        let bg = match self.params.background {
            Some(b) => b as f32,
            None => self.background(img),
        };
        let noise = self.noise(img);
        let peaks = self.peaks(img, noise);
        self.timings = StageTimes {
            peaks: t0.elapsed(),
            ..StageTimes::default()
        };
        let frame = Frame {
            px: img.pixels(),
            w,
            h,
            bg,
        };
        let r = self.resolved.clone();
        let params = &self.params;
        let times = &mut self.timings;
        let features = match &self.pool {
            Some(pool) => pool.install(|| refine_all(&frame, &peaks, &r, params, times)),
            None => refine_all(&frame, &peaks, &r, params, times),
        };
        Ok(features)
    }

    /// Where the last [`Locator::locate`] spent its time (wall clock).
    pub fn timings(&self) -> &StageTimes {
        &self.timings
    }

    /// The candidates of stage 1 (before refinement), for inspection.
    pub fn candidates(&mut self, img: &Image) -> Vec<Peak> {
        let noise = self.noise(img);
        self.peaks(img, noise)
    }

    /// The camera noise, counts rms: 1.4826 times the median absolute difference of
    /// horizontal neighbours over sqrt(2), on every 4th row (robust to sphere edges).
    fn noise(&mut self, img: &Image) -> f32 {
        let n = 1usize << img.bit_depth();
        self.hist.clear();
        self.hist.resize(n, 0);
        let mut count = 0u32;
        for y in (0..img.height()).step_by(4) {
            for p in img.row(y).chunks_exact(2) {
                self.hist[usize::from(p[0].abs_diff(p[1])).min(n - 1)] += 1;
                count += 1;
            }
        }
        let mut acc = 0;
        for (v, &c) in self.hist.iter().enumerate() {
            acc += c;
            if 2 * acc > count {
                return 1.4826 * v as f32 / std::f32::consts::SQRT_2;
            }
        }
        0.0
    }

    /// The 20th percentile of every 4th sample of every 4th row: between the spheres.
    fn background(&mut self, img: &Image) -> f32 {
        let n = 1usize << img.bit_depth();
        self.hist.clear();
        self.hist.resize(n, 0);
        let mut count = 0u32;
        for y in (0..img.height()).step_by(4) {
            for &p in img.row(y).iter().step_by(4) {
                self.hist[usize::from(p).min(n - 1)] += 1;
                count += 1;
            }
        }
        let target = count / 5;
        let mut acc = 0;
        for (v, &c) in self.hist.iter().enumerate() {
            acc += c;
            if acc > target {
                return v as f32;
            }
        }
        0.0
    }

    /// Candidates of the whole frame, band by band (in parallel with a pool).
    fn peaks(&mut self, img: &Image, noise: f32) -> Vec<Peak> {
        let (w, h) = (img.width(), img.height());
        let bands: Vec<(usize, usize)> = (0..h)
            .step_by(BAND_ROWS)
            .map(|y0| (y0, (y0 + BAND_ROWS).min(h)))
            .collect();
        let margin = self.resolved.margin;
        let bp = &self.bandpass;
        let src = img.pixels();
        let serial = self.params.threads == 1;
        let mut peaks = match &self.pool {
            _ if serial => {
                if self.scratch.is_empty() {
                    self.scratch.push(BandScratch::default());
                }
                let s = &mut self.scratch[0];
                let mut out = Vec::new();
                for &(y0, y1) in &bands {
                    bp.peaks_in_band(src, w, h, y0, y1, margin, s, &mut out);
                }
                out
            }
            None => unreachable!("a pool is always built"),
            Some(pool) => pool.install(|| {
                bands
                    .par_iter()
                    .map_init(BandScratch::default, |s, &(y0, y1)| {
                        let mut out = Vec::new();
                        bp.peaks_in_band(src, w, h, y0, y1, margin, s, &mut out);
                        out
                    })
                    .collect::<Vec<_>>()
                    .concat()
            }),
        };
        // Peaks within the noise, or far below the bright ones, are noise on the background.
        if !peaks.is_empty() {
            let mut v: Vec<f32> = peaks.iter().map(|p| p.value).collect();
            let k = (v.len() * 9) / 10;
            let k = k.min(v.len() - 1);
            let floor = (0.25 * *v.select_nth_unstable_by(k, f32::total_cmp).1)
                .max(PEAK_SNR * noise * self.bandpass.noise_gain());
            peaks.retain(|p| p.value >= floor);
        }
        let keep = suppress(
            peaks.len(),
            |i| (f64::from(peaks[i].x), f64::from(peaks[i].y)),
            |i| f64::from(peaks[i].value),
            self.resolved.separation / 2.0,
        );
        keep.into_iter().map(|i| peaks[i]).collect()
    }
}

/// A candidate's band-passed value must exceed this many times the band-passed noise.
const PEAK_SNR: f32 = 6.0;

/// Indices kept when, in decreasing `weight` order, an item is dropped if a kept one lies
/// closer than `radius`; kept indices come back in increasing order.
fn suppress(
    n: usize,
    pos: impl Fn(usize) -> (f64, f64),
    weight: impl Fn(usize) -> f64,
    radius: f64,
) -> Vec<usize> {
    if radius <= 0.0 || n == 0 {
        return (0..n).collect();
    }
    // Weights once, then sorted (the comparator would otherwise recompute them).
    let w: Vec<f64> = (0..n).map(&weight).collect();
    let mut order: Vec<u32> = (0..n as u32).collect();
    order.sort_unstable_by(|&a, &b| w[b as usize].total_cmp(&w[a as usize]).then(a.cmp(&b)));
    let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
    for i in 0..n {
        let (x, y) = pos(i);
        x0 = x0.min(x);
        y0 = y0.min(y);
        x1 = x1.max(x);
        y1 = y1.max(y);
    }
    let grid = Grid::new(x0, y0, x1, y1, radius);
    // Kept items per cell as linked lists: a head per cell and a next per item, so the
    // grid (fine: cells of the suppression radius) costs one word per cell.
    const NONE: u32 = u32::MAX;
    let mut head = vec![NONE; grid.nx * grid.ny];
    let mut next = vec![NONE; n];
    let r2 = radius * radius;
    let mut kept = Vec::new();
    for i in order {
        let i = i as usize;
        let (x, y) = pos(i);
        let (gx, gy) = grid.cell(x, y);
        let mut free = true;
        'scan: for cy in gy.saturating_sub(1)..=(gy + 1).min(grid.ny - 1) {
            for cx in gx.saturating_sub(1)..=(gx + 1).min(grid.nx - 1) {
                let mut k = head[cy * grid.nx + cx];
                while k != NONE {
                    let (kx, ky) = pos(k as usize);
                    if (kx - x).powi(2) + (ky - y).powi(2) < r2 {
                        free = false;
                        break 'scan;
                    }
                    k = next[k as usize];
                }
            }
        }
        if free {
            let c = gy * grid.nx + gx;
            next[i] = head[c];
            head[c] = i as u32;
            kept.push(i);
        }
    }
    kept.sort_unstable();
    kept
}

/// Square cells over a bounding box.
struct Grid {
    x0: f64,
    y0: f64,
    size: f64,
    nx: usize,
    ny: usize,
}

impl Grid {
    fn new(x0: f64, y0: f64, x1: f64, y1: f64, size: f64) -> Self {
        Grid {
            x0,
            y0,
            size,
            nx: (((x1 - x0) / size).floor() as usize + 1).max(1),
            ny: (((y1 - y0) / size).floor() as usize + 1).max(1),
        }
    }

    fn cell(&self, x: f64, y: f64) -> (usize, usize) {
        (
            (((x - self.x0) / self.size).max(0.0) as usize).min(self.nx - 1),
            (((y - self.y0) / self.size).max(0.0) as usize).min(self.ny - 1),
        )
    }

    /// Every item's cell, as a CSR list: `start[c]..start[c + 1]` indexes `items`.
    fn bin(&self, pts: &[[f64; 2]]) -> (Vec<u32>, Vec<u32>) {
        let nc = self.nx * self.ny;
        let mut start = vec![0u32; nc + 1];
        let cells: Vec<usize> = pts
            .iter()
            .map(|p| {
                let (cx, cy) = self.cell(p[0], p[1]);
                cy * self.nx + cx
            })
            .collect();
        for &c in &cells {
            start[c + 1] += 1;
        }
        for c in 0..nc {
            start[c + 1] += start[c];
        }
        let mut fill = start.clone();
        let mut items = vec![0u32; pts.len()];
        for (i, &c) in cells.iter().enumerate() {
            items[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
        (start, items)
    }
}

/// Stages 2 to 4 of the module docs.
fn refine_all(
    f: &Frame,
    peaks: &[Peak],
    r: &Resolved,
    p: &LocateParams,
    times: &mut StageTimes,
) -> Vec<Feature> {
    let t0 = Instant::now();
    // One pixel inside the mask radius, so the rim of a touching neighbour does not draw
    // the mask onto it.
    let rmi = (r.mask_radius.floor() as usize).saturating_sub(1).max(1);
    // The patch holds every pixel the soft mask can reach from a centre within 1 px (per
    // axis) of a start within 1/2 px of the patch centre, and the integer mask's 2 px moves.
    let half = ((r.mask_radius + 2.0).ceil() as usize - 1).max(rmi + 2);
    let m = r.margin as i64;
    let mask = SoftMask::new((r.mask_radius + 0.5) as f32);
    // Stage 2, in parallel when called inside a pool.
    let coarse: Vec<(f64, f64, f64)> = peaks
        .par_iter()
        .with_min_len(64)
        .map_init(
            || Patch::new(half),
            |patch, pk| {
                patch.load(f, i64::from(pk.x), i64::from(pk.y));
                integer_centroid(patch, rmi, f, m)
            },
        )
        .collect();
    let keep = suppress(
        coarse.len(),
        |i| (coarse[i].0, coarse[i].1),
        |i| coarse[i].2,
        r.separation,
    );
    let mut pos: Vec<[f64; 2]> = keep.iter().map(|&i| [coarse[i].0, coarse[i].1]).collect();
    let signal: Vec<f64> = keep.iter().map(|&i| f64::from(peaks[i].value)).collect();
    times.coarse = t0.elapsed();
    if pos.is_empty() {
        return Vec::new();
    }
    // Stage 3: sweeps of neighbour-corrected centroids, neighbours and the profile from
    // the previous sweep's positions.
    let extent = (r.mask_radius + 2.0) as f32;
    let reach = r.mask_radius + 1.5 + f64::from(extent);
    let bounds = (
        [m as f64, m as f64],
        [(f.w as i64 - 1 - m) as f64, (f.h as i64 - 1 - m) as f64],
    );
    let mut scale = vec![1.0f32; pos.len()];
    let mut profile = None;
    // How far each feature moved in the last sweep: one whose neighbours all stayed put
    // comes out the same, and is skipped.
    let mut moved = vec![f32::INFINITY; pos.len()];
    let mut fused: Vec<Option<(f64, f64, f64)>> = Vec::new();
    let t0 = Instant::now();
    // Neighbour lists once, with room for the moves of every sweep (a centre moves by
    // little more than its integer-mask error, a fraction of a pixel); the kernel
    // skips those out of reach.
    let nbrs = Neighbours::new(&pos, reach + LIST_MARGIN);
    let closest = (0..pos.len())
        .flat_map(|i| nbrs.of(i).iter().map(move |&j| (i, j as usize)))
        .map(|(i, j)| (pos[i][0] - pos[j][0]).powi(2) + (pos[i][1] - pos[j][1]).powi(2))
        .fold(f64::INFINITY, f64::min)
        .sqrt() as f32;
    times.neighbours = t0.elapsed();
    for sweep in 0..p.sweeps {
        let t0 = Instant::now();
        // The profile from the first two sweeps' positions (the first are pixel-locked
        // by the integer mask); later sweeps change it little.
        if sweep < 2 {
            profile = Some(Profile::estimate(
                f,
                &pos,
                |i| nbrs.of(i),
                extent,
                mask,
                closest,
            ));
        }
        times.neighbours += t0.elapsed();
        let t0 = Instant::now();
        let kernel = Corrected {
            profile: profile.as_ref().expect("estimated in the first sweep"),
            mask,
            bounds,
        };
        let (prev, prev_scale, prev_moved) = (&pos, &scale, &moved);
        let last = sweep + 1 == p.sweeps;
        let next: Vec<Refined> = (0..prev.len())
            .into_par_iter()
            .with_min_len(64)
            .map_init(
                || (Patch::new(half), Vec::new()),
                |(patch, buf), i| {
                    let near = nbrs.of(i);
                    let stale =
                        sweep < 2 || near.iter().any(|&j| prev_moved[j as usize] > SKIP_BELOW);
                    if !stale {
                        return Refined {
                            pos: prev[i],
                            scale: prev_scale[i],
                            moments: None,
                        };
                    }
                    let [x, y] = prev[i];
                    patch.load(f, x.round() as i64, y.round() as i64);
                    let others = near
                        .iter()
                        .map(|&j| (prev[j as usize], prev_scale[j as usize]));
                    let (pos, scale) =
                        kernel.centroid(patch, prev[i], others, buf, tolerance(sweep, p.sweeps));
                    // The last sweep's patch holds the final position's mask too.
                    let moments = last.then(|| moments(patch, pos[0], pos[1], mask));
                    Refined {
                        pos,
                        scale,
                        moments,
                    }
                },
            )
            .collect();
        moved = next
            .iter()
            .zip(&pos)
            .map(|(q, o)| ((q.pos[0] - o[0]).powi(2) + (q.pos[1] - o[1]).powi(2)).sqrt() as f32)
            .collect();
        pos = next.iter().map(|q| q.pos).collect();
        scale = next.iter().map(|q| q.scale).collect();
        fused = next.iter().map(|q| q.moments).collect();
        times.sweeps.push(t0.elapsed());
    }
    // Stage 4: moments (where the last sweep did not give them) and filters.
    let t0 = Instant::now();
    let features = pos
        .par_iter()
        .zip(signal.par_iter())
        .enumerate()
        .with_min_len(64)
        .map_init(
            || Patch::new(half),
            |patch, (i, (q, &signal))| {
                let (mass, size, ecc) = fused.get(i).copied().flatten().unwrap_or_else(|| {
                    patch.load(f, q[0].round() as i64, q[1].round() as i64);
                    moments(patch, q[0], q[1], mask)
                });
                let inside = |v: f64, n: usize| v >= m as f64 && v <= (n as i64 - 1 - m) as f64;
                let ok = inside(q[0], f.w)
                    && inside(q[1], f.h)
                    && mass >= p.minmass
                    && mass > 0.0
                    && p.maxsize.is_none_or(|s| size <= s)
                    && p.max_ecc.is_none_or(|e| ecc <= e);
                ok.then_some(Feature {
                    x: q[0],
                    y: q[1],
                    mass,
                    size,
                    ecc,
                    signal,
                })
            },
        )
        .flatten()
        .collect();
    times.moments = t0.elapsed();
    features
}

/// One feature after a sweep.
struct Refined {
    pos: [f64; 2],
    scale: f32,
    /// Mass, size and eccentricity, from the last sweep.
    moments: Option<(f64, f64, f64)>,
}

/// How far a sweep iterates its centroids, px: loosely while neighbours are still to move
/// (their positions only feed the next sweep), to 1e-3 px in the last.
fn tolerance(sweep: usize, sweeps: usize) -> f32 {
    match sweeps - sweep {
        1 => 1e-3,
        2 => 1e-2,
        _ => 5e-2,
    }
}

/// A feature is refined again only when a neighbour moved more than this in the last
/// sweep, px: 0, so that only features with no neighbour at all (whose result cannot
/// change) are skipped. Skipping features whose neighbours moved by less than 2e-3 px
/// left them short of convergence and biased T by -0.3 %.
const SKIP_BELOW: f32 = 0.0;

/// Slack of the neighbour lists over the reach of a neighbour's light, px.
const LIST_MARGIN: f64 = 2.0;

/// For each feature, the others within `reach` (CSR lists).
struct Neighbours {
    start: Vec<u32>,
    items: Vec<u32>,
}

impl Neighbours {
    fn new(pos: &[[f64; 2]], reach: f64) -> Self {
        let (mut x0, mut y0, mut x1, mut y1) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for q in pos {
            x0 = x0.min(q[0]);
            y0 = y0.min(q[1]);
            x1 = x1.max(q[0]);
            y1 = y1.max(q[1]);
        }
        let grid = Grid::new(x0, y0, x1, y1, reach);
        let (cs, ci) = grid.bin(pos);
        let mut start = Vec::with_capacity(pos.len() + 1);
        let mut items = Vec::with_capacity(pos.len() * 8);
        start.push(0);
        for (i, &[x, y]) in pos.iter().enumerate() {
            let (gx, gy) = grid.cell(x, y);
            for cy in gy.saturating_sub(1)..=(gy + 1).min(grid.ny - 1) {
                for cx in gx.saturating_sub(1)..=(gx + 1).min(grid.nx - 1) {
                    let c = cy * grid.nx + cx;
                    for &j in &ci[cs[c] as usize..cs[c + 1] as usize] {
                        let q = pos[j as usize];
                        let d2 = (q[0] - x).powi(2) + (q[1] - y).powi(2);
                        if j as usize != i && d2 < reach * reach {
                            items.push(j);
                        }
                    }
                }
            }
            start.push(items.len() as u32);
        }
        Neighbours { start, items }
    }

    fn of(&self, i: usize) -> &[u32] {
        &self.items[self.start[i] as usize..self.start[i + 1] as usize]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use kovacs_sim::render::{RenderConfig, Renderer};

    fn quiet(w: usize, h: usize) -> Renderer {
        Renderer::new(RenderConfig {
            width: w,
            height: h,
            gain: 0.0,
            read_noise: 0.0,
            ..RenderConfig::default()
        })
        .unwrap()
    }

    #[test]
    fn refuses_even_or_tiny_diameters_by_name() {
        for d in [0, 2, 10] {
            let e = Locator::new(LocateParams {
                diameter: d,
                ..LocateParams::default()
            })
            .unwrap_err();
            assert!(
                matches!(
                    e,
                    LocateError::Param {
                        param: "diameter",
                        ..
                    }
                ),
                "{e}"
            );
        }
    }

    #[test]
    fn an_isolated_sphere_is_found_where_it_is_at_any_sub_pixel_offset() {
        let r = quiet(48, 48);
        let mut loc = Locator::new(LocateParams::default()).unwrap();
        for k in 0..10 {
            let (x0, y0) = (20.0 + 0.1 * k as f64, 23.0 + 0.07 * k as f64);
            let f = loc.locate(&r.render(&[x0], &[y0], 0).into()).unwrap();
            assert_eq!(f.len(), 1, "{f:?}");
            assert!(
                (f[0].x - x0).abs() < 0.02 && (f[0].y - y0).abs() < 0.02,
                "{f:?} vs {x0} {y0}"
            );
        }
    }

    #[test]
    fn touching_spheres_are_both_found_without_bias() {
        let r = quiet(64, 64);
        let mut loc = Locator::new(LocateParams::default()).unwrap();
        for k in 0..8 {
            let a = 0.4 + k as f64 * std::f64::consts::PI / 8.0;
            let (x0, y0) = (31.3, 30.8);
            let (x1, y1) = (x0 + 9.5 * a.cos(), y0 + 9.5 * a.sin());
            let mut f = loc
                .locate(&r.render(&[x0, x1], &[y0, y1], 0).into())
                .unwrap();
            assert_eq!(f.len(), 2, "angle {a}: {f:?}");
            f.sort_by(|p, q| {
                (p.x - x0)
                    .hypot(p.y - y0)
                    .total_cmp(&(q.x - x0).hypot(q.y - y0))
            });
            let e0 = (f[0].x - x0).hypot(f[0].y - y0);
            let e1 = (f[1].x - x1).hypot(f[1].y - y1);
            assert!(e0 < 0.1 && e1 < 0.1, "angle {a}: errors {e0} {e1}");
        }
    }
}
