//! [`LabJackAccelerometer`]: the plate's triaxial accelerometer (Brüel & Kjær 4535-B in the
//! paper's Appendix A) read through a LabJack T7-style DAQ over Modbus TCP.
//!
//! The T7 serves analog input `n` as a big-endian float32 of volts at registers `2n`, `2n+1`
//! (AIN0 at 0), to function 3 and function 4 alike. We read with function 4 (read input
//! registers) by default: the inputs are read-only measurements, which is what the input table
//! means, and a gateway that only maps one table is more likely to map inputs there;
//! `function = "holding"` reads with function 3. The three axes are read in one request over
//! the span of their channels, so the three values of a sample share one timestamp.
//!
//! Each sample is stamped at the midpoint of its round trip (tokio's clock); a sample whose
//! round trip exceeds the median by more than `max_phase_jitter / omega` is discarded, since
//! its conversion instant is that uncertain, and a phase error is an amplitude error in a fit.
//! The amplitude at the drive frequency is then fitted by least squares
//! ([`crate::modbus::fit::fit_sines`], which explains why irregular times are fine).
//!
//! ```toml
//! [accelerometer]
//! address = "192.168.10.30:502"
//! function = "input"          # or "holding"
//! request_timeout = 0.2       # s
//! sample_interval = 0.0       # s between samples; 0 = back to back
//! max_phase_jitter = 0.2      # rad
//! min_samples = 16
//! max_windows = 8             # a window short of usable samples is extended up to 8x
//! max_condition = 100.0
//! [accelerometer.z]           # from the calibration chart
//! channel = 0
//! sensitivity = 10.0
//! sensitivity_unit = "mV_per_g"   # or "mV_per_m_s2"
//! offset_v = 0.0
//! [accelerometer.x]
//! channel = 1
//! sensitivity = 10.0
//! sensitivity_unit = "mV_per_g"
//! [accelerometer.y]
//! channel = 2
//! sensitivity = 1.02
//! sensitivity_unit = "mV_per_m_s2"
//! ```

use crate::accelerometer::{AccelReading, Accelerometer};
use crate::error::{DriverError, ErrorKind, Instrument, Result};
use crate::modbus::fit::fit_sines;
use crate::modbus::io::MAX_READ;
use crate::modbus::link::{Connect, Link, SharedLink, TcpConnector};
use crate::modbus::map::{RegisterTable, WordOrder};
use crate::retry::Backoff;
use crate::secs;
use crate::units::{G0, Gamma, Hertz, RigTime};
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;
use tokio::sync::Mutex;
use tokio::time::Instant;
use tokio_modbus::{Request, Response};

/// The unit a calibration chart states the sensitivity in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum SensitivityUnit {
    /// Millivolts per g, TOML `"mV_per_g"`. g is the rig's `G0` = 9.8 m/s², the g of Gamma;
    /// a chart referred to standard gravity (9.80665) differs by 0.07 %.
    #[serde(rename = "mV_per_g")]
    MillivoltsPerG,
    /// Millivolts per m/s², TOML `"mV_per_m_s2"`.
    #[serde(rename = "mV_per_m_s2")]
    MillivoltsPerMetrePerSecondSquared,
}

/// One axis from the accelerometer's calibration chart.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisCalibration {
    /// TOML `channel`: the DAQ analog input (AINn).
    pub channel: u16,
    /// TOML `sensitivity`, in `sensitivity_unit`.
    pub sensitivity: f64,
    /// TOML `sensitivity_unit`: `"mV_per_g"` or `"mV_per_m_s2"`.
    pub sensitivity_unit: SensitivityUnit,
    /// TOML `offset_v` (default 0): the output at rest, V, subtracted from every sample. The
    /// sine fit absorbs a constant anyway, so it matters for [`LabJackAccelerometer::sample`],
    /// not for the amplitude.
    #[serde(default)]
    pub offset_v: f64,
}

impl AxisCalibration {
    /// A sensitivity in mV/g on `channel`.
    pub fn mv_per_g(channel: u16, sensitivity: f64) -> Self {
        AxisCalibration {
            channel,
            sensitivity,
            sensitivity_unit: SensitivityUnit::MillivoltsPerG,
            offset_v: 0.0,
        }
    }

    /// Volts per g (of `G0`).
    pub fn volts_per_g(&self) -> f64 {
        match self.sensitivity_unit {
            SensitivityUnit::MillivoltsPerG => self.sensitivity / 1000.0,
            SensitivityUnit::MillivoltsPerMetrePerSecondSquared => self.sensitivity * G0 / 1000.0,
        }
    }

