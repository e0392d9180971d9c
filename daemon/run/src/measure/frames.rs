//! From what the camera delivers to the per-frame moments the analysis takes.
//!
//! Frames that carry moments (the kinetic scene) pass unchanged. Frames that carry sphere
//! positions (the MD scene, or a tracker's output) become moments the way the lab makes them:
//! each sphere's velocity is its displacement between consecutive frames over the frame
//! interval, so T and K are those of velocities averaged over one interval. A clip of n
//! position frames gives n - 1 moment frames, stamped at the middle of their interval.
//! Where the source also knows the exact moments, they are kept beside, averaged over the
//! interval's two ends, so that the bias of the frame-difference temperature can be measured.
//! Frames that carry images go through the tracker (`kovacs_tracking`): spheres located in
//! every frame, linked between consecutive frames, velocities from the linked displacements.

use kovacs_drivers::{CameraImage, Clip, Frame, FrameData, Located, Moments, Particles};
use kovacs_tracking::{
    Calibration, Image, LinkParams, LocateParams, Locator, TemperatureParams, clip_temperature,
};
use serde::Serialize;

/// The exact moments beside a frame-difference one, at the same instant.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ExactBeside {
    pub index: u64,
    pub t: f64,
    pub measured: f64,
    pub exact: f64,
}

/// A clip as the analysis takes it, with the exact moments where there were any.
#[derive(Debug, Clone, Default)]
pub struct Measured {
    pub clip: Clip,
    pub exact: Vec<ExactBeside>,
    /// Every frame's positions: the true ones on the MD scenes, the located ones from images.
    pub positions: Vec<PositionFrame>,
}

/// The shorter way from `a` to `b` in a periodic box of side `l` (`l` = 0: no wrapping).
fn unwrap(d: f64, l: f64) -> f64 {
    if l > 0.0 { d - l * (d / l).round() } else { d }
}

/// Moments of the velocities between two position frames `dt` apart.
pub fn displacement_moments(a: &Particles, b: &Particles, dt: f64) -> Option<Moments> {
    let n = a.x.len().min(b.x.len());
    if n == 0 || dt <= 0.0 {
        return None;
    }
    let (mut s2, mut s4) = (0.0, 0.0);
    for i in 0..n {
        let vx = unwrap(f64::from(b.x[i]) - f64::from(a.x[i]), a.box_size) / dt;
        let vy = unwrap(f64::from(b.y[i]) - f64::from(a.y[i]), a.box_size) / dt;
        let v2 = vx * vx + vy * vy;
        s2 += v2;
        s4 += v2 * v2;
    }
    let m2 = s2 / n as f64;
    let tz = match (a.exact, b.exact) {
        (Some(ea), Some(eb)) => match (ea.tz, eb.tz) {
            (Some(za), Some(zb)) => Some(0.5 * (za + zb)),
            _ => None,
        },
        _ => None,
    };
    Some(Moments {
        temperature: 0.5 * a.mass * m2,
        // The camera sees no vertical motion: Tz is the source's own, where it has one.
        tz,
        kurtosis: (m2 > 0.0).then(|| (s4 / n as f64) / (m2 * m2)),
    })
}

/// Why a clip's images could not be tracked.
#[derive(Debug, Clone, thiserror::Error)]
#[error("cannot track frame {index}: {message}")]
pub struct TrackError {
    pub index: u64,
    pub message: String,
}

pub use crate::positions::PositionFrame;

