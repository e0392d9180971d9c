//! The lab's clock: the monotonic clock, counted from the start of the rig session.

use crate::clock::Clock;
use crate::error::Result;
use crate::units::RigTime;
use std::time::Instant;

/// Rig time on real hardware. Every driver of one rig shares its epoch, so that the instants
/// they report (a trigger's fire time, a scope capture's start) are on one axis.
#[derive(Debug, Clone, Copy)]
pub struct MonotonicClock {
    epoch: Instant,
}

impl MonotonicClock {
    pub fn new(epoch: Instant) -> Self {
        MonotonicClock { epoch }
    }

    pub fn epoch(&self) -> Instant {
        self.epoch
    }

    /// The rig time of a monotonic instant.
    pub fn at(&self, instant: Instant) -> RigTime {
        RigTime::from_secs(instant.saturating_duration_since(self.epoch).as_secs_f64())
    }
}

impl Clock for MonotonicClock {
    fn now(&self) -> RigTime {
        self.at(Instant::now())
    }

    async fn sleep_until(&self, t: RigTime) -> Result<()> {
        let target = self.epoch + std::time::Duration::from_secs_f64(t.secs().max(0.0));
        tokio::time::sleep_until(tokio::time::Instant::from_std(target)).await;
        Ok(())
    }
}
