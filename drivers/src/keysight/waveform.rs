//! The waveform transfer format of InfiniiVision scopes: the ten-field preamble that says how
//! to read the data, and the BYTE/WORD codes of `:WAVeform:DATA?`.
//!
//! Everything the conversion needs comes from the preamble sent with the data, never from the
//! settings the driver asked for: the scope may have adjusted them (a scale rounded to its
//! steps, fewer points than asked), and the preamble is what the codes were made with.

use serde::{Deserialize, Serialize};
use std::fmt;

/// How samples travel: one byte or two bytes (least significant first, as the driver asks
/// with `:WAVeform:BYTeorder LSBFirst`) per sample, unsigned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum WaveFormat {
    /// 8-bit codes: the scope's ADC resolution, and half the transfer of WORD.
    #[default]
    #[serde(alias = "BYTE")]
    Byte,
    /// 16-bit codes: what averaging or high-resolution acquisition can fill.
    #[serde(alias = "WORD")]
    Word,
}

impl WaveFormat {
    /// The SCPI parameter (`:WAVeform:FORMat BYTE`).
    pub fn mnemonic(self) -> &'static str {
        match self {
            WaveFormat::Byte => "BYTE",
            WaveFormat::Word => "WORD",
        }
    }

    /// The preamble's format field.
    pub fn code(self) -> i64 {
        match self {
            WaveFormat::Byte => 0,
            WaveFormat::Word => 1,
        }
    }

    /// Bytes per sample.
    pub fn width(self) -> usize {
        match self {
            WaveFormat::Byte => 1,
            WaveFormat::Word => 2,
        }
    }

    /// Unpacks unsigned codes; `None` when the length is not a whole number of samples.
    pub fn decode(self, bytes: &[u8]) -> Option<Vec<u16>> {
        match self {
            WaveFormat::Byte => Some(bytes.iter().map(|&b| u16::from(b)).collect()),
            WaveFormat::Word => bytes.len().is_multiple_of(2).then(|| {
                bytes
                    .chunks_exact(2)
                    .map(|c| u16::from_le_bytes([c[0], c[1]]))
                    .collect()
            }),
        }
    }
}

/// `:WAVeform:PREamble?`: format, type, points, count, x increment, x origin, x reference,
/// y increment, y origin, y reference.
///
/// Sample `i` was taken `(i - x_reference) * x_increment + x_origin` seconds after the
/// trigger, and code `c` means `(c - y_reference) * y_increment + y_origin` volts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Preamble {
    /// 0 BYTE, 1 WORD, 4 ASCii.
    pub format: i64,
    /// Acquisition type: 0 NORMal, 1 PEAK, 2 AVERage, 3 HRESolution.
    pub acquisition: i64,
    pub points: usize,
    /// Averages (1 unless averaging).
    pub count: i64,
    pub x_increment: f64,
    pub x_origin: f64,
    pub x_reference: f64,
    pub y_increment: f64,
    pub y_origin: f64,
    pub y_reference: f64,
}

impl Preamble {
    /// Parses a preamble reply, checking that every field is a number the conversion can use.
    pub fn parse(reply: &str) -> Result<Self, String> {
        let fields: Vec<&str> = reply.trim().split(',').map(str::trim).collect();
        if fields.len() != 10 {
            return Err(format!(
                "{} fields instead of 10 in {reply:?}",
                fields.len()
            ));
        }
        let real = |i: usize, name: &str| -> Result<f64, String> {
            fields[i]
                .parse::<f64>()
                .ok()
                .filter(|x| x.is_finite())
                .ok_or_else(|| format!("{name} {:?} is not a finite number", fields[i]))
        };
        let int = |i: usize, name: &str| -> Result<i64, String> {
            let x = real(i, name)?;
            if x.fract() == 0.0 && x.abs() < 9.0e15 {
                Ok(x as i64)
            } else {
                Err(format!("{name} {:?} is not an integer", fields[i]))
            }
        };
        let points = int(2, "the point count")?;
        let p = Preamble {
            format: int(0, "the format")?,
            acquisition: int(1, "the acquisition type")?,
            points: usize::try_from(points)
                .map_err(|_| format!("a negative point count {points}"))?,
            count: int(3, "the count")?,
            x_increment: real(4, "the x increment")?,
            x_origin: real(5, "the x origin")?,
            x_reference: real(6, "the x reference")?,
            y_increment: real(7, "the y increment")?,
            y_origin: real(8, "the y origin")?,
            y_reference: real(9, "the y reference")?,
        };
        if p.x_increment <= 0.0 {
            return Err(format!("a sample interval of {} s", p.x_increment));
        }
        if p.y_increment <= 0.0 {
            return Err(format!("a code step of {} V", p.y_increment));
        }
        Ok(p)
    }

