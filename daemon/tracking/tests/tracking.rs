//! Tracking against the renderer's ground truth: a lab-like frame (4711 spheres of 9.5 px on
//! a 1024 px plate, area fraction 0.41, noise as the lab camera's), its recall, sub-pixel
//! error, pixel locking, links and temperature; and the whole path on a tiny scene.

use kovacs_sim::render::{Region, RenderConfig, Renderer, jitter_discs, random_discs};
use kovacs_tracking::{
    Calibration, ClipLocator, Feature, Image, LinkParams, Linker, LocateParams, Locator,
    displacements, frame_moments,
};

const D: f64 = 9.5;

/// The lab's plate: 4711 spheres inside a 1024 px circle.
fn lab_scene(seed: u64) -> (Vec<f64>, Vec<f64>) {
    let region = Region::Plate {
        cx: 511.5,
        cy: 511.5,
        radius: 512.0,
    };
    let (xs, ys) = random_discs(region, 4711, D, seed);
    assert_eq!(xs.len(), 4711);
    (xs, ys)
}

/// For each truth, the index of the feature within D/2 of it, if any.
fn match_truth(xs: &[f64], ys: &[f64], f: &[Feature]) -> Vec<Option<usize>> {
    let cell = D;
    let n = (1100.0 / cell) as usize + 2;
    let mut grid = vec![Vec::new(); n * n];
    let key = |x: f64, y: f64| {
        let (cx, cy) = (
            ((x / cell) as usize).min(n - 1),
            ((y / cell) as usize).min(n - 1),
        );
        (cx, cy)
    };
    for (k, p) in f.iter().enumerate() {
        let (cx, cy) = key(p.x, p.y);
        grid[cy * n + cx].push(k);
    }
    xs.iter()
        .zip(ys)
        .map(|(&x, &y)| {
            let (cx, cy) = key(x, y);
            let mut best = None;
            let mut bd = D / 2.0;
            for gy in cy.saturating_sub(1)..=(cy + 1).min(n - 1) {
                for gx in cx.saturating_sub(1)..=(cx + 1).min(n - 1) {
                    for &k in &grid[gy * n + gx] {
                        let d = (f[k].x - x).hypot(f[k].y - y);
                        if d < bd {
                            bd = d;
                            best = Some(k);
                        }
                    }
                }
            }
            best
        })
        .collect()
}

struct Score {
    recall: f64,
    false_positives: usize,
    rms: f64,
    matched: Vec<Option<usize>>,
}

fn score(xs: &[f64], ys: &[f64], f: &[Feature], margin: f64, size: f64) -> Score {
    let matched = match_truth(xs, ys, f);
    let inside = |x: f64, y: f64| {
        x >= margin + 1.0
            && y >= margin + 1.0
            && x <= size - 2.0 - margin
            && y <= size - 2.0 - margin
    };
    let (mut n, mut found, mut se) = (0usize, 0usize, 0.0);
    for (i, m) in matched.iter().enumerate() {
        if let Some(k) = m {
            se += (f[*k].x - xs[i]).powi(2) + (f[*k].y - ys[i]).powi(2);
        }
        if inside(xs[i], ys[i]) {
            n += 1;
            found += usize::from(m.is_some());
        }
    }
    let mut used = vec![false; f.len()];
    matched.iter().flatten().for_each(|&k| used[k] = true);
    let nm = matched.iter().flatten().count();
    Score {
        recall: found as f64 / n as f64,
        false_positives: used.iter().filter(|u| !**u).count(),
        rms: (se / nm as f64).sqrt(),
        matched,
    }
}

/// The largest relative deviation of a 10-bin histogram of fractional parts from uniform,
/// and its chi-square.
fn fractional_histogram(v: impl Iterator<Item = f64>) -> (f64, f64) {
    let mut h = [0usize; 10];
    let mut n = 0;
    for x in v {
        let fr = x - x.floor();
        h[((fr * 10.0) as usize).min(9)] += 1;
        n += 1;
    }
    let e = n as f64 / 10.0;
    let chi2 = h.iter().map(|&c| (c as f64 - e).powi(2) / e).sum();
    let dev = h
        .iter()
        .map(|&c| (c as f64 - e).abs() / e)
        .fold(0.0, f64::max);
    (dev, chi2)
}

