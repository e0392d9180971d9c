//! Finding spheres in one frame: band-pass, local maxima, centroid refinement, filters.
//!
//! 1. Candidates: peaks of the band-passed image ([`super::bandpass`], the frame extended
//!    by its background) at least 1 px inside the frame, a fainter one dropped when a
//!    brighter one lies within half the separation.
//! 2. Integer-mask centroid, as trackpy's `refine_com`: the centroid of `raw - background`
//!    over a disc of radius `floor(mask_radius)` around an integer centre, the mask
//!    moved by whole pixels while the offset exceeds 0.5 px (at most 10 moves, and at most
//!    2 px from the peak, so that a touching neighbour cannot draw it onto itself).
//!    Features that converged within `separation` of a heavier one are dropped.
//! 3. Sub-pixel centroid (two sweeps, [`super::refine`]): a soft mask with an
//!    anti-aliased edge is centred on the estimate itself, so a position does not lock to
//!    the pixel grid, and the light each neighbour adds to the mask (its scale times the
//!    frame's mean sphere profile, from tabulated integrals) is taken off the mask's sums.
//!    The sweeps are Gauss-Seidel: neighbours sit at their newest positions, of this sweep
//!    where they have one (cells in four colours keep that parallel and deterministic);
//!    the last sweep iterates to 3e-3 px. See `docs/TRACKING.md`.
//!    A window that crosses the frame's edge is refined over the frame's pixels, against
//!    the profile over the same pixels ([`super::refine`], `centroid_cut`).
//! 4. Filters on mass (integrated `raw - background` in the mask), size (radius of
//!    gyration) and eccentricity; the centre in the frame (at least half the disc in
//!    view: docs/TRACKING.md, "Edges").

use super::bandpass::{BAND_ROWS, BandScratch, Bandpass, Peak};
use super::cells::{Neighbours, suppress, suppress_pixels};
use super::image::Image;
use super::refine::{Corrected, Frame, Patch, Profile, SoftMask, integer_centroid, moments};
use rayon::prelude::*;
use std::sync::Arc;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering::Relaxed};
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
            sweeps: 2,
            threads: 1,
        }
    }
}

