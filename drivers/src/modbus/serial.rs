//! A serial port as an async byte stream for Modbus RTU.
//!
//! `serialport` has no async API (and tokio-serial is not in this build), so the port is
//! bridged to a [`tokio::io::DuplexStream`] by two blocking threads: one reads the port (with
//! a short read timeout, so it notices when the stream is dropped) and writes into the pipe,
//! the other reads the pipe and writes the port. The RTU client on the pipe never knows.
//! Dropping the stream ends both threads within one read timeout; a port error ends the
//! stream, which the driver sees as `Disconnected`, and [`RtuConnector::serial`] reopens the
//! port on the next request.

use crate::modbus::link::RtuConnector;
use serde::{Deserialize, Serialize};
use std::io::{self, Read, Write};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;
use tokio::io::{AsyncReadExt, AsyncWriteExt, DuplexStream};

/// How often the port reader looks up from a quiet line to see whether the stream is gone.
pub const POLL: Duration = Duration::from_millis(50);

/// Parity of the serial line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Parity {
    None,
    /// The Modbus serial-line default.
    #[default]
    Even,
    Odd,
}

/// TOML `serial = { path = "/dev/ttyUSB0", baud_rate = 19200, parity = "even", stop_bits = 1 }`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SerialConfig {
    pub path: String,
    /// Default 19200, the Modbus serial-line default.
    #[serde(default = "default_baud")]
    pub baud_rate: u32,
    /// Default even.
    #[serde(default)]
    pub parity: Parity,
    /// 1 or 2 (default 1).
    #[serde(default = "default_stop_bits")]
    pub stop_bits: u8,
}

fn default_baud() -> u32 {
    19200
}
fn default_stop_bits() -> u8 {
    1
}

/// Opens the port 8 data bits, with the configured parity and stop bits, and bridges it.
/// Must be called within a tokio runtime.
pub fn open_serial(config: &SerialConfig) -> io::Result<DuplexStream> {
    let parity = match config.parity {
        Parity::None => serialport::Parity::None,
        Parity::Even => serialport::Parity::Even,
        Parity::Odd => serialport::Parity::Odd,
    };
    let stop_bits = match config.stop_bits {
        1 => serialport::StopBits::One,
        2 => serialport::StopBits::Two,
        n => {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                format!("{n} stop bits: a serial line has 1 or 2"),
            ));
        }
    };
    let port = serialport::new(&config.path, config.baud_rate)
        .data_bits(serialport::DataBits::Eight)
        .parity(parity)
        .stop_bits(stop_bits)
        .timeout(POLL)
        .open()?;
    let reader = port.try_clone()?;
    bridge(reader, port)
}

/// Bridges a blocking reader and writer (the two handles of one port) to an async stream.
/// `reader` should time out (`TimedOut`/`WouldBlock`) now and then on a quiet line, so that
/// its thread notices when the stream has been dropped. Must be called within a tokio runtime.
pub fn bridge<R, W>(mut reader: R, mut writer: W) -> io::Result<DuplexStream>
where
    R: Read + Send + 'static,
    W: Write + Send + 'static,
{
    let handle = tokio::runtime::Handle::try_current()
        .map_err(|e| io::Error::other(format!("a serial bridge needs a tokio runtime: {e}")))?;
    let (ours, theirs) = tokio::io::duplex(1024);
    let (mut from_client, mut to_client) = tokio::io::split(ours);
    let closed = Arc::new(AtomicBool::new(false));

    let (rx_handle, rx_closed) = (handle.clone(), closed.clone());
    std::thread::Builder::new()
        .name("modbus-serial-rx".into())
        .spawn(move || {
            let mut buf = [0u8; 256];
            while !rx_closed.load(Ordering::SeqCst) {
                match reader.read(&mut buf) {
                    Ok(0) => break,
                    Ok(n) => {
                        if rx_handle.block_on(to_client.write_all(&buf[..n])).is_err() {
                            break;
                        }
                    }
                    Err(e)
                        if matches!(
                            e.kind(),
                            io::ErrorKind::TimedOut
                                | io::ErrorKind::WouldBlock
                                | io::ErrorKind::Interrupted
                        ) => {}
                    Err(e) => {
                        tracing::warn!(error = %e, "serial port read failed");
                        break;
                    }
                }
            }
            rx_closed.store(true, Ordering::SeqCst);
        })?;

    std::thread::Builder::new()
        .name("modbus-serial-tx".into())
        .spawn(move || {
            let mut buf = [0u8; 256];
            loop {
                match handle.block_on(from_client.read(&mut buf)) {
                    Ok(0) | Err(_) => break,
                    Ok(n) => {
                        if let Err(e) = writer.write_all(&buf[..n]).and_then(|()| writer.flush()) {
                            tracing::warn!(error = %e, "serial port write failed");
                            break;
                        }
                    }
                }
            }
            closed.store(true, Ordering::SeqCst);
        })?;
    Ok(theirs)
}

impl RtuConnector {
    /// Modbus RTU on a serial port, reopened on every reconnect.
    pub fn serial(unit_id: u8, config: SerialConfig) -> Self {
        let label = config.path.clone();
        RtuConnector::new(unit_id, label, move || {
            let opened = open_serial(&config);
            async move { opened }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn serial_config_defaults_are_the_modbus_line_defaults() {
        let c: SerialConfig = toml::from_str("path = \"/dev/ttyUSB0\"").unwrap();
        assert_eq!(c.baud_rate, 19200);
        assert_eq!(c.parity, Parity::Even);
        assert_eq!(c.stop_bits, 1);
        assert!(toml::from_str::<SerialConfig>("path = \"x\"\nbaud = 9600").is_err());
    }

    #[tokio::test]
    async fn a_missing_port_is_an_error_not_a_hang() {
        let c = SerialConfig {
            path: "/dev/does-not-exist-kovacs".into(),
            baud_rate: 19200,
            parity: Parity::Even,
            stop_bits: 1,
        };
        assert!(open_serial(&c).is_err());
    }
}