    /// The acceleration in g a voltage means.
    pub fn to_g(&self, volts: f64) -> f64 {
        (volts - self.offset_v) / self.volts_per_g()
    }
}

/// TOML `[accelerometer]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LabJackConfig {
    /// TOML `address`: the DAQ's Modbus TCP address, for [`LabJackAccelerometer::connect`].
    #[serde(default)]
    pub address: Option<SocketAddr>,
    /// TOML `unit_id` (default 1; the T7 answers any).
    #[serde(default = "default_unit_id")]
    pub unit_id: u8,
    /// TOML `function` (default `"input"`: function 4; `"holding"`: function 3).
    #[serde(default = "default_function")]
    pub function: RegisterTable,
    /// TOML `[z]`, `[x]`, `[y]`: the vertical and the two horizontal axes.
    pub z: AxisCalibration,
    pub x: AxisCalibration,
    pub y: AxisCalibration,
    /// TOML `request_timeout` (default 0.2 s).
    #[serde(default = "default_request_timeout", with = "secs")]
    pub request_timeout: Duration,
    /// TOML `sample_interval` (default 0 s): the pause between samples; 0 = back to back.
    #[serde(default, with = "secs")]
    pub sample_interval: Duration,
    /// TOML `max_phase_jitter` (default 0.2 rad): round trips longer than the median by more
    /// than this phase at the drive frequency are discarded.
    #[serde(default = "default_jitter")]
    pub max_phase_jitter: f64,
    /// TOML `min_samples` (default 16): fewer usable samples in a window are refused.
    #[serde(default = "default_min_samples")]
    pub min_samples: usize,
    /// TOML `max_windows` (default 8, 1 to 64): when fewer than `min_samples` samples of the
    /// asked window are usable, sampling goes on, for up to this many windows in all. A host
    /// under load or a busy link stretches the round trips and widens their scatter, so a
    /// window of a few hundred cycles can come back short; sampling longer costs a fraction of
    /// a second, refusing costs the run. 1 refuses at once.
    #[serde(default = "default_max_windows")]
    pub max_windows: u32,
    /// TOML `max_condition` (default 100; 2 for ideally spread phases): a worse conditioned
    /// fit is refused.
    #[serde(default = "default_condition")]
    pub max_condition: f64,
    /// TOML `[backoff]`: retries of a whole acquisition after a transport failure.
    #[serde(default)]
    pub backoff: Backoff,
}

fn default_unit_id() -> u8 {
    1
}
fn default_function() -> RegisterTable {
    RegisterTable::Input
}
fn default_request_timeout() -> Duration {
    Duration::from_millis(200)
}
fn default_jitter() -> f64 {
    0.2
}
fn default_min_samples() -> usize {
    16
}
fn default_max_windows() -> u32 {
    8
}
fn default_condition() -> f64 {
    100.0
}

impl LabJackConfig {
    /// The defaults around three calibrated axes.
    pub fn new(z: AxisCalibration, x: AxisCalibration, y: AxisCalibration) -> Self {
        LabJackConfig {
            address: None,
            unit_id: default_unit_id(),
            function: default_function(),
            z,
            x,
            y,
            request_timeout: default_request_timeout(),
            sample_interval: Duration::ZERO,
            max_phase_jitter: default_jitter(),
            min_samples: default_min_samples(),
            max_windows: default_max_windows(),
            max_condition: default_condition(),
            backoff: Backoff::default(),
        }
    }

    fn axes(&self) -> [AxisCalibration; 3] {
        [self.z, self.x, self.y]
    }

    /// Refuses calibrations and settings that cannot give a reading.
    pub fn validate(&self) -> Result<()> {
        for (name, a) in ["z", "x", "y"].into_iter().zip(self.axes()) {
            if !(a.sensitivity.is_finite() && a.sensitivity > 0.0 && a.offset_v.is_finite()) {
                return Err(accel_err(
                    ErrorKind::OutOfRange,
                    format!("axis {name}: sensitivity must be positive and finite, offset finite"),
                ));
            }
        }
        let (lo, hi) = self.channel_span();
        if 2 * (u32::from(hi) - u32::from(lo) + 1) > u32::from(MAX_READ) {
            return Err(accel_err(
                ErrorKind::OutOfRange,
                format!("channels {lo}..{hi} are too far apart for one read"),
            ));
        }
        if !(self.max_phase_jitter > 0.0 && self.max_condition >= 1.0)
            || self.request_timeout.is_zero()
        {
            return Err(accel_err(
                ErrorKind::OutOfRange,
                "max_phase_jitter and request_timeout must be positive, max_condition at least 1"
                    .into(),
            ));
        }
        if !(3..=MAX_MIN_SAMPLES).contains(&self.min_samples) {
            return Err(accel_err(
                ErrorKind::OutOfRange,
                format!(
                    "min_samples {} is outside 3 to {MAX_MIN_SAMPLES}",
                    self.min_samples
                ),
            ));
        }
        if !(1..=MAX_WINDOWS).contains(&self.max_windows) {
            return Err(accel_err(
                ErrorKind::OutOfRange,
                format!(
                    "max_windows {} is outside 1 to {MAX_WINDOWS}",
                    self.max_windows
                ),
            ));
        }
        Ok(())
    }

