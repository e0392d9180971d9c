//! The bias of the tracked temperature on the MD twin's rendered frames, against the exact T,
//! over the protocol's range of T (docs/TRACKING.md, "Tracking the twin's rendered frames").
//!
//! For each state a fresh rig (its own seed) is driven to it, clips of positions are recorded
//! with the exact moments beside, every frame is rendered as the scene's camera renders it
//! (the renderer's truth kept), and the frames go through the daemon's own path
//! (`measure::frames::measured`). Printed per state: the exact T; the relative bias of the
//! true-position frame difference (the collision bias of 1 ms differences alone), of the
//! daemon's tracked T, and of the clip estimators of `kovacs_tracking::temperature` on the
//! same located frames; each a mean over independent clips (one per rig) with its standard
//! error; the rms displacement per frame; the recall and rms position error against the
//! renderer's truth, inside and near the edges (within 7 px: recall and rms error).
//!
//! ```text
//! cargo run --release -p kovacs-run --example tracked_bias -- [--n 96] [--clips 8] [--frames 100]
//! ```

use kovacs_drivers::{
    Camera, CameraImage, CameraTrigger, Clip, Clock, Drive, Frame, FrameData, Gamma, Hertz,
    Particles, Shaker,
};
use kovacs_run::measure::frames::{displacement_moments, measured, temperature_bias};
use kovacs_sim::scene::CameraOutput;
use kovacs_sim::{Scene, build_rig};
use kovacs_tracking::{
    Calibration, LinkParams, NoiseCorrection, TemperatureParams, clip_temperature,
};
use std::sync::Arc;
use std::time::Duration;

const FREQUENCY: f64 = 643.217;

/// What the rig is driven through before a clip is recorded.
#[derive(Debug, Clone, Copy)]
enum State {
    /// Settled at this Gamma for `settle` s.
    Steady(f64, f64),
    /// Settled at the first Gamma for 1 s, quenched to the second, recorded `delay` s later.
    Quench(f64, f64, f64),
}

impl State {
    fn label(&self) -> String {
        match self {
            State::Steady(g, _) => format!("steady {g}"),
            State::Quench(a, b, d) => format!("{a}->{b} +{:.0} ms", d * 1e3),
        }
    }
}

struct Args {
    n: usize,
    clips: usize,
    frames: usize,
    states: Vec<State>,
}

fn args() -> Args {
    let mut a = Args {
        n: 96,
        clips: 8,
        frames: 100,
        states: vec![
            State::Steady(12.5, 1.0),
            State::Steady(5.0, 1.0),
            State::Quench(12.5, 5.0, 0.02),
            State::Quench(12.5, 5.0, 0.1),
            State::Steady(3.0, 1.5),
            State::Steady(2.0, 1.5),
        ],
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let v = it.next().unwrap_or_default();
        match k.as_str() {
            "--n" => a.n = v.parse().expect("--n N"),
            "--clips" => a.clips = v.parse().expect("--clips K"),
            "--frames" => a.frames = v.parse().expect("--frames F"),
            "--steady" => {
                a.states = v
                    .split(',')
                    .map(|g| State::Steady(g.parse().expect("--steady G,G"), 1.5))
                    .collect()
            }
            _ => panic!("unknown argument {k}"),
        }
    }
    a
}

/// One clip: positions with the exact moments, as the rig's camera took them.
async fn record(scene: Arc<Scene>, seed: u64, state: State, frames: usize) -> Clip {
    let mut rig = build_rig(scene, seed, None).expect("rig");
    let f = Hertz::new(FREQUENCY).unwrap();
    let drive = |g: f64| Drive {
        frequency: f,
        gamma: Gamma::new(g).unwrap(),
    };
    match state {
        State::Steady(g, settle) => {
            rig.shaker.set_drive(drive(g)).await.unwrap();
            rig.clock
                .sleep(Duration::from_secs_f64(settle))
                .await
                .unwrap();
        }
        State::Quench(g0, g1, delay) => {
            rig.shaker.set_drive(drive(g0)).await.unwrap();
            rig.clock.sleep(Duration::from_secs_f64(1.0)).await.unwrap();
            rig.shaker.set_drive(drive(g1)).await.unwrap();
            rig.clock
                .sleep(Duration::from_secs_f64(delay))
                .await
                .unwrap();
        }
    }
    rig.camera.start(Hertz::new(1000.0).unwrap()).await.unwrap();
    rig.trigger.fire().await.unwrap();
    rig.clock
        .sleep(Duration::from_secs_f64((frames as f64 - 0.5) * 1e-3))
        .await
        .unwrap();
    rig.camera.stop().await.unwrap()
}

