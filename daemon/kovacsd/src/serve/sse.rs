//! `GET /api/events`: server-sent events for the panel.
//!
//! Every event is serialized once, into an `Arc<str>`, and handed to one `broadcast` channel;
//! each viewer's stream is a receiver of it. A viewer too slow to keep up gets `Lagged` and
//! skips to the newest events, so no viewer can hold up the run or the other viewers. Each
//! stream starts with the current `live` state, so a new viewer has something to draw at once.

use super::Shared;
use axum::extract::State;
use axum::response::sse::{Event, KeepAlive, Sse};
use futures_util::Stream;
use serde::Serialize;
use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::broadcast;

/// Events the channel keeps for a slow viewer before it skips.
pub const EVENT_CAPACITY: usize = 4096;

/// One event: its SSE name (`live`, `run`, `row`, `curve`, `log`) and its JSON data.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ServerEvent {
    pub name: &'static str,
    pub data: Arc<str>,
}

impl ServerEvent {
    pub fn new<T: Serialize>(name: &'static str, data: &T) -> ServerEvent {
        let json = serde_json::to_string(data).unwrap_or_else(|e| {
            serde_json::json!({"error": format!("cannot serialize: {e}")}).to_string()
        });
        ServerEvent {
            name,
            data: json.into(),
        }
    }

    fn to_sse(&self) -> Event {
        Event::default().event(self.name).data(&*self.data)
    }
}

/// Publishes to every viewer; never waits.
pub fn publish(events: &broadcast::Sender<ServerEvent>, event: ServerEvent) {
    let _ = events.send(event);
}

pub(super) async fn events(
    State(shared): State<Arc<Shared>>,
) -> Sse<impl Stream<Item = Result<Event, Infallible>>> {
    let rx = shared.events.subscribe();
    let first = ServerEvent::new("live", &shared.lock().live());
    let stop = shared.shutdown.clone();
    struct Viewer {
        first: Option<ServerEvent>,
        rx: broadcast::Receiver<ServerEvent>,
        stop: tokio_util::sync::CancellationToken,
    }
    let viewer = Viewer {
        first: Some(first),
        rx,
        stop,
    };
    let stream = futures_util::stream::unfold(viewer, |mut v| async move {
        if let Some(first) = v.first.take() {
            return Some((Ok(first.to_sse()), v));
        }
        loop {
            tokio::select! {
                received = v.rx.recv() => match received {
                    Ok(e) => return Some((Ok(e.to_sse()), v)),
                    Err(broadcast::error::RecvError::Lagged(_)) => continue,
                    Err(broadcast::error::RecvError::Closed) => return None,
                },
                // The daemon is going down: end the stream so the server can close.
                _ = v.stop.cancelled() => return None,
            }
        }
    });
    Sse::new(stream).keep_alive(KeepAlive::new().interval(Duration::from_secs(15)))
}
