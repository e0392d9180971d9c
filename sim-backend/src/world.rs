//! The simulated world one rig lives in: the layer's physics engine, the plate drive as the
//! controller actually delivers it, and what the camera and the scope are doing.
//!
//! The world moves only in [`World::advance_to`], called by the simulated clock when a
//! protocol waits. Between two breakpoints of the drive (the start and end of a ramp, a jump)
//! the wall velocity is linear in time, so the engine integrates smooth segments and never
//! steps across a kink; frames are taken from the engine's dense output at their exact times.

use crate::kinetic::KineticEngine;
use crate::md::MdSystem;
use crate::md_world::MdLayer;
use crate::render::Renderer;
use crate::scene::{CameraOutput, ModelKind, Scene};
use kovacs_rig::units::G0;
use kovacs_rig::{CameraImage, Frame, FrameData, Moments};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::Serialize;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// A level change as the simulated controller delivered it: the truth the protocol's
/// location of switch instants is checked against.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DriveChange {
    /// Rig time the command was accepted.
    pub commanded: f64,
    /// Rig time the level started to change.
    pub onset: f64,
    /// Seconds the change lasted (0 for a jump).
    pub duration: f64,
    pub from: f64,
    pub to: f64,
}

/// Everything a test may want to know that the instruments do not tell.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Truth {
    pub drive_changes: Vec<DriveChange>,
    pub trigger_edges: Vec<f64>,
}

enum Engine {
    Kinetic(Box<KineticEngine>),
    Md(Box<MdLayer>),
}

pub(crate) struct Recording {
    pub fps: f64,
    pub trigger: Option<f64>,
    pub next_index: u64,
    pub frames: Vec<Frame>,
}

pub(crate) struct World {
    pub scene: Arc<Scene>,
    t: f64,
    engine: Engine,
    /// Level knots (t, Gamma): linear in between, constant after the last; two knots at one
    /// instant make a jump. History and the commanded future alike.
    schedule: Schedule,
    pub running: bool,
    pub setpoint: Option<kovacs_rig::Drive>,
    pub camera: Option<Recording>,
    pub capture: Option<(f64, f64)>,
    pub truth: Truth,
    pub rng: ChaCha8Rng,
    /// Frame instants of the segment being integrated, scratch reused between segments.
    sample_times: Vec<f64>,
    /// The camera's renderer and the box it shows, when an MD scene's camera takes images.
    renderer: Option<(Renderer, f64)>,
    /// Raised by whoever abandons an advance in progress (see [`crate::rig`]): the physics
    /// stops at its next chunk.
    interrupt: Arc<AtomicBool>,
}

/// The physics could not go on (an integrator limit, a non-finite state).
#[derive(Debug, Clone, thiserror::Error)]
#[error("simulation failed at t = {t} s: {message}")]
pub struct SimError {
    pub t: f64,
    pub message: String,
}

/// The drive as commanded: the level's knots (linear between them) and the frequency's steps.
/// Known ahead of the physics, so an instrument that only reads the drive (a controller's own
/// accelerometer, the DAQ's plate accelerometer) can read a copy without waiting for an
/// advance in progress.
#[derive(Debug, Clone, PartialEq)]
pub struct Schedule {
    /// (instant, Gamma) knots, in time order.
    knots: Vec<(f64, f64)>,
    /// Drive frequency, Hz, from each instant on.
    frequencies: Vec<(f64, f64)>,
}

impl Schedule {
    /// The level just after `t` (the value a sample taken at `t` sees).
    pub fn level_at(&self, t: f64) -> f64 {
        self.level_on_segment(self.knots.partition_point(|&(tk, _)| tk <= t), t)
    }

    /// The level just before `t`: differs from [`Self::level_at`] only at a jump.
    fn level_before(&self, t: f64) -> f64 {
        self.level_on_segment(self.knots.partition_point(|&(tk, _)| tk < t), t)
    }

    /// The level at `t` on the segment ending at knot `i`.
    fn level_on_segment(&self, i: usize, t: f64) -> f64 {
        let k = &self.knots;
        if i == 0 {
            return k[0].1;
        }
        if i == k.len() {
            return k[i - 1].1;
        }
        let ((t0, g0), (t1, g1)) = (k[i - 1], k[i]);
        g0 + (g1 - g0) * (t - t0) / (t1 - t0)
    }

