//! The trigger box in software: the line protocol served on one end of a pseudo-terminal
//! pair, by a thread, the edge itself delegated to a [`FireBackend`]. The driver opens the
//! other end exactly as it opens the real box, so everything above the serial port runs
//! unchanged against the emulator: in tests, and with the simulated rig behind a
//! [`TriggerBackend`](super::TriggerBackend).
//!
//! It behaves as the firmware is specified to: a one-shot output (armed -> fired -> idle), a
//! microsecond counter on a monotonic clock (offset and rate configurable, to look like a box
//! that has been on for a while with an imperfect crystal), `ERR` for unknown commands, `FIRE`
//! while idle and over-long lines. Faults are injected per command and consumed in order; see
//! [`Fault`].

use super::backend::FireBackend;
use super::protocol::{BoxState, Command, Reply, codes, encode_error, escape};
use serialport::{SerialPort, TTYPort};
use std::collections::VecDeque;
use std::io::{self, ErrorKind, Read, Write};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The read timeout of both ends: how quickly the serving thread notices a stop, and the
/// driver's deadline resolution.
const POLL: Duration = Duration::from_millis(5);

/// The box's line buffer: a longer line is refused with `ERR 4`.
const MAX_REQUEST: usize = 64;

/// A misbehaviour, applied to the next request it matches instead of the normal answer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Fault {
    /// The command takes effect but its reply is lost: a `FIRE` fires, unanswered.
    NoReply,
    /// The command takes effect; these bytes go out just before its reply.
    GarbageBefore(Vec<u8>),
    /// The command takes effect; these bytes go out instead of its reply.
    GarbageInstead(Vec<u8>),
    /// The command is refused with `ERR <code> <text>` and has no effect.
    Error { code: u16, text: String },
    /// The box side closes the port instead of answering; the command has no effect. The box
    /// itself (counter, armed state) lives on: [`Emulator::reopen`] plugs it in again.
    ClosePort,
}

/// How the emulated box looks.
#[derive(Debug, Clone, PartialEq)]
pub struct EmulatorConfig {
    /// What `ID?` answers.
    pub identity: String,
    /// Counter value at start-up, microseconds: a box powered long before the rig session.
    pub counter_offset_us: u64,
    /// Counter microseconds per host microsecond (1.004: a crystal 0.4 % fast).
    pub counter_rate: f64,
}

impl Default for EmulatorConfig {
    fn default() -> Self {
        EmulatorConfig {
            identity: "KOVACS TRIGGER-EMULATOR 1.0".into(),
            counter_offset_us: 1_000_000_000,
            counter_rate: 1.0,
        }
    }
}

/// A running emulated box. Dropping it (and every [`Emulator::connector`]) stops its thread.
#[derive(Clone)]
pub struct Emulator {
    inner: Arc<Inner>,
}

struct Inner {
    box_: Arc<BoxCore>,
    worker: Mutex<Option<JoinHandle<()>>>,
}

/// Everything of the box that outlives one connection.
struct BoxCore {
    config: EmulatorConfig,
    start: Instant,
    stop: AtomicBool,
    requests: [AtomicU64; 5],
    fires: AtomicU64,
    model: Mutex<Model>,
    backend: Mutex<Box<dyn FireBackend>>,
}

#[derive(Default)]
struct Model {
    armed: bool,
    faults: VecDeque<(Option<Command>, Fault)>,
    fire_log: Vec<u64>,
}

/// What the serving thread does after a request.
enum Action {
    Send(Vec<u8>),
    Silent,
    Close,
}

impl Emulator {
    /// Starts an emulated box with the default looks. Returns it and the host end of its
    /// port, ready for [`SerialTriggerBox::with_port`](super::SerialTriggerBox::with_port)
    /// (reads time out after 5 ms).
    pub fn spawn(backend: impl FireBackend) -> io::Result<(Emulator, TTYPort)> {
        Emulator::spawn_with(backend, EmulatorConfig::default())
    }

