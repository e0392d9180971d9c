//! The band-pass filter and peak search on one lab frame, on one thread, band by band as
//! the locator runs it.
//!
//! ```text
//! cargo bench -p kovacs-tracking --bench bandpass
//! ```
//!
//! The frame is the first of the `tracking` bench (4711 spheres of 9.5 px on the 1024 px
//! plate). The time is the minimum over the repetitions, since the machine may be shared;
//! the checksum of the peak positions shows whether a change to the filter moved a peak.

use kovacs_tracking::bandpass::{BAND_ROWS, BandScratch, Bandpass, Peak};
mod common;

use std::time::Instant;

const REPS: usize = 30;
/// The locator's defaults for 9.5 px spheres.
const NOISE_SIGMA: f64 = 1.0;
const BOX_SIZE: usize = 21;
const THRESHOLD: f64 = 1.0;
const MARGIN: usize = 6;

fn main() {
    let (renderer, xs, ys) = common::lab_scene();
    let img = common::image(renderer.render(&xs, &ys, 0));
    let (w, h) = (img.width(), img.height());
    let src = img.pixels();
    let bp = Bandpass::new(NOISE_SIGMA, BOX_SIZE, THRESHOLD);
    let mut scratch = BandScratch::default();
    let mut peaks: Vec<Peak> = Vec::new();
    let mut run = |peaks: &mut Vec<Peak>| {
        peaks.clear();
        for y0 in (0..h).step_by(BAND_ROWS) {
            let y1 = (y0 + BAND_ROWS).min(h);
            bp.peaks_in_band(src, w, h, y0, y1, MARGIN, &mut scratch, peaks);
        }
    };
    // Warm-up: the scratch buffers grow to size.
    run(&mut peaks);
    let mut best = f64::MAX;
    for _ in 0..REPS {
        let t0 = Instant::now();
        run(&mut peaks);
        best = best.min(t0.elapsed().as_secs_f64());
    }
    // FNV-1a over the positions, in the order found.
    let mut sum: u64 = 0xcbf2_9ce4_8422_2325;
    for p in &peaks {
        for b in p.x.to_le_bytes().into_iter().chain(p.y.to_le_bytes()) {
            sum = (sum ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
    }
    let values: f64 = peaks.iter().map(|p| f64::from(p.value)).sum();
    println!(
        "{w}x{h}, min of {REPS}: {:.3} ms/frame; {} peaks, positions checksum {sum:016x}, \
         sum of values {values:.6}; load: {}",
        best * 1e3,
        peaks.len(),
        std::fs::read_to_string("/proc/loadavg")
            .unwrap_or_default()
            .trim()
    );
}