    pub fn frequency_at(&self, t: f64) -> f64 {
        let i = self.frequencies.partition_point(|&(tk, _)| tk <= t);
        self.frequencies[i.saturating_sub(1)].1
    }

    /// Mean level over [a, b], exact: the level is linear between knots, so the integral is a
    /// sum of trapezoids between them.
    pub fn mean_level(&self, a: f64, b: f64) -> f64 {
        if b <= a {
            return self.level_at(a);
        }
        let k = &self.knots;
        let mut i = k.partition_point(|&(tk, _)| tk <= a);
        let (mut x, mut sum) = (a, 0.0);
        while x < b {
            let next = if i < k.len() && k[i].0 < b { k[i].0 } else { b };
            sum += (next - x) * (self.level_at(x) + self.level_before(next)) / 2.0;
            x = next;
            while i < k.len() && k[i].0 <= x {
                i += 1;
            }
        }
        sum / (b - a)
    }

    /// Whether, at `t`, the level is still moving towards the last command.
    pub fn ramping_at(&self, t: f64) -> bool {
        self.knots.last().is_some_and(|&(tk, _)| tk > t)
    }
}

impl World {
    pub fn new(scene: Arc<Scene>, seed: u64) -> Result<World, SimError> {
        let engine = match scene.model {
            ModelKind::Kinetic => Engine::Kinetic(Box::new(
                KineticEngine::new(
                    scene.kinetic,
                    scene.solver,
                    0.0,
                    scene.initial.temperature,
                    scene.initial.tz,
                )
                .map_err(|e| SimError {
                    t: 0.0,
                    message: e.to_string(),
                })?,
            )),
            ModelKind::Md => Engine::Md(Box::new(MdLayer::new(&scene.md, seed).map_err(|e| {
                SimError {
                    t: 0.0,
                    message: e.to_string(),
                }
            })?)),
        };
        World::new_with(scene, seed, engine)
    }

    fn new_with(scene: Arc<Scene>, seed: u64, engine: Engine) -> Result<World, SimError> {
        let renderer = match (scene.model, scene.camera.output) {
            (ModelKind::Md, CameraOutput::Images) => Some(md_renderer(&scene)?),
            _ => None,
        };
        Ok(World {
            scene,
            t: 0.0,
            engine,
            schedule: Schedule {
                knots: vec![(0.0, 0.0)],
                frequencies: vec![(0.0, 100.0)],
            },
            running: false,
            setpoint: None,
            camera: None,
            capture: None,
            truth: Truth::default(),
            rng: ChaCha8Rng::seed_from_u64(seed),
            sample_times: Vec::new(),
            renderer,
            interrupt: Arc::new(AtomicBool::new(false)),
        })
    }

    /// A world whose MD layer is `sys` (its clock at 0), driven at `drive` since before
    /// t = 0: the shaker running, no change of level on record.
    pub fn with_layer(
        scene: Arc<Scene>,
        seed: u64,
        sys: MdSystem,
        drive: kovacs_rig::Drive,
    ) -> Result<World, SimError> {
        let mut w = World::new_with(scene, seed, Engine::Md(Box::new(MdLayer::from_system(sys))))?;
        w.schedule = Schedule {
            knots: vec![(0.0, drive.gamma.value())],
            frequencies: vec![(0.0, drive.frequency.value())],
        };
        w.running = true;
        w.setpoint = Some(drive);
        Ok(w)
    }

    /// The flag that interrupts an advance in progress, from another thread.
    pub fn interrupt_flag(&self) -> Arc<AtomicBool> {
        self.interrupt.clone()
    }

    fn interrupted(&self) -> SimError {
        SimError {
            t: self.t,
            message: "interrupted: the advance was abandoned".into(),
        }
    }

    pub fn now(&self) -> f64 {
        self.t
    }

    pub fn gaussian(&mut self) -> f64 {
        StandardNormal.sample(&mut self.rng)
    }

    /// The level just after `t` (the value a sample taken at `t` sees).
    pub fn level_at(&self, t: f64) -> f64 {
        self.schedule.level_at(t)
    }