    pub fn spawn_with(
        backend: impl FireBackend,
        config: EmulatorConfig,
    ) -> io::Result<(Emulator, TTYPort)> {
        let emu = Emulator {
            inner: Arc::new(Inner {
                box_: Arc::new(BoxCore {
                    config,
                    start: Instant::now(),
                    stop: AtomicBool::new(false),
                    requests: Default::default(),
                    fires: AtomicU64::new(0),
                    model: Mutex::new(Model::default()),
                    backend: Mutex::new(Box::new(backend)),
                }),
                worker: Mutex::new(None),
            }),
        };
        let port = emu.reopen()?;
        Ok((emu, port))
    }

    /// Plugs the box in again on a fresh pseudo-terminal pair, as after pulling its cable:
    /// the previous connection (if still up) is closed; counter, armed state and counts stay.
    pub fn reopen(&self) -> io::Result<TTYPort> {
        let mut worker = lock(&self.inner.worker);
        if let Some(old) = worker.take() {
            self.inner.box_.stop.store(true, Ordering::SeqCst);
            let _ = old.join();
            self.inner.box_.stop.store(false, Ordering::SeqCst);
        }
        let (mut box_end, mut host_end) = TTYPort::pair().map_err(io::Error::from)?;
        box_end.set_timeout(POLL).map_err(io::Error::from)?;
        host_end.set_timeout(POLL).map_err(io::Error::from)?;
        let state = self.inner.box_.clone();
        *worker = Some(
            std::thread::Builder::new()
                .name("trigger-box-emulator".into())
                .spawn(move || serve(box_end, &state))?,
        );
        Ok(host_end)
    }

    /// A connector for
    /// [`SerialTriggerBox::with_connector`](super::SerialTriggerBox::with_connector) that
    /// reopens this box each time the driver reconnects.
    pub fn connector(&self) -> impl FnMut() -> io::Result<TTYPort> + Send + 'static {
        let emu = self.clone();
        move || emu.reopen()
    }

    /// Queues `fault` for the next request of command `on` (`None`: of any command).
    pub fn inject(&self, on: impl Into<Option<Command>>, fault: Fault) {
        lock(&self.inner.box_.model)
            .faults
            .push_back((on.into(), fault));
    }

    /// Faults injected and not yet applied.
    pub fn pending_faults(&self) -> usize {
        lock(&self.inner.box_.model).faults.len()
    }

    /// Edges the backend was asked to drive.
    pub fn fires(&self) -> u64 {
        self.inner.box_.fires.load(Ordering::SeqCst)
    }

    /// Requests of `cmd` received, answered or not.
    pub fn requests(&self, cmd: Command) -> u64 {
        self.inner.box_.requests[cmd.index()].load(Ordering::SeqCst)
    }

    /// The box time of every edge, in order.
    pub fn fire_log(&self) -> Vec<u64> {
        lock(&self.inner.box_.model).fire_log.clone()
    }

    pub fn is_armed(&self) -> bool {
        lock(&self.inner.box_.model).armed
    }

    /// The counter now.
    pub fn box_time_us(&self) -> u64 {
        self.inner.box_.counter_at(Instant::now())
    }

    /// The counter at `t` (before start-up too, down to the offset).
    pub fn box_time_of(&self, t: Instant) -> u64 {
        self.inner.box_.counter_at(t)
    }
}

impl Drop for Inner {
    fn drop(&mut self) {
        self.box_.stop.store(true, Ordering::SeqCst);
        if let Some(w) = lock(&self.worker).take() {
            let _ = w.join();
        }
    }
}

impl BoxCore {
    fn counter_at(&self, t: Instant) -> u64 {
        let since = match t.checked_duration_since(self.start) {
            Some(d) => d.as_secs_f64(),
            None => -self.start.duration_since(t).as_secs_f64(),
        };
        let us = self.config.counter_offset_us as f64 + since * 1e6 * self.config.counter_rate;
        us.max(0.0) as u64
    }