impl LocateParams {
    /// The defaults for spheres that look `diameter_px` wide: the odd feature size a little
    /// above it that trackpy's method wants (11 for the lab's 9.5 px).
    pub fn for_sphere(diameter_px: f64) -> Self {
        let d = diameter_px.ceil().max(1.0) as usize + 1;
        LocateParams {
            diameter: d | 1,
            ..LocateParams::default()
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
    pool: Arc<rayon::ThreadPool>,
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
        let pool = Arc::new(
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

    /// Features closer than this to an edge have masks cut by it (refined over the
    /// frame's pixels only; reported while their centre lies in the frame), px.
    pub fn margin(&self) -> usize {
        self.resolved.margin
    }

    /// The features of one frame, in row-major order of their first candidate.
    pub fn locate(&mut self, img: &Image) -> Result<Vec<Feature>, LocateError> {
        self.in_pool(|loc| loc.locate_here(img))
    }

    /// Runs `job` on the locator's own pool, all of it: with one thread a frame is then
    /// worked on one thread from band-pass to filters, not handed from the caller's thread
    /// to the pool's halfway through. (A handle of its own, as `job` borrows the locator.)
    fn in_pool<T: Send>(&mut self, job: impl FnOnce(&mut Self) -> T + Send) -> T {
        let pool = Arc::clone(&self.pool);
        pool.install(|| job(self))
    }

    /// The frame's size, refused when a feature cannot fit, and its background level.
    fn sized_background(&mut self, img: &Image) -> Result<(usize, usize, f32), LocateError> {
        let (w, h) = (img.width(), img.height());
        let need = 2 * self.resolved.margin + 3;
        if w < need || h < need {
            return Err(LocateError::TooSmall {
                width: w,
                height: h,
                need,
            });
        }
        let bg = match self.params.background {
            Some(b) => b as f32,
            None => self.background(img),
        };
        Ok((w, h, bg))
    }

    fn locate_here(&mut self, img: &Image) -> Result<Vec<Feature>, LocateError> {
        let t0 = Instant::now();
        let (w, h, bg) = self.sized_background(img)?;
        let noise = self.noise(img);
        // The frame extended by its background: a sphere cut by the edge peaks inside.
        self.bandpass.edge = Some(bg.round().clamp(0.0, f32::from(u16::MAX)) as u16);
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
        Ok(refine_all(
            &frame,
            &peaks,
            &self.resolved,
            &self.params,
            &mut self.timings,
        ))
    }

    /// The features of a frame that follows closely on one already located: `starts`
    /// (that frame's features) are refined in this one, with no band-pass, peaks or
    /// integer-mask stage. At 1000 fps a sphere moves well under a pixel between frames, and
    /// the sweeps converge from 2 px off, so the starts are as good as this frame's own
    /// integer centroids; what the starts cannot give is a sphere that was not in them (one
    /// arriving from outside the frame, or one missed), so a sequence needs a full
    /// [`Locator::locate`] now and then: [`ClipLocator`] does that. Features closer than the
    /// separation are thinned as in a full locate (the lighter dropped), before the sweeps;
    /// `signal` is carried over from the starts.
    pub fn locate_from(
        &mut self,
        img: &Image,
        starts: &[Feature],
    ) -> Result<Vec<Feature>, LocateError> {
        self.in_pool(|loc| loc.locate_from_here(img, starts))
    }

    fn locate_from_here(
        &mut self,
        img: &Image,
        starts: &[Feature],
    ) -> Result<Vec<Feature>, LocateError> {
        let t0 = Instant::now();
        let (w, h, bg) = self.sized_background(img)?;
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
        let t1 = Instant::now();
        let all: Vec<[f64; 2]> = starts.iter().map(|f| [f.x, f.y]).collect();
        let r = &self.resolved;
        let mut nbrs = Neighbours::new(&all, list_reach(r));
        let keep = separated(&nbrs, &all, |i| starts[i].mass, r);
        let (pos, signal): (Vec<[f64; 2]>, Vec<f64>) = if keep.len() < all.len() {
            nbrs.retain(&keep);
            keep.iter().map(|&i| (all[i], starts[i].signal)).unzip()
        } else {
            (all, starts.iter().map(|f| f.signal).collect())
        };
        let list_time = t1.elapsed();
        Ok(sweep_and_filter(
            &frame,
            pos,
            &signal,
            &nbrs,
            list_time,
            true,
            &self.resolved,
            &self.params,
            &mut self.timings,
        ))
    }

    /// Where the last [`Locator::locate`] spent its time (wall clock).
    pub fn timings(&self) -> &StageTimes {
        &self.timings
    }

    /// The candidates of stage 1 (before refinement), for inspection.
    pub fn candidates(&mut self, img: &Image) -> Vec<Peak> {
        self.in_pool(|loc| {
            let bg = match loc.params.background {
                Some(b) => b as f32,
                None => loc.background(img),
            };
            loc.bandpass.edge = Some(bg.round().clamp(0.0, f32::from(u16::MAX)) as u16);
            let noise = loc.noise(img);
            loc.peaks(img, noise)
        })
    }

    /// The camera noise, counts rms: 1.4826 times the median absolute difference of
    /// horizontal neighbours over sqrt(2), on rows spread over the frame (robust to sphere
    /// edges; the 32 k differences of every 16th row of a 1024 px frame put the median
    /// within 1 %, finer than the counts' own steps at the lab's noise).
    fn noise(&mut self, img: &Image) -> f32 {
        let n = 1usize << img.bit_depth();
        self.hist.clear();
        self.hist.resize(n, 0);
        let mut count = 0u32;
        let step = (img.width() * img.height() / SAMPLES / 2).clamp(1, 16);
        for y in (0..img.height()).step_by(step) {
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

    /// The 20th percentile of every 4th sample of rows spread over the frame (every 8th
    /// at 1024 px): between the spheres.
    ///
    /// Counted in four histograms, the `k`-th of every four samples in the `k`-th:
    /// neighbouring samples of the background often fall in one bin, and a single
    /// histogram would make each increment wait for the store of the one before.
    fn background(&mut self, img: &Image) -> f32 {
        let n = 1usize << img.bit_depth();
        self.hist.clear();
        self.hist.resize(4 * n, 0);
        let mut count = 0u32;
        let step = (img.width() * img.height() / SAMPLES / 4).clamp(1, 8);
        for y in (0..img.height()).step_by(step) {
            let row = img.row(y);
            let quads = row.chunks_exact(16);
            let rest = quads.remainder();
            for q in quads {
                for k in 0..4 {
                    self.hist[k * n + usize::from(q[4 * k]).min(n - 1)] += 1;
                }
                count += 4;
            }
            for &p in rest.iter().step_by(4) {
                self.hist[usize::from(p).min(n - 1)] += 1;
                count += 1;
            }
        }
        let (head, parts) = self.hist.split_at_mut(n);
        for part in parts.chunks_exact(n) {
            head.iter_mut().zip(part).for_each(|(a, b)| *a += b);
        }
        let target = count / 5;
        let mut acc = 0;
        for (v, &c) in head.iter().enumerate() {
            acc += c;
            if acc > target {
                return v as f32;
            }
        }
        0.0
    }

    /// Candidates of the whole frame, band by band (in parallel on the locator's pool,
    /// which runs it: [`Self::in_pool`]).
    fn peaks(&mut self, img: &Image, noise: f32) -> Vec<Peak> {
        let (w, h) = (img.width(), img.height());
        let bands: Vec<(usize, usize)> = (0..h)
            .step_by(BAND_ROWS)
            .map(|y0| (y0, (y0 + BAND_ROWS).min(h)))
            .collect();
        // Down to the frame's edge: a sphere cut by it peaks a pixel or two inside.
        let margin = 1;
        let bp = &self.bandpass;
        let src = img.pixels();
        let serial = self.params.threads == 1;
        let mut peaks = if serial {
            if self.scratch.is_empty() {
                self.scratch.push(BandScratch::default());
            }
            let s = &mut self.scratch[0];
            let mut out = Vec::with_capacity(w * h / PIXELS_PER_PEAK);
            for &(y0, y1) in &bands {
                bp.peaks_in_band(src, w, h, y0, y1, margin, s, &mut out);
            }
            out
        } else {
            bands
                .par_iter()
                .map_init(BandScratch::default, |s, &(y0, y1)| {
                    let mut out = Vec::with_capacity(w * (y1 - y0) / PIXELS_PER_PEAK);
                    bp.peaks_in_band(src, w, h, y0, y1, margin, s, &mut out);
                    out
                })
                .collect::<Vec<_>>()
                .concat()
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
        // In row-major order, as the bands found them.
        let at: Vec<(u32, u32)> = peaks.iter().map(|p| (p.x, p.y)).collect();
        let keep = suppress_pixels(
            &at,
            |i| f64::from(peaks[i].value),
            self.resolved.separation / 2.0,
        );
        keep.into_iter().map(|i| peaks[i]).collect()
    }
}

/// Room reserved for candidates: one per this many pixels of the frame (the lab's frames
/// give one per 100), so the list is not grown and copied a dozen times.
const PIXELS_PER_PEAK: usize = 64;

/// Samples the noise and the background are estimated from, about: twice as many gave the
/// same recall and rms error on the tracking bench's frames.
const SAMPLES: usize = 32 * 1024;

/// A candidate's band-passed value must exceed this many times the band-passed noise.
const PEAK_SNR: f32 = 6.0;

/// Stages 2 to 4 of the module docs.
fn refine_all(
    f: &Frame,
    peaks: &[Peak],
    r: &Resolved,
    p: &LocateParams,
    times: &mut StageTimes,
) -> Vec<Feature> {
    let t0 = Instant::now();
    // The whole sphere, as trackpy's mask: a flat-topped disc centres only where the
    // mask reaches its edge (a disc a pixel smaller left starts 1 px rms off, which the
    // sweeps then took longer to undo than a touching neighbour's rim costs here).
    let rmi = (r.mask_radius.floor() as usize).max(1);
    // The patch holds every pixel the soft mask can reach from a centre within 1 px (per
    // axis) of a start within 1/2 px of the patch centre, and the integer mask's 2 px moves.
    let half = ((r.mask_radius + 2.0).ceil() as usize - 1).max(rmi + 2);
    // Stage 2, in parallel on the locator's pool.
    let edge = r.margin;
    let coarse: Vec<(f64, f64, f64)> = peaks
        .par_iter()
        .enumerate()
        .with_min_len(64)
        .map_init(
            || Patch::new(half),
            |patch, (k, pk)| {
                // Two peaks ahead: each takes about as long as its rows take to arrive.
                if let Some(n) = peaks.get(k + 2) {
                    patch.prefetch(f, i64::from(n.x), i64::from(n.y));
                }
                patch.load(f, i64::from(pk.x), i64::from(pk.y));
                let c = integer_centroid(patch, rmi, f, 0);
                // Near an edge the integer disc is cut, and a touching neighbour's rim
                // draws it inward, by as much as the disc's own light where little of it
                // is in view: across that edge a feature starts at the peak (a pixel or
                // two inward of a centre at the edge), which the sweeps move outward as
                // far as it takes; along it, at the centroid.
                let near = |v: u32, n: usize| (v as usize) < edge || v as usize + edge >= n;
                let x = if near(pk.x, f.w) {
                    f64::from(pk.x)
                } else {
                    c.0
                };
                let y = if near(pk.y, f.h) {
                    f64::from(pk.y)
                } else {
                    c.1
                };
                (x, y, c.2)
            },
        )
        .collect();
    let all: Vec<[f64; 2]> = coarse.iter().map(|c| [c.0, c.1]).collect();
    let t1 = Instant::now();
    // Stage 3 needs neighbour lists (built once, with room for the moves of every sweep:
    // a centre moves by little more than its integer-mask error, a fraction of a pixel;
    // the kernel skips those out of reach). The separation test reads them too, when they
    // reach that far, and the features it drops are then taken out of them.
    let mut nbrs = Neighbours::new(&all, list_reach(r));
    let mut list_time = t1.elapsed();
    let keep = separated(&nbrs, &all, |i| coarse[i].2, r);
    let signal: Vec<f64> = keep.iter().map(|&i| f64::from(peaks[i].value)).collect();
    let mut pos = all;
    if keep.len() < pos.len() {
        pos = keep.iter().map(|&i| pos[i]).collect();
        let t2 = Instant::now();
        nbrs.retain(&keep);
        list_time += t2.elapsed();
    }
    times.coarse = t0.elapsed() - list_time;
    sweep_and_filter(f, pos, &signal, &nbrs, list_time, false, r, p, times)
}

/// The indices of `pos` kept by the separation test (the lighter of two closer than the
/// separation dropped), through the neighbour lists where they reach that far.
fn separated(
    nbrs: &Neighbours,
    pos: &[[f64; 2]],
    weight: impl Fn(usize) -> f64,
    r: &Resolved,
) -> Vec<usize> {
    if r.separation < list_reach(r) {
        nbrs.suppress(pos, weight, r.separation)
    } else {
        suppress(pos, weight, r.separation)
    }
}

/// How far the neighbour lists reach: the features whose light can fall in a mask, with room
/// for the moves of every sweep.
fn list_reach(r: &Resolved) -> f64 {
    let extent = r.mask_radius + 2.0;
    r.mask_radius + 1.5 + extent + LIST_MARGIN
}

/// Stages 3 and 4 of the module docs, from starting positions, their band-passed peaks and
/// their neighbour lists (built in `list_time`). With `far_starts` every refinement that
/// moved its centre by more than half a pixel is started again about its result (as those
/// cut by the frame's edge always are): a refinement's window lets the centre move 1 px,
/// enough from an integer-mask start, not from a start a sphere has moved 2 px from.
#[allow(clippy::too_many_arguments)]
fn sweep_and_filter(
    f: &Frame,
    mut pos: Vec<[f64; 2]>,
    signal: &[f64],
    nbrs: &Neighbours,
    list_time: Duration,
    far_starts: bool,
    r: &Resolved,
    p: &LocateParams,
    times: &mut StageTimes,
) -> Vec<Feature> {
    if pos.is_empty() {
        return Vec::new();
    }
    let rmi = (r.mask_radius.floor() as usize).max(1);
    let half = ((r.mask_radius + 2.0).ceil() as usize - 1).max(rmi + 2);
    let m = r.margin as i64;
    let mask = SoftMask::new((r.mask_radius + 0.5) as f32);
    let extent = (r.mask_radius + 2.0) as f32;
    // Stage 3: sweeps of neighbour-corrected centroids, neighbours and the profile from
    // the previous sweep's positions.
    // Centres may go a little past the frame's edge (a sphere there is still a neighbour
    // of the spheres inside); those of the spheres whose whole mask lies in the frame
    // give the profile.
    let bounds = (
        [-EDGE_OUT, -EDGE_OUT],
        [f.w as f64 - 1.0 + EDGE_OUT, f.h as f64 - 1.0 + EDGE_OUT],
    );
    let interior = (
        [m as f64, m as f64],
        [(f.w as i64 - 1 - m) as f64, (f.h as i64 - 1 - m) as f64],
    );
    let mut profile = None;
    let t0 = Instant::now();
    let closest = nbrs.closest(&pos);
    times.neighbours = t0.elapsed() + list_time;
    let state: Vec<Slot> = pos.iter().map(|&q| Slot::new(q)).collect();
    // Within the margin of an edge (the mask cut, or nearly).
    let near_edge = |q: [f64; 2]| {
        let e = (r.margin + 1) as f64;
        q[0] < e || q[1] < e || q[0] > f.w as f64 - 1.0 - e || q[1] > f.h as f64 - 1.0 - e
    };
    for sweep in 0..p.sweeps {
        let t0 = Instant::now();
        // The profile from the first two sweeps' positions (the first are pixel-locked
        // by the integer mask); later sweeps change it little.
        if sweep < 2 {
            if sweep > 0 {
                pos = state.iter().map(Slot::pos).collect();
            }
            let scales: Vec<f32> = state.iter().map(Slot::scale).collect();
            // The second estimate takes the neighbours' light, as the first models it, off
            // the pixels it averages: the tails of a dense layer's neighbours otherwise
            // widen the profile, the neighbours' light is then over-subtracted, and the
            // temperature comes out 0.1 % lower (tests/tracking.rs).
            let prior = profile.as_ref().map(|p| (p, &scales[..]));
            profile = Some(Profile::estimate(
                f,
                &pos,
                |i| nbrs.of(i),
                extent,
                mask,
                closest,
                interior,
                prior,
            ));
        }
        times.neighbours += t0.elapsed();
        let t0 = Instant::now();
        let kernel = Corrected {
            profile: profile.as_ref().expect("estimated in the first sweep"),
            mask,
            bounds,
        };
        let last = sweep + 1 == p.sweeps;
        // Gauss-Seidel: colour after colour, each feature is refined against its
        // neighbours' newest positions, those of this sweep where they have one. No two
        // features of one colour in different cells are neighbours, so the cells of a
        // colour run in parallel and the result does not depend on the threads.
        // The first sweep is preceded by one over the features near the frame's edge
        // alone: their starts are the furthest off, and their neighbours inside would
        // otherwise be refined against them first.
        let passes: &[bool] = if sweep == 0 { &[true, false] } else { &[false] };
        for (&edge_only, all_cells) in passes
            .iter()
            .flat_map(|e| std::iter::repeat(e).zip(&nbrs.colours))
        {
            // The pass near the edges visits only the cells that hold such features.
            let edge_cells: Vec<u32>;
            let cells = if edge_only {
                edge_cells = all_cells
                    .iter()
                    .copied()
                    .filter(|&c| {
                        nbrs.members(c as usize)
                            .iter()
                            .any(|&i| near_edge(state[i as usize].pos()))
                    })
                    .collect();
                &edge_cells
            } else {
                all_cells
            };
            cells.par_iter().enumerate().with_min_len(8).for_each_init(
                || (Patch::new(half), Vec::new()),
                |(patch, buf), (k, &c)| {
                    // The next cell's pixels, while this one's are refined (with rayon's
                    // contiguous splits the next cell is mostly this thread's next).
                    if let Some(&next) = cells.get(k + 1) {
                        for &j in nbrs.members(next as usize) {
                            let q = state[j as usize].pos();
                            patch.prefetch(f, q[0].round() as i64, q[1].round() as i64);
                        }
                    }
                    for &i in nbrs.members(c as usize) {
                        let i = i as usize;
                        let near = nbrs.of(i);
                        // Alone, a feature depends on no one: refined once, to the end.
                        let alone = near.is_empty();
                        if alone && (sweep > 0 || edge_only) {
                            continue;
                        }
                        let mut start = state[i].pos();
                        if edge_only && !near_edge(start) {
                            continue;
                        }
                        patch.load(f, start[0].round() as i64, start[1].round() as i64);
                        let others = || {
                            near.iter()
                                .map(|&j| (state[j as usize].pos(), state[j as usize].scale()))
                        };
                        let tol = tolerance(if alone { 1 } else { p.sweeps - sweep });
                        // The last refinement gives the moments too.
                        let with = last || alone;
                        let (mut q, mut scale, mut shape) =
                            kernel.centroid(patch, start, others(), buf, tol, with);
                        // A window cut by the frame's edge, again about the result while
                        // that moved by more than half a pixel: the starts there are up to
                        // 2 px off, and a move inward is held to 1 px by the window.
                        for _ in 0..RECENTRE {
                            let moved = (q[0] - start[0]).abs().max((q[1] - start[1]).abs());
                            if !(far_starts || patch.crosses_edge()) || moved <= 0.5 {
                                break;
                            }
                            start = q;
                            patch.load(f, start[0].round() as i64, start[1].round() as i64);
                            (q, scale, shape) =
                                kernel.centroid(patch, start, others(), buf, tol, with);
                        }
                        state[i].set(q, scale);
                        if let Some(m) = shape {
                            state[i].set_moments(m);
                        }
                    }
                },
            );
        }
        times.sweeps.push(t0.elapsed());
    }
    if p.sweeps > 0 {
        pos = state.iter().map(Slot::pos).collect();
    }
    let fused: Vec<Option<(f64, f64, f64)>> = state.iter().map(Slot::moments).collect();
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
                // The centre in the frame: at least half the disc in view.
                let inside = |v: f64, n: usize| v >= -0.5 && v <= n as f64 - 0.5;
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
        // Not `flatten`: that drives every `Option` as a parallel iterator of its own.
        .filter_map(|f| f)
        .collect();
    times.moments = t0.elapsed();
    features
}

/// Locates the frames of a clip in order: a full [`Locator::locate`] every `redetect`
/// frames (and the first), and in between [`Locator::locate_from`] the previous frame's
/// features. At the lab's 1000 fps the spheres move a small fraction of a pixel per frame,
/// so the starts are good, and the band-pass, peaks and integer centroids (about 45 % of a
/// lab frame's time) are skipped; a sphere that arrives or was missed is found at the next
/// full locate. `redetect = 1` locates every frame in full.
#[derive(Debug)]
pub struct ClipLocator {
    locator: Locator,
    redetect: usize,
    previous: Vec<Feature>,
    since_full: usize,
}

impl ClipLocator {
    /// `redetect`: 1 to [`MAX_REDETECT`] frames from one full locate to the next.
    pub fn new(params: LocateParams, redetect: usize) -> Result<Self, LocateError> {
        if !(1..=MAX_REDETECT).contains(&redetect) {
            return Err(LocateError::Param {
                param: "redetect",
                message: format!("{redetect}: must be 1 to {MAX_REDETECT} frames"),
            });
        }
        Ok(ClipLocator {
            locator: Locator::new(params)?,
            redetect,
            previous: Vec::new(),
            since_full: 0,
        })
    }

    /// The features of the clip's next frame.
    pub fn next(&mut self, img: &Image) -> Result<Vec<Feature>, LocateError> {
        let full = self.since_full == 0 || self.previous.is_empty();
        let found = if full {
            self.locator.locate(img)?
        } else {
            self.locator.locate_from(img, &self.previous)?
        };
        let done = if full { 1 } else { self.since_full + 1 };
        self.since_full = done % self.redetect;
        self.previous.clone_from(&found);
        Ok(found)
    }
}

/// The most frames [`ClipLocator`] goes between full locates: a second at the lab's rate.
pub const MAX_REDETECT: usize = 1000;

/// A feature during the sweeps, read by its neighbours' threads while its own cell's
/// thread writes it (never at once: see the colours of [`Neighbours`]). Atomics with
/// relaxed order, plain loads and stores on x86; rayon orders the colours.
struct Slot {
    x: AtomicU64,
    y: AtomicU64,
    scale: AtomicU32,
    /// Mass, size and eccentricity from the last refinement; NaN until then.
    moments: [AtomicU64; 3],
}

impl Slot {
    fn new(q: [f64; 2]) -> Self {
        let bits = |v: f64| AtomicU64::new(v.to_bits());
        Slot {
            x: bits(q[0]),
            y: bits(q[1]),
            scale: AtomicU32::new(1.0f32.to_bits()),
            moments: [bits(f64::NAN), bits(f64::NAN), bits(f64::NAN)],
        }
    }

    fn pos(&self) -> [f64; 2] {
        let get = |a: &AtomicU64| f64::from_bits(a.load(Relaxed));
        [get(&self.x), get(&self.y)]
    }

    fn scale(&self) -> f32 {
        f32::from_bits(self.scale.load(Relaxed))
    }

    fn set(&self, q: [f64; 2], scale: f32) {
        self.x.store(q[0].to_bits(), Relaxed);
        self.y.store(q[1].to_bits(), Relaxed);
        self.scale.store(scale.to_bits(), Relaxed);
    }

    fn set_moments(&self, m: (f64, f64, f64)) {
        for (a, v) in self.moments.iter().zip([m.0, m.1, m.2]) {
            a.store(v.to_bits(), Relaxed);
        }
    }

    fn moments(&self) -> Option<(f64, f64, f64)> {
        let [m, s, e] = self
            .moments
            .each_ref()
            .map(|a| f64::from_bits(a.load(Relaxed)));
        (!m.is_nan()).then_some((m, s, e))
    }
}

/// How far a refinement iterates its centroid, px, by the sweeps left including this one:
/// loosely while neighbours are still to move (its position feeds their next refinement),
/// to 3e-3 px in the last: 1e-3 px costs 7 % more sweep time for the same rms error on the
/// lab frames (0.0145 px), whose error is the noise's, not the iteration's.
fn tolerance(sweeps_left: usize) -> f32 {
    match sweeps_left {
        1 => 3e-3,
        _ => 5e-2,
    }
}

/// Times a refinement whose window crosses the frame's edge is started again about its
/// result, at most.
const RECENTRE: usize = 3;

/// How far past the frame's edge (from the centre of its outermost pixels) a centre may
/// move during the sweeps, px; it is reported only inside the frame.
const EDGE_OUT: f64 = 2.0;

/// Slack of the neighbour lists over the reach of a neighbour's light, px.
const LIST_MARGIN: f64 = 2.0;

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
    fn spheres_cut_by_the_frame_edge_are_refined_and_taken_off_their_neighbours() {
        let r = quiet(64, 64);
        let mut loc = Locator::new(LocateParams::default()).unwrap();
        let (mut worst_cut, mut worst_inner) = (0.0f64, 0.0f64);
        for k in 0..40 {
            // Along the left edge and into the top-left corner, from 2 px outside the
            // frame in, a touching neighbour inside.
            let x = -2.0 + 0.25 * k as f64;
            let y = if k % 2 == 0 { 30.3 } else { x + 0.4 };
            // A third sphere, whole, for the profile.
            let f = loc
                .locate(&r.render(&[x, x + 9.6, 40.2], &[y, y + 1.0, 44.7], 0).into())
                .unwrap();
            for p in &f {
                assert!(
                    p.x >= -0.5 && p.y >= -0.5 && p.x <= 63.5 && p.y <= 63.5,
                    "{x} {y}: {p:?}"
                );
            }
            let err = |x0: f64, y0: f64| {
                f.iter()
                    .map(|p| (p.x - x0).hypot(p.y - y0))
                    .fold(f64::MAX, f64::min)
            };
            // The neighbour, wherever the cut sphere is: its light is taken off.
            let inner = err(x + 9.6, y + 1.0);
            assert!(inner < 0.05, "{x} {y}: neighbour off by {inner}: {f:?}");
            worst_inner = worst_inner.max(inner);
            // The cut sphere, where its centre is in the frame (at least half of it in
            // view; at -0.5 it may be refined to either side); else it is not reported.
            if x > -0.4 && y > -0.4 {
                let cut = err(x, y);
                assert!(cut < 0.1, "{x} {y}: off by {cut}: {f:?}");
                worst_cut = worst_cut.max(cut);
            } else if x < -0.6 || y < -0.6 {
                assert_eq!(f.len(), 2, "{x} {y}: {f:?}");
            }
        }
        eprintln!("worst error: cut sphere {worst_cut:.4} px, its neighbour {worst_inner:.4} px");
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
