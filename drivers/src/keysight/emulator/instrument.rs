//! The emulated scope itself: its settings, error queue, acquisition state and record, shared
//! by every connection (as on the real instrument, a new session finds the scope as the last
//! one left it), and the command set it understands.

use super::EmulatorOptions;
use super::faults::{Faults, Query, Target};
use super::parse::{self, Unit};
use super::record::{self, Plan, PlannedChannel, Record};
use crate::error::Result;
use crate::keysight::config::Slope;
use crate::keysight::error::QueueEntry;
use crate::keysight::waveform::{Preamble, WaveFormat};
use crate::oscilloscope::{Oscilloscope, ScopeSignal, Trace};
use std::collections::VecDeque;
use std::future::Future;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;
use tokio::sync::watch;
use tokio::task::JoinHandle;

/// The real 2000 X-Series queue holds this many errors; further ones replace the last with
/// a queue overflow.
const QUEUE_LEN: usize = 30;

type BoxFuture<'a, T> = Pin<Box<dyn Future<Output = T> + Send + 'a>>;

/// Any [`Oscilloscope`], object-safe, so that the emulator does not carry its type around.
pub(super) trait Backend: Send {
    fn arm_boxed(&mut self, span: Duration) -> BoxFuture<'_, Result<()>>;
    fn fetch_boxed(&mut self, signal: ScopeSignal) -> BoxFuture<'_, Result<Trace>>;
}

impl<T: Oscilloscope> Backend for T {
    fn arm_boxed(&mut self, span: Duration) -> BoxFuture<'_, Result<()>> {
        Box::pin(self.arm(span))
    }
    fn fetch_boxed(&mut self, signal: ScopeSignal) -> BoxFuture<'_, Result<Trace>> {
        Box::pin(self.fetch(signal))
    }
}

/// Where the acquisition system is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Phase {
    /// Not acquiring: idle, done, or failed.
    Stopped,
    /// `:SINGle`/`:DIGitize` received, the backend not yet armed.
    Arming,
    /// Armed, waiting for the trigger and the record to fill.
    Waiting,
}

/// `:OPERegister:CONDition?` bits.
const RUN: i64 = 8;
const WAIT_TRIG: i64 = 32;

#[derive(Debug, Clone, Copy, PartialEq)]
struct Vertical {
    scale: f64,
    offset: f64,
    probe: f64,
    display: bool,
}

/// What the commands set; defaults as after `*RST`.
#[derive(Debug, Clone, PartialEq)]
struct Settings {
    channels: [Vertical; 4],
    range: f64,
    position: f64,
    /// Where the reference sits on screen: 0 left, 0.5 centre, 1 right.
    reference: f64,
    trigger_source: u8,
    level: f64,
    slope: Slope,
    auto_sweep: bool,
    wav_source: u8,
    format: WaveFormat,
    msb_first: bool,
    /// `None`: MAXimum.
    points: Option<usize>,
}

impl Default for Settings {
    fn default() -> Self {
        let v = |display| Vertical {
            scale: 1.0,
            offset: 0.0,
            probe: 1.0,
            display,
        };
        Settings {
            channels: [v(true), v(false), v(false), v(false)],
            range: 1e-3,
            position: 0.0,
            reference: 0.5,
            trigger_source: 1,
            level: 0.0,
            slope: Slope::Positive,
            auto_sweep: true,
            wav_source: 1,
            format: WaveFormat::Byte,
            msb_first: true,
            points: Some(1000),
        }
    }
}

#[derive(Debug, Default)]
struct State {
    settings: Settings,
    errors: VecDeque<QueueEntry>,
    record: Option<Record>,
    /// The acquisition was started by `:DIGitize`: `*OPC?` waits for it.
    blocking: bool,
    /// `:AER?`: latched when the trigger system arms, cleared by reading.
    arm_event: bool,
    /// Counts acquisitions started or stopped, so that a capture task that was overtaken
    /// leaves the state alone.
    generation: u64,
    task: Option<JoinHandle<()>>,
}

impl State {
    fn push_error(&mut self, e: QueueEntry) {
        if self.errors.len() >= QUEUE_LEN {
            self.errors.pop_back();
            self.errors
                .push_back(QueueEntry::new(-350, "Queue overflow"));
        } else {
            self.errors.push_back(e);
        }
    }
}

