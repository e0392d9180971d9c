//! The trigger box as the rig sees it: a [`CameraTrigger`] over the line protocol.

use super::clock::{Anchor, ClockMap, ClockSample};
use super::config::TriggerBoxConfig;
use super::protocol::{BoxState, Command, Reply, ReplyError, parse_reply};
use super::transport::{LineTransport, LinkError, LinkHandle, Port};
use crate::camera::CameraTrigger;
use crate::error::{DriverError, ErrorKind, Instrument, Result};
use crate::units::RigTime;
use std::io;
use std::sync::{Mutex, PoisonError};
use std::time::{Duration, Instant};

/// How long a read of the opened serial port waits for a byte before the port thread checks
/// its deadline again: the resolution of the request deadlines.
const READ_POLL: Duration = Duration::from_millis(10);

/// Opens a fresh port: the first connection and every reconnection after the link dropped.
type Connector = Box<dyn FnMut() -> io::Result<Box<dyn Port>> + Send>;

/// One fire as the box reported it and as it was mapped.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FireRecord {
    /// The box counter at the edge.
    pub box_us: u64,
    /// The edge in rig time, as [`CameraTrigger::fire`] returned it.
    pub rig: RigTime,
    /// Bound on the mapping error of `rig`, seconds (see [`ClockMap::uncertainty`]).
    pub uncertainty: f64,
}

/// A reply with the host instants that bracket it.
struct Answer {
    reply: Reply,
    sent: Instant,
    received: Instant,
}

struct Link {
    transport: LineTransport,
    connect: Connector,
}

/// The microcontroller trigger box on a serial port.
///
/// Every constructor checks the box answers `ID?` and establishes the clock map before
/// returning, so a rig with a dead or wrong port fails at start-up, not at the first trigger.
pub struct SerialTriggerBox {
    link: Mutex<Link>,
    config: TriggerBoxConfig,
    epoch: Instant,
    identity: String,
    clock: ClockMap,
    last_fire: Option<FireRecord>,
}

impl std::fmt::Debug for SerialTriggerBox {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SerialTriggerBox")
            .field("port", &self.config.port)
            .field("identity", &self.identity)
            .field("clock", &self.clock)
            .finish_non_exhaustive()
    }
}

impl SerialTriggerBox {
    /// Opens `config.port` (8N1 at `config.baud`); a dropped link reopens it. `epoch` is the
    /// rig clock's epoch: rig time t is the instant `epoch + t`.
    pub async fn open(config: TriggerBoxConfig, epoch: Instant) -> Result<SerialTriggerBox> {
        let path = config.port.clone();
        let baud = config.baud;
        let connect = move || -> io::Result<Box<dyn Port>> {
            let port = serialport::new(&path, baud)
                .data_bits(serialport::DataBits::Eight)
                .parity(serialport::Parity::None)
                .stop_bits(serialport::StopBits::One)
                .flow_control(serialport::FlowControl::None)
                .timeout(READ_POLL)
                .open()
                .map_err(|e| io::Error::other(format!("{path}: {e}")))?;
            Ok(Box::new(port))
        };
        SerialTriggerBox::with_connector(connect, config, epoch).await
    }

