//! A minimal little-endian CDR (XCDR1, ROS 2's wire format) encoder for the binary message
//! types, `kovacs/CameraFrame`, `kovacs/Positions` and `kovacs/ScopeTrace`.
//!
//! Hand-written rather than a dependency because two fixed layouts need only a few primitives,
//! and the layout rules are what standard readers check:
//! - a 4-byte encapsulation header `00 01 00 00` (CDR, little-endian);
//! - every primitive aligned to its own size, counted from the byte after the header;
//! - a string as a `u32` length that counts the terminating NUL, the bytes, then the NUL;
//! - a sequence as a `u32` element count, then the elements (each aligned).
//!
//! Padding bytes are zero, so equal messages encode to equal bytes.

use crate::positions::PositionFrame;
use kovacs_drivers::{Frame, ScopeSignal, Trace};

/// The encapsulation header of little-endian plain CDR.
pub const CDR_LE_HEADER: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Appends one CDR message to a buffer that may already hold others; alignment is relative to
/// this message's own header.
pub struct CdrWriter<'a> {
    buf: &'a mut Vec<u8>,
    origin: usize,
}

impl<'a> CdrWriter<'a> {
    /// Starts a message at the end of `buf` by writing the encapsulation header.
    pub fn begin(buf: &'a mut Vec<u8>) -> Self {
        buf.extend_from_slice(&CDR_LE_HEADER);
        let origin = buf.len();
        CdrWriter { buf, origin }
    }

    fn align(&mut self, n: usize) {
        let pos = self.buf.len() - self.origin;
        let pad = (n - pos % n) % n;
        self.buf.resize(self.buf.len() + pad, 0);
    }

    pub fn u32(&mut self, v: u32) -> &mut Self {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    pub fn u64(&mut self, v: u64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    pub fn f64(&mut self, v: f64) -> &mut Self {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
        self
    }

    /// A string. CDR strings end at their first NUL for C readers, so an interior NUL would
    /// silently truncate the value there; callers pass step and signal names, which have none.
    pub fn string(&mut self, s: &str) -> &mut Self {
        debug_assert!(!s.contains('\0'), "CDR string with an interior NUL: {s:?}");
        let len = u32::try_from(s.len() + 1).expect("string longer than 4 GiB");
        self.u32(len);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
        self
    }

    /// A `float32[]`: the count, then the samples.
    pub fn f32_seq(&mut self, v: &[f32]) -> &mut Self {
        let n = u32::try_from(v.len()).expect("sequence longer than u32::MAX");
        self.u32(n);
        // After a u32 the position is already 4-aligned, as f32 needs.
        self.buf.reserve(4 * v.len());
        for x in v {
            self.buf.extend_from_slice(&x.to_le_bytes());
        }
        self
    }
}

/// Appends a `kovacs/CameraFrame` to `buf`. Absent moments are NaN: a frame whose data carries
/// no moments (e.g. a future image frame) records NaN temperature too.
pub fn encode_camera_frame(buf: &mut Vec<u8>, realization: u32, step: &str, frame: &Frame) {
    let (temperature, tz, kurtosis) = match frame.moments() {
        Some(m) => (
            m.temperature,
            m.tz.unwrap_or(f64::NAN),
            m.kurtosis.unwrap_or(f64::NAN),
        ),
        None => (f64::NAN, f64::NAN, f64::NAN),
    };
    CdrWriter::begin(buf)
        .u32(realization)
        .string(step)
        .u64(frame.index)
        .f64(frame.t)
        .f64(temperature)
        .f64(tz)
        .f64(kurtosis);
}

/// Appends a `kovacs/Positions` to `buf`.
pub fn encode_positions(
    buf: &mut Vec<u8>,
    realization: u32,
    step: &str,
    extent: [f64; 2],
    frame: &PositionFrame,
) {
    CdrWriter::begin(buf)
        .u32(realization)
        .string(step)
        .u64(frame.index)
        .f64(frame.t)
        .f64(extent[0])
        .f64(extent[1])
        .f32_seq(&frame.x)
        .f32_seq(&frame.y);
}

/// The `signal` field of a `kovacs/ScopeTrace`, matching `ScopeSignal`'s serde names.
pub fn signal_name(signal: ScopeSignal) -> &'static str {
    match signal {
        ScopeSignal::Drive => "drive",
        ScopeSignal::Trigger => "trigger",
    }
}

/// Appends a `kovacs/ScopeTrace` to `buf`.
pub fn encode_scope_trace(buf: &mut Vec<u8>, realization: u32, step: &str, trace: &Trace) {
    CdrWriter::begin(buf)
        .u32(realization)
        .string(step)
        .string(signal_name(trace.signal))
        .f64(trace.t0.secs())
        .f64(trace.dt)
        .f32_seq(&trace.volts);
}

#[cfg(test)]
mod tests {
    use super::*;
    use kovacs_drivers::{FrameData, Moments, RigTime};

