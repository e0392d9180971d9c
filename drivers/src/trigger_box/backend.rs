//! What the emulated box's output stage drives: the physical edge, delegated.

use crate::camera::CameraTrigger;
use crate::error::{DriverError, ErrorKind, Instrument, Result};
use crate::units::RigTime;
use std::time::{Duration, Instant};
use tokio::runtime::{Handle, Runtime};

/// The emulator's output stage. `fire` drives the edge now and returns the host monotonic
/// instant of the edge, which the emulator turns into its own counter value. It runs on the
/// emulator's thread, never on an async worker, so it may block.
pub trait FireBackend: Send + 'static {
    fn fire(&mut self) -> Result<Instant>;
}

/// A box with nothing behind it: the edge is "now".
#[derive(Debug, Clone, Copy, Default)]
pub struct InstantBackend;

impl FireBackend for InstantBackend {
    fn fire(&mut self) -> Result<Instant> {
        Ok(Instant::now())
    }
}

/// Puts any [`CameraTrigger`] behind the emulated box (the simulated rig's trigger, a test
/// double): on `FIRE` the emulator calls its `fire()` and reports, in box time, the instant
/// `epoch + t` of the rig time `t` it returned.
///
/// Give the [`SerialTriggerBox`](super::SerialTriggerBox) the same `epoch`, and it maps that box
/// time back to `t`, to within the clock-map uncertainty. This holds for a simulated clock too,
/// paced or not: the instant may lie ahead of the wall clock, and the box counter and the map
/// are both linear in it.
pub struct TriggerBackend<T> {
    trigger: T,
    epoch: Instant,
    exec: Exec,
}

enum Exec {
    /// A private current-thread runtime; in an `Option` so that drop can shut it down without
    /// blocking (dropping a runtime inside another runtime's task would panic).
    Own(Option<Runtime>),
    Shared(Handle),
}

impl<T: CameraTrigger + 'static> TriggerBackend<T> {
    /// Runs the trigger's `fire()` on a private current-thread runtime, which is enough for
    /// triggers that need at most timers.
    pub fn new(trigger: T, epoch: Instant) -> std::io::Result<TriggerBackend<T>> {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?;
        Ok(TriggerBackend {
            trigger,
            epoch,
            exec: Exec::Own(Some(rt)),
        })
    }

    /// Runs the trigger's `fire()` on `handle`'s runtime, for triggers bound to resources of
    /// that runtime. On a current-thread runtime its timers then advance only while that
    /// runtime's `block_on` runs (as it does while a driver awaits the box).
    pub fn with_handle(trigger: T, epoch: Instant, handle: Handle) -> TriggerBackend<T> {
        TriggerBackend {
            trigger,
            epoch,
            exec: Exec::Shared(handle),
        }
    }

    pub fn trigger(&self) -> &T {
        &self.trigger
    }
}

impl<T: CameraTrigger + 'static> FireBackend for TriggerBackend<T> {
    fn fire(&mut self) -> Result<Instant> {
        let fut = self.trigger.fire();
        let t = match &self.exec {
            Exec::Own(Some(rt)) => rt.block_on(fut)?,
            Exec::Own(None) => unreachable!("the runtime is only taken on drop"),
            Exec::Shared(h) => h.block_on(fut)?,
        };
        instant_of(self.epoch, t).ok_or_else(|| {
            DriverError::new(
                Instrument::CameraTrigger,
                ErrorKind::Protocol,
                format!("the backend's fire time {t} is not an instant"),
            )
        })
    }
}

impl<T> Drop for TriggerBackend<T> {
    fn drop(&mut self) {
        if let Exec::Own(rt) = &mut self.exec
            && let Some(rt) = rt.take()
        {
            rt.shutdown_background();
        }
    }
}

/// The instant `epoch + t`.
pub fn instant_of(epoch: Instant, t: RigTime) -> Option<Instant> {
    let secs = t.secs();
    if secs >= 0.0 {
        epoch.checked_add(Duration::try_from_secs_f64(secs).ok()?)
    } else {
        epoch.checked_sub(Duration::try_from_secs_f64(-secs).ok()?)
    }
}
