//! `/log`: the daemon's tracing events, recorded next to what they are about.

use super::topics::Stream;
use super::writer::Batch;
use super::{MODULE, Recorder, Topic};
use serde_json::{Map, Value};
use std::cell::Cell;
use std::fmt;
use std::sync::{Arc, PoisonError, RwLock};
use tracing::field::{Field, Visit};
use tracing::{Event, Subscriber, span};
use tracing_subscriber::Layer;
use tracing_subscriber::layer::Context;
use tracing_subscriber::registry::LookupSpan;

thread_local! {
    /// Set while this thread is inside [`LogLayer::on_event`]: whatever the layer's own work
    /// might emit is not recorded, so it can never recurse.
    static IN_LAYER: Cell<bool> = const { Cell::new(false) };
}

/// A `tracing_subscriber` layer that records every event it sees on `/log` of the attached
/// recording, as a `foxglove.Log` JSON message, so that Foxglove's Log panel shows it:
/// `timestamp` (`{sec, nsec}`, the Unix time of the event), `level` (Foxglove's `LogLevel`:
/// 1 debug, also for trace, 2 info, 3 warning, 4 error), `message`, `name` (the event's
/// target), `file` and `line` (empty and 0 when unknown); beside them the other fields
/// formatted in `fields`, the enclosing span names in `spans`, and `realization` and `step`
/// lifted from the event's fields or, failing that, from the nearest span that has them. Its
/// publish time is the largest rig time the recorder has seen so far, since a tracing event
/// carries no rig time of its own.
///
/// The subscriber outlives recordings, so the layer is installed once and recordings are
/// [attached](Self::attach) to it in turn. Tracing callbacks are synchronous and never wait:
/// an event that finds the channel full is parked and written before the writer's next
/// command; only beyond a large backlog is one dropped and counted
/// ([`Recorder::dropped_log_events`]). Events of the recorder's own module are skipped. Filter levels with the usual
/// per-layer filters (`LogLayer::new().with_filter(LevelFilter::INFO)`).
#[derive(Clone, Default)]
pub struct LogLayer {
    slot: Arc<RwLock<Option<Recorder>>>,
}

impl fmt::Debug for LogLayer {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let slot = self.slot.read().unwrap_or_else(PoisonError::into_inner);
        f.debug_struct("LogLayer")
            .field("recorder", &*slot)
            .finish()
    }
}

impl LogLayer {
    /// A layer with no recording attached yet: it records nothing until [`Self::attach`].
    pub fn new() -> Self {
        Self::default()
    }

    /// A layer recording into `recorder`.
    pub fn for_recorder(recorder: &Recorder) -> Self {
        let layer = Self::new();
        layer.attach(recorder);
        layer
    }

    /// Records from now on into `recorder`, replacing any recording attached before.
    pub fn attach(&self, recorder: &Recorder) {
        *self.slot.write().unwrap_or_else(PoisonError::into_inner) = Some(recorder.clone());
    }

    /// Stops recording. A finished recording needs no detaching (its events are skipped),
    /// but detaching releases the layer's handle on it.
    pub fn detach(&self) {
        *self.slot.write().unwrap_or_else(PoisonError::into_inner) = None;
    }
}

/// Foxglove's `LogLevel` of a tracing level. Foxglove has no trace level: trace reads as
/// debug, and its `FATAL` (5) is never written, since tracing has no such level.
pub(crate) fn foxglove_level(level: tracing::Level) -> u8 {
    match level {
        tracing::Level::TRACE | tracing::Level::DEBUG => 1,
        tracing::Level::INFO => 2,
        tracing::Level::WARN => 3,
        tracing::Level::ERROR => 4,
    }
}

fn is_recorder_target(target: &str) -> bool {
    target
        .strip_prefix(MODULE)
        .is_some_and(|rest| rest.is_empty() || rest.starts_with("::"))
}

/// The fields of a span that `/log` entries inherit.
#[derive(Default)]
struct Inherited {
    realization: Option<Value>,
    step: Option<Value>,
}

impl Inherited {
    fn is_empty(&self) -> bool {
        self.realization.is_none() && self.step.is_none()
    }
}

impl Visit for Inherited {
    fn record_debug(&mut self, field: &Field, value: &dyn fmt::Debug) {
        match field.name() {
            "realization" => self.realization = Some(Value::String(format!("{value:?}"))),
            "step" => self.step = Some(Value::String(format!("{value:?}"))),
            _ => {}
        }
    }
    fn record_str(&mut self, field: &Field, value: &str) {
        match field.name() {
            "realization" => self.realization = Some(value.into()),
            "step" => self.step = Some(value.into()),
            _ => {}
        }
    }
    fn record_u64(&mut self, field: &Field, value: u64) {
        match field.name() {
            "realization" => self.realization = Some(value.into()),
            "step" => self.step = Some(value.to_string().into()),
            _ => {}
        }
    }
    fn record_i64(&mut self, field: &Field, value: i64) {
        match field.name() {
            "realization" => self.realization = Some(value.into()),
            "step" => self.step = Some(value.to_string().into()),
            _ => {}
        }
    }
}

/// Collects an event's fields as JSON.
#[derive(Default)]
struct EventFields {
    message: Option<String>,
    fields: Map<String, Value>,
}