    /// Talks over an already open port (a pseudo-terminal in tests). It cannot be reopened: a
    /// dropped link stays down. The port's reads must time out (see
    /// [the transport](super::transport)).
    pub async fn with_port<P: Port + 'static>(
        port: P,
        config: TriggerBoxConfig,
        epoch: Instant,
    ) -> Result<SerialTriggerBox> {
        let mut port = Some(port);
        let connect = move || -> io::Result<Box<dyn Port>> {
            match port.take() {
                Some(p) => Ok(Box::new(p)),
                None => Err(io::Error::new(
                    io::ErrorKind::NotConnected,
                    "this port was given open and cannot be reopened",
                )),
            }
        };
        SerialTriggerBox::with_connector(connect, config, epoch).await
    }

    /// Talks over ports from `connect`, called once now and again after each dropped link.
    pub async fn with_connector<F, P>(
        mut connect: F,
        config: TriggerBoxConfig,
        epoch: Instant,
    ) -> Result<SerialTriggerBox>
    where
        F: FnMut() -> io::Result<P> + Send + 'static,
        P: Port + 'static,
    {
        config
            .validate()
            .map_err(|e| err(ErrorKind::OutOfRange, e.to_string()))?;
        let mut connect: Connector = Box::new(move || connect().map(|p| Box::new(p) as _));
        let transport = spawn(&mut connect)?;
        let mut tbox = SerialTriggerBox {
            link: Mutex::new(Link { transport, connect }),
            config,
            epoch,
            identity: String::new(),
            // Replaced below, before anyone can use it.
            clock: ClockMap::new(Anchor {
                box_us: 0,
                rig: 0.0,
                error: f64::INFINITY,
            }),
            last_fire: None,
        };
        tbox.identify().await?;
        tbox.clock = ClockMap::new(tbox.clock_round().await?);
        Ok(tbox)
    }

    /// Asks `ID?` again and returns the identity.
    pub async fn identify(&mut self) -> Result<&str> {
        let a = self.query(Command::Id).await?;
        if let Reply::Id(id) = a.reply {
            self.identity = id;
        }
        Ok(&self.identity)
    }

    /// The identity the box gave when last asked.
    pub fn identity(&self) -> &str {
        &self.identity
    }

    pub async fn status(&mut self) -> Result<BoxState> {
        match self.query(Command::Status).await?.reply {
            Reply::Status(s) => Ok(s),
            other => Err(unexpected(Command::Status, &other)),
        }
    }

    /// Arms the box (a no-op on an armed one).
    pub async fn arm(&mut self) -> Result<()> {
        self.query(Command::Arm).await.map(|_| ())
    }

    /// Refreshes the clock map with a round of `TIME?` exchanges.
    pub async fn sync_clock(&mut self) -> Result<&ClockMap> {
        let anchor = self.clock_round().await?;
        self.clock = self.clock.refine(anchor);
        Ok(&self.clock)
    }

    /// The current box-to-rig clock map.
    pub fn clock_map(&self) -> &ClockMap {
        &self.clock
    }

    /// The last successful fire.
    pub fn last_fire(&self) -> Option<FireRecord> {
        self.last_fire
    }

    pub fn config(&self) -> &TriggerBoxConfig {
        &self.config
    }

    /// A round of `TIME?` exchanges, combined into one anchor.
    async fn clock_round(&self) -> Result<Anchor> {
        let mut samples = Vec::with_capacity(self.config.clock_samples as usize);
        for _ in 0..self.config.clock_samples {
            let a = self.query(Command::Time).await?;
            if let Reply::Time { t_us } = a.reply {
                samples.push(ClockSample {
                    box_us: t_us,
                    sent: a.sent,
                    received: a.received,
                });
            }
        }
        Anchor::from_round(&samples, self.epoch, self.clock.rate())
            .ok_or_else(|| err(ErrorKind::Protocol, "TIME?: no reading in the round"))
    }

    /// An idempotent request, retried with the configured backoff on a timeout or a dropped
    /// link (reconnecting first).
    async fn query(&self, cmd: Command) -> Result<Answer> {
        debug_assert!(cmd.is_idempotent());
        self.config
            .retry
            .run(
                || self.exchange(cmd, self.config.timeout),
                |e| {
                    let kind = e.kind;
                    async move {
                        if kind == ErrorKind::Disconnected {
                            self.reconnect()
                        } else {
                            Ok(())
                        }
                    }
                },
            )
            .await
    }

    /// One request and its parsed reply, no retry.
    async fn exchange(&self, cmd: Command, timeout: Duration) -> Result<Answer> {
        let link = self.handle();
        let ex = link
            .request(cmd.wire(), timeout)
            .await
            .map_err(|e| link_error(cmd, e))?;
        match parse_reply(cmd, &ex.line) {
            Ok(reply) => Ok(Answer {
                reply,
                sent: ex.sent,
                received: ex.received,
            }),
            Err(e) => {
                if !e.is_refusal() {
                    link.resync();
                }
                Err(reply_error(cmd, e))
            }
        }
    }

    fn handle(&self) -> LinkHandle {
        self.link
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .transport
            .handle()
    }

    fn reconnect(&self) -> Result<()> {
        let mut link = self.link.lock().unwrap_or_else(PoisonError::into_inner);
        tracing::info!(port = %self.config.port, "trigger box: reconnecting");
        link.transport = spawn(&mut link.connect)?;
        Ok(())
    }

    /// Arms when needed and fires once, returning the box's fire time.
    async fn fire_box(&mut self) -> Result<u64> {
        let not_fired = |e: DriverError| DriverError {
            message: format!("not fired: {}", e.message),
            ..e
        };
        if self.status().await.map_err(not_fired)? == BoxState::Idle {
            self.arm().await.map_err(not_fired)?;
        }
        match self
            .exchange(Command::Fire, self.config.fire_timeout)
            .await?
            .reply
        {
            Reply::Fired { t_us } => Ok(t_us),
            other => Err(unexpected(Command::Fire, &other)),
        }
    }
}

