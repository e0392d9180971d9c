//! Locate + link per lab frame, on one thread and on two, with the accuracy against the
//! renderer's truth.
//!
//! ```text
//! cargo bench -p kovacs-tracking --bench tracking
//! KOVACS_TRACKING_FRAMES_DIR=/tmp/frames cargo bench -p kovacs-tracking --bench tracking
//! KOVACS_TRACKING_SWEEPS=3 cargo bench -p kovacs-tracking --bench tracking
//! ```
//!
//! `KOVACS_TRACKING_SWEEPS` sets `LocateParams::sweeps` (default 2), for speed against
//! error. `KOVACS_TRACKING_ROUND_SECONDS` makes each round locate the frames again until
//! it has lasted that long (default: once): `scripts/bench_tracking_vs_trackpy.sh` sets
//! it to trackpy's round, so that both sides take their least of seven rounds of one
//! length, over one span of the machine's time.
//!
//! The frames: 4711 spheres of 9.5 px on the lab's 1024 px plate (area fraction 0.41,
//! random sequential addition), 12-bit with shot and read noise, each frame the previous
//! one's spheres moved by N(0, 0.6 px) per axis as hard spheres. With
//! `KOVACS_TRACKING_FRAMES_DIR` the frames are also written there as 16-bit PNGs
//! (`frame_000.png`, ...) with the truth (`truth.csv`: frame,x,y,particle), for
//! `scripts/bench_tracking_vs_trackpy.sh`.
//!
//! Then the same frames as one clip through `ClipLocator` (`warm_starts`: each frame after
//! the first from the previous one's features), and the border scene: the plate filling the
//! view, spheres cut by all four edges (`border_scene`), for the recall of every sphere whose
//! centre is in the frame.

use kovacs_tracking::{
    ClipLocator, Feature, LinkParams, Linker, LocateParams, Locator, StageTimes, write_image,
};
mod common;

use common::D;
use kovacs_sim::render::{Region, RenderConfig, Renderer, jitter_discs, random_discs};
use std::io::Write;
use std::time::Instant;

const FRAMES: usize = 10;
const ROUNDS: usize = 7;

