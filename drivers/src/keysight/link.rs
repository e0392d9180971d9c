//! The SCPI session shared by the driver and its capture watcher, and retries over it.
//!
//! The watcher polls the scope while the caller is busy elsewhere, so the session sits behind
//! an async mutex; whoever holds the lock owns the one outstanding exchange.

use super::error::ScpiError;
use super::scpi::Scpi;
use crate::error::{DriverError, Result};
use crate::retry::Backoff;
use std::future::Future;
use std::sync::Arc;
use tokio::sync::{Mutex, MutexGuard};

#[derive(Debug, Clone)]
pub(super) struct Link(Arc<Mutex<Scpi>>);

impl Link {
    pub(super) fn new(scpi: Scpi) -> Self {
        Link(Arc::new(Mutex::new(scpi)))
    }

    pub(super) async fn lock(&self) -> MutexGuard<'_, Scpi> {
        self.0.lock().await
    }

    pub(super) async fn reconnect(&self) -> Result<()> {
        self.lock()
            .await
            .reconnect()
            .await
            .map_err(DriverError::from)
    }

    /// Runs `op` (which must be safe to repeat) until it succeeds or fails for a reason that
    /// is not transient, reconnecting before each new try.
    pub(super) async fn retry<T, Op, Fut>(&self, backoff: &Backoff, mut op: Op) -> Result<T>
    where
        Op: FnMut(Link) -> Fut,
        Fut: Future<Output = Result<T, ScpiError>>,
    {
        backoff
            .run(
                || {
                    let attempt = op(self.clone());
                    async move { attempt.await.map_err(DriverError::from) }
                },
                |e: &DriverError| {
                    tracing::debug!(error = %e, "reconnecting to the scope");
                    self.reconnect()
                },
            )
            .await
    }
}