#[test]
fn a_lab_frame_is_located_and_linked_against_the_truth() {
    let renderer = Renderer::new(RenderConfig::default()).unwrap();
    let (xs, ys) = lab_scene(11);
    let img: Image = image(renderer.render(&xs, &ys, 1));
    let mut loc = Locator::new(LocateParams::default()).unwrap();
    let f0 = loc.locate(&img).unwrap();
    let margin = loc.margin() as f64;
    let s0 = score(&xs, &ys, &f0, margin, 1024.0);
    eprintln!(
        "frame 0: {} features, recall {:.5}, false positives {}, rms {:.4} px",
        f0.len(),
        s0.recall,
        s0.false_positives,
        s0.rms
    );
    assert!(s0.recall >= 0.999, "recall {}", s0.recall);
    assert_eq!(s0.false_positives, 0);
    assert!(s0.rms <= 0.1, "rms {}", s0.rms);
    // Pixel locking: fractional parts of x and y, 10 bins. The chi-square of 9 degrees of
    // freedom exceeds 27.9 with probability 0.001 for uniform fractional parts.
    let (dev, chi2) = fractional_histogram(f0.iter().flat_map(|p| [p.x, p.y]));
    eprintln!("fractional parts: max deviation {dev:.4}, chi2 {chi2:.2}");
    assert!(
        chi2 < 27.9,
        "pixel locking: chi2 {chi2}, max deviation {dev}"
    );

    // The next frame: every sphere moved by N(0, 0.6 px) per axis, as hard spheres.
    let (xs1, ys1) = jitter_discs(&xs, &ys, 0.6, D, 5);
    let dx: Vec<f64> = xs1.iter().zip(&xs).map(|(a, b)| a - b).collect();
    let dy: Vec<f64> = ys1.iter().zip(&ys).map(|(a, b)| a - b).collect();
    let f1 = loc.locate(&image(renderer.render(&xs1, &ys1, 2))).unwrap();
    let s1 = score(&xs1, &ys1, &f1, margin, 1024.0);
    let mut linker = Linker::new(LinkParams {
        search_range: 4.0,
        ..LinkParams::default()
    })
    .unwrap();
    let p0: Vec<[f64; 2]> = f0.iter().map(|p| [p.x, p.y]).collect();
    let p1: Vec<[f64; 2]> = f1.iter().map(|p| [p.x, p.y]).collect();
    linker.link(&p0);
    let step1 = linker.link(&p1);
    let links = &step1.links;
    // A link is right when both ends are the same sphere.
    let mut truth_of_1 = vec![usize::MAX; f1.len()];
    for (i, m) in s1.matched.iter().enumerate() {
        if let Some(k) = m {
            truth_of_1[*k] = i;
        }
    }
    let mut truth_of_0 = vec![usize::MAX; f0.len()];
    for (i, m) in s0.matched.iter().enumerate() {
        if let Some(k) = m {
            truth_of_0[*k] = i;
        }
    }
    let right = links
        .pairs
        .iter()
        .filter(|&&(a, b)| truth_of_0[a] != usize::MAX && truth_of_0[a] == truth_of_1[b])
        .count();
    let both_found = (0..xs.len())
        .filter(|&i| s0.matched[i].is_some() && s1.matched[i].is_some())
        .count();
    let frac = right as f64 / both_found as f64;
    eprintln!(
        "frame 1: {} features, recall {:.5}, false positives {}, rms {:.4} px",
        f1.len(),
        s1.recall,
        s1.false_positives,
        s1.rms
    );
    eprintln!(
        "links: {} made, {right} right of {both_found} possible ({frac:.6}); {} subnets",
        links.pairs.len(),
        links.stats.subnets
    );
    assert!(frac >= 0.9999, "links right {frac}");

    // Temperature: measured displacements against the true ones of the same spheres.
    let cal = Calibration::lab();
    let meas = displacements(&p0, &p1, links);
    let true_d: Vec<[f64; 2]> = links
        .pairs
        .iter()
        .filter(|&&(a, _)| truth_of_0[a] != usize::MAX)
        .map(|&(a, _)| [dx[truth_of_0[a]], dy[truth_of_0[a]]])
        .collect();
    let t_meas = frame_moments(&meas, &cal).unwrap().temperature;
    let t_true = frame_moments(&true_d, &cal).unwrap().temperature;
    let (e2_0, e2_1) = (s0.rms.powi(2), s1.rms.powi(2));
    let v2: f64 = true_d
        .iter()
        .map(|d| d[0] * d[0] + d[1] * d[1])
        .sum::<f64>()
        / true_d.len() as f64;
    // <|dr + e1 - e0|²> = <dr²> + <e0²> + <e1²>: the bias 2 sigma_pos² / dt² of the docs.
    let expect = (e2_0 + e2_1) / v2;
    let bias = t_meas / t_true - 1.0;
    // Its scatter: the cross term 2 <dr . (e1 - e0)> over N links.
    let sd = 2.0 * (v2 * (e2_0 + e2_1) / 2.0 / true_d.len() as f64).sqrt() / v2;
    eprintln!("T bias {bias:.5}, expected {expect:.5} +- {sd:.5}");
    assert!(
        (bias - expect).abs() < 4.0 * sd + 0.3 * expect,
        "T bias {bias}, expected {expect} +- {sd}"
    );
}