fn main() {
    let (renderer, mut xs, mut ys) = common::lab_scene();
    let mut truth = Vec::new();
    let mut frames = Vec::new();
    for t in 0..FRAMES {
        if t > 0 {
            (xs, ys) = jitter_discs(&xs, &ys, 0.6, D, 100 + t as u64);
        }
        frames.push(common::image(renderer.render(&xs, &ys, t as u64)));
        truth.push((xs.clone(), ys.clone()));
    }
    if let Some(dir) = std::env::var_os("KOVACS_TRACKING_FRAMES_DIR") {
        let dir = std::path::PathBuf::from(dir);
        std::fs::create_dir_all(&dir).unwrap();
        for (t, f) in frames.iter().enumerate() {
            write_image(&dir.join(format!("frame_{t:03}.png")), f).unwrap();
        }
        let mut out = std::fs::File::create(dir.join("truth.csv")).unwrap();
        writeln!(out, "frame,x,y,particle").unwrap();
        for (t, (x, y)) in truth.iter().enumerate() {
            for i in 0..x.len() {
                writeln!(out, "{t},{:.5},{:.5},{i}", x[i], y[i]).unwrap();
            }
        }
        println!("wrote {FRAMES} frames and truth.csv to {}", dir.display());
    }
    println!(
        "{FRAMES} frames of {}x{}, {} spheres, {ROUNDS} rounds; load: {}",
        frames[0].width(),
        frames[0].height(),
        truth[0].0.len(),
        std::fs::read_to_string("/proc/loadavg")
            .unwrap_or_default()
            .trim()
    );
    let sweeps = match std::env::var("KOVACS_TRACKING_SWEEPS") {
        Ok(v) => v
            .parse()
            .expect("KOVACS_TRACKING_SWEEPS: a number of sweeps"),
        Err(_) => LocateParams::default().sweeps,
    };
    println!("sweeps {sweeps}");
    let round_seconds: f64 = match std::env::var("KOVACS_TRACKING_ROUND_SECONDS") {
        Ok(v) => v
            .parse()
            .expect("KOVACS_TRACKING_ROUND_SECONDS: a round's least length in seconds"),
        Err(_) => 0.0,
    };
    if round_seconds > 0.0 {
        println!("rounds of at least {round_seconds:.2} s (the frames located again until then)");
    }
    let mut reference: Option<Vec<Vec<Feature>>> = None;
    for threads in [1, 2] {
        let mut loc = Locator::new(LocateParams {
            threads,
            sweeps,
            ..LocateParams::default()
        })
        .unwrap();
        // Warm-up: buffers and the thread pool.
        loc.locate(&frames[0]).unwrap();
        let cpu0 = cpu_seconds();
        let mut located = 0;
        let mut rounds = Vec::with_capacity(ROUNDS);
        let mut best_locate = f64::MAX;
        let mut best_link = f64::MAX;
        let mut stages: Option<Stages> = None;
        let mut found = Vec::new();
        let mut link_ok = (0, 0);
        for _ in 0..ROUNDS {
            let t0 = Instant::now();
            let mut round = Stages::default();
            let mut passes = 0;
            // The frames once, or again until the round has lasted `round_seconds`.
            while passes == 0 || t0.elapsed().as_secs_f64() < round_seconds {
                found.clear();
                for f in &frames {
                    found.push(loc.locate(f).unwrap());
                    round.add(loc.timings());
                }
                passes += 1;
            }
            located += passes * FRAMES;
            let took = t0.elapsed().as_secs_f64() / (passes * FRAMES) as f64;
            rounds.push(took);
            best_locate = best_locate.min(took);
            stages.keep_least(round);
            let positions: Vec<Vec<[f64; 2]>> = found
                .iter()
                .map(|f| f.iter().map(|p| [p.x, p.y]).collect())
                .collect();
            let mut linker = Linker::new(LinkParams {
                search_range: 4.0,
                ..LinkParams::default()
            })
            .unwrap();
            let t1 = Instant::now();
            let steps: Vec<_> = positions.iter().map(|p| linker.link(p)).collect();
            best_link = best_link.min(t1.elapsed().as_secs_f64() / FRAMES as f64);
            link_ok = links_right(&truth, &found, &steps);
        }
        let cpu = (cpu_seconds() - cpu0) / located as f64;
        rounds.sort_by(f64::total_cmp);
        let median_locate = rounds[rounds.len() / 2];
        match &reference {
            None => reference = Some(found.clone()),
            Some(r) => assert_eq!(r, &found, "results differ between 1 and {threads} threads"),
        }
        let (recall, fp, rms) = accuracy(&truth, &found, loc.margin() as f64);
        println!(
            "threads {threads}: locate {:.2} ms/frame, link {:.2} ms/frame, total {:.2} ms/frame \
             (CPU {:.2} ms/frame); recall {recall:.5}, false positives {fp}, rms {rms:.4} px, \
             links right {}/{}",
            best_locate * 1e3,
            best_link * 1e3,
            (best_locate + best_link) * 1e3,
            cpu * 1e3,
            link_ok.0,
            link_ok.1
        );
        println!(
            "  stages, ms/frame (each the least over the rounds): {}",
            stages.expect("rounds ran").show()
        );
        println!(
            "  locate over the rounds, ms/frame: least {:.2}, median {:.2}, greatest {:.2} \
             ({} frames located in all)",
            best_locate * 1e3,
            median_locate * 1e3,
            rounds[rounds.len() - 1] * 1e3,
            located
        );
        println!(
            "RESULT threads={threads} locate_ms={:.3} link_ms={:.3} cpu_ms={:.3} recall={recall:.5} fp={fp} rms={rms:.4} locate_median_ms={:.3}",
            best_locate * 1e3,
            best_link * 1e3,
            cpu * 1e3,
            median_locate * 1e3
        );
    }
    warm_starts(
        &frames,
        &truth,
        sweeps,
        reference.as_deref().expect("located above"),
    );
    border_scene(sweeps);
}

