//! The rig's clock: the only source of time for protocols, timeouts and the recorder.

use crate::error::Result;
use crate::units::RigTime;
use std::future::Future;
use std::time::Duration;

/// Rig time. In the lab this is the monotonic clock; on a simulated rig time moves only when a
/// protocol waits, and `sleep_until` is what advances the physics, so a simulated run is
/// reproducible and runs as fast as the engine allows.
pub trait Clock: Send + Sync {
    /// The current instant. Never decreases.
    fn now(&self) -> RigTime;

    /// Returns once rig time has reached `t` (at once if it already has). On a simulated rig
    /// every instrument has been brought up to `t` when this returns.
    fn sleep_until(&self, t: RigTime) -> impl Future<Output = Result<()>> + Send;

    /// Waits `d` of rig time from now.
    fn sleep(&self, d: Duration) -> impl Future<Output = Result<()>> + Send {
        self.sleep_until(self.now() + d)
    }
}
