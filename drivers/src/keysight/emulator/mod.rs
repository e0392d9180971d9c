//! A DSOX2024A at the SCPI level, over TCP, in front of any [`Oscilloscope`]: the simulated
//! rig's scope served to the real driver (`kovacsd emulate`), and the test bench of the
//! driver.
//!
//! The backend is any `Oscilloscope` implementation. On `:SINGle` or `:DIGitize` the emulator
//! calls its `arm(range)` (the timebase range), reports the trigger armed once that returns,
//! then calls `fetch` for both roles; the capture is complete when both have returned.
//! The backend's `fetch` therefore has to wait in real time for its span (a paced simulated
//! rig does), or the emulated capture completes at once. The trigger, the window and the
//! codes follow the settings the client sent, as described in [`record`].
//!
//! The scope state (settings, error queue, acquisition, record) outlives connections; one
//! connection is served at a time, and a new one replaces the previous (as a driver that
//! reconnects after a timeout expects: its old session may still be waiting on a reply that
//! never comes). Commands are one per line or separated by `;` (each with its full path).
//!
//! Command subset: `*IDN? *RST *CLS *OPC *OPC?`, `:SYSTem:ERRor?`,
//! `:OPERegister:CONDition?` (Run 8, Wait Trig 32), `:AER?`, `:SINGle`, `:DIGitize [chans]`,
//! `:STOP`, `:CHANnel<n>:{SCALe,OFFSet,PROBe,DISPlay}`,
//! `:TIMebase:{RANGe,POSition,REFerence,MODE}`, `:TRIGger:{MODE,SWEep}`,
//! `:TRIGger:EDGE:{SOURce,LEVel,SLOPe}`, `:ACQuire:TYPE NORMal`,
//! `:WAVeform:{SOURce,FORMat,BYTeorder,UNSigned,POINts,POINts:MODE,PREamble?,DATA?}`, with
//! their queries. An unknown header queues `-113,"Undefined header"` (and a query gets no
//! reply, as on the scope); a bad parameter `-224,"Illegal parameter value"`; data asked for
//! before a capture `-222,"Data out of range"`.

mod faults;
mod instrument;
mod parse;
pub mod record;

pub use faults::{Fault, Faults, Query};

use crate::oscilloscope::Oscilloscope;
use faults::Target;
use instrument::{Instrument, Outcome};
use parse::Unit;
use std::io;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use tokio::io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader};
use tokio::net::tcp::OwnedWriteHalf;
use tokio::net::{TcpListener, TcpStream, ToSocketAddrs};
use tokio::task::JoinHandle;

/// Longest command line read; a client sending more has lost its framing.
const MAX_LINE: u64 = 1 << 16;

/// How the emulated scope is wired.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct EmulatorOptions {
    /// The channel that carries the backend's drive signal. Default 1.
    pub drive_channel: u8,
    /// The channel that carries the backend's trigger line. Default 2.
    pub trigger_channel: u8,
    /// The `*IDN?` reply.
    pub identity: String,
}

impl Default for EmulatorOptions {
    fn default() -> Self {
        EmulatorOptions {
            drive_channel: 1,
            trigger_channel: 2,
            identity: "KEYSIGHT TECHNOLOGIES,DSO-X 2024A,EMULATOR,02.65.2021030800".into(),
        }
    }
}

/// The SCPI emulator.
#[derive(Debug)]
pub struct ScopeEmulator;

impl ScopeEmulator {
    /// Serves `backend` at `addr` (`"127.0.0.1:0"` for any free port) with the default
    /// wiring; returns the bound address and the handle that keeps the emulator alive.
    pub async fn bind<B: Oscilloscope + 'static>(
        addr: impl ToSocketAddrs,
        backend: B,
    ) -> io::Result<(SocketAddr, EmulatorHandle)> {
        ScopeEmulator::bind_with(addr, backend, EmulatorOptions::default()).await
    }

    /// [`ScopeEmulator::bind`] with explicit wiring.
    pub async fn bind_with<B: Oscilloscope + 'static>(
        addr: impl ToSocketAddrs,
        backend: B,
        options: EmulatorOptions,
    ) -> io::Result<(SocketAddr, EmulatorHandle)> {
        let valid = |c: u8| (1..=4).contains(&c);
        if !valid(options.drive_channel)
            || !valid(options.trigger_channel)
            || options.drive_channel == options.trigger_channel
        {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                "the drive and trigger channels must be two of 1 to 4",
            ));
        }
        let listener = TcpListener::bind(addr).await?;
        let local = listener.local_addr()?;
        let faults = Faults::default();
        let instrument = Arc::new(Instrument::new(Box::new(backend), options, faults.clone()));
        let server = tokio::spawn(accept(listener, instrument.clone()));
        tracing::info!(%local, "scope emulator listening");
        Ok((
            local,
            EmulatorHandle {
                local,
                faults,
                instrument,
                server,
            },
        ))
    }
}

/// A running emulator; dropping it stops the server, its connection and its acquisition.
pub struct EmulatorHandle {
    local: SocketAddr,
    faults: Faults,
    instrument: Arc<Instrument>,
    server: JoinHandle<()>,
}

