//! Mapping the box's microsecond counter to rig time.
//!
//! The box stamps the TTL edge with its own counter; the rig needs that instant on its own
//! clock. A `TIME?` round trip brackets the box's reading: it was taken after the host sent
//! the request and before the host received the reply. So each round trip bounds the offset
//! between the two clocks to an interval as wide as the round trip, whatever the asymmetry of
//! the link. A round of several round trips gives several intervals; their intersection holds
//! the offset too, and is narrower than the narrowest of them when the delays fall
//! differently (one reply that left at once, another request that was read at once). The map
//! takes the middle of the intersection; half its width bounds the error. With one round trip
//! this is the classic midpoint with half the round trip as error; a round trip lengthened by
//! a busy USB frame or a descheduled thread only adds a loose interval.
//!
//! The counter runs at the box's crystal rate, not exactly at 1 MHz: a cheap resonator is off
//! by up to 0.5 %, which is 5 us per ms. So the map is refreshed right after every fire, which
//! keeps the edge within a few milliseconds of the anchor, and successive anchors at least
//! [`MIN_RATE_SPAN`] apart give the rate, which bounds the drift term of the uncertainty for
//! maps used later (see [`ClockMap::uncertainty`]).

use crate::units::RigTime;
use std::time::{Duration, Instant};

/// The largest rate error a working box counter can have. A measured rate further from 1 means
/// the counter is not a microsecond counter or the box rebooted between anchors; the rate is
/// then not trusted.
pub const MAX_DRIFT: f64 = 0.01;

/// Anchors closer than this give a rate too uncertain to use: errors of ~0.5 ms over one
/// second already bound it to 1e-3.
pub const MIN_RATE_SPAN: Duration = Duration::from_secs(1);

/// One `TIME?` round trip.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClockSample {
    /// The counter value the box replied with.
    pub box_us: u64,
    /// Host instant just before the request was written.
    pub sent: Instant,
    /// Host instant just after the reply was read.
    pub received: Instant,
}

impl ClockSample {
    pub fn round_trip(&self) -> Duration {
        self.received.saturating_duration_since(self.sent)
    }

    /// Whether `next` (taken after `self`) can be a fresh reading: the box counter must have
    /// advanced as much as host time did between the two exchanges, to within the drift. A
    /// stale reply (one that arrived late, after its request timed out, and was read as the
    /// reply to a later `TIME?`) holds an older count and fails this; it would otherwise
    /// narrow the intersection to a wrong offset.
    pub fn is_followed_by(&self, next: &ClockSample) -> bool {
        let Some(advanced) = next.box_us.checked_sub(self.box_us) else {
            return false;
        };
        let advanced = advanced as f64 * 1e-6;
        let least = next
            .sent
            .saturating_duration_since(self.received)
            .as_secs_f64();
        let most = next
            .received
            .saturating_duration_since(self.sent)
            .as_secs_f64();
        advanced >= least * (1.0 - MAX_DRIFT) - 2e-6 && advanced <= most * (1.0 + MAX_DRIFT) + 2e-6
    }
}

/// A point of the map: a counter value, its rig time, and a bound on the error of that time.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Anchor {
    pub box_us: u64,
    /// Rig seconds.
    pub rig: f64,
    /// Seconds.
    pub error: f64,
}

impl Anchor {
    /// The midpoint of one round trip.
    pub fn from_sample(s: &ClockSample, epoch: Instant) -> Anchor {
        let sent = rig_secs(s.sent, epoch);
        let received = rig_secs(s.received, epoch);
        Anchor {
            box_us: s.box_us,
            rig: (sent + received) / 2.0,
            error: (received - sent) / 2.0,
        }
    }