/// The same frames through [`ClipLocator`]: the first located in full, the other nine from
/// the previous frame's features (the spheres move 0.6 px rms per axis per frame here, more
/// than in the lab's slowest and fastest states alike). Least time over the rounds per
/// frame, the accuracy against the truth, and the largest distance from the full locate's
/// positions.
fn warm_starts(
    frames: &[kovacs_tracking::Image],
    truth: &[(Vec<f64>, Vec<f64>)],
    sweeps: usize,
    full: &[Vec<Feature>],
) {
    for threads in [1, 2] {
        let params = LocateParams {
            threads,
            sweeps,
            ..LocateParams::default()
        };
        let mut best = f64::MAX;
        let mut found = Vec::new();
        for _ in 0..ROUNDS {
            let mut clip = ClipLocator::new(params.clone(), FRAMES).unwrap();
            found.clear();
            let t0 = Instant::now();
            for f in frames {
                found.push(clip.next(f).unwrap());
            }
            best = best.min(t0.elapsed().as_secs_f64() / FRAMES as f64);
        }
        // The warm frames alone, from the full locate's features of the frame before.
        let mut loc = Locator::new(params.clone()).unwrap();
        loc.locate_from(&frames[1], &full[0]).unwrap();
        let mut warm = f64::MAX;
        for _ in 0..ROUNDS {
            let mut prev = full[0].clone();
            let t0 = Instant::now();
            for f in &frames[1..] {
                prev = loc.locate_from(f, &prev).unwrap();
            }
            warm = warm.min(t0.elapsed().as_secs_f64() / (FRAMES - 1) as f64);
        }
        let (recall, fp, rms) =
            accuracy(truth, &found, Locator::new(params).unwrap().margin() as f64);
        // Each full locate's feature against the warm feature nearest it.
        let (mut worst, mut unmatched): (f64, usize) = (0.0, 0);
        for (warm, full) in found.iter().zip(full) {
            let (x, y): (Vec<f64>, Vec<f64>) = full.iter().map(|f| (f.x, f.y)).unzip();
            for (i, m) in matches(&x, &y, warm).iter().enumerate() {
                match m {
                    Some(k) => worst = worst.max((warm[*k].x - x[i]).hypot(warm[*k].y - y[i])),
                    None => unmatched += 1,
                }
            }
        }
        let same = unmatched == 0 && found.iter().zip(full).all(|(a, b)| a.len() == b.len());
        println!(
            "warm starts, threads {threads}: {:.2} ms/frame over the clip (one full locate in \
             {FRAMES}), {:.2} ms per warm frame; recall {recall:.5}, false \
             positives {fp}, rms {rms:.4} px; as many features as the full locates: {same}, \
             largest distance from them {worst:.4} px",
            best * 1e3,
            warm * 1e3,
        );
        println!(
            "RESULT warm threads={threads} clip_ms={:.3} warm_ms={:.3} recall={recall:.5} fp={fp} rms={rms:.4} worst_px={worst:.4}",
            best * 1e3,
            warm * 1e3
        );
    }
}

/// Frames of the border scene, and the band along the edges its edge figures cover, px.
const BORDER_FRAMES: usize = 5;
const EDGE_BAND: f64 = 7.0;

