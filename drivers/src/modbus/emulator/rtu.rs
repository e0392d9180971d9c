//! A Modbus RTU server loop over any byte stream, for the emulators.
//!
//! tokio-modbus's own RTU server needs its `rtu-server` feature and a serial port, neither of
//! which this build has, so this is a small one: it frames requests of the functions the
//! emulators serve (1–6, 15, 16) by their length rules, checks the CRC, answers the frames
//! addressed to its unit, and stays silent on the others, on a bad CRC and on broadcasts, as
//! an RTU server must. Good enough to show the driver's RTU framing end to end over an
//! in-memory pipe; not a general RTU server (it resynchronizes by discarding its buffer
//! rather than by the 3.5-character silence a real line has).

use crate::modbus::emulator::server::{Handler, dispatch};
use crate::modbus::emulator::wire::Wire;
use std::sync::Arc;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt};
use tokio::task::JoinHandle;
use tokio_modbus::bytes::Bytes;
use tokio_modbus::{ExceptionCode, Request, Response};

/// CRC-16/MODBUS (reflected 0x8005, initial 0xFFFF), sent low byte first.
pub fn crc16(bytes: &[u8]) -> u16 {
    let mut crc = 0xFFFFu16;
    for &b in bytes {
        crc ^= u16::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xA001
            } else {
                crc >> 1
            };
        }
    }
    crc
}

/// The length of the request frame at the start of `buf` (address to CRC), if known yet.
/// `Some(None)`: a function this server cannot frame.
fn frame_len(buf: &[u8]) -> Option<Option<usize>> {
    let fc = *buf.get(1)?;
    Some(match fc {
        1..=6 => Some(8),
        15 | 16 => Some(9 + usize::from(*buf.get(6)?)),
        _ => None,
    })
}

fn encode_response(response: &Response) -> Option<Vec<u8>> {
    let mut pdu = vec![response.function_code().value()];
    match response {
        Response::ReadCoils(bits) | Response::ReadDiscreteInputs(bits) => {
            let mut packed = vec![0u8; bits.len().div_ceil(8)];
            for (i, &b) in bits.iter().enumerate() {
                if b {
                    packed[i / 8] |= 1 << (i % 8);
                }
            }
            pdu.push(packed.len() as u8);
            pdu.extend(packed);
        }
        Response::ReadHoldingRegisters(words) | Response::ReadInputRegisters(words) => {
            pdu.push((words.len() * 2) as u8);
            pdu.extend(words.iter().flat_map(|w| w.to_be_bytes()));
        }
        Response::WriteSingleCoil(a, on) => {
            pdu.extend(a.to_be_bytes());
            pdu.extend(if *on { [0xFF, 0x00] } else { [0x00, 0x00] });
        }
        Response::WriteSingleRegister(a, w) => {
            pdu.extend(a.to_be_bytes());
            pdu.extend(w.to_be_bytes());
        }
        Response::WriteMultipleCoils(a, n) | Response::WriteMultipleRegisters(a, n) => {
            pdu.extend(a.to_be_bytes());
            pdu.extend(n.to_be_bytes());
        }
        _ => return None,
    }
    Some(pdu)
}

fn frame(unit: u8, pdu: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(pdu.len() + 3);
    out.push(unit);
    out.extend_from_slice(pdu);
    let crc = crc16(&out);
    out.extend(crc.to_le_bytes());
    out
}

/// Serves `handler` as RTU unit `unit` over `stream` until the stream ends.
pub(crate) fn serve_rtu<T>(
    mut stream: T,
    unit: u8,
    wire: Arc<Wire>,
    handler: Arc<dyn Handler>,
) -> JoinHandle<()>
where
    T: AsyncRead + AsyncWrite + Unpin + Send + 'static,
{
    tokio::spawn(async move {
        let mut buf: Vec<u8> = Vec::new();
        let mut chunk = [0u8; 256];
        loop {
            let n = match stream.read(&mut chunk).await {
                Ok(0) | Err(_) => return,
                Ok(n) => n,
            };
            buf.extend_from_slice(&chunk[..n]);
            while let Some(len) = frame_len(&buf) {
                let Some(len) = len else {
                    buf.clear();
                    break;
                };
                if buf.len() < len {
                    break;
                }
                let adu: Vec<u8> = buf.drain(..len).collect();
                let crc = u16::from_le_bytes([adu[len - 2], adu[len - 1]]);
                if crc16(&adu[..len - 2]) != crc {
                    buf.clear();
                    break;
                }
                if adu[0] != unit {
                    continue;
                }
                let pdu = Bytes::copy_from_slice(&adu[1..len - 2]);
                let fc = adu[1];
                let reply = match Request::try_from(pdu) {
                    Ok(request) => match dispatch(&wire, &handler, request).await {
                        Ok(None) => continue,
                        Ok(Some(response)) => encode_response(&response).unwrap_or_else(|| {
                            vec![fc | 0x80, u8::from(ExceptionCode::IllegalFunction)]
                        }),
                        Err(code) => vec![fc | 0x80, u8::from(code)],
                    },
                    Err(_) => vec![fc | 0x80, u8::from(ExceptionCode::IllegalDataValue)],
                };
                if stream.write_all(&frame(unit, &reply)).await.is_err() {
                    return;
                }
            }
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_matches_the_specification_example() {
        // The usual worked example: read 3 holding registers from 0x006B of unit 0x11 is
        // framed 11 03 00 6B 00 03 76 87, the CRC 0x8776 sent low byte first.
        let frame = [0x11, 0x03, 0x00, 0x6B, 0x00, 0x03];
        assert_eq!(crc16(&frame), 0x8776);
    }

    #[test]
    fn frames_are_measured_by_function() {
        assert_eq!(frame_len(&[1]), None);
        assert_eq!(frame_len(&[1, 3]), Some(Some(8)));
        assert_eq!(frame_len(&[1, 16, 0, 0, 0, 2]), None);
        assert_eq!(frame_len(&[1, 16, 0, 0, 0, 2, 4]), Some(Some(13)));
        assert_eq!(frame_len(&[1, 43]), Some(None));
    }
}