    fn channel_span(&self) -> (u16, u16) {
        let chans = self.axes().map(|a| a.channel);
        (
            chans.iter().copied().min().unwrap_or(0),
            chans.iter().copied().max().unwrap_or(0),
        )
    }
}

/// The most samples a fit may ask for: a sine has three parameters, and more than this many
/// back-to-back samples is minutes of sampling.
const MAX_MIN_SAMPLES: usize = 100_000;
/// The most windows one read may stretch to (see [`LabJackConfig::max_windows`]).
const MAX_WINDOWS: u32 = 64;

fn accel_err(kind: ErrorKind, message: String) -> DriverError {
    DriverError::new(Instrument::Accelerometer, kind, message)
}

/// One sample of the three axes.
struct Sample {
    /// Seconds from the window start to the round-trip midpoint.
    t: f64,
    round_trip: f64,
    g: [f64; 3],
}

/// The triaxial accelerometer on a LabJack T7-style DAQ.
pub struct LabJackAccelerometer {
    link: SharedLink,
    config: LabJackConfig,
    epoch: Instant,
}

impl std::fmt::Debug for LabJackAccelerometer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LabJackAccelerometer")
            .field("config", &self.config)
            .finish_non_exhaustive()
    }
}

impl LabJackAccelerometer {
    /// Connects to `config.address`.
    pub async fn connect(config: LabJackConfig) -> Result<Self> {
        let Some(address) = config.address else {
            return Err(accel_err(
                ErrorKind::State,
                "the accelerometer configuration has no `address` to connect to".into(),
            ));
        };
        Self::connect_tcp(address, config).await
    }

    /// Connects to `address` (overriding `config.address`).
    pub async fn connect_tcp(address: SocketAddr, config: LabJackConfig) -> Result<Self> {
        let connector = TcpConnector {
            address,
            unit_id: config.unit_id,
        };
        Self::with_connector(Arc::new(connector), config).await
    }

    /// Connects through any connector.
    pub async fn with_connector(
        connector: Arc<dyn Connect>,
        config: LabJackConfig,
    ) -> Result<Self> {
        config.validate()?;
        let mut link = Link::new(connector, config.request_timeout, Instrument::Accelerometer);
        link.ensure_connected().await?;
        Ok(LabJackAccelerometer {
            link: Arc::new(Mutex::new(link)),
            config,
            epoch: Instant::now(),
        })
    }

    /// Measures rig time from `epoch` (the rig clock's start) instead of from the connect.
    pub fn with_epoch(mut self, epoch: Instant) -> Self {
        self.epoch = epoch;
        self
    }

    pub fn config(&self) -> &LabJackConfig {
        &self.config
    }