#[test]
fn render_locate_link_and_temperature_on_a_tiny_scene() {
    // Nine spheres on a 3x3 lattice in a 96 px frame, moving with known velocities.
    let r = Renderer::new(RenderConfig {
        width: 96,
        height: 96,
        ..RenderConfig::default()
    })
    .unwrap();
    let mut xs = Vec::new();
    let mut ys = Vec::new();
    for i in 0..3 {
        for j in 0..3 {
            xs.push(24.3 + 22.0 * i as f64);
            ys.push(25.1 + 21.0 * j as f64);
        }
    }
    // Velocities: 1 or 2 px per frame in turn, along x or y, so <v²> and <v⁴> are known.
    let v: Vec<[f64; 2]> = (0..9)
        .map(|k| {
            let s = if k % 2 == 0 { 1.0 } else { 2.0 };
            if k % 3 == 0 { [s, 0.0] } else { [0.0, -s] }
        })
        .collect();
    let mut loc = Locator::new(LocateParams::default()).unwrap();
    let mut linker = Linker::new(LinkParams::default()).unwrap();
    let cal = Calibration {
        pixel_size_m: 2.5e-4,
        frame_interval_s: 1e-3,
        mass_kg: 5.55e-5,
    };
    let mut prev: Vec<[f64; 2]> = Vec::new();
    let mut ids0 = Vec::new();
    for t in 0..3 {
        let x: Vec<f64> = (0..9).map(|k| xs[k] + v[k][0] * t as f64).collect();
        let y: Vec<f64> = (0..9).map(|k| ys[k] + v[k][1] * t as f64).collect();
        let f = loc.locate(&image(r.render(&x, &y, t))).unwrap();
        assert_eq!(f.len(), 9, "frame {t}");
        let pos: Vec<[f64; 2]> = f.iter().map(|p| [p.x, p.y]).collect();
        let step = linker.link(&pos);
        if t == 0 {
            ids0 = step.ids.clone();
        } else {
            assert_eq!(step.links.pairs.len(), 9);
            let mut ids = step.ids.clone();
            ids.sort_unstable();
            let mut want = ids0.clone();
            want.sort_unstable();
            assert_eq!(ids, want, "the same nine trajectories");
            let m = frame_moments(&displacements(&prev, &pos, &step.links), &cal).unwrap();
            // Five spheres at 1 px/frame, four at 2: <v²> = (5 + 16)/9, <v⁴> = (5 + 64)/9.
            let k = cal.pixel_size_m / cal.frame_interval_s;
            let t_exp = 0.5 * cal.mass_kg * (21.0 / 9.0) * k * k;
            let k_exp = (69.0 / 9.0) / (21.0f64 / 9.0).powi(2);
            assert!(
                (m.temperature / t_exp - 1.0).abs() < 0.02,
                "T {} vs {t_exp}",
                m.temperature
            );
            assert!(
                (m.kurtosis.unwrap() - k_exp).abs() < 0.03,
                "K {:?} vs {k_exp}",
                m.kurtosis
            );
        }
        prev = pos;
    }
}

/// The renderer's frame as the tracker's image: the conversion is the caller's, so that the
/// tracker depends on no simulator type.
fn image(i: kovacs_sim::render::Image16) -> Image {
    Image::new(i.width, i.height, i.bit_depth, i.pixels).unwrap()
}