    /// The level just before `t`: differs from [`Self::level_at`] only at a jump.
    fn level_before(&self, t: f64) -> f64 {
        self.schedule.level_before(t)
    }

    pub fn frequency_at(&self, t: f64) -> f64 {
        self.schedule.frequency_at(t)
    }

    /// Mean level over [a, b] (for the accelerometer, and each scope sample).
    pub fn mean_level(&self, a: f64, b: f64) -> f64 {
        self.schedule.mean_level(a, b)
    }

    /// The drive as commanded, ahead of the physics.
    pub fn schedule(&self) -> &Schedule {
        &self.schedule
    }

    /// Commands a new level at the current time: after the controller latency, at its next
    /// amplitude refresh if it refreshes per cycle, the level moves from wherever it is to
    /// `gamma`, at once or at the ramp rate.
    pub fn command_level(&mut self, gamma: f64, frequency: Option<f64>) {
        let fidelity = self.scene.shaker;
        let mut onset = self.t + fidelity.latency;
        let f = frequency.unwrap_or_else(|| self.frequency_at(onset));
        if fidelity.refresh_cycles > 0 && f > 0.0 {
            let period = f64::from(fidelity.refresh_cycles) / f;
            onset = (onset / period).ceil() * period;
        }
        let from = self.level_at(onset);
        // The commanded future after the onset is replaced by the new command.
        self.schedule.knots.retain(|&(tk, _)| tk <= onset);
        self.schedule.knots.push((onset, from));
        let duration = if fidelity.ramp_rate > 0.0 {
            (gamma - from).abs() / fidelity.ramp_rate
        } else {
            0.0
        };
        self.schedule.knots.push((onset + duration, gamma));
        if let Some(f) = frequency {
            self.schedule.frequencies.retain(|&(tk, _)| tk <= onset);
            self.schedule.frequencies.push((onset, f));
        }
        if (gamma - from).abs() > 0.0 {
            self.truth.drive_changes.push(DriveChange {
                commanded: self.t,
                onset,
                duration,
                from,
                to: gamma,
            });
        }
    }

    /// Whether the level is still moving towards the last command.
    pub fn ramping(&self) -> bool {
        self.schedule.ramping_at(self.t)
    }

    /// The wall velocity the engine sees, from the level and the frequency.
    fn wall_velocity(&self, gamma: f64, frequency: f64) -> f64 {
        match &self.engine {
            Engine::Kinetic(_) => {
                self.scene.kinetic.wall_velocity_factor * gamma * G0
                    / (std::f64::consts::TAU * frequency)
            }
            // The plates themselves move; the engine takes Gamma and the frequency.
            Engine::Md(_) => gamma * G0 / (std::f64::consts::TAU * frequency),
        }
    }

    /// Moves the world to rig time `t_end`, taking every frame due on the way.
    pub fn advance_to(&mut self, t_end: f64) -> Result<(), SimError> {
        if t_end <= self.t {
            return Ok(());
        }
        self.emit_due_frames_now();
        while self.t < t_end {
            if self.interrupt.load(Ordering::Relaxed) {
                return Err(self.interrupted());
            }
            let next_break = self
                .schedule
                .knots
                .iter()
                .map(|k| k.0)
                .chain(self.schedule.frequencies.iter().map(|f| f.0))
                .filter(|&tk| tk > self.t)
                .fold(t_end, f64::min);
            let (a, b) = (self.t, next_break);
            let freq = self.frequency_at(a);
            let v0a = self.wall_velocity(self.level_at(a), freq);
            let v0b = self.wall_velocity(self.level_before(b), freq);
            self.frame_times(a, b);
            let times = std::mem::take(&mut self.sample_times);
            let mut produced: Vec<(f64, FrameData)> = Vec::with_capacity(times.len());
            let (ga, gb) = (self.level_at(a), self.level_before(b));
            match &mut self.engine {
                Engine::Kinetic(e) => e
                    .advance(b, v0a, v0b, &times, &mut |t, temp, tz| {
                        produced.push((t, moments_frame(temp, tz)))
                    })
                    .map_err(|e| SimError {
                        t: a,
                        message: e.to_string(),
                    })?,
                Engine::Md(e) => {
                    // The level is linear on the segment: from ga at a to gb at b.
                    let level = |t: f64| {
                        if b > a {
                            ga + (gb - ga) * ((t - a) / (b - a)).clamp(0.0, 1.0)
                        } else {
                            gb
                        }
                    };
                    let done = e
                        .advance(
                            b,
                            &level,
                            freq,
                            &times,
                            &mut |t, data| produced.push((t, data)),
                            &self.interrupt,
                        )
                        .map_err(|e| SimError {
                            t: a,
                            message: e.to_string(),
                        })?;
                    if !done {
                        // The clock says how far the physics got.
                        self.t = e.time().clamp(a, b);
                        self.sample_times = times;
                        return Err(self.interrupted());
                    }
                }
            }
            self.sample_times = times;
            for (t, data) in produced {
                // Rendering a frame is the costly part of an image scene's segment.
                if self.interrupt.load(Ordering::Relaxed) {
                    return Err(self.interrupted());
                }
                self.push_frame(t, data);
            }
            self.t = b;
        }
        Ok(())
    }