    /// Answers one request line.
    fn handle(&self, line: &[u8]) -> Action {
        let text = String::from_utf8_lossy(line);
        let text = text.trim();
        if text.is_empty() {
            return Action::Silent;
        }
        let Some(cmd) = Command::parse(text) else {
            let msg = format!("UNKNOWN COMMAND {}", escape(text.as_bytes()));
            return Action::Send(line_bytes(&encode_error(codes::UNKNOWN_COMMAND, &msg)));
        };
        self.requests[cmd.index()].fetch_add(1, Ordering::SeqCst);
        let fault = {
            let mut m = lock(&self.model);
            let at = m
                .faults
                .iter()
                .position(|(on, _)| on.is_none_or(|c| c == cmd));
            at.and_then(|i| m.faults.remove(i)).map(|(_, f)| f)
        };
        match fault {
            Some(Fault::Error { code, text }) => {
                Action::Send(line_bytes(&encode_error(code, &text)))
            }
            Some(Fault::ClosePort) => Action::Close,
            Some(Fault::NoReply) => {
                self.execute(cmd);
                Action::Silent
            }
            Some(Fault::GarbageInstead(g)) => {
                self.execute(cmd);
                Action::Send(g)
            }
            Some(Fault::GarbageBefore(mut g)) => {
                g.extend(self.execute(cmd));
                Action::Send(g)
            }
            None => Action::Send(self.execute(cmd)),
        }
    }

    /// Carries out `cmd` and returns its reply line.
    fn execute(&self, cmd: Command) -> Vec<u8> {
        let reply = match cmd {
            Command::Id => Reply::Id(self.config.identity.clone()),
            Command::Arm => {
                lock(&self.model).armed = true;
                Reply::Armed
            }
            Command::Time => Reply::Time {
                t_us: self.counter_at(Instant::now()),
            },
            Command::Status => Reply::Status(if lock(&self.model).armed {
                BoxState::Armed
            } else {
                BoxState::Idle
            }),
            Command::Fire => {
                if !lock(&self.model).armed {
                    return line_bytes(&encode_error(codes::NOT_ARMED, "NOT ARMED"));
                }
                self.fires.fetch_add(1, Ordering::SeqCst);
                let edge = lock(&self.backend).fire();
                match edge {
                    Ok(t) => {
                        let t_us = self.counter_at(t);
                        let mut m = lock(&self.model);
                        m.armed = false;
                        m.fire_log.push(t_us);
                        Reply::Fired { t_us }
                    }
                    Err(e) => {
                        let msg = format!("FIRE FAULT {}", escape(e.message.as_bytes()));
                        return line_bytes(&encode_error(codes::FIRE_FAULT, &msg));
                    }
                }
            }
        };
        line_bytes(&reply.encode())
    }
}

/// Serves requests on `port` until told to stop, the host closes its end, or a fault closes
/// the box's.
fn serve(mut port: TTYPort, state: &BoxCore) {
    let mut buf = Vec::new();
    let mut chunk = [0u8; 128];
    let mut overlong = false;
    while !state.stop.load(Ordering::SeqCst) {
        match port.read(&mut chunk) {
            Ok(0) => return,
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
            Err(e) if matches!(e.kind(), ErrorKind::TimedOut | ErrorKind::WouldBlock) => continue,
            Err(e) if e.kind() == ErrorKind::Interrupted => continue,
            // The host end is closed.
            Err(_) => return,
        }
        while let Some(i) = buf.iter().position(|&b| b == b'\n') {
            let line: Vec<u8> = buf.drain(..=i).collect();
            let action = if std::mem::take(&mut overlong) || line.len() > MAX_REQUEST + 1 {
                Action::Send(line_bytes(&encode_error(
                    codes::LINE_TOO_LONG,
                    "LINE TOO LONG",
                )))
            } else {
                state.handle(&line)
            };
            match action {
                Action::Send(bytes) => {
                    if port.write_all(&bytes).is_err() {
                        return;
                    }
                }
                Action::Silent => {}
                Action::Close => return,
            }
        }
        if buf.len() > MAX_REQUEST {
            buf.clear();
            overlong = true;
        }
    }
}

fn line_bytes(line: &str) -> Vec<u8> {
    let mut v = Vec::with_capacity(line.len() + 1);
    v.extend_from_slice(line.as_bytes());
    v.push(b'\n');
    v
}

fn lock<T: ?Sized>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}