/// Spheres along all four edges of a noisy 160 px frame, their centres from 1.5 px outside
/// the frame (the centres of its outermost pixels at 0) to 6 px inside, each with a
/// neighbour close to contact further in: their light is no longer left on the neighbours,
/// and the spheres whose centre lies in the frame are found where they are.
#[test]
fn spheres_across_the_frame_edge_are_found_at_their_positions() {
    let n = 160usize;
    let renderer = Renderer::new(RenderConfig {
        width: n,
        height: n,
        ..RenderConfig::default()
    })
    .unwrap();
    let mut loc = Locator::new(LocateParams::default()).unwrap();
    let last = (n - 1) as f64;
    // Per bin of the centre's coordinate from the nearest edge (-1.5, -0.5, 0, 1, ..., 6):
    // truths, found, squared error.
    let edges = [-1.5, -0.5, 0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0];
    let mut bins = [[0.0f64; 3]; 8];
    let (mut inner, mut inner_se, mut false_pos) = (0usize, 0.0f64, 0usize);
    let mut k = 0usize;
    for frame in 0..6u64 {
        let (mut xs, mut ys, mut depth) = (Vec::new(), Vec::new(), Vec::new());
        for side in 0..4 {
            for j in 0..11 {
                // Spread over [-1.5, 6) px by the golden ratio.
                let d = -1.5 + 7.5 * (k as f64 * 0.618_034).fract();
                k += 1;
                let t = 26.0 + 10.6 * j as f64 + 0.37 * frame as f64;
                let (u, v) = (t + 1.0, d + 9.6);
                let (a, b) = match side {
                    0 => ([t, d], [u, v]),
                    1 => ([d, t], [v, u]),
                    2 => ([t, last - d], [u, last - v]),
                    _ => ([last - d, t], [last - v, u]),
                };
                xs.extend([a[0], b[0]]);
                ys.extend([a[1], b[1]]);
                depth.extend([Some(d), None]);
            }
        }
        let f = loc
            .locate(&image(renderer.render(&xs, &ys, 10 + frame)))
            .unwrap();
        for p in &f {
            assert!(
                p.x >= -0.5 && p.y >= -0.5 && p.x <= last + 0.5 && p.y <= last + 0.5,
                "reported outside the frame: {p:?}"
            );
            let near = xs
                .iter()
                .zip(&ys)
                .any(|(&x, &y)| (p.x - x).hypot(p.y - y) < 1.5);
            false_pos += usize::from(!near);
        }
        for ((&x, &y), d) in xs.iter().zip(&ys).zip(&depth) {
            let err = f
                .iter()
                .map(|p| (p.x - x).hypot(p.y - y))
                .fold(f64::MAX, f64::min);
            match d {
                Some(d) => {
                    let b = edges.iter().rposition(|&e| *d >= e).unwrap().min(7);
                    bins[b][0] += 1.0;
                    if err < 1.5 {
                        bins[b][1] += 1.0;
                        bins[b][2] += err * err;
                    }
                }
                None => {
                    assert!(err < 1.5, "the neighbour at {x:.2} {y:.2} is lost");
                    inner += 1;
                    inner_se += err * err;
                }
            }
        }
    }
    for (b, s) in bins.iter().enumerate() {
        eprintln!(
            "centre {:+.1} to {:+.1} px: {} spheres, recall {:.3}, rms error {:.4} px",
            edges[b],
            edges[b + 1],
            s[0],
            s[1] / s[0],
            (s[2] / s[1].max(1.0)).sqrt()
        );
    }
    let inner_rms = (inner_se / inner as f64).sqrt();
    eprintln!(
        "their neighbours: {inner}, rms error {inner_rms:.4} px; false positives {false_pos}"
    );
    assert_eq!(false_pos, 0);
    // Measured: recall 1 from 0 to 6 px, 0.94 from -0.5 to 0 (a centre refined past -0.5
    // is not reported), rms errors 0.010-0.036 px; the neighbours 0.015 px.
    for (b, s) in bins.iter().enumerate().skip(1) {
        let (recall, rms) = (s[1] / s[0], (s[2] / s[1]).sqrt());
        let least = if b == 1 { 0.8 } else { 0.99 };
        assert!(
            recall >= least && rms < 0.06,
            "bin {b}: recall {recall}, rms {rms}"
        );
    }
    // Centres more than half a pixel outside the frame are not reported.
    assert!(bins[0][1] / bins[0][0] <= 0.1, "{:?}", bins[0]);
    assert!(inner_rms < 0.03, "neighbours: rms {inner_rms}");
}

