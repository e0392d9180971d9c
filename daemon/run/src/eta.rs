//! The time a run has left: the admission's cost model gives every realization a weight (its
//! least rig time, proportional to what it costs), and the measured rate of finished weight
//! per wall second turns the weight left into seconds. Before anything has finished, a prior
//! (the lab's rig time, an MD scene's compute) stands in for the rate.

use serde::Serialize;
use std::collections::BTreeMap;
use std::time::Instant;

/// How far a run is, and how long it has left.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct EtaReading {
    /// Of the run's estimated work, finished, 0 to 1.
    pub fraction: f64,
    /// Wall seconds since the run started.
    pub elapsed: f64,
    /// Wall seconds left: from the measured rate once a realization finished, else from the
    /// prior, if there is one.
    pub remaining: Option<f64>,
    /// Whether `remaining` comes from the measured rate.
    pub measured: bool,
    /// Realizations ended, of the run's.
    pub realizations_done: u64,
    pub realizations: u64,
}

/// The run's plan of work and what of it is done.
#[derive(Debug, Clone)]
pub struct Eta {
    weights: BTreeMap<String, f64>,
    total: f64,
    done: f64,
    realizations: u64,
    realizations_done: u64,
    /// Seconds from the start to the latest realization's end: the rate is measured there,
    /// and the time left counts down from it until the next one ends.
    done_at: f64,
    started: Instant,
    /// Wall seconds the whole run is expected to take before any rate is measured.
    prior: Option<f64>,
}

impl Eta {
    /// `steps`: (step, realizations, weight of one); `prior`: the expected wall seconds.
    pub fn new(steps: impl IntoIterator<Item = (String, u64, f64)>, prior: Option<f64>) -> Eta {
        let mut weights = BTreeMap::new();
        let (mut total, mut realizations) = (0.0, 0);
        for (step, n, w) in steps {
            total += n as f64 * w;
            realizations += n;
            weights.insert(step, w);
        }
        Eta {
            weights,
            total,
            done: 0.0,
            realizations,
            realizations_done: 0,
            done_at: 0.0,
            started: Instant::now(),
            prior: prior.filter(|p| p.is_finite() && *p > 0.0),
        }
    }

    /// A realization of `step` ended.
    pub fn realization_done(&mut self, step: &str) {
        self.realization_done_at(step, self.started.elapsed().as_secs_f64());
    }

    fn realization_done_at(&mut self, step: &str, elapsed: f64) {
        if let Some(w) = self.weights.get(step) {
            self.done_at = elapsed;
            self.done = (self.done + w).min(self.total);
            self.realizations_done = (self.realizations_done + 1).min(self.realizations);
        }
    }

    pub fn reading(&self) -> EtaReading {
        self.reading_at(self.started.elapsed().as_secs_f64())
    }

    fn reading_at(&self, elapsed: f64) -> EtaReading {
        let fraction = if self.total > 0.0 {
            self.done / self.total
        } else {
            0.0
        };
        let (remaining, measured) = if self.done > 0.0 {
            let at_done = self.done_at * (self.total - self.done) / self.done;
            (Some((at_done - (elapsed - self.done_at)).max(0.0)), true)
        } else {
            (self.prior.map(|p| (p - elapsed).max(0.0)), false)
        };
        EtaReading {
            fraction,
            elapsed,
            remaining,
            measured,
            realizations_done: self.realizations_done,
            realizations: self.realizations,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rate_of_finished_weight_gives_the_time_left() {
        let mut eta = Eta::new(
            [
                ("1-steady".to_string(), 2, 1.0),
                ("3-relaxation".into(), 4, 2.0),
            ],
            Some(100.0),
        );
        let r = eta.reading_at(10.0);
        assert_eq!(r.remaining, Some(90.0));
        assert!(!r.measured && r.fraction == 0.0);
        eta.realization_done_at("1-steady", 5.0);
        eta.realization_done_at("1-steady", 12.0);
        eta.realization_done_at("3-relaxation", 20.0);
        // 4 of 10 done in 20 s: 6 left at the same rate is 30 s...
        let r = eta.reading_at(20.0);
        assert!((r.fraction - 0.4).abs() < 1e-12);
        assert!((r.remaining.unwrap() - 30.0).abs() < 1e-9);
        assert!(r.measured);
        // ...counting down until the next realization ends.
        assert!((eta.reading_at(26.0).remaining.unwrap() - 24.0).abs() < 1e-9);
        assert_eq!(eta.reading_at(90.0).remaining, Some(0.0));
        assert_eq!((r.realizations_done, r.realizations), (3, 6));
        // A step the plan does not know changes nothing.
        eta.realization_done_at("9-unknown", 21.0);
        assert!((eta.reading_at(20.0).fraction - 0.4).abs() < 1e-12);
    }

    #[test]
    fn no_prior_no_estimate_until_a_realization_ends() {
        let eta = Eta::new([("1-steady".to_string(), 2, 1.0)], None);
        assert_eq!(eta.reading_at(5.0).remaining, None);
        let eta = Eta::new([("1-steady".to_string(), 2, 1.0)], Some(f64::NAN));
        assert_eq!(eta.reading_at(5.0).remaining, None);
    }
}
