//! Retrying a request that failed for a transient reason (a timeout, a dropped link), with
//! exponential backoff. Only what is safe to repeat goes through here: queries and idempotent
//! writes, never "fire the trigger".

use crate::error::{DriverError, Result};
use crate::secs;
use std::future::Future;
use std::time::Duration;

/// How often and how patiently to retry.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Backoff {
    /// Tries in all, the first included.
    pub attempts: u32,
    /// Wait before the second try; doubled for each further one.
    #[serde(with = "secs")]
    pub initial: Duration,
    /// The longest wait between two tries.
    #[serde(with = "secs")]
    pub max: Duration,
}

impl Default for Backoff {
    fn default() -> Self {
        Backoff {
            attempts: 4,
            initial: Duration::from_millis(50),
            max: Duration::from_secs(1),
        }
    }
}

impl Backoff {
    /// No retry at all.
    pub const NONE: Backoff = Backoff {
        attempts: 1,
        initial: Duration::ZERO,
        max: Duration::ZERO,
    };

    /// The wait after failed try number `n` (0-based).
    pub fn delay(&self, n: u32) -> Duration {
        self.initial
            .saturating_mul(1u32.checked_shl(n).unwrap_or(u32::MAX))
            .min(self.max)
    }

    /// Runs `op` until it succeeds, fails for a reason that is not transient, or the attempts
    /// are used up; `on_retry` runs before each new try (to reconnect, typically) and may fail
    /// too. The last error is returned.
    pub async fn run<T, Op, Fut, Re, ReFut>(&self, mut op: Op, mut on_retry: Re) -> Result<T>
    where
        Op: FnMut() -> Fut,
        Fut: Future<Output = Result<T>>,
        Re: FnMut(&DriverError) -> ReFut,
        ReFut: Future<Output = Result<()>>,
    {
        let mut n = 0;
        loop {
            let err = match op().await {
                Ok(v) => return Ok(v),
                Err(e) => e,
            };
            n += 1;
            if !err.is_transient() || n >= self.attempts.max(1) {
                return Err(err);
            }
            tracing::debug!(attempt = n, error = %err, "retrying");
            tokio::time::sleep(self.delay(n - 1)).await;
            if let Err(e) = on_retry(&err).await
                && (!e.is_transient() || n + 1 >= self.attempts)
            {
                return Err(e);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::error::{ErrorKind, Instrument};
    use std::cell::Cell;

    fn err(kind: ErrorKind) -> DriverError {
        DriverError::new(Instrument::Oscilloscope, kind, "x")
    }

    #[tokio::test(start_paused = true)]
    async fn transient_failures_are_retried_then_given_up() {
        let b = Backoff::default();
        let tries = Cell::new(0);
        let reconnects = Cell::new(0);
        let r: Result<()> = b
            .run(
                || {
                    tries.set(tries.get() + 1);
                    async { Err(err(ErrorKind::Timeout)) }
                },
                |_| {
                    reconnects.set(reconnects.get() + 1);
                    async { Ok(()) }
                },
            )
            .await;
        assert_eq!(r.unwrap_err().kind, ErrorKind::Timeout);
        assert_eq!(tries.get(), 4);
        assert_eq!(reconnects.get(), 3);
    }

    #[tokio::test(start_paused = true)]
    async fn a_refusal_is_not_retried_and_success_stops() {
        let b = Backoff::default();
        let tries = Cell::new(0);
        let r: Result<()> = b
            .run(
                || {
                    tries.set(tries.get() + 1);
                    async { Err(err(ErrorKind::Rejected)) }
                },
                |_| async { Ok(()) },
            )
            .await;
        assert_eq!(r.unwrap_err().kind, ErrorKind::Rejected);
        assert_eq!(tries.get(), 1);
        let tries = Cell::new(0);
        let r = b
            .run(
                || {
                    tries.set(tries.get() + 1);
                    let n = tries.get();
                    async move {
                        if n < 3 {
                            Err(err(ErrorKind::Disconnected))
                        } else {
                            Ok(n)
                        }
                    }
                },
                |_| async { Ok(()) },
            )
            .await;
        assert_eq!(r.unwrap(), 3);
    }

    #[test]
    fn delays_double_up_to_the_cap() {
        let b = Backoff::default();
        assert_eq!(b.delay(0), Duration::from_millis(50));
        assert_eq!(b.delay(2), Duration::from_millis(200));
        assert_eq!(b.delay(10), Duration::from_secs(1));
        assert_eq!(b.delay(40), Duration::from_secs(1));
    }
}
