//! The MD engine as the physics of a simulated rig's world: the plates follow the level the
//! controller delivers, and the camera sees the spheres' positions.
//!
//! Time is the engine's step count times dt, so a world segment [a, b] ends at the step
//! nearest b and a frame is taken at the step nearest its instant: at most dt/2 (about 7 us at
//! the default dt = t_c/50) from the frame's stamp, far below the 1 ms between frames.

use crate::md::{MdError, MdParams, MdSystem};
use kovacs_rig::{FrameData, Moments, Particles};
use std::sync::atomic::{AtomicBool, Ordering};

/// Sphere-steps between looks at the interrupt flag: about 10 ms of work at the engine's
/// speed, so an abort is seen at once whatever N, at no measurable cost.
const SPHERE_STEPS_PER_CHECK: u64 = 1 << 20;

/// Steps between updates of the plates' amplitude while the level ramps: about a tenth of a
/// drive period at the default dt, so a ramp is followed to a fraction of a percent.
const RAMP_UPDATE_STEPS: u64 = 8;

pub(crate) struct MdLayer {
    sys: MdSystem,
}

impl MdLayer {
    pub fn new(params: &MdParams, seed: u64) -> Result<MdLayer, MdError> {
        let mut sys = MdSystem::new(params, seed)?;
        sys.set_drive(0.0, params.frequency)?;
        Ok(MdLayer { sys })
    }

    /// A layer already in a state (a branch of a steady trajectory, its clock at 0).
    pub fn from_system(sys: MdSystem) -> MdLayer {
        MdLayer { sys }
    }

    fn step_at(&self, t: f64) -> u64 {
        (t / self.sys.dt()).round().max(0.0) as u64
    }

    /// Advances to rig time `b` with the level `level(t)` (linear on the segment) at drive
    /// frequency `frequency`, calling `sample` at the step nearest each of `times`. Returns
    /// `Ok(false)`, short of `b`, when `interrupt` is raised: the realization is being
    /// abandoned, and a long segment must not keep it (and its rig's lock) for minutes. The
    /// steps run in chunks, which the fused half kicks make bitwise the same as one run.
    pub fn advance(
        &mut self,
        b: f64,
        level: &dyn Fn(f64) -> f64,
        frequency: f64,
        times: &[f64],
        sample: &mut dyn FnMut(f64, FrameData),
        interrupt: &AtomicBool,
    ) -> Result<bool, MdError> {
        let check = (SPHERE_STEPS_PER_CHECK / self.sys.n().max(1) as u64).clamp(16, 1 << 16);
        let end = self.step_at(b);
        let ramping = {
            let a = self.sys.time();
            (level(a) - level(b)).abs() > 1e-12
        };
        let mut next_frame = times.iter().copied().peekable();
        while self.sys.step_count() < end {
            if interrupt.load(Ordering::Relaxed) {
                return Ok(false);
            }
            let now = self.sys.step_count();
            let mut target = end.min(now + check);
            if ramping {
                target = target.min(now + RAMP_UPDATE_STEPS);
            }
            if let Some(&t) = next_frame.peek() {
                target = target.min(self.step_at(t).max(now));
            }
            let (gamma, f) = self.sys.drive();
            let wanted = level(self.sys.time() + 0.5 * (target - now) as f64 * self.sys.dt());
            if (wanted - gamma).abs() > 1e-12 || f != frequency {
                self.sys.set_drive(wanted.max(0.0), frequency)?;
            }
            self.sys.run_steps(target - now)?;
            while let Some(&t) = next_frame.peek() {
                if self.step_at(t) > self.sys.step_count() {
                    break;
                }
                sample(t, self.frame());
                next_frame.next();
            }
        }
        // Frames due at the very end (a segment ending on a frame instant).
        for t in next_frame {
            if self.step_at(t) <= self.sys.step_count() {
                sample(t, self.frame());
            }
        }
        Ok(true)
    }

    /// The engine's time: its step count times dt.
    pub fn time(&self) -> f64 {
        self.sys.time()
    }

    /// What the camera sees now.
    pub fn frame(&self) -> FrameData {
        let (x, y, _) = self.sys.positions();
        let o = self.sys.observables();
        FrameData::Particles(Particles {
            x: x.iter().map(|&v| v as f32).collect(),
            y: y.iter().map(|&v| v as f32).collect(),
            box_size: self.sys.box_size(),
            mass: self.sys.mass(),
            sphere_diameter: self.sys.params().sigma,
            exact: Some(Moments {
                temperature: o.t,
                tz: Some(o.tz),
                kurtosis: Some(o.k),
            }),
        })
    }

    /// (T, Tz) from the exact velocities.
    pub fn moments(&self) -> (f64, f64) {
        let o = self.sys.observables();
        (o.t, o.tz)
    }
}
