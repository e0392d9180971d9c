//! The watchdog heartbeat: while the shaker is driven, a task increments the controller's
//! heartbeat register every interval. The controller stops the shaker on its own when the
//! value has not changed for its watchdog timeout, so a driver that crashes, hangs, or loses
//! its link never leaves the plates driven.

use crate::modbus::link::SharedLink;
use std::time::Duration;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;
use tokio::time::MissedTickBehavior;
use tokio_modbus::Request;

/// A running heartbeat; dropping it (or [`Heartbeat::cease`]) ends it.
///
/// The task is told to end rather than aborted, so a beat already on the wire completes and
/// never leaves a half-answered request on the shared connection.
pub(crate) struct Heartbeat {
    stop: Option<oneshot::Sender<()>>,
    task: JoinHandle<()>,
}

impl Heartbeat {
    /// Beats every `interval`; ends by itself once no beat has been confirmed for `give_up`.
    pub(crate) fn start(
        link: SharedLink,
        address: u16,
        interval: Duration,
        give_up: Duration,
    ) -> Self {
        let (stop, mut stopped) = oneshot::channel::<()>();
        let task = tokio::spawn(async move {
            let mut ticks = tokio::time::interval(interval);
            ticks.set_missed_tick_behavior(MissedTickBehavior::Delay);
            let mut beat: u16 = 0;
            let mut confirmed = tokio::time::Instant::now();
            loop {
                tokio::select! {
                    biased;
                    _ = &mut stopped => break,
                    _ = ticks.tick() => {}
                }
                beat = beat.wrapping_add(1);
                let request = Request::WriteSingleRegister(address, beat);
                // Not retried: the next beat is a new value anyway, and the watchdog timeout
                // leaves room for a few lost ones. A reconnect happens in the next beat.
                let result = link.lock().await.call(&request, "write heartbeat").await;
                match result {
                    Ok(_) => confirmed = tokio::time::Instant::now(),
                    Err(e) => {
                        tracing::warn!(error = %e, "heartbeat not delivered");
                        // Beats may still arrive while their replies are lost: a driver that
                        // has heard nothing for half the watchdog's time is not in charge, so
                        // it stops feeding the watchdog and lets the controller stop.
                        if confirmed.elapsed() >= give_up {
                            tracing::error!(
                                "no heartbeat confirmed for {:?}: ceasing, the controller's \
                                 watchdog stops the shaker",
                                confirmed.elapsed()
                            );
                            break;
                        }
                    }
                }
            }
        });
        Heartbeat {
            stop: Some(stop),
            task,
        }
    }

    /// Ends the heartbeat and waits for a beat in flight to finish, so that no beat is sent
    /// after this returns.
    pub(crate) async fn cease(mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        let _ = (&mut self.task).await;
    }
}

impl Drop for Heartbeat {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
    }
}
