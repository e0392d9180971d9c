//! The daemon's recent log lines for the panel: a bounded ring fed by a tracing layer, and a
//! broadcast of each new line for the event stream.

use serde::Serialize;
use std::collections::VecDeque;
use std::fmt;
use std::sync::{Arc, Mutex};
use tokio::sync::broadcast;
use tracing::field::{Field, Visit};
use tracing::{Event, Subscriber};
use tracing_subscriber::Layer;
use tracing_subscriber::layer::Context;

/// Lines the ring keeps: `GET /api/logs` serves at most these.
pub const LOG_RING: usize = 2000;

/// One log line.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct LogLine {
    pub level: String,
    pub target: String,
    /// The message, with the event's other fields appended as `key=value`.
    pub message: String,
    /// RFC 3339, UTC.
    pub time: String,
}

struct Inner {
    ring: Mutex<VecDeque<LogLine>>,
    lines: broadcast::Sender<LogLine>,
}

/// A tracing layer that keeps the last [`LOG_RING`] lines and broadcasts each one. Clones
/// share the ring. Install it once in the subscriber; the server reads it.
#[derive(Clone)]
pub struct LogHub {
    inner: Arc<Inner>,
}

impl fmt::Debug for LogHub {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("LogHub").finish_non_exhaustive()
    }
}

impl Default for LogHub {
    fn default() -> Self {
        Self::new()
    }
}

impl LogHub {
    pub fn new() -> Self {
        LogHub {
            inner: Arc::new(Inner {
                ring: Mutex::new(VecDeque::with_capacity(LOG_RING)),
                lines: broadcast::channel(256).0,
            }),
        }
    }

    /// The last `n` lines, oldest first.
    pub fn last(&self, n: usize) -> Vec<LogLine> {
        let ring = self.inner.ring.lock().unwrap_or_else(|p| p.into_inner());
        ring.iter()
            .skip(ring.len().saturating_sub(n))
            .cloned()
            .collect()
    }

    /// Follows new lines; a slow receiver skips.
    pub fn subscribe(&self) -> broadcast::Receiver<LogLine> {
        self.inner.lines.subscribe()
    }

    /// Adds a line (what the layer does for every event).
    pub fn push(&self, line: LogLine) {
        {
            let mut ring = self.inner.ring.lock().unwrap_or_else(|p| p.into_inner());
            if ring.len() == LOG_RING {
                ring.pop_front();
            }
            ring.push_back(line.clone());
        }
        let _ = self.inner.lines.send(line);
    }
}

#[derive(Default)]
struct Text {
    message: String,
    fields: String,
}

impl Visit for Text {
    fn record_debug(&mut self, field: &Field, value: &dyn fmt::Debug) {
        if field.name() == "message" {
            self.message = format!("{value:?}");
        } else {
            use fmt::Write;
            let _ = write!(self.fields, " {}={value:?}", field.name());
        }
    }
    fn record_str(&mut self, field: &Field, value: &str) {
        if field.name() == "message" {
            self.message = value.to_string();
        } else {
            use fmt::Write;
            let _ = write!(self.fields, " {}={value}", field.name());
        }
    }
}

impl<S: Subscriber> Layer<S> for LogHub {
    fn on_event(&self, event: &Event<'_>, _ctx: Context<'_, S>) {
        let meta = event.metadata();
        let mut text = Text::default();
        event.record(&mut text);
        text.message.push_str(&text.fields);
        self.push(LogLine {
            level: meta.level().as_str().to_string(),
            target: meta.target().to_string(),
            message: text.message,
            time: kovacs_run::files::rfc3339(std::time::SystemTime::now()),
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tracing_subscriber::layer::SubscriberExt;

    #[test]
    fn the_ring_keeps_the_latest_lines() {
        let hub = LogHub::new();
        let subscriber = tracing_subscriber::registry().with(hub.clone());
        tracing::subscriber::with_default(subscriber, || {
            for i in 0..LOG_RING + 5 {
                tracing::info!(step = "1-steady", "line {i}");
            }
        });
        let last = hub.last(3);
        assert_eq!(last.len(), 3);
        assert_eq!(
            last[2].message,
            format!("line {} step=1-steady", LOG_RING + 4)
        );
        assert_eq!(last[2].level, "INFO");
        assert_eq!(hub.last(usize::MAX).len(), LOG_RING);
    }
}