/// Centres of the spheres found in a camera image, as the lab camera reports them.
fn locate(
    locator: &mut Option<Locator>,
    frame: &Frame,
    img: &CameraImage,
) -> Result<Located, TrackError> {
    let fail = |message: String| TrackError {
        index: frame.index,
        message,
    };
    if locator.is_none() {
        let params = LocateParams {
            // Spheres at different heights overlap in a top view: the merged, elongated blob
            // is no sphere's position, and its jumps would pass for speed.
            max_ecc: Some(0.15),
            ..LocateParams::for_sphere(img.sphere_diameter_px)
        };
        *locator = Some(Locator::new(params).map_err(|e| fail(e.to_string()))?);
    }
    let image = Image::new(img.width, img.height, img.bit_depth, img.pixels.clone())
        .map_err(|e| fail(e.to_string()))?;
    let features = locator
        .as_mut()
        .expect("made above")
        .locate(&image)
        .map_err(|e| fail(e.to_string()))?;
    Ok(Located {
        x_px: features.iter().map(|f| f.x as f32).collect(),
        y_px: features.iter().map(|f| f.y as f32).collect(),
        width: img.width,
        height: img.height,
        pixel_size_m: img.pixel_size_m,
        sphere_diameter_px: img.sphere_diameter_px,
        // Far more than a sphere moves in one frame, far less than the gap between spheres.
        search_range_px: 0.5 * img.sphere_diameter_px,
        mass: img.mass,
        exact: img.exact,
    })
}

fn centres(l: &Located) -> Vec<[f64; 2]> {
    l.x_px
        .iter()
        .zip(&l.y_px)
        .map(|(&x, &y)| [f64::from(x), f64::from(y)])
        .collect()
}

/// A frame's number and instant, without its data.
#[derive(Debug, Clone, Copy)]
struct Stamp {
    index: u64,
    t: f64,
}

fn position_frame(frame: Stamp, l: &Located) -> PositionFrame {
    let s = l.pixel_size_m as f32;
    PositionFrame {
        index: frame.index,
        t: frame.t,
        x: l.x_px.iter().map(|&x| x * s).collect(),
        y: l.y_px.iter().map(|&y| y * s).collect(),
    }
}

/// Located frames become moments as in the lab: centres linked frame to frame, velocities
/// from the linked displacements over one frame interval, with the clip's localisation-noise
/// floor taken off and centroids that jump between overlapping spheres left out
/// (`kovacs_tracking::temperature`, docs/TRACKING.md).
fn linked(clip: Clip, located: Vec<(Stamp, Located)>) -> Measured {
    let positions = located.iter().map(|(f, l)| position_frame(*f, l)).collect();
    let all: Vec<Vec<[f64; 2]>> = located.iter().map(|(_, l)| centres(l)).collect();
    let params = TemperatureParams {
        link: LinkParams {
            search_range: located.first().map_or(5.0, |(_, l)| l.search_range_px),
            ..LinkParams::default()
        },
        ..TemperatureParams::default()
    };
    // In pixels per frame: each interval's own length and scale are applied below.
    let unit = Calibration {
        pixel_size_m: 1.0,
        frame_interval_s: 1.0,
        mass_kg: 1.0,
    };
    let estimate = clip_temperature(&all, &unit, &params);
    let mut frames = Vec::with_capacity(located.len().saturating_sub(1));
    let mut exact = Vec::new();
    for f in &estimate.frames {
        let (Some(m), [(f0, l0), (f1, l)]) = (f.moments, &located[f.frame..f.frame + 2]) else {
            continue;
        };
        let dt = f1.t - f0.t;
        if dt.is_nan() || dt <= 0.0 {
            continue;
        }
        let scale = l.mass * (l.pixel_size_m / dt).powi(2);
        let m = Moments {
            temperature: m.temperature * scale,
            ..m
        };
        let t = 0.5 * (f0.t + f1.t);
        if let (Some(ea), Some(eb)) = (l0.exact, l.exact) {
            exact.push(ExactBeside {
                index: f0.index,
                t,
                measured: m.temperature,
                exact: 0.5 * (ea.temperature + eb.temperature),
            });
        }
        let tz = match (l0.exact.and_then(|e| e.tz), l.exact.and_then(|e| e.tz)) {
            (Some(a), Some(b)) => Some(0.5 * (a + b)),
            _ => None,
        };
        frames.push(Frame {
            index: f0.index,
            t,
            data: FrameData::Moments(Moments { tz, ..m }),
        });
    }
    Measured {
        clip: Clip {
            fps: clip.fps,
            frames,
            source: clip.source,
        },
        exact,
        positions,
    }
}