impl CameraTrigger for SerialTriggerBox {
    /// Arms the box if it is idle, fires once (never retried: a repeated `FIRE` would be a
    /// second trigger), then refreshes the clock map so that the edge is mapped through an
    /// anchor taken milliseconds after it. Should that refresh fail, the previous map is used
    /// and the wider uncertainty is in [`SerialTriggerBox::last_fire`]. An error whose message
    /// starts with "not fired" was raised before `FIRE` was sent.
    async fn fire(&mut self) -> Result<RigTime> {
        let box_us = self.fire_box().await?;
        if let Err(e) = self.sync_clock().await {
            tracing::warn!(error = %e, "trigger box: clock refresh after FIRE failed");
        }
        let rig = self.clock.rig_time(box_us);
        let uncertainty = self.clock.uncertainty(box_us);
        self.last_fire = Some(FireRecord {
            box_us,
            rig,
            uncertainty,
        });
        tracing::debug!(box_us, %rig, uncertainty, "trigger box fired");
        Ok(rig)
    }
}

fn spawn(connect: &mut Connector) -> Result<LineTransport> {
    let port = connect().map_err(|e| {
        err(
            ErrorKind::Disconnected,
            format!("cannot open the port: {e}"),
        )
    })?;
    LineTransport::spawn(port).map_err(|e| {
        err(
            ErrorKind::Disconnected,
            format!("cannot start the port thread: {e}"),
        )
    })
}

fn err(kind: ErrorKind, message: impl Into<String>) -> DriverError {
    DriverError::new(Instrument::CameraTrigger, kind, message)
}

fn link_error(cmd: Command, e: LinkError) -> DriverError {
    let kind = match e {
        LinkError::Timeout { .. } => ErrorKind::Timeout,
        LinkError::Disconnected(_) | LinkError::Closed => ErrorKind::Disconnected,
        LinkError::Garbage { .. } => ErrorKind::Protocol,
    };
    let may_have_fired = cmd == Command::Fire
        && !matches!(
            e,
            LinkError::Timeout { sent: false, .. } | LinkError::Closed
        );
    let note = if may_have_fired { MAY_HAVE_FIRED } else { "" };
    err(kind, format!("{cmd}: {e}{note}"))
}

fn reply_error(cmd: Command, e: ReplyError) -> DriverError {
    if e.is_refusal() {
        return err(ErrorKind::Rejected, format!("{cmd}: {e}"));
    }
    // An unreadable answer to FIRE does not say the edge did not happen.
    let note = if cmd == Command::Fire {
        MAY_HAVE_FIRED
    } else {
        ""
    };
    err(ErrorKind::Protocol, format!("{cmd}: {e}{note}"))
}

const MAY_HAVE_FIRED: &str = "; the box may have fired, FIRE is not retried";

fn unexpected(cmd: Command, reply: &Reply) -> DriverError {
    err(
        ErrorKind::Protocol,
        format!("{cmd}: unexpected reply \"{}\"", reply.encode()),
    )
}