/// The plate filling the view: random sequential addition at the lab's area fraction (0.41)
/// over a square 8 px wider than the frame on every side, so that every edge cuts spheres
/// at every depth and some lie wholly outside. Recall over every sphere whose centre is in
/// the frame (the locator reports a sphere when its centre is: docs/TRACKING.md, "Edges")
/// and over those within `EDGE_BAND` of an edge; features matching no sphere; rms error over
/// all and over the band. One thread; the same locator as above.
fn border_scene(sweeps: usize) {
    let renderer = Renderer::new(RenderConfig::default()).unwrap();
    let (w, h) = (
        renderer.config().width as f64,
        renderer.config().height as f64,
    );
    let pad = 8.0;
    let region = Region::Rectangle {
        width: w + 2.0 * pad,
        height: h + 2.0 * pad,
        margin: 0.0,
    };
    let count =
        (0.41 * (w + 2.0 * pad) * (h + 2.0 * pad) / (std::f64::consts::PI * D * D / 4.0)) as usize;
    let (x0, y0) = random_discs(region, count, D, 21);
    let (mut xs, mut ys): (Vec<f64>, Vec<f64>) = (
        x0.iter().map(|v| v - pad).collect(),
        y0.iter().map(|v| v - pad).collect(),
    );
    let mut loc = Locator::new(LocateParams {
        threads: 1,
        sweeps,
        ..LocateParams::default()
    })
    .unwrap();
    let in_frame = |v: f64, side: f64| (-0.5..=side - 0.5).contains(&v);
    let (mut n, mut hit, mut n_edge, mut hit_edge, mut fp) = (0usize, 0usize, 0usize, 0usize, 0);
    let (mut se, mut nm, mut se_edge, mut nm_edge) = (0.0, 0usize, 0.0, 0usize);
    for t in 0..BORDER_FRAMES {
        if t > 0 {
            (xs, ys) = jitter_discs(&xs, &ys, 0.6, D, 200 + t as u64);
        }
        let found = loc
            .locate(&common::image(renderer.render(&xs, &ys, 50 + t as u64)))
            .unwrap();
        let m = matches(&xs, &ys, &found);
        let mut used = vec![false; found.len()];
        for (i, k) in m.iter().enumerate() {
            let (x, y) = (xs[i], ys[i]);
            let edge_distance = (x + 0.5).min(y + 0.5).min(w - 0.5 - x).min(h - 0.5 - y);
            let inside = in_frame(x, w) && in_frame(y, h);
            let edge = inside && edge_distance < EDGE_BAND;
            if inside {
                n += 1;
                hit += usize::from(k.is_some());
            }
            if edge {
                n_edge += 1;
                hit_edge += usize::from(k.is_some());
            }
            if let Some(k) = *k {
                used[k] = true;
                let e = (found[k].x - x).powi(2) + (found[k].y - y).powi(2);
                se += e;
                nm += 1;
                if edge {
                    se_edge += e;
                    nm_edge += 1;
                }
            }
        }
        fp += used.iter().filter(|u| !**u).count();
    }
    let recall = hit as f64 / n as f64;
    let recall_edge = hit_edge as f64 / n_edge as f64;
    let (rms, rms_edge) = ((se / nm as f64).sqrt(), (se_edge / nm_edge as f64).sqrt());
    println!(
        "border scene ({BORDER_FRAMES} frames, {count} spheres over the frame and 8 px beyond): \
         recall {recall:.5} ({hit}/{n} with the centre in the frame), within {EDGE_BAND} px of \
         an edge {recall_edge:.5} ({hit_edge}/{n_edge}); false positives {fp}; rms {rms:.4} px, \
         {rms_edge:.4} px within {EDGE_BAND} px of an edge"
    );
    println!(
        "RESULT border recall={recall:.5} recall_edge={recall_edge:.5} fp={fp} rms={rms:.4} rms_edge={rms_edge:.4} missed={}",
        n - hit
    );
}

/// Stage times summed over the frames of a round.
#[derive(Default)]
struct Stages {
    frames: usize,
    peaks: f64,
    coarse: f64,
    neighbours: f64,
    sweeps: Vec<f64>,
    moments: f64,
}

trait KeepLeast {
    fn keep_least(&mut self, round: Stages);
}

/// Each stage's least time over the rounds: the machine's noise only ever adds.
impl KeepLeast for Option<Stages> {
    fn keep_least(&mut self, r: Stages) {
        let Some(s) = self else {
            *self = Some(r);
            return;
        };
        s.peaks = s.peaks.min(r.peaks);
        s.coarse = s.coarse.min(r.coarse);
        s.neighbours = s.neighbours.min(r.neighbours);
        for (a, b) in s.sweeps.iter_mut().zip(&r.sweeps) {
            *a = a.min(*b);
        }
        s.moments = s.moments.min(r.moments);
    }
}

impl Stages {
    fn add(&mut self, t: &StageTimes) {
        self.frames += 1;
        self.peaks += t.peaks.as_secs_f64();
        self.coarse += t.coarse.as_secs_f64();
        self.neighbours += t.neighbours.as_secs_f64();
        self.sweeps
            .resize(t.sweeps.len().max(self.sweeps.len()), 0.0);
        for (a, b) in self.sweeps.iter_mut().zip(&t.sweeps) {
            *a += b.as_secs_f64();
        }
        self.moments += t.moments.as_secs_f64();
    }

    fn show(&self) -> String {
        let ms = |v: f64| v * 1e3 / self.frames.max(1) as f64;
        let sweeps: Vec<String> = self
            .sweeps
            .iter()
            .map(|&v| format!("{:.2}", ms(v)))
            .collect();
        format!(
            "band-pass and peaks {:.2}, integer centroids {:.2}, neighbours and profile {:.2}, \
             sweeps [{}], moments {:.2}",
            ms(self.peaks),
            ms(self.coarse),
            ms(self.neighbours),
            sweeps.join(", "),
            ms(self.moments)
        )
    }
}

