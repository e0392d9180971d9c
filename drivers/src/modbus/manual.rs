//! [`ManualShaker`]: a shaker whose level an operator sets by hand (the controller's front
//! panel, with no remote link), confirmed by the accelerometer.
//!
//! `set_drive` checks the limits, announces the request through an [`Operator`], and then
//! reads the accelerometer until the level is within tolerance of the request for
//! `confirmations` readings in a row, or the confirmation timeout passes (`Timeout`, saying
//! what was measured). `stop` asks the operator to stop and confirms Gamma ≈ 0 the same way.
//!
//! Time is counted on the accelerometer's readings (their `at`), so the timeout means rig
//! time on the lab rig and on a simulated one alike, and no clock is needed besides.

use crate::accelerometer::{AccelReading, Accelerometer};
use crate::error::{DriverError, ErrorKind, Instrument, Result};
use crate::secs;
use crate::shaker::{Drive, Shaker, ShakerLimits, ShakerStatus};
use crate::units::{Gamma, Hertz, RigTime};
use serde::{Deserialize, Serialize};
use std::future::Future;
use std::time::Duration;
use tokio::sync::mpsc;

/// Consecutive failed readings that end a confirmation.
const MAX_FAILED_READINGS: u32 = 3;

/// What the operator is asked to do.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub enum OperatorRequest {
    /// Set the drive to this level and frequency.
    Set(Drive),
    /// Stop driving.
    Stop,
}

/// The person at the controller, as far as the driver can reach them.
pub trait Operator: Send {
    /// Announces a request. Returns once it is announced, not once it is done: the
    /// accelerometer says when it is done.
    fn request(&mut self, request: OperatorRequest) -> impl Future<Output = Result<()>> + Send;
}

/// Announces requests in the log only (the operator watches the daemon's console).
#[derive(Debug, Default, Clone, Copy)]
pub struct LogOperator;

impl Operator for LogOperator {
    async fn request(&mut self, request: OperatorRequest) -> Result<()> {
        match request {
            OperatorRequest::Set(d) => tracing::warn!(
                gamma = d.gamma.value(),
                frequency = d.frequency.value(),
                "OPERATOR: set the shaker to Γ={} at {} Hz",
                d.gamma.value(),
                d.frequency.value()
            ),
            OperatorRequest::Stop => tracing::warn!("OPERATOR: stop the shaker"),
        }
        Ok(())
    }
}

/// Sends requests on a channel, for a UI (the web console) to show.
#[derive(Debug, Clone)]
pub struct ChannelOperator(pub mpsc::Sender<OperatorRequest>);

impl Operator for ChannelOperator {
    async fn request(&mut self, request: OperatorRequest) -> Result<()> {
        self.0.send(request).await.map_err(|_| {
            DriverError::new(
                Instrument::Shaker,
                ErrorKind::Disconnected,
                "nobody is listening for operator requests",
            )
        })
    }
}

/// TOML `[shaker]` of a manual rig.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ManualShakerConfig {
    /// TOML `[limits]`: max_gamma, min_frequency, max_frequency.
    pub limits: ShakerLimits,
    /// TOML `tolerance` (default 0.02): relative tolerance on Gamma for confirming a level.
    #[serde(default = "default_tolerance")]
    pub tolerance: f64,
    /// TOML `zero_tolerance` (default 0.05): Gamma below which the plates count as stopped,
    /// and the least absolute tolerance for a level.
    #[serde(default = "default_zero_tolerance")]
    pub zero_tolerance: f64,
    /// TOML `confirmations` (default 2): readings in a row within tolerance.
    #[serde(default = "default_confirmations")]
    pub confirmations: u32,
    /// TOML `cycles` (default 50): drive cycles per confirming reading.
    #[serde(default = "default_cycles")]
    pub cycles: u32,
    /// TOML `confirm_timeout` (default 120 s of rig time).
    #[serde(default = "default_confirm_timeout", with = "secs")]
    pub confirm_timeout: Duration,
    /// TOML `idle_frequency` (default 180 Hz): the frequency read at when stopping a shaker
    /// never driven through this driver.
    #[serde(default = "default_idle_frequency")]
    pub idle_frequency: Hertz,
}

fn default_tolerance() -> f64 {
    0.02
}
fn default_zero_tolerance() -> f64 {
    0.05
}
fn default_confirmations() -> u32 {
    2
}
fn default_cycles() -> u32 {
    50
}
fn default_confirm_timeout() -> Duration {
    Duration::from_secs(120)
}
fn default_idle_frequency() -> Hertz {
    Hertz::new(180.0).expect("180 Hz is a frequency")
}