/// The clip in moments, with the positions of every frame where it has any.
pub fn measured(clip: Clip) -> Result<Measured, TrackError> {
    let tracked = clip
        .frames
        .iter()
        .any(|f| matches!(f.data, FrameData::Image(_) | FrameData::Located(_)));
    if tracked {
        let mut locator = None;
        let mut located = Vec::with_capacity(clip.frames.len());
        let mut rest = clip;
        for frame in std::mem::take(&mut rest.frames) {
            let l = match &frame.data {
                FrameData::Image(img) => locate(&mut locator, &frame, img)?,
                FrameData::Located(l) => l.clone(),
                _ => continue,
            };
            let stamp = Stamp {
                index: frame.index,
                t: frame.t,
            };
            located.push((stamp, l));
        }
        return Ok(linked(rest, located));
    }
    let has_particles = clip
        .frames
        .iter()
        .any(|f| matches!(f.data, FrameData::Particles(_)));
    if !has_particles {
        return Ok(Measured {
            clip,
            exact: Vec::new(),
            positions: Vec::new(),
        });
    }
    let positions = clip
        .frames
        .iter()
        .filter_map(|f| match &f.data {
            FrameData::Particles(p) => Some(PositionFrame {
                index: f.index,
                t: f.t,
                x: p.x.clone(),
                y: p.y.clone(),
            }),
            _ => None,
        })
        .collect();
    let mut frames = Vec::with_capacity(clip.frames.len().saturating_sub(1));
    let mut exact = Vec::new();
    for pair in clip.frames.windows(2) {
        let (FrameData::Particles(a), FrameData::Particles(b)) = (&pair[0].data, &pair[1].data)
        else {
            continue;
        };
        let dt = pair[1].t - pair[0].t;
        let Some(m) = displacement_moments(a, b, dt) else {
            continue;
        };
        let t = 0.5 * (pair[0].t + pair[1].t);
        if let (Some(ea), Some(eb)) = (a.exact, b.exact) {
            exact.push(ExactBeside {
                index: pair[0].index,
                t,
                measured: m.temperature,
                exact: 0.5 * (ea.temperature + eb.temperature),
            });
        }
        frames.push(Frame {
            index: pair[0].index,
            t,
            data: FrameData::Moments(m),
        });
    }
    Ok(Measured {
        clip: Clip {
            fps: clip.fps,
            frames,
            source: clip.source,
        },
        exact,
        positions,
    })
}

