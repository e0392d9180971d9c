//! Waiting for an armed capture to complete, in the background.
//!
//! The rig time of a trace is derived from the instant the capture completed (see
//! [`super::device`]), and a protocol typically fetches long after that (it records the
//! camera for seconds after the scope's span ends). So the driver cannot wait for completion
//! when `fetch` is called: a watcher task, started by `arm`, polls the scope (or waits on
//! `*OPC?`) from the arming on and records the instant it saw the capture done.

use super::config::AcquisitionMode;
use super::link::Link;
use super::scpi::parse_int;
use crate::error::{DriverError, ErrorKind, Instrument, Result};
use crate::retry::Backoff;
use crate::units::RigTime;
use std::time::{Duration, Instant};
use tokio::task::JoinHandle;
use tokio::time::Instant as Deadline;

/// `:OPERegister:CONDition?` bit 3: the scope is acquiring; cleared when a single capture
/// is done (or the scope was stopped).
pub(super) const RUN_BIT: i64 = 8;

/// The rig time now on a monotonic clock whose epoch is `epoch`.
pub(super) fn rig_now(epoch: Instant) -> RigTime {
    RigTime::from_secs(epoch.elapsed().as_secs_f64())
}

/// What the watcher needs: the session, how to poll, and until when.
#[derive(Debug, Clone)]
pub(super) struct Watch {
    pub link: Link,
    pub mode: AcquisitionMode,
    pub backoff: Backoff,
    pub poll_interval: Duration,
    pub deadline: Deadline,
    pub epoch: Instant,
    /// Named in the timeout message, since the usual cause is a trigger that never came.
    pub trigger: String,
}

impl Watch {
    fn timed_out(&self) -> DriverError {
        DriverError::new(
            Instrument::Oscilloscope,
            ErrorKind::Timeout,
            format!(
                "the capture did not complete by its deadline: no trigger ({})?",
                self.trigger
            ),
        )
    }

    /// Returns the rig time at which the scope was first seen done.
    pub(super) async fn run(self) -> Result<RigTime> {
        match self.mode {
            AcquisitionMode::Single => self.poll_run_bit().await,
            AcquisitionMode::Digitize => self.wait_opc().await,
        }
    }

    async fn poll_run_bit(self) -> Result<RigTime> {
        loop {
            let poll = self.link.retry(&self.backoff, |l| async move {
                l.lock().await.query_int(":OPERegister:CONDition?").await
            });
            let condition = tokio::time::timeout_at(self.deadline, poll)
                .await
                .map_err(|_| self.timed_out())??;
            let seen = rig_now(self.epoch);
            if condition & RUN_BIT == 0 {
                return Ok(seen);
            }
            let next = Deadline::now() + self.poll_interval;
            if next >= self.deadline {
                tokio::time::sleep_until(self.deadline).await;
                return Err(self.timed_out());
            }
            tokio::time::sleep_until(next).await;
        }
    }

    /// `*OPC?` after `:DIGitize` answers when the capture is done. A dropped connection is
    /// reconnected and the query repeated (asking again changes nothing on the scope) until
    /// the attempts or the deadline run out.
    async fn wait_opc(self) -> Result<RigTime> {
        let mut failures = 0;
        loop {
            let remaining = self.deadline.saturating_duration_since(Deadline::now());
            if remaining.is_zero() {
                return Err(self.timed_out());
            }
            let reply = self
                .link
                .lock()
                .await
                .query_within("*OPC?", remaining)
                .await;
            let seen = rig_now(self.epoch);
            let err = match reply {
                Ok(r) if parse_int(&r) == Some(1) => return Ok(seen),
                Ok(r) => {
                    return Err(DriverError::new(
                        Instrument::Oscilloscope,
                        ErrorKind::Protocol,
                        format!("*OPC? answered {r:?} instead of 1"),
                    ));
                }
                Err(e) => DriverError::from(e),
            };
            if err.kind == ErrorKind::Timeout {
                return Err(self.timed_out());
            }
            failures += 1;
            if !err.is_transient() || failures >= self.backoff.attempts.max(1) {
                return Err(err);
            }
            tracing::debug!(error = %err, "waiting for the capture again");
            tokio::time::sleep(self.backoff.delay(failures - 1)).await;
            // A failed reconnection shows up as the next query's failure.
            let _ = self.link.reconnect().await;
        }
    }
}

/// Whether the armed capture has completed, and when.
#[derive(Debug)]
pub(super) enum Completion {
    Pending(JoinHandle<Result<RigTime>>),
    Done(Result<RigTime>),
}

impl Completion {
    pub(super) fn watch(watch: Watch) -> Self {
        Completion::Pending(tokio::spawn(watch.run()))
    }

    /// The instant the capture was seen complete, waiting for the watcher if it is still at
    /// work. Cancel-safe: a cancelled wait leaves the watcher running.
    pub(super) async fn wait(&mut self) -> Result<RigTime> {
        if let Completion::Pending(handle) = self {
            let outcome = match handle.await {
                Ok(r) => r,
                Err(e) => Err(DriverError::new(
                    Instrument::Oscilloscope,
                    ErrorKind::State,
                    format!("the capture watcher ended: {e}"),
                )),
            };
            *self = Completion::Done(outcome);
        }
        match self {
            Completion::Done(r) => r.clone(),
            Completion::Pending(_) => unreachable!("resolved above"),
        }
    }

    /// Stops the watcher and waits until it has let go of the session.
    pub(super) async fn cancel(self) {
        if let Completion::Pending(handle) = self {
            handle.abort();
            let _ = handle.await;
        }
    }

    pub(super) fn abort(&self) {
        if let Completion::Pending(handle) = self {
            handle.abort();
        }
    }
}
