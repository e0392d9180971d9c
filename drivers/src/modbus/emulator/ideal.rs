//! [`IdealShaker`]: a [`Shaker`] that delivers exactly what it is told at once, with a
//! [`IdealShakerProbe`] to watch it from outside. The backend for emulator tests and for
//! running the emulator without a simulation behind it.

use crate::error::Result;
use crate::shaker::{Drive, Shaker, ShakerLimits, ShakerStatus};
use crate::units::{Gamma, Hertz, RigTime};
use std::sync::{Arc, Mutex, MutexGuard};
use tokio::time::Instant;

/// A call the shaker received.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ShakerCall {
    SetDrive(Drive),
    Stop,
}

#[derive(Debug)]
struct State {
    drive: Option<Drive>,
    calls: Vec<ShakerCall>,
}

/// A shaker without physics: driven at the last drive until stopped.
#[derive(Debug)]
pub struct IdealShaker {
    state: Arc<Mutex<State>>,
    limits: ShakerLimits,
    epoch: Instant,
}

/// Watches an [`IdealShaker`] that has been handed to an emulator.
#[derive(Debug, Clone)]
pub struct IdealShakerProbe {
    state: Arc<Mutex<State>>,
}

fn lock(state: &Mutex<State>) -> MutexGuard<'_, State> {
    state.lock().unwrap_or_else(|p| p.into_inner())
}

impl IdealShaker {
    /// A stopped shaker with wide limits (Gamma up to 25, 5 Hz to 5 kHz, like the simulated
    /// scene's defaults).
    pub fn new() -> (IdealShaker, IdealShakerProbe) {
        let limits = ShakerLimits {
            max_gamma: Gamma::new(25.0).expect("a level"),
            min_frequency: Hertz::new(5.0).expect("a frequency"),
            max_frequency: Hertz::new(5000.0).expect("a frequency"),
        };
        Self::with_limits(limits)
    }

    pub fn with_limits(limits: ShakerLimits) -> (IdealShaker, IdealShakerProbe) {
        let state = Arc::new(Mutex::new(State {
            drive: None,
            calls: Vec::new(),
        }));
        let probe = IdealShakerProbe {
            state: state.clone(),
        };
        (
            IdealShaker {
                state,
                limits,
                epoch: Instant::now(),
            },
            probe,
        )
    }
}

impl IdealShakerProbe {
    /// The drive now, `None` when stopped.
    pub fn drive(&self) -> Option<Drive> {
        lock(&self.state).drive
    }

    /// Every call received, in order.
    pub fn calls(&self) -> Vec<ShakerCall> {
        lock(&self.state).calls.clone()
    }
}

impl Shaker for IdealShaker {
    fn limits(&self) -> ShakerLimits {
        self.limits
    }

    async fn set_drive(&mut self, drive: Drive) -> Result<RigTime> {
        self.limits.check(&drive)?;
        let mut s = lock(&self.state);
        s.drive = Some(drive);
        s.calls.push(ShakerCall::SetDrive(drive));
        Ok(RigTime::from_secs(self.epoch.elapsed().as_secs_f64()))
    }

    async fn stop(&mut self) -> Result<()> {
        let mut s = lock(&self.state);
        s.drive = None;
        s.calls.push(ShakerCall::Stop);
        Ok(())
    }

    async fn status(&mut self) -> Result<ShakerStatus> {
        let s = lock(&self.state);
        Ok(ShakerStatus {
            running: s.drive.is_some(),
            setpoint: s.drive,
            ramping: false,
            alarms: Vec::new(),
        })
    }
}