/// User plus system CPU time of the whole process (all threads), from /proc (Linux; clock
/// ticks of 10 ms); 0 where unavailable.
fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the command name in parentheses: utime and stime are the 12th and 13th.
    let rest = stat.rsplit_once(')').map(|r| r.1).unwrap_or("");
    let f: Vec<&str> = rest.split_whitespace().collect();
    let at = |k: usize| f.get(k).and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
    (at(11) + at(12)) / 100.0
}

/// For each truth of a frame, the feature within D/2.
fn matches(x: &[f64], y: &[f64], f: &[Feature]) -> Vec<Option<usize>> {
    let n = 1100 / 10 + 2;
    let mut grid = vec![Vec::new(); n * n];
    let key = |x: f64, y: f64| {
        (
            (x / 10.0).clamp(0.0, (n - 1) as f64) as usize,
            (y / 10.0).clamp(0.0, (n - 1) as f64) as usize,
        )
    };
    for (k, p) in f.iter().enumerate() {
        let (cx, cy) = key(p.x, p.y);
        grid[cy * n + cx].push(k);
    }
    x.iter()
        .zip(y)
        .map(|(&x, &y)| {
            let (cx, cy) = key(x, y);
            let mut best = (D / 2.0, None);
            for gy in cy.saturating_sub(1)..=(cy + 1).min(n - 1) {
                for gx in cx.saturating_sub(1)..=(cx + 1).min(n - 1) {
                    for &k in &grid[gy * n + gx] {
                        let d = (f[k].x - x).hypot(f[k].y - y);
                        if d < best.0 {
                            best = (d, Some(k));
                        }
                    }
                }
            }
            best.1
        })
        .collect()
}

/// Recall of spheres whose centre lies a pixel inside the margin, features matching no
/// sphere, and the rms position error, over all frames.
fn accuracy(
    truth: &[(Vec<f64>, Vec<f64>)],
    found: &[Vec<Feature>],
    margin: f64,
) -> (f64, usize, f64) {
    let (mut n, mut hit, mut fp, mut se, mut nm) = (0, 0, 0, 0.0, 0);
    for ((x, y), f) in truth.iter().zip(found) {
        let m = matches(x, y, f);
        let mut used = vec![false; f.len()];
        for (i, k) in m.iter().enumerate() {
            let inside = [x[i], y[i]]
                .iter()
                .all(|&v| v >= margin + 1.0 && v <= 1022.0 - margin);
            if inside {
                n += 1;
                hit += usize::from(k.is_some());
            }
            if let Some(k) = *k {
                used[k] = true;
                se += (f[k].x - x[i]).powi(2) + (f[k].y - y[i]).powi(2);
                nm += 1;
            }
        }
        fp += used.iter().filter(|u| !**u).count();
    }
    (hit as f64 / n as f64, fp, (se / nm as f64).sqrt())
}

/// Links joining the same sphere, of the spheres found in both frames.
fn links_right(
    truth: &[(Vec<f64>, Vec<f64>)],
    found: &[Vec<Feature>],
    steps: &[kovacs_tracking::Step],
) -> (usize, usize) {
    let (mut right, mut possible) = (0, 0);
    for t in 1..found.len() {
        let m0 = matches(&truth[t - 1].0, &truth[t - 1].1, &found[t - 1]);
        let m1 = matches(&truth[t].0, &truth[t].1, &found[t]);
        let mut sphere_of_0 = vec![usize::MAX; found[t - 1].len()];
        m0.iter().enumerate().for_each(|(i, k)| {
            if let Some(k) = k {
                sphere_of_0[*k] = i;
            }
        });
        let mut sphere_of_1 = vec![usize::MAX - 1; found[t].len()];
        m1.iter().enumerate().for_each(|(i, k)| {
            if let Some(k) = k {
                sphere_of_1[*k] = i;
            }
        });
        possible += m0
            .iter()
            .zip(&m1)
            .filter(|(a, b)| a.is_some() && b.is_some())
            .count();
        right += steps[t]
            .links
            .pairs
            .iter()
            .filter(|&&(a, b)| sphere_of_0[a] == sphere_of_1[b])
            .count();
    }
    (right, possible)
}