/// A clip through [`ClipLocator`]: frames between full locates are refined from the previous
/// frame's spheres, as well as a full locate does; a sphere that appears between full
/// locates is missing until the next one, and found there.
#[test]
fn a_clip_is_located_from_its_previous_frames_and_redetected_in_full() {
    let n = 200usize;
    let renderer = Renderer::new(RenderConfig {
        width: n,
        height: n,
        ..RenderConfig::default()
    })
    .unwrap();
    let region = Region::Rectangle {
        width: n as f64,
        height: n as f64,
        margin: 12.0,
    };
    let (mut xs, mut ys) = random_discs(region, 190, D, 3);
    // The last sphere shows from frame 3 on (a sphere that was hidden, or arrives).
    let late = xs.len() - 1;
    let mut loc = ClipLocator::new(LocateParams::default(), 5).unwrap();
    let mut full = Locator::new(LocateParams::default()).unwrap();
    for frame in 0..7u64 {
        if frame > 0 {
            (xs, ys) = jitter_discs(&xs, &ys, 0.2, D, 40 + frame);
        }
        let shown = if frame < 3 { late } else { late + 1 };
        let img = image(renderer.render(&xs[..shown], &ys[..shown], frame));
        let found = loc.next(&img).unwrap();
        let s = score(&xs[..shown], &ys[..shown], &found, 6.0, n as f64);
        let reference = full.locate(&img).unwrap();
        let r = score(&xs[..shown], &ys[..shown], &reference, 6.0, n as f64);
        assert_eq!(s.false_positives, 0, "frame {frame}");
        // Full locates at frames 0 and 5, from the previous frame's spheres in between.
        let late_found = frame >= 3 && match_truth(&xs[late..], &ys[late..], &found)[0].is_some();
        if (3..5).contains(&frame) {
            assert!(
                !late_found,
                "frame {frame}: the new sphere before a full locate"
            );
        } else {
            assert!(
                frame < 3 || late_found,
                "frame {frame}: the new sphere after one"
            );
        }
        let missing = usize::from((3..5).contains(&frame));
        assert!(
            s.recall >= r.recall - missing as f64 / shown as f64 - 1e-9,
            "frame {frame}: recall {} against the full locate's {}",
            s.recall,
            r.recall
        );
        // The unseen sphere's light stays on its neighbours until it is found: their error
        // grows, within the lab's bound of 0.05 px over the frame.
        let bound = if missing == 1 {
            0.05
        } else {
            1.2 * r.rms + 0.002
        };
        assert!(
            s.rms < bound,
            "frame {frame}: rms {} px against the full locate's {}",
            s.rms,
            r.rms
        );
    }
    let e = ClipLocator::new(LocateParams::default(), 0).unwrap_err();
    assert!(e.to_string().contains("redetect"), "{e}");
}

/// The lab's plate fills the view, so the frame's edges cut spheres at every depth: every
/// sphere whose centre is in the frame (the rule for reporting one) is found, with no false
/// positive and within the lab's 0.05 px rms (the bench's border scene does the same on
/// lab-sized frames: BENCHMARKS.md, "Spheres touching the border").
#[test]
fn spheres_touching_the_border_of_a_filled_view_are_all_found() {
    let n = 320usize;
    let pad = 8.0;
    let renderer = Renderer::new(RenderConfig {
        width: n,
        height: n,
        ..RenderConfig::default()
    })
    .unwrap();
    let side = n as f64 + 2.0 * pad;
    let count = (0.41 * side * side / (std::f64::consts::PI * D * D / 4.0)) as usize;
    let region = Region::Rectangle {
        width: side,
        height: side,
        margin: 0.0,
    };
    let (x0, y0) = random_discs(region, count, D, 17);
    let (mut xs, mut ys): (Vec<f64>, Vec<f64>) = (
        x0.iter().map(|v| v - pad).collect(),
        y0.iter().map(|v| v - pad).collect(),
    );
    let mut loc = Locator::new(LocateParams::default()).unwrap();
    let (mut truths, mut found, mut cut, mut se, mut matched) = (0usize, 0usize, 0usize, 0.0, 0);
    for frame in 0..4u64 {
        if frame > 0 {
            (xs, ys) = jitter_discs(&xs, &ys, 0.2, D, 60 + frame);
        }
        let f = loc
            .locate(&image(renderer.render(&xs, &ys, frame)))
            .unwrap();
        // Centres in the frame: -0.5 to n - 0.5 (margin -1.5 in `score`'s terms).
        let s = score(&xs, &ys, &f, -1.5, n as f64 + 0.0);
        assert_eq!(s.false_positives, 0, "frame {frame}");
        let inside = |v: f64| (-0.5..=n as f64 - 0.5).contains(&v);
        for (i, m) in s.matched.iter().enumerate() {
            if inside(xs[i]) && inside(ys[i]) {
                truths += 1;
                found += usize::from(m.is_some());
                let e = (xs[i] + 0.5).min(ys[i] + 0.5).min(n as f64 - 0.5 - xs[i]);
                cut += usize::from(e.min(n as f64 - 0.5 - ys[i]) < D / 2.0);
            }
            if let Some(k) = m {
                se += (f[*k].x - xs[i]).powi(2) + (f[*k].y - ys[i]).powi(2);
                matched += 1;
            }
        }
    }
    let recall = found as f64 / truths as f64;
    let rms = (se / matched as f64).sqrt();
    assert!(cut > 100, "only {cut} spheres cut by the border");
    assert!(recall >= 0.9995, "recall {recall}: {found} of {truths}");
    assert!(rms < 0.05, "rms {rms} px");
}