impl EventFields {
    fn put(&mut self, field: &Field, value: Value) {
        if field.name() == "message" {
            self.message = Some(match value {
                Value::String(s) => s,
                other => other.to_string(),
            });
        } else {
            self.fields.insert(field.name().to_string(), value);
        }
    }
}

impl Visit for EventFields {
    fn record_debug(&mut self, field: &Field, value: &dyn fmt::Debug) {
        self.put(field, Value::String(format!("{value:?}")));
    }
    fn record_str(&mut self, field: &Field, value: &str) {
        self.put(field, value.into());
    }
    fn record_bool(&mut self, field: &Field, value: bool) {
        self.put(field, value.into());
    }
    fn record_i64(&mut self, field: &Field, value: i64) {
        self.put(field, value.into());
    }
    fn record_u64(&mut self, field: &Field, value: u64) {
        self.put(field, value.into());
    }
    fn record_f64(&mut self, field: &Field, value: f64) {
        // JSON has no NaN or infinities; keep them readable as text.
        let v = serde_json::Number::from_f64(value)
            .map(Value::Number)
            .unwrap_or_else(|| Value::String(value.to_string()));
        self.put(field, v);
    }
    fn record_error(&mut self, field: &Field, value: &(dyn std::error::Error + 'static)) {
        self.put(field, Value::String(value.to_string()));
    }
}

impl<S> Layer<S> for LogLayer
where
    S: Subscriber + for<'a> LookupSpan<'a>,
{
    fn on_new_span(&self, attrs: &span::Attributes<'_>, id: &span::Id, ctx: Context<'_, S>) {
        let mut inherited = Inherited::default();
        attrs.record(&mut inherited);
        if !inherited.is_empty()
            && let Some(span) = ctx.span(id)
        {
            span.extensions_mut().insert(inherited);
        }
    }

    fn on_record(&self, id: &span::Id, values: &span::Record<'_>, ctx: Context<'_, S>) {
        let Some(span) = ctx.span(id) else { return };
        let mut ext = span.extensions_mut();
        match ext.get_mut::<Inherited>() {
            Some(inherited) => values.record(inherited),
            None => {
                let mut inherited = Inherited::default();
                values.record(&mut inherited);
                if !inherited.is_empty() {
                    ext.insert(inherited);
                }
            }
        }
    }

    fn on_event(&self, event: &Event<'_>, ctx: Context<'_, S>) {
        let meta = event.metadata();
        if is_recorder_target(meta.target()) || IN_LAYER.with(|f| f.replace(true)) {
            return;
        }
        struct Reset;
        impl Drop for Reset {
            fn drop(&mut self) {
                IN_LAYER.with(|f| f.set(false));
            }
        }
        let _reset = Reset;

        let slot = self.slot.read().unwrap_or_else(PoisonError::into_inner);
        let Some(recorder) = slot.as_ref().filter(|r| !r.is_closed()) else {
            return;
        };

        let mut fields = EventFields::default();
        event.record(&mut fields);
        let mut entry = Map::new();
        let now = super::unix_ns();
        entry.insert(
            "timestamp".into(),
            serde_json::json!({
                "sec": u64::try_from(now / 1_000_000_000).unwrap_or(u64::MAX),
                "nsec": (now % 1_000_000_000) as u64,
            }),
        );
        entry.insert("level".into(), foxglove_level(*meta.level()).into());
        entry.insert("message".into(), fields.message.unwrap_or_default().into());
        entry.insert("name".into(), meta.target().into());
        entry.insert("file".into(), meta.file().unwrap_or_default().into());
        entry.insert("line".into(), meta.line().unwrap_or(0).into());
        let mut realization = fields.fields.remove("realization");
        let mut step = fields.fields.remove("step");
        let mut spans = Vec::new();
        if let Some(scope) = ctx.event_scope(event) {
            // Innermost first: the nearest span's fields win.
            for span in scope {
                if let Some(inherited) = span.extensions().get::<Inherited>() {
                    realization = realization.or_else(|| inherited.realization.clone());
                    step = step.or_else(|| inherited.step.clone());
                }
                spans.push(Value::String(span.name().to_string()));
            }
        }
        spans.reverse();
        if let Some(r) = realization {
            entry.insert("realization".into(), r);
        }
        if let Some(s) = step {
            entry.insert("step".into(), s);
        }
        entry.insert("fields".into(), Value::Object(fields.fields));
        entry.insert("spans".into(), Value::Array(spans));

        let mut batch = Batch::new(Stream::Json(Topic::Log));
        if serde_json::to_writer(&mut batch.data, &entry).is_err() {
            return;
        }
        batch.end_message(recorder.latest_ns());
        recorder.try_send_log(batch);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn levels_are_foxglove_s() {
        use tracing::Level;
        let levels = [
            Level::TRACE,
            Level::DEBUG,
            Level::INFO,
            Level::WARN,
            Level::ERROR,
        ];
        assert_eq!(levels.map(foxglove_level), [1, 1, 2, 3, 4]);
    }

    #[test]
    fn recorder_targets_are_recognised() {
        assert!(is_recorder_target("kovacs_run::recorder"));
        assert!(is_recorder_target("kovacs_run::recorder::writer"));
        assert!(!is_recorder_target("kovacs_run::recorderish"));
        assert!(!is_recorder_target("kovacs_run::protocol"));
    }
}