/// Mean relative bias of the frame-difference temperature, measured/exact - 1.
pub fn temperature_bias(exact: &[ExactBeside]) -> Option<f64> {
    let (mut m, mut e) = (0.0, 0.0);
    for x in exact {
        m += x.measured;
        e += x.exact;
    }
    (e > 0.0).then(|| m / e - 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn particles(x: Vec<f32>, y: Vec<f32>, box_size: f64) -> Particles {
        Particles {
            x,
            y,
            box_size,
            mass: 2.0,
            sphere_diameter: 1e-3,
            exact: None,
        }
    }

    #[test]
    fn uniform_motion_gives_its_temperature_and_kurtosis() {
        // Two spheres moving at (3, 4) and (0, -5) mm/ms: |v|^2 = 25 for both.
        let a = particles(vec![0.0, 0.010], vec![0.0, 0.010], 0.0);
        let b = particles(vec![0.003, 0.010], vec![0.004, 0.005], 0.0);
        let m = displacement_moments(&a, &b, 1e-3).unwrap();
        assert!((m.temperature - 0.5 * 2.0 * 25.0).abs() < 1e-3, "{m:?}");
        assert!((m.kurtosis.unwrap() - 1.0).abs() < 1e-6);
    }

    #[test]
    fn a_sphere_crossing_the_periodic_edge_moves_a_little_not_a_box() {
        let l = 0.05;
        let a = particles(vec![0.0499], vec![0.02], l);
        let b = particles(vec![0.0001], vec![0.02], l);
        let m = displacement_moments(&a, &b, 1e-3).unwrap();
        // 0.2 mm in 1 ms: 0.2 m/s.
        let v2 = 0.2f64 * 0.2;
        assert!((m.temperature / v2 - 1.0).abs() < 1e-4, "{m:?}");
    }

    #[test]
    fn n_position_frames_give_n_minus_one_moments_at_mid_interval() {
        let frames: Vec<Frame> = (0..4)
            .map(|k| Frame {
                index: k,
                t: k as f64 * 1e-3,
                data: FrameData::Particles(Particles {
                    x: vec![k as f32 * 1e-4],
                    y: vec![0.0],
                    box_size: 0.0,
                    mass: 1.0,
                    sphere_diameter: 1e-3,
                    exact: Some(Moments {
                        temperature: 0.005,
                        tz: Some(1.0),
                        kurtosis: Some(1.0),
                    }),
                }),
            })
            .collect();
        let m = measured(Clip {
            fps: 1000.0,
            frames,
            source: None,
        })
        .unwrap();
        assert_eq!(m.clip.frames.len(), 3);
        assert!((m.clip.frames[1].t - 1.5e-3).abs() < 1e-15);
        let t = m.clip.frames[1].moments().unwrap().temperature;
        // 0.1 m/s: T = 0.5 * 1 * 0.01.
        assert!((t - 0.005).abs() < 1e-9, "{t}");
        assert_eq!(m.exact.len(), 3);
        assert!(temperature_bias(&m.exact).unwrap().abs() < 1e-6);
    }

    /// Clips of the MD twin's rendered frames, `clips` rigs settled at Gamma = `gamma`.
    fn rendered_clips(gamma: f64, clips: u64, frames: usize) -> Vec<Clip> {
        use kovacs_drivers::{Camera, CameraTrigger, Clock, Drive, Gamma, Hertz, Shaker};
        use std::time::Duration;
        let scene = std::sync::Arc::new(
            kovacs_sim::Scene::from_toml(
                include_str!("../../../../sim-backend/scenes/md-small-images.toml"),
                "md-small-images",
            )
            .unwrap(),
        );
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        (0..clips)
            .map(|seed| {
                rt.block_on(async {
                    let mut rig = kovacs_sim::build_rig(scene.clone(), seed + 11, None).unwrap();
                    let drive = Drive {
                        frequency: Hertz::new(643.217).unwrap(),
                        gamma: Gamma::new(gamma).unwrap(),
                    };
                    rig.shaker.set_drive(drive).await.unwrap();
                    rig.clock.sleep(Duration::from_secs_f64(1.5)).await.unwrap();
                    rig.camera.start(Hertz::new(1000.0).unwrap()).await.unwrap();
                    rig.trigger.fire().await.unwrap();
                    let d = Duration::from_secs_f64((frames as f64 - 0.5) * 1e-3);
                    rig.clock.sleep(d).await.unwrap();
                    rig.camera.stop().await.unwrap()
                })
            })
            .collect()
    }

    #[test]
    fn tracked_t_of_rendered_md_frames_is_close_to_the_exact_t() {
        // Gamma = 3: the layer nearly still, 0.018 px rms per frame, where the raw frame
        // differences gave T 2.7 times the exact one (tracked_bias example: +168 %) and the
        // corrected T is +2.1 ± 1.4 % over 16 clips. Over these 4 clips of 100 frames the
        // mean scatters by about 2.7 % (the tracked spheres are a sample of the 96), so 10 %
        // is over 3 sigma and still far below what the uncorrected T gives.
        let clips = rendered_clips(3.0, 4, 100);
        let mut biases = Vec::new();
        for clip in clips {
            let m = measured(clip).unwrap();
            assert_eq!(m.positions.len(), 100);
            assert!(m.clip.frames.len() >= 95, "{} frames", m.clip.frames.len());
            for f in &m.clip.frames {
                let t = f.moments().unwrap().temperature;
                assert!(t.is_finite() && t >= 0.0, "{t}");
            }
            biases.push(temperature_bias(&m.exact).unwrap());
        }
        let mean = biases.iter().sum::<f64>() / biases.len() as f64;
        assert!(mean.abs() < 0.10, "bias {mean} over clips {biases:?}");
    }
}