/// What a connection does after a command.
#[derive(Debug)]
pub(super) enum Outcome {
    Nothing,
    /// A reply line, and the query it answers (for faults aimed at it).
    Reply(Option<Query>, String),
    /// A `:WAVeform:DATA?` block body of samples `width` bytes wide.
    Block {
        data: Vec<u8>,
        width: usize,
    },
    /// `:DIGitize`: read no further command until the acquisition ends.
    Digitize,
    /// `*OPC?`: reply once the commands before it are complete.
    Opc,
}

fn undefined() -> QueueEntry {
    QueueEntry::new(-113, "Undefined header")
}
fn illegal() -> QueueEntry {
    QueueEntry::new(-224, "Illegal parameter value")
}
fn missing() -> QueueEntry {
    QueueEntry::new(-109, "Missing parameter")
}
fn no_data() -> QueueEntry {
    QueueEntry::new(-222, "Data out of range")
}

/// Exactly one parameter.
fn one(args: &[String]) -> std::result::Result<&str, QueueEntry> {
    match args {
        [a] => Ok(a),
        [] => Err(missing()),
        _ => Err(QueueEntry::new(-108, "Parameter not allowed")),
    }
}

fn real(args: &[String]) -> std::result::Result<f64, QueueEntry> {
    parse::real(one(args)?).ok_or_else(illegal)
}

fn positive(args: &[String]) -> std::result::Result<f64, QueueEntry> {
    Some(real(args)?).filter(|&x| x > 0.0).ok_or_else(illegal)
}

fn source(arg: &str) -> std::result::Result<u8, QueueEntry> {
    parse::channel(&arg.to_ascii_uppercase()).ok_or_else(illegal)
}

fn number(x: f64) -> String {
    format!("{x:+e}")
}

/// Activity counters, for tests and logs.
#[derive(Debug, Default)]
pub(super) struct Stats {
    pub connections: AtomicU64,
    pub captures: AtomicU64,
}

/// The emulated instrument.
pub(super) struct Instrument {
    backend: tokio::sync::Mutex<Box<dyn Backend>>,
    state: Mutex<State>,
    phase: watch::Sender<Phase>,
    pub faults: Faults,
    pub stats: Stats,
    options: EmulatorOptions,
}