impl ManualShakerConfig {
    /// The defaults around the given limits.
    pub fn new(limits: ShakerLimits) -> Self {
        ManualShakerConfig {
            limits,
            tolerance: default_tolerance(),
            zero_tolerance: default_zero_tolerance(),
            confirmations: default_confirmations(),
            cycles: default_cycles(),
            confirm_timeout: default_confirm_timeout(),
            idle_frequency: default_idle_frequency(),
        }
    }
}

/// A shaker set by hand and confirmed by the accelerometer.
#[derive(Debug)]
pub struct ManualShaker<O, A> {
    operator: O,
    accelerometer: A,
    config: ManualShakerConfig,
    driven: Option<Drive>,
    frequency: Hertz,
}

impl<O: Operator, A: Accelerometer> ManualShaker<O, A> {
    pub fn new(operator: O, accelerometer: A, config: ManualShakerConfig) -> Self {
        ManualShaker {
            operator,
            accelerometer,
            frequency: config.idle_frequency,
            config,
            driven: None,
        }
    }

    /// The accelerometer, for the rest of the protocol to read between changes.
    pub fn accelerometer(&mut self) -> &mut A {
        &mut self.accelerometer
    }

    fn tolerance(&self, target: Gamma) -> f64 {
        (self.config.tolerance * target.value()).max(self.config.zero_tolerance)
    }

    /// Reads until `target` is held for `confirmations` readings or `deadline` (rig time)
    /// passes. Returns the first confirming reading.
    async fn confirm(
        &mut self,
        target: Gamma,
        frequency: Hertz,
        deadline: RigTime,
        what: &str,
    ) -> Result<AccelReading> {
        let tol = self.tolerance(target);
        let mut streak: Option<AccelReading> = None;
        let mut held = 0;
        let mut readings = 0;
        let mut failed = 0;
        loop {
            let r = match self.accelerometer.read(frequency, self.config.cycles).await {
                Ok(r) => r,
                // One bad acquisition (a stalled DAQ) must not abort minutes of waiting for the
                // operator; a few in a row mean the accelerometer is the problem.
                Err(e) if failed + 1 < MAX_FAILED_READINGS => {
                    failed += 1;
                    tracing::warn!(error = %e, "confirming reading failed");
                    held = 0;
                    streak = None;
                    continue;
                }
                Err(e) => return Err(e),
            };
            failed = 0;
            readings += 1;
            if (r.gamma.value() - target.value()).abs() <= tol {
                held += 1;
                let first = *streak.get_or_insert(r);
                if held >= self.config.confirmations.max(1) {
                    return Ok(first);
                }
            } else {
                held = 0;
                streak = None;
            }
            if r.at > deadline {
                return Err(DriverError::new(
                    Instrument::Shaker,
                    ErrorKind::Timeout,
                    format!(
                        "{what}: not confirmed within {:?}: the accelerometer measured Γ={:.4} \
                         at {frequency} after {readings} readings, wanted Γ={} ± {tol:.4}",
                        self.config.confirm_timeout,
                        r.gamma.value(),
                        target.value()
                    ),
                ));
            }
        }
    }
}

impl<O: Operator, A: Accelerometer> Shaker for ManualShaker<O, A> {
    fn limits(&self) -> ShakerLimits {
        self.config.limits
    }

    /// Asks the operator for `drive` and returns, once the accelerometer confirms it, the
    /// end of the reading taken just before asking: the change starts after it. A reading
    /// that fails is tolerated unless three fail in a row.
    async fn set_drive(&mut self, drive: Drive) -> Result<RigTime> {
        self.config.limits.check(&drive)?;
        let before = self
            .accelerometer
            .read(drive.frequency, self.config.cycles)
            .await?;
        self.operator.request(OperatorRequest::Set(drive)).await?;
        let deadline = before.at + self.config.confirm_timeout;
        let what = format!(
            "operator asked for Γ={} at {}",
            drive.gamma.value(),
            drive.frequency
        );
        self.confirm(drive.gamma, drive.frequency, deadline, &what)
            .await?;
        self.driven = Some(drive);
        self.frequency = drive.frequency;
        Ok(before.at)
    }

    /// Confirms Gamma ≈ 0, asking the operator to stop unless the plates are already at
    /// rest and were not driven through this driver.
    async fn stop(&mut self) -> Result<()> {
        let frequency = self.frequency;
        let before = self
            .accelerometer
            .read(frequency, self.config.cycles)
            .await?;
        let at_rest = before.gamma.value() <= self.config.zero_tolerance;
        if self.driven.is_none() && at_rest {
            return Ok(());
        }
        self.operator.request(OperatorRequest::Stop).await?;
        let deadline = before.at + self.config.confirm_timeout;
        self.confirm(Gamma::ZERO, frequency, deadline, "operator asked to stop")
            .await?;
        self.driven = None;
        Ok(())
    }