    /// Frame instants of the running recording in (a, b].
    fn frame_times(&mut self, a: f64, b: f64) {
        self.sample_times.clear();
        let latency = self.scene.camera.trigger_latency;
        if let Some(rec) = &self.camera
            && let Some(trigger) = rec.trigger
        {
            let mut k = rec.next_index;
            loop {
                let t = trigger + latency + k as f64 / rec.fps;
                if t > b {
                    break;
                }
                if t > a {
                    self.sample_times.push(t);
                }
                k += 1;
            }
        }
    }

    /// A frame due exactly now (a trigger with no latency) is taken from the current state.
    pub fn emit_due_frames_now(&mut self) {
        let latency = self.scene.camera.trigger_latency;
        let due = match &self.camera {
            Some(Recording {
                trigger: Some(trigger),
                next_index,
                fps,
                ..
            }) => trigger + latency + *next_index as f64 / fps <= self.t,
            _ => false,
        };
        if due {
            let data = match &self.engine {
                Engine::Kinetic(e) => moments_frame(e.temperature(), e.tz()),
                Engine::Md(e) => e.frame(),
            };
            let t = self.t;
            self.push_frame(t, data);
        }
    }

    fn push_frame(&mut self, t: f64, mut data: FrameData) {
        let noise = self.scene.camera.temperature_noise;
        if noise > 0.0
            && let FrameData::Moments(m) = &mut data
        {
            m.temperature *= 1.0 + noise * self.gaussian();
        }
        if let Some((renderer, box_m)) = &self.renderer
            && let FrameData::Particles(p) = &data
        {
            let xs: Vec<f64> = p.x.iter().map(|&v| f64::from(v)).collect();
            let ys: Vec<f64> = p.y.iter().map(|&v| f64::from(v)).collect();
            let seed = rand::Rng::random::<u64>(&mut self.rng);
            let (img, _, _) = renderer.render_m(&xs, &ys, [*box_m, *box_m], seed);
            let c = renderer.config();
            data = FrameData::Image(CameraImage {
                width: img.width,
                height: img.height,
                bit_depth: img.bit_depth,
                pixels: img.pixels,
                pixel_size_m: c.pixel_size_m,
                sphere_diameter_px: self.scene.md.sigma / c.pixel_size_m,
                mass: p.mass,
                exact: p.exact,
            });
        }
        let latency = self.scene.camera.trigger_latency;
        let Some(rec) = self.camera.as_mut() else {
            return;
        };
        let Some(trigger) = rec.trigger else { return };
        let index = rec.next_index;
        rec.next_index += 1;
        rec.frames.push(Frame {
            index,
            t: latency + index as f64 / rec.fps,
            data,
        });
        debug_assert!((trigger + latency + index as f64 / rec.fps - t).abs() < 1e-9);
    }