    fn frame(tz: Option<f64>, kurtosis: Option<f64>) -> Frame {
        Frame {
            index: 7,
            t: 0.5,
            data: FrameData::Moments(Moments {
                temperature: 1.0,
                tz,
                kurtosis,
            }),
        }
    }

    #[test]
    fn camera_frame_bytes_by_hand() {
        let mut buf = Vec::new();
        encode_camera_frame(&mut buf, 3, "ab", &frame(None, Some(2.0)));
        let nan = f64::NAN.to_le_bytes();
        #[rustfmt::skip]
        let mut expected = vec![
            0x00, 0x01, 0x00, 0x00,             // encapsulation: CDR little-endian
            3, 0, 0, 0,                         // 0: realization
            3, 0, 0, 0,                         // 4: step length, NUL included
            b'a', b'b', 0,                      // 8: "ab\0"
            0, 0, 0, 0, 0,                      // 11: pad to 16 for the u64
            7, 0, 0, 0, 0, 0, 0, 0,             // 16: index
            0, 0, 0, 0, 0, 0, 0xE0, 0x3F,       // 24: t = 0.5
            0, 0, 0, 0, 0, 0, 0xF0, 0x3F,       // 32: temperature = 1.0
        ];
        expected.extend_from_slice(&nan); // 40: tz absent
        expected.extend_from_slice(&[0, 0, 0, 0, 0, 0, 0, 0x40]); // 48: kurtosis = 2.0
        assert_eq!(buf, expected);
        assert_eq!(buf.len(), 4 + 56);
    }

    #[test]
    fn string_lengths_move_the_u64_alignment() {
        // The u64 after the string lands at the next multiple of 8 past 8 + len + 1.
        for (step, index_at) in [("", 16), ("abcdef", 16), ("abcdefg", 16), ("abcdefgh", 24)] {
            let mut buf = Vec::new();
            encode_camera_frame(&mut buf, 0, step, &frame(Some(0.25), None));
            let body = &buf[4..];
            assert_eq!(
                &body[index_at..index_at + 8],
                &7u64.to_le_bytes(),
                "step {step:?}"
            );
            assert!(body[8 + step.len() + 1..index_at].iter().all(|&b| b == 0));
            assert_eq!(body.len(), index_at + 40);
            assert_eq!(&body[index_at + 24..index_at + 32], &0.25f64.to_le_bytes());
        }
    }

    #[test]
    fn scope_trace_bytes_by_hand() {
        let trace = Trace {
            signal: ScopeSignal::Drive,
            t0: RigTime::from_secs(2.0),
            dt: 0.25,
            volts: vec![1.0, -0.5],
        };
        let mut buf = Vec::new();
        encode_scope_trace(&mut buf, 1, "s", &trace);
        #[rustfmt::skip]
        let expected = vec![
            0x00, 0x01, 0x00, 0x00,
            1, 0, 0, 0,                         // 0: realization
            2, 0, 0, 0, b's', 0,                // 4: step "s\0"
            0, 0,                               // 10: pad to 12
            6, 0, 0, 0,                         // 12: signal length
            b'd', b'r', b'i', b'v', b'e', 0,    // 16: "drive\0"
            0, 0,                               // 22: pad to 24
            0, 0, 0, 0, 0, 0, 0, 0x40,          // 24: t0 = 2.0
            0, 0, 0, 0, 0, 0, 0xD0, 0x3F,       // 32: dt = 0.25
            2, 0, 0, 0,                         // 40: volts count
            0, 0, 0x80, 0x3F,                   // 44: 1.0f32
            0, 0, 0, 0xBF,                      // 48: -0.5f32
        ];
        assert_eq!(buf, expected);
    }

    #[test]
    fn alignment_is_relative_to_each_message() {
        // A second message appended after an odd-length one aligns to its own header, not
        // to the buffer start.
        let mut buf = vec![0xAA; 3];
        encode_camera_frame(&mut buf, 3, "ab", &frame(None, Some(2.0)));
        let mut alone = Vec::new();
        encode_camera_frame(&mut alone, 3, "ab", &frame(None, Some(2.0)));
        assert_eq!(&buf[3..], &alone[..]);
    }

    #[test]
    fn empty_trace_has_a_zero_count() {
        let trace = Trace {
            signal: ScopeSignal::Trigger,
            t0: RigTime::EPOCH,
            dt: 1e-6,
            volts: vec![],
        };
        let mut buf = Vec::new();
        encode_scope_trace(&mut buf, 0, "", &trace);
        // 0 realization, 4 "\0" (len 1) -> 9, pad 12, "trigger\0" len 8 -> 24, t0 24, dt 32,
        // count at 40.
        let body = &buf[4..];
        assert_eq!(&body[12..16], &8u32.to_le_bytes());
        assert_eq!(&body[16..24], b"trigger\0");
        assert_eq!(&body[40..44], &0u32.to_le_bytes());
        assert_eq!(body.len(), 44);
    }
}