    /// What this driver last confirmed; the operator's panel is not readable from here.
    async fn status(&mut self) -> Result<ShakerStatus> {
        Ok(ShakerStatus {
            running: self.driven.is_some(),
            setpoint: self.driven,
            ramping: false,
            alarms: Vec::new(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::{Arc, Mutex};

    /// A plate whose level follows the operator's requests after a lag, read by an ideal
    /// accelerometer on tokio's (paused) clock.
    #[derive(Clone)]
    struct Plate {
        state: Arc<Mutex<(f64, f64, tokio::time::Instant)>>,
        lag: Duration,
        obeys: bool,
        start: tokio::time::Instant,
    }

    impl Plate {
        fn new(lag: Duration, obeys: bool) -> Self {
            let now = tokio::time::Instant::now();
            Plate {
                state: Arc::new(Mutex::new((0.0, 0.0, now))),
                lag,
                obeys,
                start: now,
            }
        }
        fn level(&self) -> f64 {
            let (old, new, since) = *self.state.lock().unwrap();
            if since.elapsed() >= self.lag {
                new
            } else {
                old
            }
        }
    }

    impl Operator for Plate {
        async fn request(&mut self, request: OperatorRequest) -> Result<()> {
            if self.obeys {
                let level = match request {
                    OperatorRequest::Set(d) => d.gamma.value(),
                    OperatorRequest::Stop => 0.0,
                };
                let now_level = self.level();
                *self.state.lock().unwrap() = (now_level, level, tokio::time::Instant::now());
            }
            Ok(())
        }
    }

    impl Accelerometer for Plate {
        async fn read(&mut self, frequency: Hertz, cycles: u32) -> Result<AccelReading> {
            tokio::time::sleep(Duration::from_secs_f64(
                f64::from(cycles) * frequency.period(),
            ))
            .await;
            Ok(AccelReading {
                at: RigTime::from_secs(self.start.elapsed().as_secs_f64()),
                gamma: Gamma::new(self.level()).unwrap(),
                horizontal: [0.0, 0.0],
            })
        }
    }

    fn config() -> ManualShakerConfig {
        let mut c = ManualShakerConfig::new(ShakerLimits {
            max_gamma: Gamma::new(8.0).unwrap(),
            min_frequency: Hertz::new(20.0).unwrap(),
            max_frequency: Hertz::new(1000.0).unwrap(),
        });
        c.confirm_timeout = Duration::from_secs(10);
        c
    }

    fn drive(gamma: f64) -> Drive {
        Drive {
            frequency: Hertz::new(180.0).unwrap(),
            gamma: Gamma::new(gamma).unwrap(),
        }
    }

    #[tokio::test(start_paused = true)]
    async fn a_level_set_by_hand_is_confirmed_by_the_accelerometer() {
        let plate = Plate::new(Duration::from_secs(3), true);
        let mut shaker = ManualShaker::new(plate.clone(), plate.clone(), config());
        let run = async {
            let t = shaker.set_drive(drive(5.0)).await.unwrap();
            let asked = plate.state.lock().unwrap().2 - plate.start;
            assert!(
                t.secs() <= asked.as_secs_f64(),
                "{t} is after the request at {asked:?}"
            );
            assert!(plate.level() == 5.0);
            assert!(shaker.status().await.unwrap().running);
            shaker.stop().await.unwrap();
            assert_eq!(plate.level(), 0.0);
            assert!(!shaker.status().await.unwrap().running);
            // Stopping a stopped shaker at rest succeeds without bothering anyone.
            shaker.stop().await.unwrap();
        };
        tokio::time::timeout(Duration::from_secs(60), run)
            .await
            .unwrap();
    }

    #[tokio::test(start_paused = true)]
    async fn an_operator_who_does_not_act_times_out_saying_what_was_measured() {
        let plate = Plate::new(Duration::ZERO, false);
        let mut shaker = ManualShaker::new(plate.clone(), plate, config());
        let e = tokio::time::timeout(Duration::from_secs(60), shaker.set_drive(drive(5.0)))
            .await
            .unwrap()
            .unwrap_err();
        assert_eq!(e.kind, ErrorKind::Timeout);
        assert!(e.message.contains("measured Γ=0.0000"), "{e}");
        assert!(e.message.contains("wanted Γ=5"), "{e}");
        assert!(!shaker.status().await.unwrap().running);
    }

    #[tokio::test(start_paused = true)]
    async fn limits_are_checked_before_asking_anyone() {
        let (tx, mut rx) = mpsc::channel(4);
        let plate = Plate::new(Duration::ZERO, true);
        let mut shaker = ManualShaker::new(ChannelOperator(tx), plate, config());
        let e = shaker.set_drive(drive(9.0)).await.unwrap_err();
        assert_eq!(e.kind, ErrorKind::OutOfRange);
        assert!(
            rx.try_recv().is_err(),
            "the operator was asked for an out-of-range level"
        );
    }
}
