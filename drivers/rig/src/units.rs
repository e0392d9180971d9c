//! Units in types: a drive level is a [`Gamma`], a frequency a [`Hertz`], an instant a
//! [`RigTime`]. Raw device codes are converted to these at the driver edge, never later.

use serde::{Deserialize, Serialize};
use std::fmt;
use std::ops::{Add, Sub};
use std::time::Duration;

/// Standard gravity as the paper uses it (g = 9.8 m/s^2), the unit of [`Gamma`].
pub const G0: f64 = 9.8;

/// Dimensionless peak acceleration of the plates, Gamma = A omega^2 / g.
///
/// Always finite and non-negative: a [`Gamma`] that exists is a level a shaker could be asked
/// for; range limits of a particular shaker are checked separately ([`crate::ShakerLimits`]).
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd, Serialize, Deserialize)]
#[serde(try_from = "f64", into = "f64")]
pub struct Gamma(f64);

impl Gamma {
    /// Zero drive: the plates at rest.
    pub const ZERO: Gamma = Gamma(0.0);

    /// A drive level, refused when negative or not finite.
    pub fn new(value: f64) -> Result<Self, UnitError> {
        if value.is_finite() && value >= 0.0 {
            Ok(Gamma(value))
        } else {
            Err(UnitError::Gamma(value))
        }
    }

    pub fn value(self) -> f64 {
        self.0
    }

    /// Velocity amplitude of the plates, A omega = Gamma g / omega, in m/s.
    pub fn velocity_amplitude(self, frequency: Hertz) -> f64 {
        self.0 * G0 / frequency.angular()
    }

    /// Displacement amplitude of the plates, A = Gamma g / omega^2, in m.
    pub fn displacement_amplitude(self, frequency: Hertz) -> f64 {
        let w = frequency.angular();
        self.0 * G0 / (w * w)
    }
}

impl TryFrom<f64> for Gamma {
    type Error = UnitError;
    fn try_from(value: f64) -> Result<Self, Self::Error> {
        Gamma::new(value)
    }
}

impl From<Gamma> for f64 {
    fn from(g: Gamma) -> f64 {
        g.0
    }
}

impl fmt::Display for Gamma {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "Γ={}", self.0)
    }
}

/// A frequency in Hz (cycles per second), strictly positive and finite.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd, Serialize, Deserialize)]
#[serde(try_from = "f64", into = "f64")]
pub struct Hertz(f64);

impl Hertz {
    pub fn new(value: f64) -> Result<Self, UnitError> {
        if value.is_finite() && value > 0.0 {
            Ok(Hertz(value))
        } else {
            Err(UnitError::Hertz(value))
        }
    }

    pub fn value(self) -> f64 {
        self.0
    }

    /// omega = 2 pi nu, in rad/s.
    pub fn angular(self) -> f64 {
        std::f64::consts::TAU * self.0
    }

    /// The period 1/nu, in seconds.
    pub fn period(self) -> f64 {
        1.0 / self.0
    }
}

impl TryFrom<f64> for Hertz {
    type Error = UnitError;
    fn try_from(value: f64) -> Result<Self, Self::Error> {
        Hertz::new(value)
    }
}

impl From<Hertz> for f64 {
    fn from(h: Hertz) -> f64 {
        h.0
    }
}

impl fmt::Display for Hertz {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} Hz", self.0)
    }
}

/// A value that cannot be a physical quantity of its kind.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum UnitError {
    #[error("Gamma must be finite and non-negative, got {0}")]
    Gamma(f64),
    #[error("a frequency must be finite and positive, got {0} Hz")]
    Hertz(f64),
}

/// An instant on the rig's clock, in seconds since the clock's epoch (the start of the rig
/// session). The lab clock is monotonic; the simulated clock moves only when a protocol waits.
///
/// Seconds in `f64` keep sub-nanosecond resolution over days, which the frame and scope
/// timestamps need, and make the protocol arithmetic plain.
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd, Default, Serialize, Deserialize)]
#[serde(transparent)]
pub struct RigTime(f64);

impl RigTime {
    pub const EPOCH: RigTime = RigTime(0.0);

    pub fn from_secs(secs: f64) -> Self {
        RigTime(secs)
    }

    pub fn secs(self) -> f64 {
        self.0
    }

    /// Nanoseconds since the epoch, as MCAP log times want them (clamped at zero).
    pub fn as_nanos(self) -> u64 {
        (self.0.max(0.0) * 1e9).round() as u64
    }
}

impl Add<Duration> for RigTime {
    type Output = RigTime;
    fn add(self, d: Duration) -> RigTime {
        RigTime(self.0 + d.as_secs_f64())
    }
}

impl Add<f64> for RigTime {
    type Output = RigTime;
    /// Adds seconds.
    fn add(self, secs: f64) -> RigTime {
        RigTime(self.0 + secs)
    }
}

impl Sub<f64> for RigTime {
    type Output = RigTime;
    /// Subtracts seconds.
    fn sub(self, secs: f64) -> RigTime {
        RigTime(self.0 - secs)
    }
}

impl Sub for RigTime {
    type Output = f64;
    /// Signed seconds from `rhs` to `self`.
    fn sub(self, rhs: RigTime) -> f64 {
        self.0 - rhs.0
    }
}

impl fmt::Display for RigTime {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "t={:.6} s", self.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gamma_refuses_negative_and_non_finite() {
        assert!(Gamma::new(-0.1).is_err());
        assert!(Gamma::new(f64::NAN).is_err());
        assert!(Gamma::new(f64::INFINITY).is_err());
        assert_eq!(Gamma::new(5.0).unwrap().value(), 5.0);
        let parsed: Result<Gamma, _> = serde_json::from_str("-3.0");
        assert!(parsed.is_err());
    }

    #[test]
    fn velocity_amplitude_is_gamma_g_over_omega() {
        let nu = Hertz::new(643.217).unwrap();
        let v = Gamma::new(5.0).unwrap().velocity_amplitude(nu);
        assert!((v - 5.0 * 9.8 / (2.0 * std::f64::consts::PI * 643.217)).abs() < 1e-15);
        let a = Gamma::new(5.0).unwrap().displacement_amplitude(nu);
        assert!((a * nu.angular() * nu.angular() / G0 - 5.0).abs() < 1e-12);
    }

    #[test]
    fn rig_time_arithmetic() {
        let t = RigTime::from_secs(1.5) + Duration::from_millis(250);
        assert_eq!(t.secs(), 1.75);
        assert_eq!(t - RigTime::from_secs(2.0), -0.25);
        assert_eq!((t - 0.75).secs(), 1.0);
        assert_eq!(RigTime::from_secs(2.5e-9).as_nanos(), 3);
    }
}