    /// The intersection of a round's intervals, referred to the counter value of its shortest
    /// round trip. Readings inconsistent with the one before them are skipped as stale;
    /// counter rates within `rate` +- [`MAX_DRIFT`] are allowed for over the round's span.
    /// `None` only for an empty round.
    pub fn from_round(samples: &[ClockSample], epoch: Instant, rate: f64) -> Option<Anchor> {
        let mut good: Vec<ClockSample> = Vec::with_capacity(samples.len());
        for s in samples {
            match good.last() {
                Some(prev) if !prev.is_followed_by(s) => {
                    tracing::warn!(box_us = s.box_us, "trigger box: stale TIME? reply skipped");
                }
                _ => good.push(*s),
            }
        }
        let best = *good.iter().min_by_key(|s| s.round_trip())?;
        let (mut lo, mut hi) = (f64::NEG_INFINITY, f64::INFINITY);
        for s in &good {
            // Rig time of the reference count as this reading bounds it.
            let span = (i128::from(best.box_us) - i128::from(s.box_us)) as f64 * 1e-6;
            let drift = span.abs() * MAX_DRIFT;
            lo = lo.max(rig_secs(s.sent, epoch) + span * rate - drift);
            hi = hi.min(rig_secs(s.received, epoch) + span * rate + drift);
        }
        if lo > hi {
            // Only a box whose counter jumps within a round gets here.
            tracing::warn!("trigger box: TIME? readings disagree; using the shortest alone");
            return Some(Anchor::from_sample(&best, epoch));
        }
        Some(Anchor {
            box_us: best.box_us,
            rig: (lo + hi) / 2.0,
            error: (hi - lo) / 2.0,
        })
    }
}

/// Box counter to rig time: a line through the anchor with the measured rate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockMap {
    anchor: Anchor,
    /// Rig seconds per box second.
    rate: f64,
    /// Bound on the error of `rate`.
    rate_error: f64,
}

impl ClockMap {
    /// A map through one anchor, assuming a nominal counter rate (error [`MAX_DRIFT`]).
    pub fn new(anchor: Anchor) -> ClockMap {
        ClockMap {
            anchor,
            rate: 1.0,
            rate_error: MAX_DRIFT,
        }
    }

    /// The map re-anchored at a newer point. When the old anchor is far enough back, the rate
    /// is measured between the two; a counter that went backwards (a rebooted box) or a rate
    /// beyond [`MAX_DRIFT`] starts afresh.
    pub fn refine(&self, anchor: Anchor) -> ClockMap {
        let old = self.anchor;
        let mut next = ClockMap::new(anchor);
        if anchor.box_us < old.box_us {
            tracing::warn!("trigger box counter went backwards (rebooted?); clock map reset");
            return next;
        }
        let span_box = (anchor.box_us - old.box_us) as f64 * 1e-6;
        if span_box < MIN_RATE_SPAN.as_secs_f64() {
            next.rate = self.rate;
            next.rate_error = self.rate_error;
            return next;
        }
        let rate = (anchor.rig - old.rig) / span_box;
        if (rate - 1.0).abs() > MAX_DRIFT {
            tracing::warn!(
                rate,
                "trigger box counter rate implausible; assuming nominal"
            );
            return next;
        }
        next.rate = rate;
        next.rate_error = (old.error + anchor.error) / span_box;
        next
    }

    /// The rig time of box counter value `box_us`.
    pub fn rig_time(&self, box_us: u64) -> RigTime {
        RigTime::from_secs(self.anchor.rig + self.box_span(box_us) * self.rate)
    }

    /// A bound on the error of [`ClockMap::rig_time`] at `box_us`, in seconds: the anchor's
    /// error, plus the rate error over the span from the anchor. Not included: the box's own
    /// latency from the edge to latching its counter (firmware; microseconds at most) and the
    /// counter's 1 us resolution.
    pub fn uncertainty(&self, box_us: u64) -> f64 {
        self.anchor.error + self.box_span(box_us).abs() * self.rate_error
    }

    /// Measured rig seconds per box second (1 until two anchors are far enough apart).
    pub fn rate(&self) -> f64 {
        self.rate
    }

    pub fn anchor(&self) -> Anchor {
        self.anchor
    }

    fn box_span(&self, box_us: u64) -> f64 {
        (i128::from(box_us) - i128::from(self.anchor.box_us)) as f64 * 1e-6
    }
}