    fn request(&self) -> Request<'static> {
        let (lo, hi) = self.config.channel_span();
        let count = 2 * (hi - lo + 1);
        match self.config.function {
            RegisterTable::Input => Request::ReadInputRegisters(2 * lo, count),
            RegisterTable::Holding => Request::ReadHoldingRegisters(2 * lo, count),
        }
    }

    /// One read of the three axes: accelerations in g (z, x, y), with the send instant and
    /// the reply instant.
    async fn read_axes(
        &self,
        link: &mut Link,
        request: &Request<'static>,
    ) -> Result<([f64; 3], Instant, Instant)> {
        let (response, sent) = link.call(request, "read the accelerometer inputs").await?;
        let got = Instant::now();
        let words = match response {
            Response::ReadInputRegisters(w) | Response::ReadHoldingRegisters(w) => w,
            other => {
                return Err(accel_err(
                    ErrorKind::Protocol,
                    format!("unexpected reply {other:?}"),
                ));
            }
        };
        let (lo, hi) = self.config.channel_span();
        if words.len() < 2 * usize::from(hi - lo + 1) {
            return Err(accel_err(
                ErrorKind::Protocol,
                format!(
                    "{} registers in the reply, {} asked for",
                    words.len(),
                    2 * (hi - lo + 1)
                ),
            ));
        }
        let g = self.config.axes().map(|a| {
            let i = 2 * usize::from(a.channel - lo);
            let volts = f64::from(WordOrder::HighFirst.decode([words[i], words[i + 1]]));
            a.to_g(volts)
        });
        Ok((g, sent, got))
    }

    /// The instantaneous accelerations (z, x, y) in g, offsets removed: for levelling and
    /// for checking the wiring.
    pub async fn sample(&mut self) -> Result<[f64; 3]> {
        let request = self.request();
        let backoff = self.config.backoff;
        let link = self.link.clone();
        let this = &*self;
        backoff
            .run(
                || async {
                    let mut l = link.lock().await;
                    this.read_axes(&mut l, &request).await.map(|(g, _, _)| g)
                },
                |_| async { Ok(()) },
            )
            .await
    }

    /// Samples for `window` from now, and on, up to `max_windows` windows, until `need`
    /// samples are usable at angular frequency `omega`.
    async fn acquire(
        &self,
        window: Duration,
        need: usize,
        omega: f64,
    ) -> Result<(Vec<Sample>, Instant)> {
        let request = self.request();
        let mut link = self.link.lock().await;
        let start = Instant::now();
        let end = start + window;
        let last = start + window * self.config.max_windows;
        let mut samples = Vec::new();
        loop {
            let now = Instant::now();
            if now >= last || (now >= end && self.usable_count(&samples, omega) >= need) {
                let span = now.saturating_duration_since(start);
                if span > window * 2 {
                    tracing::info!(
                        window_s = window.as_secs_f64(),
                        sampled_s = span.as_secs_f64(),
                        samples = samples.len(),
                        "accelerometer window extended for usable samples"
                    );
                }
                return Ok((samples, now));
            }
            let (g, sent, got) = self.read_axes(&mut link, &request).await?;
            let round_trip = got.saturating_duration_since(sent);
            let mid = sent + round_trip / 2;
            samples.push(Sample {
                t: mid.saturating_duration_since(start).as_secs_f64(),
                round_trip: round_trip.as_secs_f64(),
                g,
            });
            if !self.config.sample_interval.is_zero() {
                tokio::time::sleep(self.config.sample_interval).await;
            }
        }
    }

    /// The longest round trip whose timing is good enough for the fit: the median's plus
    /// `max_phase_jitter` of phase.
    fn round_trip_limit(&self, samples: &[Sample], omega: f64) -> f64 {
        let mut rtts: Vec<f64> = samples.iter().map(|s| s.round_trip).collect();
        rtts.sort_by(f64::total_cmp);
        rtts.get(rtts.len() / 2).copied().unwrap_or(0.0) + self.config.max_phase_jitter / omega
    }

    fn usable_count(&self, samples: &[Sample], omega: f64) -> usize {
        let limit = self.round_trip_limit(samples, omega);
        samples.iter().filter(|s| s.round_trip <= limit).count()
    }

    /// Keeps the samples whose timing is good enough for the fit.
    fn usable(&self, mut samples: Vec<Sample>, omega: f64) -> Vec<Sample> {
        let limit = self.round_trip_limit(&samples, omega);
        samples.retain(|s| s.round_trip <= limit);
        samples
    }
}

/// A reading with what its samples leave uncertain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FittedReading {
    pub reading: AccelReading,
    /// The standard error of `reading.gamma` from the fit's residuals, Gamma: how far the
    /// noise alone may have moved it, so a level check can tell a wrong level from a noisy one.
    pub gamma_sigma: f64,
    /// The same for the horizontal amplitudes (x, y), g.
    pub horizontal_sigma: [f64; 2],
    /// The samples the fit used.
    pub samples: usize,
}