    /// The drive signal's sample at `t`, noise excluded: the mean over the sample's interval
    /// [t - dt/2, t + dt/2], as an integrating converter (or a front end whose bandwidth
    /// matches the sample rate) reports it. A level change between samples then leaves its
    /// sub-sample position in the samples, as the trigger line's one-sample rise does, and
    /// the scope trace locates it exactly (`kovacs_rig::edges`), not to within a sample.
    pub fn drive_volts(&self, t: f64, dt: f64) -> f64 {
        self.scene.scope.volts_per_gamma * self.mean_level(t - dt / 2.0, t + dt / 2.0)
    }

    /// Trigger line volts at `t`: a pulse per edge, with a rise of one scope sample so that
    /// the half-level crossing falls on the edge itself.
    pub fn trigger_volts(&self, t: f64) -> f64 {
        let s = self.scene.scope;
        let rise = 1.0 / s.sample_rate;
        let mut v: f64 = 0.0;
        for &e in &self.truth.trigger_edges {
            let up = ((t - e) / rise + 0.5).clamp(0.0, 1.0);
            let down = ((t - e - s.trigger_width) / rise + 0.5).clamp(0.0, 1.0);
            v = v.max(up - down);
        }
        v * s.trigger_volts
    }

    /// The current horizontal and vertical temperatures (for tests and status).
    pub fn moments(&self) -> (f64, f64) {
        match &self.engine {
            Engine::Kinetic(e) => (e.temperature(), e.tz()),
            Engine::Md(e) => e.moments(),
        }
    }
}

/// The renderer of an MD scene's camera and the side of the box it shows, m: the whole
/// periodic box, wrapped, at the profile's sphere diameter in pixels. Public for a camera
/// that renders its frames itself, after the fact (the emulated Phantom, which renders a
/// clip's frames on several threads when it saves them rather than one by one under the
/// paced world, where 1000 frames a second do not keep up with the wall clock).
pub fn md_renderer(scene: &Scene) -> Result<(Renderer, f64), SimError> {
    let fail = |message: String| SimError { t: 0.0, message };
    let mut config = scene.camera.render.clone();
    let box_m = scene.md.box_size();
    let side = scene.image_side();
    config.width = side;
    config.height = side;
    // The box is exactly `side` pixels: the pixel size follows from it.
    config.pixel_size_m = box_m / side as f64;
    config.wrap = true;
    let renderer = Renderer::new(config).map_err(|e| fail(e.to_string()))?;
    Ok((renderer, box_m))
}

