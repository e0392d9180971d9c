//! Turning a backend's traces into what the scope would have recorded: triggered where the
//! trigger channel crosses the level, cut to the timebase window, and quantized to codes.
//!
//! # Quantization
//!
//! Codes span 10 divisions centred on the channel offset, as on the real scope (whose 8-bit
//! ADC covers a little more than the 8 divisions on screen):
//!
//! | format | y_increment        | y_reference | y_origin | codes      |
//! |--------|--------------------|-------------|----------|------------|
//! | BYTE   | 10 * scale / 256   | 128         | offset   | 0 to 255   |
//! | WORD   | 10 * scale / 65536 | 32768       | offset   | 0 to 65535 |
//!
//! A sample becomes `round((v - y_origin) / y_increment + y_reference)`, clamped to the codes
//! (an overdriven input clips, as on the ADC); the preamble carries these exact reals, so a
//! reader computing `(code - y_reference) * y_increment + y_origin` gets the emulator's own
//! value for that code, within half a code step of the backend's volts.
//!
//! # Time
//!
//! The trigger is the first crossing of the level with the set slope on the trigger source,
//! linearly interpolated between the two samples around it, and no earlier than the
//! pre-trigger part of the window after the start of the backend's capture (the scope does
//! not accept a trigger before it has recorded what comes before it). The record keeps the
//! backend samples inside the window `[left, left + range)` around it, on the backend's own
//! sample grid: `x_origin` is the time of the first kept sample after the trigger.

use crate::keysight::config::Slope;
use crate::keysight::waveform::{Preamble, WaveFormat};
use crate::oscilloscope::{ScopeSignal, Trace};
use std::collections::BTreeMap;
use std::time::Duration;

/// One channel's part in a capture.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) struct PlannedChannel {
    pub channel: u8,
    pub signal: ScopeSignal,
    pub scale: f64,
    pub offset: f64,
}

/// The settings of a capture, fixed when it is armed.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Plan {
    /// What the backend is asked to capture: the timebase range, from the arming.
    pub span: Duration,
    pub range: f64,
    /// Seconds from the trigger to the left edge of the window.
    pub left: f64,
    pub source: u8,
    pub level: f64,
    pub slope: Slope,
    /// AUTO sweep: without an edge, trigger as soon as the pre-trigger part is recorded.
    pub auto: bool,
    pub channels: Vec<PlannedChannel>,
}

/// What one channel recorded.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct ChannelRecord {
    pub volts: Vec<f32>,
    pub dt: f64,
    /// Seconds from the trigger to the first sample.
    pub x_origin: f64,
    pub scale: f64,
    pub offset: f64,
}

pub(super) type Record = BTreeMap<u8, ChannelRecord>;

/// The first crossing of `level` with `slope` at or after `not_before` (seconds of the
/// trace's clock), interpolated.
pub(super) fn find_trigger(
    trace: &Trace,
    level: f64,
    slope: Slope,
    not_before: f64,
) -> Option<f64> {
    let v = &trace.volts;
    (1..v.len()).find_map(|i| {
        let (a, b) = (f64::from(v[i - 1]), f64::from(v[i]));
        let rising = a < level && b >= level;
        let falling = a > level && b <= level;
        let hit = match slope {
            Slope::Positive => rising,
            Slope::Negative => falling,
            Slope::Either => rising || falling,
        };
        if !hit {
            return None;
        }
        let t = trace.time_of((i - 1) as f64 + (level - a) / (b - a)).secs();
        (t >= not_before).then_some(t)
    })
}

/// The record of a capture from the backend's traces, by channel; `None` when nothing
/// triggered it (in NORMal sweep the scope then waits forever).
pub(super) fn build(plan: &Plan, traces: &[(PlannedChannel, Trace)]) -> Option<Record> {
    let pre = (-plan.left).max(0.0);
    let from_source = traces
        .iter()
        .find(|(c, _)| c.channel == plan.source)
        .and_then(|(_, tr)| find_trigger(tr, plan.level, plan.slope, tr.t0.secs() + pre));
    let trigger = match from_source {
        Some(t) => t,
        None if plan.auto => traces.first()?.1.t0.secs() + pre,
        None => return None,
    };
    let start = trigger + plan.left;
    let end = start + plan.range;
    let record = traces
        .iter()
        .map(|(c, tr)| {
            let n = tr.volts.len() as f64;
            let index = |t: f64| ((t - tr.t0.secs()) / tr.dt).ceil().clamp(0.0, n) as usize;
            let (i0, i1) = (index(start), index(end));
            let i1 = i1.max(i0);
            let rec = ChannelRecord {
                volts: tr.volts[i0..i1].to_vec(),
                dt: tr.dt,
                x_origin: tr.time_of(i0 as f64).secs() - trigger,
                scale: c.scale,
                offset: c.offset,
            };
            (c.channel, rec)
        })
        .collect();
    Some(record)
}

/// `(y_increment, y_reference, top code)` of a format at `scale` V/div.
pub(super) fn vertical(format: WaveFormat, scale: f64) -> (f64, f64, f64) {
    match format {
        WaveFormat::Byte => (10.0 * scale / 256.0, 128.0, 255.0),
        WaveFormat::Word => (10.0 * scale / 65536.0, 32768.0, 65535.0),
    }
}