impl Instrument {
    pub(super) fn new(backend: Box<dyn Backend>, options: EmulatorOptions, faults: Faults) -> Self {
        Instrument {
            backend: tokio::sync::Mutex::new(backend),
            state: Mutex::new(State::default()),
            phase: watch::channel(Phase::Stopped).0,
            faults,
            stats: Stats::default(),
            options,
        }
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Runs one command or query.
    pub(super) fn execute(self: &Arc<Self>, unit: &Unit) -> Outcome {
        let injected = if !unit.common && !unit.query {
            self.faults.take(Target::Configuration)
        } else {
            None
        };
        let mut st = self.lock();
        if let Some(super::Fault::QueueErrors(errors)) = injected {
            for e in errors {
                st.push_error(e);
            }
        }
        match self.dispatch(&mut st, unit) {
            Ok(outcome) => outcome,
            Err(e) => {
                tracing::debug!(?unit, error = %e, "emulated scope refused a command");
                st.push_error(e);
                Outcome::Nothing
            }
        }
    }

    fn dispatch(
        self: &Arc<Self>,
        st: &mut State,
        u: &Unit,
    ) -> std::result::Result<Outcome, QueueEntry> {
        use Outcome::{Nothing, Reply};
        if u.common {
            return match (u.nodes[0].as_str(), u.query) {
                ("*IDN", true) => Ok(Reply(Some(Query::Idn), self.options.identity.clone())),
                ("*RST", false) => {
                    self.stop(st);
                    st.settings = Settings::default();
                    st.record = None;
                    Ok(Nothing)
                }
                ("*CLS", false) => {
                    st.errors.clear();
                    st.arm_event = false;
                    Ok(Nothing)
                }
                ("*OPC", true) => Ok(Outcome::Opc),
                ("*OPC", false) => Ok(Nothing),
                _ => Err(undefined()),
            };
        }
        let q = u.query;
        if q && u.is(&["SYSTem", "ERRor"]) {
            let e = st.errors.pop_front().unwrap_or_else(QueueEntry::no_error);
            return Ok(Reply(Some(Query::SystemError), e.to_string()));
        }
        if q && u.is(&["OPERegister", "CONDition"]) {
            let bits = match *self.phase.borrow() {
                Phase::Stopped => 0,
                Phase::Arming => RUN,
                Phase::Waiting => RUN | WAIT_TRIG,
            };
            return Ok(Reply(Some(Query::OperCondition), format!("{bits:+}")));
        }
        if q && u.is(&["AER"]) {
            let armed = std::mem::take(&mut st.arm_event);
            return Ok(Reply(Some(Query::Aer), format!("{:+}", i32::from(armed))));
        }
        if !q && u.is(&["SINGle"]) {
            self.start(st, false);
            return Ok(Nothing);
        }
        if !q && u.is(&["DIGitize"]) {
            for a in &u.args {
                source(a)?;
            }
            self.start(st, true);
            return Ok(Outcome::Digitize);
        }
        if !q && u.is(&["STOP"]) {
            self.stop(st);
            return Ok(Nothing);
        }
        if let Some(n) = u.channel().filter(|_| u.nodes.len() == 2) {
            return channel_setting(st, u, usize::from(n - 1));
        }
        let s = &mut st.settings;
        let set = |ok: bool| if ok { Ok(Nothing) } else { Err(illegal()) };
        let reply = |text: String| Ok(Reply(None, text));
        if u.is(&["TIMebase", "RANGe"]) {
            return if q {
                reply(number(s.range))
            } else {
                s.range = positive(&u.args)?;
                Ok(Nothing)
            };
        }
        if u.is(&["TIMebase", "POSition"]) {
            return if q {
                reply(number(s.position))
            } else {
                s.position = real(&u.args)?;
                Ok(Nothing)
            };
        }
        if u.is(&["TIMebase", "REFerence"]) {
            const REFS: [(&str, f64); 3] = [("LEFT", 0.0), ("CENTer", 0.5), ("RIGHt", 1.0)];
            if q {
                let name = REFS
                    .iter()
                    .find(|r| r.1 == s.reference)
                    .map_or("CENT", |r| r.0);
                return reply(name.to_ascii_uppercase());
            }
            s.reference = parse::choice(one(&u.args)?, &REFS).ok_or_else(illegal)?;
            return Ok(Nothing);
        }
        if u.is(&["TIMebase", "MODE"]) {
            return if q {
                reply("MAIN".into())
            } else {
                set(parse::mnemonic(one(&u.args)?, "MAIN"))
            };
        }
        if u.is(&["TRIGger", "MODE"]) {
            return if q {
                reply("EDGE".into())
            } else {
                set(parse::mnemonic(one(&u.args)?, "EDGE"))
            };
        }
        if u.is(&["TRIGger", "SWEep"]) {
            if q {
                return reply(if s.auto_sweep { "AUTO" } else { "NORM" }.into());
            }
            s.auto_sweep = parse::choice(one(&u.args)?, &[("AUTO", true), ("NORMal", false)])
                .ok_or_else(illegal)?;
            return Ok(Nothing);
        }
        if u.is(&["TRIGger", "EDGE", "SOURce"]) {
            if q {
                return reply(format!("CHAN{}", s.trigger_source));
            }
            s.trigger_source = source(one(&u.args)?)?;
            return Ok(Nothing);
        }
        if u.is(&["TRIGger", "EDGE", "LEVel"]) {
            if q {
                return reply(number(s.level));
            }
            // `<level>[,<source>]`
            let (level, src) = match u.args.as_slice() {
                [l] => (l, None),
                [l, src] => (l, Some(source(src)?)),
                [] => return Err(missing()),
                _ => return Err(illegal()),
            };
            s.level = parse::real(level).ok_or_else(illegal)?;
            if let Some(src) = src {
                s.trigger_source = src;
            }
            return Ok(Nothing);
        }
        if u.is(&["TRIGger", "EDGE", "SLOPe"]) {
            const SLOPES: [(&str, Slope); 4] = [
                ("POSitive", Slope::Positive),
                ("NEGative", Slope::Negative),
                ("EITHer", Slope::Either),
                ("ALTernate", Slope::Either),
            ];
            if q {
                let name = SLOPES
                    .iter()
                    .find(|x| x.1 == s.slope)
                    .map_or("POS", |x| x.0);
                return reply(name.to_ascii_uppercase());
            }
            s.slope = parse::choice(one(&u.args)?, &SLOPES).ok_or_else(illegal)?;
            return Ok(Nothing);
        }
        if u.is(&["ACQuire", "TYPE"]) {
            // Only NORMal is emulated: averaging would need several backend captures.
            return if q {
                reply("NORM".into())
            } else {
                set(parse::mnemonic(one(&u.args)?, "NORMal"))
            };
        }
        if u.is(&["WAVeform", "SOURce"]) {
            if q {
                return reply(format!("CHAN{}", s.wav_source));
            }
            s.wav_source = source(one(&u.args)?)?;
            return Ok(Nothing);
        }
        if u.is(&["WAVeform", "FORMat"]) {
            if q {
                return reply(s.format.mnemonic().into());
            }
            // ASCii is a real format the emulator does not serve.
            s.format = parse::choice(
                one(&u.args)?,
                &[("BYTE", WaveFormat::Byte), ("WORD", WaveFormat::Word)],
            )
            .ok_or_else(illegal)?;
            return Ok(Nothing);
        }
        if u.is(&["WAVeform", "BYTeorder"]) {
            if q {
                return reply(if s.msb_first { "MSBF" } else { "LSBF" }.into());
            }
            s.msb_first = parse::choice(one(&u.args)?, &[("MSBFirst", true), ("LSBFirst", false)])
                .ok_or_else(illegal)?;
            return Ok(Nothing);
        }
        if u.is(&["WAVeform", "UNSigned"]) {
            // Only unsigned codes are emulated.
            return if q {
                reply("1".into())
            } else {
                set(parse::boolean(one(&u.args)?) == Some(true))
            };
        }
        if u.is(&["WAVeform", "POINts", "MODE"]) {
            // The emulator keeps every point in every mode.
            let modes = [("NORMal", ()), ("MAXimum", ()), ("RAW", ())];
            return if q {
                reply("RAW".into())
            } else {
                set(parse::choice(one(&u.args)?, &modes).is_some())
            };
        }
        if u.is(&["WAVeform", "POINts"]) {
            if q {
                let n = self.transfer(st).map_or(0, |(p, _)| p.points);
                return reply(n.to_string());
            }
            let a = one(&u.args)?;
            s.points = if parse::mnemonic(a, "MAXimum") {
                None
            } else {
                Some(
                    a.parse::<usize>()
                        .ok()
                        .filter(|&n| n > 0)
                        .ok_or_else(illegal)?,
                )
            };
            return Ok(Nothing);
        }
        if q && u.is(&["WAVeform", "PREamble"]) {
            let preamble = match self.transfer(st) {
                Some((p, _)) => p,
                None => {
                    st.push_error(no_data());
                    self.empty_preamble(st)
                }
            };
            return Ok(Reply(Some(Query::Preamble), preamble.to_string()));
        }
        if q && u.is(&["WAVeform", "DATA"]) {
            let width = st.settings.format.width();
            let data = match self.transfer(st) {
                Some((_, data)) => data,
                None => {
                    st.push_error(no_data());
                    Vec::new()
                }
            };
            return Ok(Outcome::Block { data, width });
        }
        Err(undefined())
    }

    /// The transfer the current waveform settings give, if the source channel holds data.
    fn transfer(&self, st: &State) -> Option<(Preamble, Vec<u8>)> {
        let s = &st.settings;
        let rec = st.record.as_ref()?.get(&s.wav_source)?;
        Some(rec.transfer(s.format, s.msb_first, s.points))
    }

    fn empty_preamble(&self, st: &State) -> Preamble {
        let s = &st.settings;
        let v = s.channels[usize::from(s.wav_source - 1)];
        let (y_increment, y_reference, _) = record::vertical(s.format, v.scale);
        Preamble {
            format: s.format.code(),
            acquisition: 0,
            points: 0,
            count: 1,
            x_increment: s.range / 1000.0,
            x_origin: s.position - s.reference * s.range,
            x_reference: 0.0,
            y_increment,
            y_origin: v.offset,
            y_reference,
        }
    }

    /// Ends any acquisition; the last record stays.
    fn stop(&self, st: &mut State) {
        st.generation += 1;
        if let Some(t) = st.task.take() {
            t.abort();
        }
        self.phase.send_replace(Phase::Stopped);
    }

    /// `:SINGle` or `:DIGitize`: a new acquisition with the settings as they are now.
    fn start(self: &Arc<Self>, st: &mut State, blocking: bool) {
        self.stop(st);
        let s = &st.settings;
        let o = &self.options;
        let channels = [
            (o.drive_channel, ScopeSignal::Drive),
            (o.trigger_channel, ScopeSignal::Trigger),
        ]
        .map(|(channel, signal)| {
            let v = s.channels[usize::from(channel - 1)];
            PlannedChannel {
                channel,
                signal,
                scale: v.scale,
                offset: v.offset,
            }
        });
        let plan = Plan {
            span: Duration::from_secs_f64(s.range),
            range: s.range,
            left: s.position - s.reference * s.range,
            source: s.trigger_source,
            level: s.level,
            slope: s.slope,
            auto: s.auto_sweep,
            channels: channels.to_vec(),
        };
        st.record = None;
        st.blocking = blocking;
        st.arm_event = false;
        self.phase.send_replace(Phase::Arming);
        self.stats.captures.fetch_add(1, Ordering::Relaxed);
        let generation = st.generation;
        st.task = Some(tokio::spawn(self.clone().capture(plan, generation)));
    }

    async fn capture(self: Arc<Self>, plan: Plan, generation: u64) {
        let outcome = self.acquire(&plan, generation).await;
        let mut st = self.lock();
        if st.generation != generation {
            return;
        }
        match outcome {
            Ok(Some(record)) => {
                st.record = Some(record);
                self.phase.send_replace(Phase::Stopped);
            }
            // No trigger: a NORMal sweep waits until stopped.
            Ok(None) => tracing::debug!("emulated scope: no trigger in the capture"),
            Err(e) => {
                st.push_error(QueueEntry::new(
                    -310,
                    format!("System error; backend: {}", e.message),
                ));
                self.phase.send_replace(Phase::Stopped);
            }
        }
    }

    async fn acquire(&self, plan: &Plan, generation: u64) -> Result<Option<Record>> {
        let mut backend = self.backend.lock().await;
        backend.arm_boxed(plan.span).await?;
        {
            let mut st = self.lock();
            if st.generation == generation {
                st.arm_event = true;
                self.phase.send_replace(Phase::Waiting);
            }
        }
        let mut traces = Vec::with_capacity(plan.channels.len());
        for c in &plan.channels {
            traces.push((*c, backend.fetch_boxed(c.signal).await?));
        }
        drop(backend);
        Ok(record::build(plan, &traces))
    }

    /// Until the acquisition in progress, if any, has ended.
    pub(super) async fn until_stopped(&self) {
        let mut rx = self.phase.subscribe();
        let _ = rx.wait_for(|p| *p == Phase::Stopped).await;
    }

    /// `*OPC?` completes once a `:DIGitize` in progress has.
    pub(super) async fn operation_complete(&self) {
        let blocking = self.lock().blocking;
        if blocking {
            self.until_stopped().await;
        }
    }

    /// Stops the acquisition for good (the emulator is going away).
    pub(super) fn shutdown(&self) {
        let mut st = self.lock();
        self.stop(&mut st);
    }
}

fn channel_setting(st: &mut State, u: &Unit, i: usize) -> std::result::Result<Outcome, QueueEntry> {
    let v = &mut st.settings.channels[i];
    let reply = |text: String| Ok(Outcome::Reply(None, text));
    let node = &u.nodes[1];
    if parse::mnemonic(node, "SCALe") {
        return if u.query {
            reply(number(v.scale))
        } else {
            v.scale = positive(&u.args)?;
            Ok(Outcome::Nothing)
        };
    }
    if parse::mnemonic(node, "OFFSet") {
        return if u.query {
            reply(number(v.offset))
        } else {
            v.offset = real(&u.args)?;
            Ok(Outcome::Nothing)
        };
    }
    if parse::mnemonic(node, "PROBe") {
        return if u.query {
            reply(number(v.probe))
        } else {
            v.probe = positive(&u.args)?;
            Ok(Outcome::Nothing)
        };
    }
    if parse::mnemonic(node, "DISPlay") {
        if u.query {
            return reply(i32::from(v.display).to_string());
        }
        v.display = parse::boolean(one(&u.args)?).ok_or_else(illegal)?;
        return Ok(Outcome::Nothing);
    }
    Err(undefined())
}
