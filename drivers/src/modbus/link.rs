//! The transport layer: how a driver (re)opens its Modbus connection, bounds every request by
//! a deadline, and turns what tokio-modbus reports into the rig's [`ErrorKind`]s.
//!
//! A link owns at most one client context. Any request that failed for a transport reason
//! (a timeout, an I/O error, a reply that did not match) drops the context, and the next
//! request reconnects: after a timeout the late reply may still arrive, and on a reused
//! connection it would be taken for the answer to the next request.

use crate::error::{DriverError, ErrorKind, Instrument, Result};
use crate::retry::Backoff;
use std::fmt;
use std::future::Future;
use std::io;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::{Arc, Mutex as StdMutex};
use std::time::Duration;
use tokio::io::{AsyncRead, AsyncWrite};
use tokio::sync::Mutex;
use tokio::time::Instant;
use tokio_modbus::client::{Client, Context};
use tokio_modbus::{ExceptionCode, Request, Response, Slave};

/// A boxed future, for the object-safe [`Connect`].
pub type BoxFuture<'a, T> = Pin<Box<dyn Future<Output = T> + Send + 'a>>;

/// Opens a fresh client connection to one device. A driver's link calls it on its first request and
/// after every transport failure, so reconnection is the connector's whole job.
pub trait Connect: Send + Sync + 'static {
    fn connect(&self) -> BoxFuture<'_, io::Result<Context>>;

    /// "tcp 10.0.0.5:502 unit 1", for messages.
    fn describe(&self) -> String;
}

/// Modbus TCP to one unit behind an address.
#[derive(Debug, Clone, Copy)]
pub struct TcpConnector {
    pub address: SocketAddr,
    pub unit_id: u8,
}

impl Connect for TcpConnector {
    fn connect(&self) -> BoxFuture<'_, io::Result<Context>> {
        Box::pin(async move {
            let stream = tokio::net::TcpStream::connect(self.address).await?;
            // One small request, one small reply: never wait for Nagle to fill a segment.
            stream.set_nodelay(true)?;
            Ok(tokio_modbus::client::tcp::attach_slave(
                stream,
                Slave(self.unit_id),
            ))
        })
    }

    fn describe(&self) -> String {
        format!("tcp {} unit {}", self.address, self.unit_id)
    }
}

/// A byte stream a Modbus RTU client can run over: a serial port bridge, a TCP-to-serial
/// converter, or an in-memory pipe in tests.
pub trait RtuTransport: AsyncRead + AsyncWrite + Unpin + Send + 'static {}
impl<T: AsyncRead + AsyncWrite + Unpin + Send + 'static> RtuTransport for T {}

type OpenRtu = dyn Fn() -> BoxFuture<'static, io::Result<Box<dyn RtuTransport>>> + Send + Sync;

/// Modbus RTU to one unit over a byte stream.
///
/// RTU has no transaction ids, so a link that lost track of a reply must start over on a fresh
/// stream: [`RtuConnector::new`] reopens it on every reconnect; [`RtuConnector::once`] takes a
/// single stream and reports `Disconnected` once that one is given up.
pub struct RtuConnector {
    open: Box<OpenRtu>,
    unit_id: u8,
    label: String,
}

impl RtuConnector {
    /// Opens the stream with `open` on every (re)connect.
    pub fn new<F, Fut, T>(unit_id: u8, label: impl Into<String>, open: F) -> Self
    where
        F: Fn() -> Fut + Send + Sync + 'static,
        Fut: Future<Output = io::Result<T>> + Send + 'static,
        T: RtuTransport,
    {
        RtuConnector {
            open: Box::new(move || {
                let fut = open();
                Box::pin(async move { fut.await.map(|t| Box::new(t) as Box<dyn RtuTransport>) })
            }),
            unit_id,
            label: label.into(),
        }
    }

    /// Uses `transport` for the first connection and cannot reconnect.
    pub fn once<T: RtuTransport>(unit_id: u8, label: impl Into<String>, transport: T) -> Self {
        let slot = Arc::new(StdMutex::new(Some(
            Box::new(transport) as Box<dyn RtuTransport>
        )));
        RtuConnector {
            open: Box::new(move || {
                let taken = slot.lock().unwrap_or_else(|p| p.into_inner()).take();
                Box::pin(async move {
                    taken.ok_or_else(|| {
                        io::Error::new(
                            io::ErrorKind::NotConnected,
                            "the RTU stream was handed over once and cannot be reopened",
                        )
                    })
                })
            }),
            unit_id,
            label: label.into(),
        }
    }
}

impl fmt::Debug for RtuConnector {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.describe())
    }
}

impl Connect for RtuConnector {
    fn connect(&self) -> BoxFuture<'_, io::Result<Context>> {
        let opening = (self.open)();
        let slave = Slave(self.unit_id);
        Box::pin(async move {
            let transport = opening.await?;
            Ok(tokio_modbus::client::rtu::attach_slave(transport, slave))
        })
    }

    fn describe(&self) -> String {
        format!("rtu {} unit {}", self.label, self.unit_id)
    }
}

/// What one request is, for messages: "write gamma setpoint (holding registers 0-1)".
pub(crate) type What<'a> = &'a str;