impl ChannelRecord {
    /// The preamble and data bytes of a transfer of at most `max_points` (every k-th sample
    /// when there are more, as the scope decimates).
    pub(super) fn transfer(
        &self,
        format: WaveFormat,
        msb_first: bool,
        max_points: Option<usize>,
    ) -> (Preamble, Vec<u8>) {
        let m = self.volts.len();
        let k = match max_points {
            Some(n) if n > 0 && m > n => m.div_ceil(n),
            _ => 1,
        };
        let (y_increment, y_reference, top) = vertical(format, self.scale);
        let codes: Vec<u16> = self
            .volts
            .iter()
            .step_by(k)
            .map(|&v| {
                ((f64::from(v) - self.offset) / y_increment + y_reference)
                    .round()
                    .clamp(0.0, top) as u16
            })
            .collect();
        let preamble = Preamble {
            format: format.code(),
            acquisition: 0,
            points: codes.len(),
            count: 1,
            x_increment: self.dt * k as f64,
            x_origin: self.x_origin,
            x_reference: 0.0,
            y_increment,
            y_origin: self.offset,
            y_reference,
        };
        let bytes = match format {
            WaveFormat::Byte => codes.iter().map(|&c| c as u8).collect(),
            WaveFormat::Word => codes
                .iter()
                .flat_map(|&c| {
                    if msb_first {
                        c.to_be_bytes()
                    } else {
                        c.to_le_bytes()
                    }
                })
                .collect(),
        };
        (preamble, bytes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::units::RigTime;

    fn trace(volts: &[f32]) -> Trace {
        Trace {
            signal: ScopeSignal::Trigger,
            t0: RigTime::from_secs(10.0),
            dt: 0.5,
            volts: volts.to_vec(),
        }
    }

    #[test]
    fn the_trigger_is_the_interpolated_crossing_with_the_slope() {
        let tr = trace(&[0.0, 0.0, 2.0, 2.0, 0.0]);
        assert_eq!(
            find_trigger(&tr, 0.5, Slope::Positive, 0.0),
            Some(10.0 + 0.5 * 1.25)
        );
        assert_eq!(
            find_trigger(&tr, 0.5, Slope::Negative, 0.0),
            Some(10.0 + 0.5 * 3.75)
        );
        assert_eq!(find_trigger(&tr, 0.5, Slope::Positive, 11.0), None);
        assert_eq!(find_trigger(&tr, 5.0, Slope::Either, 0.0), None);
    }

    #[test]
    fn the_record_is_the_window_around_the_trigger() {
        let c = PlannedChannel {
            channel: 2,
            signal: ScopeSignal::Trigger,
            scale: 1.0,
            offset: 0.0,
        };
        let plan = Plan {
            span: Duration::from_secs(2),
            range: 1.5,
            left: -0.5,
            source: 2,
            level: 1.0,
            slope: Slope::Positive,
            auto: false,
            channels: vec![c],
        };
        // Crossing half way between samples 2 and 3: t = 11.25.
        let tr = trace(&[0.0, 0.0, 0.0, 2.0, 2.0, 2.0, 2.0]);
        let rec = build(&plan, &[(c, tr.clone())]).unwrap();
        let r = &rec[&2];
        // The window [10.75, 12.25) holds samples 2, 3, 4 (t = 11, 11.5, 12).
        assert_eq!(r.volts, [0.0, 2.0, 2.0]);
        assert_eq!(r.x_origin, -0.25);
        let flat = trace(&[0.0; 7]);
        assert!(build(&plan, &[(c, flat.clone())]).is_none());
        let auto = Plan { auto: true, ..plan };
        assert_eq!(build(&auto, &[(c, flat)]).unwrap()[&2].x_origin, -0.5);
    }

    #[test]
    fn codes_round_trip_through_the_preamble_within_half_a_step() {
        let rec = ChannelRecord {
            volts: vec![-3.0, -2.5, 0.0, 0.013, 2.49, 7.0],
            dt: 1e-6,
            x_origin: -1e-4,
            scale: 0.5,
            offset: 0.0,
        };
        for format in [WaveFormat::Byte, WaveFormat::Word] {
            let (p, bytes) = rec.transfer(format, false, None);
            let codes = format.decode(&bytes).unwrap();
            assert_eq!(codes.len(), 6);
            for (&v, &c) in rec.volts[1..5].iter().zip(&codes[1..5]) {
                assert!((p.volts(c) - f64::from(v)).abs() <= p.y_increment / 2.0 + 1e-7);
            }
            // Clipped at both ends of the 10 divisions.
            assert_eq!(codes[0], 0);
            assert_eq!(f64::from(codes[5]), vertical(format, 0.5).2);
        }
        let (p, bytes) = rec.transfer(WaveFormat::Word, true, Some(4));
        assert_eq!((p.points, p.x_increment), (3, 2e-6));
        assert_eq!(bytes.len(), 6);
    }
}