/// A kinetic-model frame: the moments themselves, there being no particles.
fn moments_frame(temperature: f64, tz: f64) -> FrameData {
    FrameData::Moments(Moments {
        temperature,
        tz: Some(tz),
        kurtosis: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn world(ramp_rate: f64, latency: f64) -> World {
        let mut scene = Scene::default_kinetic();
        scene.shaker.ramp_rate = ramp_rate;
        scene.shaker.latency = latency;
        World::new(Arc::new(scene), 7).unwrap()
    }

    #[test]
    fn a_controller_that_refreshes_per_cycle_changes_the_level_at_its_next_refresh() {
        let mut scene = Scene::default_kinetic();
        scene.shaker.latency = 1e-3;
        scene.shaker.refresh_cycles = 2;
        let mut w = World::new(Arc::new(scene), 7).unwrap();
        w.advance_to(0.0123).unwrap();
        // At 100 Hz a refresh every 20 ms: the command at 12.3 ms, plus 1 ms, waits for 20 ms.
        w.command_level(5.0, Some(100.0));
        let onset = w.truth.drive_changes[0].onset;
        assert!((onset - 0.02).abs() < 1e-12, "{onset}");
        assert_eq!(w.level_before(onset), 0.0);
        assert_eq!(w.level_at(onset), 5.0);
    }

    #[test]
    fn a_mean_level_is_exact_across_jumps_and_ramps() {
        let mut w = world(0.0, 1e-3);
        w.command_level(5.0, Some(100.0));
        // 0 until 1 ms, then 5: over [0.75, 1.75] ms, 0.75 ms of it at 5.
        assert!((w.mean_level(0.75e-3, 1.75e-3) - 3.75).abs() < 1e-12);
        let mut w = world(100.0, 0.0);
        w.command_level(10.0, Some(100.0));
        // The ramp 0 -> 10 over 0.1 s: its mean over the first 0.05 s is 2.5.
        assert!((w.mean_level(0.0, 0.05) - 2.5).abs() < 1e-12);
    }

    #[test]
    fn a_jump_takes_effect_after_the_latency() {
        let mut w = world(0.0, 1e-3);
        w.command_level(5.0, Some(100.0));
        assert_eq!(w.level_at(0.5e-3), 0.0);
        assert_eq!(w.level_before(1e-3), 0.0);
        assert_eq!(w.level_at(1e-3), 5.0);
        assert_eq!(w.truth.drive_changes[0].onset, 1e-3);
        assert_eq!(w.truth.drive_changes[0].duration, 0.0);
    }

    #[test]
    fn a_ramp_runs_at_its_rate_and_a_new_command_takes_over_midway() {
        let mut w = world(100.0, 0.0);
        w.command_level(10.0, Some(100.0));
        assert!((w.level_at(0.05) - 5.0).abs() < 1e-12);
        assert!(w.ramping());
        w.advance_to(0.05).unwrap();
        // Down again from wherever the ramp got to.
        w.command_level(2.0, None);
        assert!((w.level_at(0.05) - 5.0).abs() < 1e-12);
        assert!((w.level_at(0.065) - 3.5).abs() < 1e-12);
        assert_eq!(w.level_at(1.0), 2.0);
        let last = w.truth.drive_changes.last().unwrap();
        assert!((last.from - 5.0).abs() < 1e-12 && (last.duration - 0.03).abs() < 1e-12);
        // The accelerometer sees the mean of the ramp.
        assert!((w.mean_level(0.05, 0.08) - 3.5).abs() < 1e-3);
    }

    #[test]
    fn md_frames_carry_positions_on_the_trigger_grid_and_follow_the_drive() {
        let mut scene = Scene::from_toml(include_str!("../scenes/md-small.toml"), "md-small")
            .expect("the MD scene parses");
        scene.md.n = 48;
        let mut w = World::new(Arc::new(scene), 3).unwrap();
        w.command_level(12.5, Some(643.217));
        w.advance_to(0.3).unwrap();
        let (t_driven, _) = w.moments();
        w.camera = Some(Recording {
            fps: 1000.0,
            trigger: Some(0.3),
            next_index: 0,
            frames: Vec::new(),
        });
        w.emit_due_frames_now();
        w.advance_to(0.31).unwrap();
        let rec = w.camera.take().unwrap();
        assert_eq!(rec.frames.len(), 11);
        for (k, f) in rec.frames.iter().enumerate() {
            assert!((f.t - k as f64 * 1e-3).abs() < 1e-12);
            let FrameData::Particles(p) = &f.data else {
                panic!("MD frames carry particles");
            };
            assert_eq!(p.x.len(), 48);
            assert!(p.x.iter().all(|&x| x >= 0.0 && f64::from(x) <= p.box_size));
            assert!(p.exact.unwrap().temperature > 0.0);
        }
        // Stopping the drive cools the layer: the world follows the commanded level.
        w.command_level(0.0, None);
        w.advance_to(1.0).unwrap();
        let (t_stopped, _) = w.moments();
        assert!(t_stopped < 0.2 * t_driven, "{t_driven:e} -> {t_stopped:e}");
    }

    #[test]
    fn frames_fall_on_the_trigger_grid_and_the_layer_heats_when_driven() {
        let mut w = world(0.0, 0.0);
        w.command_level(5.0, Some(643.217));
        w.camera = Some(Recording {
            fps: 1000.0,
            trigger: Some(0.0),
            next_index: 0,
            frames: Vec::new(),
        });
        w.emit_due_frames_now();
        w.advance_to(0.5).unwrap();
        let rec = w.camera.take().unwrap();
        assert_eq!(rec.frames.len(), 501);
        for (k, f) in rec.frames.iter().enumerate() {
            assert_eq!(f.index, k as u64);
            assert!((f.t - k as f64 * 1e-3).abs() < 1e-12);
        }
        let t = |i: usize| rec.frames[i].moments().unwrap().temperature;
        assert!(t(500) > 100.0 * t(0), "{} -> {}", t(0), t(500));
    }
}