impl LabJackAccelerometer {
    /// [`Accelerometer::read`], with the fit's uncertainties.
    pub async fn read_fitted(&mut self, frequency: Hertz, cycles: u32) -> Result<FittedReading> {
        if cycles == 0 {
            return Err(accel_err(
                ErrorKind::OutOfRange,
                "an acquisition needs at least one cycle".into(),
            ));
        }
        let window = Duration::from_secs_f64(f64::from(cycles) * frequency.period());
        let omega = frequency.angular();
        let backoff = self.config.backoff;
        let this = &*self;
        let (samples, end) = backoff
            .run(
                || this.acquire(window, this.config.min_samples, omega),
                |_| async { Ok(()) },
            )
            .await?;
        let taken = samples.len();
        let samples = self.usable(samples, omega);
        let times: Vec<f64> = samples.iter().map(|s| s.t).collect();
        let axes: Vec<Vec<f64>> = (0..3)
            .map(|k| samples.iter().map(|s| s.g[k]).collect())
            .collect();
        let columns: Vec<&[f64]> = axes.iter().map(Vec::as_slice).collect();
        let fits = fit_sines(
            &times,
            omega,
            &columns,
            self.config.min_samples,
            self.config.max_condition,
        )
        .map_err(|e| {
            accel_err(
                ErrorKind::Protocol,
                format!(
                    "no amplitude at {frequency} over {cycles} cycles: {e} \
                     ({} usable of {taken} samples taken)",
                    times.len()
                ),
            )
        })?;
        let gamma = Gamma::new(fits[0].amplitude())
            .map_err(|e| accel_err(ErrorKind::Protocol, e.to_string()))?;
        Ok(FittedReading {
            reading: AccelReading {
                at: RigTime::from_secs(end.saturating_duration_since(self.epoch).as_secs_f64()),
                gamma,
                horizontal: [fits[1].amplitude(), fits[2].amplitude()],
            },
            gamma_sigma: fits[0].amplitude_sigma,
            horizontal_sigma: [fits[1].amplitude_sigma, fits[2].amplitude_sigma],
            samples: times.len(),
        })
    }
}

impl Accelerometer for LabJackAccelerometer {
    /// Samples the three axes back to back for `cycles / frequency` seconds (longer, up to
    /// `max_windows` windows, while too few samples are usable) and fits the amplitude at
    /// `frequency` on each. Refuses with `Protocol` when too few samples were usable or their
    /// phases do not determine a sine.
    async fn read(&mut self, frequency: Hertz, cycles: u32) -> Result<AccelReading> {
        Ok(self.read_fitted(frequency, cycles).await?.reading)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_sensitivity_units_convert_to_g() {
        let a = AxisCalibration::mv_per_g(0, 10.0);
        assert!((a.to_g(0.05) - 5.0).abs() < 1e-12);
        let b = AxisCalibration {
            sensitivity: 10.0 / G0,
            sensitivity_unit: SensitivityUnit::MillivoltsPerMetrePerSecondSquared,
            offset_v: 0.01,
            ..a
        };
        assert!((b.to_g(0.06) - 5.0).abs() < 1e-12);
    }

    #[test]
    fn config_parses_with_defaults_and_refuses_unknown_keys() {
        let text = "address = \"127.0.0.1:502\"\n\
            [z]\nchannel = 0\nsensitivity = 10.0\nsensitivity_unit = \"mV_per_g\"\n\
            [x]\nchannel = 1\nsensitivity = 10.0\nsensitivity_unit = \"mV_per_g\"\n\
            [y]\nchannel = 2\nsensitivity = 1.02\nsensitivity_unit = \"mV_per_m_s2\"\noffset_v = 0.001\n";
        let c: LabJackConfig = toml::from_str(text).unwrap();
        assert_eq!(c.function, RegisterTable::Input);
        assert_eq!(c.request_timeout, Duration::from_millis(200));
        assert_eq!(c.min_samples, 16);
        assert_eq!(
            c.y.sensitivity_unit,
            SensitivityUnit::MillivoltsPerMetrePerSecondSquared
        );
        assert_eq!(c.y.offset_v, 0.001);
        c.validate().unwrap();
        let typo = text.replace(
            "sensitivity_unit = \"mV_per_g\"\n[x]",
            "unit = \"mV_per_g\"\n[x]",
        );
        assert!(toml::from_str::<LabJackConfig>(&typo).is_err());
        let bad_unit = text.replace("\"mV_per_m_s2\"", "\"mV/g\"");
        assert!(toml::from_str::<LabJackConfig>(&bad_unit).is_err());
    }

    #[test]
    fn a_zero_sensitivity_is_refused() {
        let mut c = LabJackConfig::new(
            AxisCalibration::mv_per_g(0, 10.0),
            AxisCalibration::mv_per_g(1, 10.0),
            AxisCalibration::mv_per_g(2, 0.0),
        );
        assert_eq!(c.validate().unwrap_err().kind, ErrorKind::OutOfRange);
        c.y.sensitivity = 10.0;
        c.x.channel = 100;
        assert!(c.validate().unwrap_err().message.contains("too far apart"));
        c.x.channel = 1;
        c.validate().unwrap();
        for (min_samples, max_windows, field) in [
            (2, 8, "min_samples"),
            (16, 0, "max_windows"),
            (16, 65, "max_windows"),
        ] {
            let bad = LabJackConfig {
                min_samples,
                max_windows,
                ..c.clone()
            };
            let e = bad.validate().unwrap_err();
            assert_eq!(e.kind, ErrorKind::OutOfRange);
            assert!(e.message.contains(field), "{e}");
        }
    }
}