#[derive(Default)]
struct Acc {
    xs: Vec<f64>,
}

impl Acc {
    fn push(&mut self, x: f64) {
        if x.is_finite() {
            self.xs.push(x);
        }
    }
    fn mean(&self) -> f64 {
        self.xs.iter().sum::<f64>() / self.xs.len().max(1) as f64
    }
    /// Standard error of the mean over independent clips.
    fn se(&self) -> f64 {
        let n = self.xs.len() as f64;
        if n < 2.0 {
            return f64::NAN;
        }
        let m = self.mean();
        (self.xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0) / n).sqrt()
    }
    fn pm(&self) -> String {
        format!("{:+6.2}±{:4.2}", 100.0 * self.mean(), 100.0 * self.se())
    }
}

/// Truth matched to located features: (matched inside, truth inside, matched near the edge,
/// truth near the edge, sum of squared errors, matches, sum of squared errors near the
/// edge) with "inside" at least `m` px from every edge.
fn recall(truth: &[[f64; 2]], found: &[[f64; 2]], side: f64, m: f64) -> [f64; 7] {
    let mut r = [0.0; 7];
    for t in truth {
        let edge = t[0].min(t[1]).min(side - 1.0 - t[0]).min(side - 1.0 - t[1]);
        let best = found
            .iter()
            .map(|f| (f[0] - t[0]).powi(2) + (f[1] - t[1]).powi(2))
            .fold(f64::MAX, f64::min);
        let hit = best < 1.0;
        let k = if edge >= m { 0 } else { 2 };
        r[k + 1] += 1.0;
        if hit {
            r[k] += 1.0;
            r[4] += best;
            r[5] += 1.0;
            if k == 2 {
                r[6] += best;
            }
        }
    }
    r
}

/// Errors by the nearest neighbour's projected distance (bins of D: <0.5, <0.9, <1.0, <1.1, <1.3, more).
fn diag(truth: &[[f64; 2]], found: &[[f64; 2]], side: f64, d: f64, dg: &mut [[f64; 4]; 6]) {
    for (i, t) in truth.iter().enumerate() {
        let edge = t[0].min(t[1]).min(side - 1.0 - t[0]).min(side - 1.0 - t[1]);
        if edge < 7.0 {
            continue;
        }
        let nn = truth
            .iter()
            .enumerate()
            .filter(|(j, _)| *j != i)
            .map(|(_, q)| {
                let dx = (q[0] - t[0] + side / 2.0).rem_euclid(side) - side / 2.0;
                let dy = (q[1] - t[1] + side / 2.0).rem_euclid(side) - side / 2.0;
                (dx * dx + dy * dy).sqrt() / d
            })
            .fold(f64::MAX, f64::min);
        let b = [0.5, 0.9, 1.0, 1.1, 1.3, f64::MAX]
            .iter()
            .position(|&e| nn < e)
            .unwrap();
        let best = found
            .iter()
            .map(|f| (f[0] - t[0]).powi(2) + (f[1] - t[1]).powi(2))
            .fold(f64::MAX, f64::min);
        dg[b][0] += 1.0;
        if best < 1.0 {
            dg[b][1] += 1.0;
            dg[b][2] += best;
            if best > 0.01 {
                dg[b][3] += 1.0;
            }
        }
    }
}

/// Per interval, T of the true displacements of the spheres behind the located links (a
/// located feature is the sphere whose rendered centre lies within 1 px), so that the
/// tracking bias is measured on the same spheres, free of their sampling.
fn matched_truth_t(
    truth: &[Vec<[f64; 2]>],
    located: &[Vec<[f64; 2]>],
    parts: &[&Particles],
    link: &LinkParams,
    pixel: f64,
    dt: f64,
) -> Vec<f64> {
    let side = parts[0].box_size / pixel;
    let who: Vec<Vec<Option<usize>>> = truth
        .iter()
        .zip(located)
        .map(|(t, l)| {
            l.iter()
                .map(|f| {
                    let (k, d2) = t
                        .iter()
                        .enumerate()
                        .map(|(k, q)| (k, (q[0] - f[0]).powi(2) + (q[1] - f[1]).powi(2)))
                        .fold((0, f64::MAX), |a, b| if b.1 < a.1 { b } else { a });
                    (d2 < 1.0).then_some(k)
                })
                .collect()
        })
        .collect();
    located
        .windows(2)
        .enumerate()
        .map(|(k, w)| {
            let links = kovacs_tracking::link_frames(&w[0], &w[1], link);
            let (mut s, mut n) = (0.0, 0usize);
            for (i, j) in links.pairs {
                if let (Some(a), Some(b)) = (who[k][i], who[k + 1][j])
                    && a == b
                {
                    let wrap = |d: f64| d - side * (d / side).round();
                    let dx = wrap(truth[k + 1][a][0] - truth[k][a][0]);
                    let dy = wrap(truth[k + 1][a][1] - truth[k][a][1]);
                    s += dx * dx + dy * dy;
                    n += 1;
                }
            }
            let v2 = s / n.max(1) as f64 * (pixel / dt).powi(2);
            0.5 * parts[0].mass * v2
        })
        .collect()
}