impl std::fmt::Debug for EmulatorHandle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("EmulatorHandle")
            .field("local", &self.local)
            .finish_non_exhaustive()
    }
}

impl EmulatorHandle {
    pub fn local_addr(&self) -> SocketAddr {
        self.local
    }

    /// The faults to commit; plan them at any time.
    pub fn faults(&self) -> &Faults {
        &self.faults
    }

    /// Connections accepted so far.
    pub fn connections(&self) -> u64 {
        self.instrument.stats.connections.load(Ordering::Relaxed)
    }

    /// Acquisitions started so far (`:SINGle` and `:DIGitize`).
    pub fn captures(&self) -> u64 {
        self.instrument.stats.captures.load(Ordering::Relaxed)
    }

    /// Stops the emulator (as dropping the handle does).
    pub fn shutdown(self) {}
}

impl Drop for EmulatorHandle {
    fn drop(&mut self) {
        self.server.abort();
        self.instrument.shutdown();
    }
}

/// Stops what the server started when the server goes.
struct Serving {
    instrument: Arc<Instrument>,
    connection: Option<JoinHandle<()>>,
}

impl Drop for Serving {
    fn drop(&mut self) {
        if let Some(c) = self.connection.take() {
            c.abort();
        }
        self.instrument.shutdown();
    }
}

async fn accept(listener: TcpListener, instrument: Arc<Instrument>) {
    let mut serving = Serving {
        instrument,
        connection: None,
    };
    loop {
        match listener.accept().await {
            Ok((stream, peer)) => {
                let _ = stream.set_nodelay(true);
                let inst = serving.instrument.clone();
                inst.stats.connections.fetch_add(1, Ordering::Relaxed);
                tracing::debug!(%peer, "scope emulator: new connection");
                if let Some(previous) = serving
                    .connection
                    .replace(tokio::spawn(serve(inst, stream)))
                {
                    previous.abort();
                }
            }
            Err(e) => {
                // Out of descriptors and the like: wait rather than spin.
                tracing::warn!(error = %e, "scope emulator: accept failed");
                tokio::time::sleep(std::time::Duration::from_millis(10)).await;
            }
        }
    }
}

async fn serve(instrument: Arc<Instrument>, stream: TcpStream) {
    let (read, mut write) = stream.into_split();
    let mut read = BufReader::new(read);
    let mut line = Vec::new();
    loop {
        line.clear();
        match (&mut read)
            .take(MAX_LINE)
            .read_until(b'\n', &mut line)
            .await
        {
            Ok(0) | Err(_) => return,
            Ok(_) => {}
        }
        let text = String::from_utf8_lossy(&line).into_owned();
        for part in text.split(';') {
            let Some(unit) = Unit::parse(part) else {
                continue;
            };
            let outcome = instrument.execute(&unit);
            if !respond(&instrument, outcome, &mut write).await {
                let _ = write.shutdown().await;
                return;
            }
        }
    }
}

/// Sends what `outcome` calls for, committing any fault aimed at it; false closes the
/// connection.
async fn respond(instrument: &Instrument, outcome: Outcome, write: &mut OwnedWriteHalf) -> bool {
    match outcome {
        Outcome::Nothing => true,
        Outcome::Reply(query, text) => reply(instrument, query, &text, write).await,
        Outcome::Digitize => {
            instrument.until_stopped().await;
            true
        }
        Outcome::Opc => {
            instrument.operation_complete().await;
            reply(instrument, Some(Query::Opc), "1", write).await
        }
        Outcome::Block { data, width } => {
            if let Some(f) = instrument.faults.take(Target::Reply(Query::Data)) {
                return matches!(f, Fault::NoReply(_));
            }
            let header = |len: usize| format!("#8{len:08}").into_bytes();
            let message = match instrument.faults.take(Target::Block) {
                Some(Fault::DropMidBlock) => {
                    let mut m = header(data.len());
                    m.extend_from_slice(&data[..data.len() / 2]);
                    let _ = write.write_all(&m).await;
                    return false;
                }
                Some(Fault::MalformedBlockHeader) => {
                    let mut m = format!("#X{:08}", data.len()).into_bytes();
                    m.extend_from_slice(&data);
                    m
                }
                Some(Fault::TruncatedBlock) => {
                    let kept = data.len() / width / 2 * width;
                    let mut m = header(kept);
                    m.extend_from_slice(&data[..kept]);
                    m
                }
                _ => {
                    let mut m = header(data.len());
                    m.extend_from_slice(&data);
                    m
                }
            };
            let mut message = message;
            message.push(b'\n');
            write.write_all(&message).await.is_ok()
        }
    }
}

async fn reply(
    instrument: &Instrument,
    query: Option<Query>,
    text: &str,
    write: &mut OwnedWriteHalf,
) -> bool {
    if let Some(q) = query {
        match instrument.faults.take(Target::Reply(q)) {
            Some(Fault::NoReply(_)) => return true,
            Some(Fault::Hangup(_)) => return false,
            _ => {}
        }
    }
    let mut message = text.as_bytes().to_vec();
    message.push(b'\n');
    write.write_all(&message).await.is_ok()
}
