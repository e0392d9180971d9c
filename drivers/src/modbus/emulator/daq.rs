//! [`DaqEmulator`]: a LabJack T7-style DAQ on Modbus TCP. Analog input `n` is the float32
//! (volts, high word first) at registers `2n`, `2n+1`, served by function 4 and function 3
//! alike as the T7 does, its value computed when the request arrives from an
//! [`AnalogSource`].

use crate::modbus::emulator::server::{Handler, TcpServer, serve_tcp};
use crate::modbus::emulator::wire::Wire;
use crate::modbus::link::BoxFuture;
use crate::modbus::map::WordOrder;
use std::io;
use std::net::SocketAddr;
use std::sync::Arc;
use tokio::time::Instant;
use tokio_modbus::{ExceptionCode, Request, Response};

/// The voltage on each analog input, sampled at the instant of the call. The simulation
/// implements it as sensitivity × Gamma(t) sin(omega t) per axis.
pub trait AnalogSource: Send + Sync + 'static {
    fn volts(&self, channel: u16) -> f64;
}

/// One channel of a [`SineSource`]: offset + amplitude sin(2 pi frequency t + phase).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sine {
    /// Volts.
    pub amplitude: f64,
    /// Hz.
    pub frequency: f64,
    /// Radians.
    pub phase: f64,
    /// Volts.
    pub offset: f64,
}

/// A test source: a sine per channel on tokio's clock (so paused time works too), 0 V on the
/// channels not given.
#[derive(Debug, Clone)]
pub struct SineSource {
    epoch: Instant,
    channels: Vec<(u16, Sine)>,
}

impl SineSource {
    /// A source whose time zero is now.
    pub fn new() -> Self {
        SineSource {
            epoch: Instant::now(),
            channels: Vec::new(),
        }
    }

    /// Puts `sine` on `channel`.
    pub fn channel(mut self, channel: u16, sine: Sine) -> Self {
        self.channels.retain(|(c, _)| *c != channel);
        self.channels.push((channel, sine));
        self
    }
}

impl Default for SineSource {
    fn default() -> Self {
        Self::new()
    }
}

impl AnalogSource for SineSource {
    fn volts(&self, channel: u16) -> f64 {
        let t = self.epoch.elapsed().as_secs_f64();
        self.channels
            .iter()
            .find(|(c, _)| *c == channel)
            .map_or(0.0, |(_, s)| {
                s.offset + s.amplitude * (std::f64::consts::TAU * s.frequency * t + s.phase).sin()
            })
    }
}

/// How the emulated DAQ is built.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DaqEmulatorConfig {
    /// Analog inputs AIN0 .. AIN(channels-1) (the T7 has 14).
    pub channels: u16,
}

impl Default for DaqEmulatorConfig {
    fn default() -> Self {
        DaqEmulatorConfig { channels: 14 }
    }
}

struct Daq {
    source: Arc<dyn AnalogSource>,
    channels: u16,
}

impl Daq {
    fn read(&self, address: u16, count: u16) -> Result<Vec<u16>, ExceptionCode> {
        // Whole floats only, within the inputs that exist.
        let end = u32::from(address) + u32::from(count);
        if count == 0 || count > 125 {
            return Err(ExceptionCode::IllegalDataValue);
        }
        if !address.is_multiple_of(2)
            || !count.is_multiple_of(2)
            || end > 2 * u32::from(self.channels)
        {
            return Err(ExceptionCode::IllegalDataAddress);
        }
        Ok((address / 2..(end / 2) as u16)
            .flat_map(|ch| WordOrder::HighFirst.encode(self.source.volts(ch) as f32))
            .collect())
    }
}

impl Handler for Daq {
    fn handle(
        self: Arc<Self>,
        request: Request<'static>,
    ) -> BoxFuture<'static, Result<Response, ExceptionCode>> {
        let reply = match request {
            Request::ReadInputRegisters(a, n) => self.read(a, n).map(Response::ReadInputRegisters),
            Request::ReadHoldingRegisters(a, n) => {
                self.read(a, n).map(Response::ReadHoldingRegisters)
            }
            Request::WriteSingleRegister(..) | Request::WriteMultipleRegisters(..) => {
                Err(ExceptionCode::IllegalDataAddress)
            }
            _ => Err(ExceptionCode::IllegalFunction),
        };
        Box::pin(std::future::ready(reply))
    }
}

/// An emulated DAQ serving Modbus TCP on a local port.
#[derive(Debug)]
pub struct DaqEmulator {
    wire: Arc<Wire>,
    server: TcpServer,
}

impl DaqEmulator {
    /// Serves on 127.0.0.1 at a free port ([`Self::address`]).
    pub async fn start(
        source: Arc<dyn AnalogSource>,
        config: DaqEmulatorConfig,
    ) -> io::Result<Self> {
        Self::bind(SocketAddr::from(([127, 0, 0, 1], 0)), source, config).await
    }

    /// Serves on `address`.
    pub async fn bind(
        address: SocketAddr,
        source: Arc<dyn AnalogSource>,
        config: DaqEmulatorConfig,
    ) -> io::Result<Self> {
        let wire = Arc::new(Wire::default());
        let daq = Arc::new(Daq {
            source,
            channels: config.channels,
        });
        let server = serve_tcp(address, wire.clone(), daq).await?;
        Ok(DaqEmulator { wire, server })
    }

    pub fn address(&self) -> SocketAddr {
        self.server.address
    }

    /// Its wire: fault injection and the log of requests.
    pub fn wire(&self) -> &Wire {
        &self.wire
    }
}