fn main() {
    let a = args();
    let mut scene = Scene::from_toml(
        include_str!("../../../sim-backend/scenes/md-small-images.toml"),
        "md-small-images",
    )
    .unwrap();
    scene.md.n = a.n;
    // Positions from the rig; the frames are rendered here so the truth stays beside them.
    scene.camera.output = CameraOutput::Positions;
    let scene = Arc::new(scene);
    let (render, box_m) = kovacs_sim::world::md_renderer(&scene).unwrap();
    let side = render.config().width;
    let pixel = render.config().pixel_size_m;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    println!(
        "N = {}, {side} px square, {:.3} px per diameter, {} clips of {} frames per state",
        a.n,
        scene.md.sigma / pixel,
        a.clips,
        a.frames
    );
    let variants: Vec<(&str, TemperatureParams)> = {
        let link = LinkParams {
            search_range: 0.5 * scene.md.sigma / pixel,
            ..LinkParams::default()
        };
        let d = scene.md.sigma / pixel;
        let v = |noise, exclusion_px, jump_sd| TemperatureParams {
            link: link.clone(),
            exclusion_px,
            noise,
            jump_sd,
        };
        vec![
            ("raw", v(NoiseCorrection::None, None, None)),
            (
                "bal2 nojump",
                v(NoiseCorrection::Ballistic { lags: 2 }, None, None),
            ),
            (
                "bal2",
                v(NoiseCorrection::Ballistic { lags: 2 }, None, Some(5.0)),
            ),
            (
                "bal4",
                v(NoiseCorrection::Ballistic { lags: 4 }, None, Some(5.0)),
            ),
            (
                "cub3",
                v(NoiseCorrection::Cubic { lags: 3 }, None, Some(5.0)),
            ),
            ("adaptive", v(NoiseCorrection::Adaptive, None, Some(5.0))),
            (
                "bal2 x0.9D",
                v(
                    NoiseCorrection::Ballistic { lags: 2 },
                    Some(0.9 * d),
                    Some(5.0),
                ),
            ),
        ]
    };
    print!(
        "{:<18} {:>10} {:>6} {:>13} {:>13}",
        "state", "T exact J", "rms px", "positions %", "daemon %"
    );
    for (name, _) in &variants {
        print!(" {name:>13}");
    }
    println!(
        " {:>8} {:>6} {:>8} {:>8} {:>7} {:>7}",
        "N px2", "a/N", "recall", "edge", "err px", "edge px"
    );
    for (si, &state) in a.states.iter().enumerate() {
        let clips: Vec<Clip> = rt.block_on(async {
            let mut tasks = Vec::new();
            for c in 0..a.clips {
                let seed = 1000 * si as u64 + c as u64 + 1;
                tasks.push(tokio::spawn(record(scene.clone(), seed, state, a.frames)));
            }
            let mut out = Vec::new();
            for t in tasks {
                out.push(t.await.unwrap());
            }
            out
        });
        let (mut t_exact, mut rms, mut pos, mut daemon) = (
            Acc::default(),
            Acc::default(),
            Acc::default(),
            Acc::default(),
        );
        let mut est: Vec<Acc> = variants.iter().map(|_| Acc::default()).collect();
        let mut noise = Acc::default();
        let mut snr = Acc::default();
        let mut same: Vec<Acc> = variants.iter().map(|_| Acc::default()).collect();
        let mut rec = [0.0; 7];
        let mut dg = [[0.0f64; 4]; 6];
        for (c, clip) in clips.into_iter().enumerate() {
            let parts: Vec<&Particles> = clip
                .frames
                .iter()
                .filter_map(|f| match &f.data {
                    FrameData::Particles(p) => Some(p),
                    _ => None,
                })
                .collect();
            let exact: Vec<f64> = parts
                .windows(2)
                .map(|w| 0.5 * (w[0].exact.unwrap().temperature + w[1].exact.unwrap().temperature))
                .collect();
            let e_sum: f64 = exact.iter().sum();
            t_exact.push(e_sum / exact.len() as f64);
            let dt = 1e-3;
            let p_sum: f64 = parts
                .windows(2)
                .map(|w| displacement_moments(w[0], w[1], dt).unwrap().temperature)
                .sum();
            pos.push(p_sum / e_sum - 1.0);
            let mass = parts[0].mass;
            rms.push((2.0 * p_sum / exact.len() as f64 / mass).sqrt() * dt / pixel);
            // Render every frame as the scene's camera does, keeping the truth.
            let mut truth = Vec::new();
            let frames: Vec<Frame> = clip
                .frames
                .iter()
                .zip(&parts)
                .enumerate()
                .map(|(k, (f, p))| {
                    let xs: Vec<f64> = p.x.iter().map(|&v| f64::from(v)).collect();
                    let ys: Vec<f64> = p.y.iter().map(|&v| f64::from(v)).collect();
                    let seed = (c as u64) << 32 | k as u64;
                    let (img, tx, ty) = render.render_m(&xs, &ys, [box_m, box_m], seed);
                    truth.push(
                        tx.into_iter()
                            .zip(ty)
                            .map(|(x, y)| [x, y])
                            .collect::<Vec<_>>(),
                    );
                    Frame {
                        index: f.index,
                        t: f.t,
                        data: FrameData::Image(CameraImage {
                            width: img.width,
                            height: img.height,
                            bit_depth: img.bit_depth,
                            pixels: img.pixels,
                            pixel_size_m: pixel,
                            sphere_diameter_px: scene.md.sigma / pixel,
                            mass: p.mass,
                            exact: p.exact,
                        }),
                    }
                })
                .collect();
            let m = measured(Clip {
                fps: clip.fps,
                frames,
                source: None,
            })
            .unwrap();
            daemon.push(temperature_bias(&m.exact).unwrap_or(f64::NAN));
            let located: Vec<Vec<[f64; 2]>> = m
                .positions
                .iter()
                .map(|p| {
                    p.x.iter()
                        .zip(&p.y)
                        .map(|(&x, &y)| [f64::from(x) / pixel, f64::from(y) / pixel])
                        .collect()
                })
                .collect();
            for (t, l) in truth.iter().zip(&located) {
                if std::env::var("DIAG").is_ok() {
                    diag(t, l, side as f64, scene.md.sigma / pixel, &mut dg);
                }
                let r = recall(t, l, side as f64, 7.0);
                rec.iter_mut().zip(r).for_each(|(a, b)| *a += b);
            }
            let matched_t =
                matched_truth_t(&truth, &located, &parts, &variants[0].1.link, pixel, dt);
            let cal = Calibration {
                pixel_size_m: pixel,
                frame_interval_s: dt,
                mass_kg: mass,
            };
            for (k, (_, p)) in variants.iter().enumerate() {
                let ct = clip_temperature(&located, &cal, p);
                let mut s = 0.0;
                let mut e = 0.0;
                for (f, x) in ct.frames.iter().zip(&exact) {
                    if let Some(mo) = f.moments {
                        s += mo.temperature;
                        e += x;
                    }
                }
                est[k].push(s / e - 1.0);
                same[k].push(s / matched_t.iter().take(ct.frames.len()).sum::<f64>() - 1.0);
                if k == 2 {
                    noise.push(ct.noise.map_or(f64::NAN, |n| n.n_px2));
                    snr.push(ct.noise.map_or(f64::NAN, |n| n.a_px2 / n.n_px2));
                }
            }
        }
        print!(
            "{:<18} {:>10.3e} {:>6.3} {:>13} {:>13}",
            state.label(),
            t_exact.mean(),
            rms.mean(),
            pos.pm(),
            daemon.pm()
        );
        for e in &est {
            print!(" {:>13}", e.pm());
        }
        if std::env::var("DIAG").is_ok() {
            for (b, d) in dg.iter().enumerate() {
                println!(
                    "  nn bin {b}: truth {} found {:.3} rms err {:.4} frac>0.1px {:.3}",
                    d[0],
                    d[1] / d[0],
                    (d[2] / d[1]).sqrt(),
                    d[3] / d[1]
                );
            }
        }
        println!(
            " {:>8.2e} {:>6.1} {:>8.4} {:>8.4} {:>7.4} {:>7.4}",
            noise.mean(),
            snr.mean(),
            rec[0] / rec[1],
            rec[2] / rec[3].max(1.0),
            (rec[4] / rec[5]).sqrt(),
            (rec[6] / rec[2].max(1.0)).sqrt()
        );
        print!(
            "{:<18} {:>10} {:>6} {:>13} {:>13}",
            "  same spheres", "", "", "", ""
        );
        for e in &same {
            print!(" {:>13}", e.pm());
        }
        println!();
    }
}