    /// Seconds from the trigger to sample `i`.
    pub fn time(&self, i: f64) -> f64 {
        (i - self.x_reference) * self.x_increment + self.x_origin
    }

    /// Seconds from the trigger to the end of the record (just after the last sample).
    pub fn end(&self) -> f64 {
        self.time(self.points as f64)
    }

    /// Volts of a code.
    pub fn volts(&self, code: u16) -> f64 {
        (f64::from(code) - self.y_reference) * self.y_increment + self.y_origin
    }
}

impl fmt::Display for Preamble {
    /// The reply line, with every real in the shortest form that reads back to the same
    /// `f64`, so that a reader computes exactly the volts and times the writer meant.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{:+},{:+},{:+},{:+},{:+e},{:+e},{:+},{:+e},{:+e},{:+}",
            self.format,
            self.acquisition,
            self.points,
            self.count,
            self.x_increment,
            self.x_origin,
            self.x_reference,
            self.y_increment,
            self.y_origin,
            self.y_reference,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_real_scope_preamble_parses() {
        let p = Preamble::parse(
            "+0,+0,+62500,+1,+1.60000000E-08,-5.00000000E-04,+0,+4.00000000E-02,+0.00000E+00,+128\n",
        )
        .unwrap();
        assert_eq!(p.points, 62500);
        assert_eq!(p.x_increment, 1.6e-8);
        assert_eq!(p.time(0.0), -5e-4);
        assert_eq!(p.volts(128), 0.0);
        assert_eq!(p.volts(153), 25.0 * 0.04);
        assert!((p.end() - (-5e-4 + 62500.0 * 1.6e-8)).abs() < 1e-15);
    }

    #[test]
    fn printed_preambles_read_back_bit_for_bit() {
        let p = Preamble {
            format: 1,
            acquisition: 0,
            points: 2000,
            count: 1,
            x_increment: 1.0 / 3.0 * 1e-5,
            x_origin: -0.1 * 0.2 - 7e-9 / 3.0,
            x_reference: 0.0,
            y_increment: 10.0 * 0.7 / 65536.0,
            y_origin: -1.3,
            y_reference: 32768.0,
        };
        assert_eq!(Preamble::parse(&p.to_string()).unwrap(), p);
    }

    #[test]
    fn unusable_preambles_are_refused() {
        for bad in [
            "+0,+0,+10,+1,+1e-6,+0,+0,+1e-2,+0",
            "+0,+0,+10,+1,+0,+0,+0,+1e-2,+0,+128",
            "+0,+0,-10,+1,+1e-6,+0,+0,+1e-2,+0,+128",
            "+0,+0,+10.5,+1,+1e-6,+0,+0,+1e-2,+0,+128",
            "+0,+0,+10,+1,+1e-6,NaN,+0,+1e-2,+0,+128",
            "+0,+0,+10,+1,+1e-6,+0,+0,+1e-2,+0,x",
        ] {
            assert!(Preamble::parse(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn codes_unpack_least_significant_byte_first() {
        assert_eq!(
            WaveFormat::Word.decode(&[0x34, 0x12, 0xff, 0x00]).unwrap(),
            [0x1234, 0xff]
        );
        assert!(WaveFormat::Word.decode(&[1, 2, 3]).is_none());
        assert_eq!(WaveFormat::Byte.decode(&[0, 255]).unwrap(), [0, 255]);
    }
}