/// Signed seconds from `epoch` to `t`.
pub fn rig_secs(t: Instant, epoch: Instant) -> f64 {
    match t.checked_duration_since(epoch) {
        Some(d) => d.as_secs_f64(),
        None => -epoch.duration_since(t).as_secs_f64(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    fn sample(epoch: Instant, sent_ms: u64, rtt_ms: u64, box_us: u64) -> ClockSample {
        ClockSample {
            box_us,
            sent: epoch + ms(sent_ms),
            received: epoch + ms(sent_ms + rtt_ms),
        }
    }

    fn map(s: &ClockSample, epoch: Instant) -> ClockMap {
        ClockMap::new(Anchor::from_sample(s, epoch))
    }

    #[test]
    fn one_reading_maps_through_the_midpoint() {
        let epoch = Instant::now();
        // Box counter = rig time + 5 s; the box read it at 11 ms (midpoint of 10..12 ms).
        let s = sample(epoch, 10, 2, 5_011_000);
        let m = map(&s, epoch);
        assert!((m.rig_time(5_011_000).secs() - 0.011).abs() < 1e-9);
        assert!((m.rig_time(5_111_000).secs() - 0.111).abs() < 1e-9);
        assert!((m.uncertainty(5_011_000) - 0.001).abs() < 1e-9);
        assert!((m.uncertainty(5_111_000) - (0.001 + 0.1 * MAX_DRIFT)).abs() < 1e-9);
        assert_eq!(Anchor::from_round(&[s], epoch, 1.0), Some(m.anchor()));
    }

    #[test]
    fn a_round_narrows_to_the_intersection_of_its_intervals() {
        let epoch = Instant::now();
        // Counter = host + 1 s exactly. The first request was read at once (1 ms into a 10 ms
        // round trip), the second reply left at once (29 ms into 20..30 ms).
        let early = sample(epoch, 0, 10, 1_001_000);
        let late = sample(epoch, 20, 10, 1_029_000);
        let a = Anchor::from_round(&[early, late], epoch, 1.0).unwrap();
        assert!(a.error < 0.0012, "{a:?}");
        let t = ClockMap::new(a).rig_time(1_001_000).secs();
        assert!((t - 0.001).abs() <= a.error, "{t} {a:?}");
        // Each alone is only good to 5 ms.
        assert!((Anchor::from_sample(&early, epoch).error - 0.005).abs() < 1e-9);
    }

    #[test]
    fn two_anchors_measure_the_rate_and_shrink_the_drift_term() {
        let epoch = Instant::now();
        // A counter 0.4 % slow: 10 s of rig time is 9.96 s of box time.
        let a = sample(epoch, 1000, 2, 1_000_000);
        let b = sample(epoch, 11_000, 2, 1_000_000 + 9_960_000);
        let m = map(&a, epoch).refine(Anchor::from_sample(&b, epoch));
        assert!((m.rate() - 10.0 / 9.96).abs() < 1e-9);
        let later = 1_000_000 + 9_960_000 + 996_000;
        assert!((m.rig_time(later).secs() - 12.001).abs() < 1e-6);
        assert!(m.uncertainty(later) < 0.001 + 1e-3 * 0.21);
    }

    #[test]
    fn close_anchors_keep_the_rate_and_a_reboot_resets_it() {
        let epoch = Instant::now();
        let at = |s: ClockSample| Anchor::from_sample(&s, epoch);
        let m =
            map(&sample(epoch, 0, 2, 0), epoch).refine(at(sample(epoch, 10_000, 2, 10_040_000)));
        let kept = m.refine(at(sample(epoch, 10_100, 2, 10_140_400)));
        assert_eq!(kept.rate(), m.rate());
        let rebooted = kept.refine(at(sample(epoch, 20_000, 2, 5)));
        assert_eq!(rebooted.rate(), 1.0);
        let wild = kept.refine(at(sample(epoch, 30_000, 2, 10_140_400 + 30_000_000)));
        assert_eq!(wild.rate(), 1.0);
    }

    #[test]
    fn a_stale_reply_does_not_pull_the_anchor() {
        let epoch = Instant::now();
        // Counter = host + 0.1 s.
        let first = sample(epoch, 0, 3, 100_001);
        // Sent at 50 ms, answered at once, but with a count from 40 ms ago: stale.
        let stale = sample(epoch, 50, 0, 110_000);
        let fresh = sample(epoch, 60, 2, 160_001);
        assert!(first.is_followed_by(&fresh));
        assert!(!first.is_followed_by(&stale));
        assert!(!fresh.is_followed_by(&first));
        let a = Anchor::from_round(&[first, stale, fresh], epoch, 1.0).unwrap();
        let t = ClockMap::new(a).rig_time(160_001).secs();
        assert!((t - 0.061).abs() <= a.error + 1e-9, "{t} {a:?}");
    }

    #[test]
    fn rig_secs_is_signed() {
        let epoch = Instant::now() + ms(100);
        assert!((rig_secs(epoch - ms(50), epoch) + 0.05).abs() < 1e-9);
        assert!((rig_secs(epoch + ms(50), epoch) - 0.05).abs() < 1e-9);
    }
}