/// One device's connection, reopened on demand.
pub(crate) struct Link {
    connector: Arc<dyn Connect>,
    context: Option<Context>,
    /// Set while a request is on the wire. Still set when the next request starts, it means
    /// the previous caller was cancelled mid-request: its reply may yet arrive, so the
    /// connection is not reused.
    in_flight: bool,
    timeout: Duration,
    instrument: Instrument,
}

impl Link {
    pub(crate) fn new(
        connector: Arc<dyn Connect>,
        timeout: Duration,
        instrument: Instrument,
    ) -> Self {
        Link {
            connector,
            context: None,
            in_flight: false,
            timeout,
            instrument,
        }
    }

    fn err(&self, kind: ErrorKind, message: String) -> DriverError {
        DriverError::new(self.instrument, kind, message)
    }

    /// Connects now if not connected.
    pub(crate) async fn ensure_connected(&mut self) -> Result<()> {
        if self.in_flight {
            self.context = None;
            self.in_flight = false;
        }
        if self.context.is_some() {
            return Ok(());
        }
        let who = self.connector.describe();
        match tokio::time::timeout(self.timeout, self.connector.connect()).await {
            Ok(Ok(ctx)) => {
                tracing::debug!(device = %who, "modbus connected");
                self.context = Some(ctx);
                Ok(())
            }
            Ok(Err(e)) => Err(self.err(
                ErrorKind::Disconnected,
                format!("cannot connect to {who}: {e}"),
            )),
            Err(_) => Err(self.err(
                ErrorKind::Timeout,
                format!("no connection to {who} within {:?}", self.timeout),
            )),
        }
    }

    /// Sends one request and waits at most the link timeout for its reply. Returns the
    /// instant the request was handed to the transport with the reply: nothing the request
    /// causes can happen before it.
    pub(crate) async fn call(
        &mut self,
        request: &Request<'static>,
        what: What<'_>,
    ) -> Result<(Response, Instant)> {
        self.ensure_connected().await?;
        let timeout = self.timeout;
        let Some(ctx) = self.context.as_mut() else {
            unreachable!("connected just above")
        };
        self.in_flight = true;
        let sent = Instant::now();
        let outcome = tokio::time::timeout(timeout, ctx.call(request.clone())).await;
        self.in_flight = false;
        let who = self.connector.describe();
        match outcome {
            Ok(Ok(Ok(response))) => Ok((response, sent)),
            Ok(Ok(Err(code))) => Err(self.err(
                ErrorKind::Rejected,
                format!("{who} refused to {what}: {}", describe_exception(code)),
            )),
            Ok(Err(tokio_modbus::Error::Transport(e))) => {
                self.context = None;
                Err(self.err(
                    ErrorKind::Disconnected,
                    format!("link to {who} lost during {what}: {e}"),
                ))
            }
            Ok(Err(tokio_modbus::Error::Protocol(e))) => {
                self.context = None;
                Err(self.err(
                    ErrorKind::Protocol,
                    format!("unexpected reply from {who} to {what}: {e}"),
                ))
            }
            Err(_) => {
                self.context = None;
                Err(self.err(
                    ErrorKind::Timeout,
                    format!("no reply from {who} to {what} within {timeout:?}"),
                ))
            }
        }
    }
}

/// "exception 0x02 illegal data address: ..." with what it usually means for a register map.
pub fn describe_exception(code: ExceptionCode) -> String {
    let n = u8::from(code);
    let meaning = match code {
        ExceptionCode::IllegalFunction => {
            "illegal function (the device does not support this function code)"
        }
        ExceptionCode::IllegalDataAddress => {
            "illegal data address (no such register: the register map does not match the device)"
        }
        ExceptionCode::IllegalDataValue => "illegal data value (the device refused the value)",
        ExceptionCode::ServerDeviceFailure => {
            "server device failure (the device could not carry out the request)"
        }
        ExceptionCode::Acknowledge => "acknowledge (accepted, still processing)",
        ExceptionCode::ServerDeviceBusy => "server device busy",
        ExceptionCode::MemoryParityError => "memory parity error",
        ExceptionCode::GatewayPathUnavailable => "gateway path unavailable",
        ExceptionCode::GatewayTargetDevice => "gateway target device failed to respond",
        ExceptionCode::Custom(_) => "non-standard exception",
    };
    format!("exception 0x{n:02X} {meaning}")
}

/// A link shared by a driver and its background tasks (the heartbeat), one request at a time.
pub(crate) type SharedLink = Arc<Mutex<Link>>;

/// Sends a request that is safe to repeat (a read, or a write of an absolute value), retrying
/// transient failures with `backoff`. The lock is taken per try so that the heartbeat goes on
/// between tries; a reconnect happens in the next try's [`Link::call`].
pub(crate) async fn call_idempotent(
    link: &SharedLink,
    backoff: &Backoff,
    request: Request<'static>,
    what: What<'_>,
) -> Result<(Response, Instant)> {
    backoff
        .run(
            || async { link.lock().await.call(&request, what).await },
            |_| async { Ok(()) },
        )
        .await
}
