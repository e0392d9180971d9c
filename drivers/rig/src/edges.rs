//! Locating instants in scope traces, as the lab does by hand: the drive change and the
//! camera trigger, each to a fraction of a sample.
//!
//! A level change is located by its onset: the instant the drive starts to move. A sample is
//! taken to be the signal's mean over its interval (an integrating converter, or a front end
//! whose bandwidth matches the sample rate: a jump between two samples leaves a sample part
//! way, and so its sub-sample position). The change's midpoint then follows exactly from the
//! area between the signal and its new level around the change, for any change symmetric about
//! its midpoint (a jump, a linear ramp), and its duration from the 20 % and 80 % crossings of
//! the smoothed signal; the onset is the midpoint less half the duration. The levels come from
//! medians of many samples, so noise on the flat parts moves neither.

use crate::oscilloscope::Trace;
use crate::units::RigTime;
use serde::Serialize;

/// Why an instant could not be located.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EdgeError {
    #[error(
        "the search window [{from}, {to}] holds only {samples} samples of the trace, which \
         spans [{trace_from}, {trace_to}]"
    )]
    TooShort {
        from: f64,
        to: f64,
        samples: usize,
        trace_from: f64,
        trace_to: f64,
    },
    #[error(
        "no clear level change between {from} s and {to} s: the step ({step:.3e} V) is not \
         above {min_snr} times its uncertainty ({noise:.3e} V)"
    )]
    NoTransition {
        from: f64,
        to: f64,
        step: f64,
        noise: f64,
        min_snr: f64,
    },
}

/// A located level change.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Transition {
    /// When the level starts to change.
    pub onset: RigTime,
    /// When it is half way.
    pub midpoint: RigTime,
    /// How long the change takes from start to end, seconds (0 for a jump, to within a sample).
    pub duration: f64,
    /// Median levels before and after, volts.
    pub before: f64,
    pub after: f64,
    /// Robust noise estimate of the flat parts, volts.
    pub noise: f64,
}

/// The step must stand this many noise deviations above the noise to count.
const MIN_SNR: f64 = 8.0;

fn window(trace: &Trace, from: RigTime, to: RigTime) -> Result<(usize, usize), EdgeError> {
    let n = trace.volts.len();
    let idx = |t: RigTime| ((t - trace.t0) / trace.dt).clamp(0.0, n as f64);
    let (a, b) = (idx(from).ceil() as usize, idx(to).floor() as usize);
    let b = b.min(n);
    if b <= a || b - a < 16 {
        return Err(EdgeError::TooShort {
            from: from.secs(),
            to: to.secs(),
            samples: b.saturating_sub(a),
            trace_from: trace.t0.secs(),
            trace_to: trace.t0.secs() + n as f64 * trace.dt,
        });
    }
    Ok((a, b))
}

fn median(values: &mut [f64]) -> f64 {
    let mid = values.len() / 2;
    let (_, m, _) = values.select_nth_unstable_by(mid, f64::total_cmp);
    *m
}

/// Robust standard deviation from the median absolute deviation of successive differences,
/// which a step does not inflate.
fn noise_of(samples: &[f64]) -> f64 {
    if samples.len() < 3 {
        return 0.0;
    }
    let mut d: Vec<f64> = samples.windows(2).map(|w| w[1] - w[0]).collect();
    let med = median(&mut d);
    let mut dev: Vec<f64> = d.iter().map(|x| (x - med).abs()).collect();
    // MAD -> sigma for a Gaussian is 1.4826; a difference of two samples has sqrt(2) sigma.
    median(&mut dev) * 1.4826 / std::f64::consts::SQRT_2
}

/// Locates the one level change of `trace` between `from` and `to` that starts no earlier
/// than `not_before` (the command that caused it: nothing changes before its command).
///
/// The level before is the median of [`from`, `not_before`], the level after the median of the
/// last tenth of [`not_before`, `to`], so the window must end on the new flat level and hold
/// exactly one change after `not_before`.
pub fn locate_transition(
    trace: &Trace,
    from: RigTime,
    not_before: RigTime,
    to: RigTime,
) -> Result<Transition, EdgeError> {
    let (a, b) = window(trace, from, to)?;
    let raw: Vec<f64> = trace.volts[a..b].iter().map(|&v| f64::from(v)).collect();
    let n = raw.len();
    let start = (((not_before - trace.t0) / trace.dt).floor() as isize - a as isize)
        .clamp(0, n as isize) as usize;
    if start < 4 || n - start < 8 {
        return Err(EdgeError::TooShort {
            from: from.secs(),
            to: to.secs(),
            samples: start.min(n - start),
            trace_from: trace.t0.secs(),
            trace_to: trace.t0.secs() + n as f64 * trace.dt,
        });
    }
    let tail = ((n - start) / 10).max(4);
    let before = median(&mut raw[..start].to_vec());
    let after = median(&mut raw[n - tail..].to_vec());
    let noise = noise_of(&raw);
    let step = after - before;
    // The levels are medians of many samples: what the step must stand out of is their
    // standard error (1.2533 sigma / sqrt(n) for a median of Gaussian noise), not the noise
    // of one sample.
    let level_error = 1.2533 * noise * (1.0 / start as f64 + 1.0 / tail as f64).sqrt();
    let clear = step.abs() > MIN_SNR * level_error && step != 0.0;
    if !clear {
        return Err(EdgeError::NoTransition {
            from: from.secs(),
            to: to.secs(),
            step: step.abs(),
            noise: level_error,
            min_snr: MIN_SNR,
        });
    }
    // Smooth just enough that the noise cannot fake a crossing: a centred moving average whose
    // width brings the noise to a twentieth of the step.
    let ratio = 20.0 * noise / step.abs();
    let half = ((ratio * ratio / 2.0).ceil() as usize).min(n / 8);
    let smooth = moving_average(&raw, half);
    // Progress of the signal from `before` (0) to `after` (1).
    let p = |i: usize| (smooth[i] - before) / step;
    let Some(i80) = (start..n).find(|&i| p(i) >= 0.8) else {
        return Err(EdgeError::NoTransition {
            from: from.secs(),
            to: to.secs(),
            step: step.abs(),
            noise,
            min_snr: MIN_SNR,
        });
    };
    let cross = |level: f64, upto: usize| -> f64 {
        // Last sample below `level` before `upto`, interpolated to the crossing.
        let i = (0..upto).rev().find(|&i| p(i) < level).unwrap_or(0);
        let (p0, p1) = (p(i), p(i + 1));
        let frac = if p1 > p0 {
            ((level - p0) / (p1 - p0)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        (a + i) as f64 + frac
    };
    let i20 = cross(0.2, i80);
    let i80f = cross(0.8, i80 + 1);
    let span = (i80f - i20).max(0.0);
    // The 20-80 % span S of a linear ramp of D samples after a moving average of width w:
    // 0.6 w while D <= 0.4 w (no shorter change can be told from a jump), then
    // D + w - 2 sqrt(0.4 w D), then 0.6 D once D >= 2.5 w (both crossings on the ramp's
    // straight part). Inverted here, with the samples' own averaging counted into w, and a
    // margin of two deviations of S (the smoothing leaves a twentieth of the step as noise)
    // before a change counts as a ramp.
    let width = (2 * half + 2) as f64;
    let duration_samples = if span <= 0.6 * width + 0.15 * width {
        0.0
    } else if span >= 1.5 * width {
        span / 0.6
    } else {
        ((0.4 * width).sqrt() + (span - 0.6 * width).sqrt()).powi(2)
    };
    // The midpoint from the area: over samples lo..=hi that start on the old level and end on
    // the new one, each the mean over [i - 1/2, i + 1/2], the sum of the progress is exactly
    // hi + 1/2 - midpoint for a change symmetric about its midpoint. The window spans the
    // change and a few samples either side, so that little noise enters the sum.
    let margin = half + 3 + duration_samples.ceil() as usize;
    let lo = ((i20 - a as f64).floor() as usize).saturating_sub(margin);
    let hi = (((i80f - a as f64).ceil() as usize) + margin).min(n - 1);
    let progress: f64 = raw[lo..=hi].iter().map(|v| (v - before) / step).sum();
    let midpoint = a as f64 + hi as f64 + 0.5 - progress;
    let onset = midpoint - duration_samples / 2.0;
    Ok(Transition {
        onset: trace.time_of(onset),
        midpoint: trace.time_of(midpoint),
        duration: duration_samples * trace.dt,
        before,
        after,
        noise,
    })
}

fn moving_average(x: &[f64], half: usize) -> Vec<f64> {
    if half == 0 {
        return x.to_vec();
    }
    let n = x.len();
    let mut prefix = Vec::with_capacity(n + 1);
    prefix.push(0.0);
    for v in x {
        prefix.push(prefix.last().unwrap() + v);
    }
    (0..n)
        .map(|i| {
            let lo = i.saturating_sub(half);
            let hi = (i + half + 1).min(n);
            (prefix[hi] - prefix[lo]) / (hi - lo) as f64
        })
        .collect()
}

/// Locates the first rising edge of a logic signal (the camera trigger) between `from` and
/// `to`: its midpoint, from the area between the samples and the high level around the first
/// crossing of the half-way level (exact for an edge whose rise is symmetric, the samples being
/// means over their intervals; see the module's notes).
pub fn locate_rising_edge(trace: &Trace, from: RigTime, to: RigTime) -> Result<RigTime, EdgeError> {
    let (a, b) = window(trace, from, to)?;
    let v = &trace.volts[a..b];
    let (lo, hi) = v
        .iter()
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &x| {
            (lo.min(x), hi.max(x))
        });
    let noise = noise_of(&v.iter().map(|&x| f64::from(x)).collect::<Vec<_>>());
    let step = f64::from(hi - lo);
    let clear = step > MIN_SNR * noise && step != 0.0;
    if !clear {
        return Err(EdgeError::NoTransition {
            from: from.secs(),
            to: to.secs(),
            step,
            noise,
            min_snr: MIN_SNR,
        });
    }
    let mid = f64::from(lo) + step / 2.0;
    let i = v
        .windows(2)
        .position(|w| f64::from(w[0]) < mid && f64::from(w[1]) >= mid)
        .ok_or(EdgeError::NoTransition {
            from: from.secs(),
            to: to.secs(),
            step,
            noise,
            min_snr: MIN_SNR,
        })?;
    // Samples i - 3 ..= i + 4 hold the rise, as long as they stay on the two levels: the
    // window ends before the pulse falls again.
    let (low, high) = (f64::from(lo), f64::from(hi));
    let first = i.saturating_sub(3);
    let mut last = i + 1;
    while last + 1 < v.len() && last < i + 4 && f64::from(v[last + 1]) >= mid {
        last += 1;
    }
    let progress: f64 = v[first..=last]
        .iter()
        .map(|&x| (f64::from(x) - low) / (high - low))
        .sum();
    Ok(trace.time_of(a as f64 + last as f64 + 0.5 - progress))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::oscilloscope::ScopeSignal;

    /// A deterministic, roughly Gaussian noise source (sum of uniforms), so the tests do not
    /// depend on a random-number crate.
    fn noise(seed: &mut u64) -> f64 {
        let mut s = 0.0;
        for _ in 0..12 {
            *seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            s += (*seed >> 11) as f64 / (1u64 << 53) as f64;
        }
        s - 6.0
    }

    /// A level trace that changes from `v0` to `v1` starting at `onset`, linearly over `ramp`
    /// seconds, each sample the mean of the signal over its interval [t - dt/2, t + dt/2]
    /// (computed exactly), plus noise.
    fn ramp_trace(onset: f64, ramp: f64, v0: f64, v1: f64, sigma: f64, seed: u64) -> Trace {
        let dt = 1e-4;
        let mut seed = seed;
        // The integral of the level from 0 to t.
        let area = |t: f64| {
            if t <= onset {
                v0 * t
            } else if t >= onset + ramp {
                v0 * onset + (v0 + v1) / 2.0 * ramp + v1 * (t - onset - ramp)
            } else {
                let x = t - onset;
                v0 * onset + v0 * x + (v1 - v0) * x * x / (2.0 * ramp)
            }
        };
        let volts = (0..4000)
            .map(|i| {
                let t = i as f64 * dt;
                let mean = (area(t + dt / 2.0) - area(t - dt / 2.0)) / dt;
                (mean + sigma * noise(&mut seed)) as f32
            })
            .collect();
        Trace {
            signal: ScopeSignal::Drive,
            t0: RigTime::from_secs(0.0),
            dt,
            volts,
        }
    }

    #[test]
    fn a_jump_is_located_exactly_wherever_it_falls_between_samples() {
        for k in 0..=20 {
            // From on a sample to half way and on to the next one.
            let onset = 0.1234 + f64::from(k) * 5e-6;
            for (v0, v1) in [(5.0, 2.0), (1.0, 1.1)] {
                let tr = ramp_trace(onset, 0.0, v0, v1, 0.0, 1);
                let x = locate_transition(&tr, tr.t0, RigTime::from_secs(0.1), tr.end()).unwrap();
                assert!((x.onset.secs() - onset).abs() < 1e-9, "{k}: {x:?}");
                assert_eq!(x.duration, 0.0, "{k}");
            }
        }
    }

    #[test]
    fn a_ramp_is_located_to_a_small_part_of_a_sample() {
        for k in 0..10 {
            let onset = 0.2 + f64::from(k) * 1.3e-5;
            let tr = ramp_trace(onset, 0.01, 1.0, 3.0, 0.0, 1);
            let x = locate_transition(&tr, tr.t0, RigTime::from_secs(0.19), tr.end()).unwrap();
            // The midpoint exactly; the onset as well as the duration is estimated.
            assert!(
                (x.midpoint.secs() - (onset + 0.005)).abs() < 1e-9,
                "{k}: {x:?}"
            );
            assert!((x.onset.secs() - onset).abs() < 1e-4, "{k}: {x:?}");
        }
    }

    #[test]
    fn noisy_ramp_onset_is_located_well_below_a_frame() {
        for seed in 1..20 {
            let onset = 0.1 + 0.0137 * seed as f64;
            let tr = ramp_trace(onset, 0.02, 1.0, 3.0, 0.02, seed);
            let x =
                locate_transition(&tr, tr.t0, RigTime::from_secs(onset - 0.005), tr.end()).unwrap();
            // One camera frame at 1000 fps is 1e-3 s.
            assert!((x.onset.secs() - onset).abs() < 3e-4, "seed {seed}: {x:?}");
            assert!((x.duration - 0.02).abs() < 1e-3, "seed {seed}: {x:?}");
        }
    }

    #[test]
    fn a_step_of_a_few_sample_deviations_is_found_from_its_many_samples() {
        // A step of 5 noise deviations of one sample (Gamma 5.0 -> 5.5 on a noisy scope):
        // hundreds of samples on each side pin both levels far better than that.
        for seed in 1..10 {
            let tr = ramp_trace(0.2, 0.0, 1.0, 1.1, 0.02, seed);
            let x = locate_transition(&tr, tr.t0, RigTime::from_secs(0.19), tr.end()).unwrap();
            assert!((x.onset.secs() - 0.2).abs() < 5e-4, "seed {seed}: {x:?}");
        }
    }

    #[test]
    fn flat_trace_is_refused() {
        let tr = ramp_trace(0.2, 0.0, 1.0, 1.0, 0.01, 3);
        let e = locate_transition(&tr, tr.t0, RigTime::from_secs(0.1), tr.end()).unwrap_err();
        assert!(matches!(e, EdgeError::NoTransition { .. }), "{e}");
    }

    #[test]
    fn window_picks_one_of_two_changes() {
        let mut tr = ramp_trace(0.1, 0.0, 4.0, 1.0, 0.01, 5);
        let second = ramp_trace(0.3, 0.005, 0.0, 1.5, 0.0, 6);
        for (v, s) in tr.volts.iter_mut().zip(&second.volts) {
            *v += *s;
        }
        let a = locate_transition(
            &tr,
            tr.t0,
            RigTime::from_secs(0.09),
            RigTime::from_secs(0.25),
        )
        .unwrap();
        let b = locate_transition(
            &tr,
            RigTime::from_secs(0.25),
            RigTime::from_secs(0.299),
            tr.end(),
        )
        .unwrap();
        assert!((a.onset.secs() - 0.1).abs() < 2e-4, "{a:?}");
        assert!((b.onset.secs() - 0.3).abs() < 2e-4, "{b:?}");
    }

    #[test]
    fn a_change_soon_after_the_window_start_is_found() {
        // Two changes 4 ms apart (a Kovacs switch at a short waiting time): the second one's
        // window starts 2 ms before its command and is mostly the new level.
        let mut tr = ramp_trace(0.1, 0.0, 4.0, 1.0, 0.002, 8);
        let second = ramp_trace(0.1045, 0.0, 0.0, 0.6, 0.0, 9);
        for (v, s) in tr.volts.iter_mut().zip(&second.volts) {
            *v += *s;
        }
        let x = locate_transition(
            &tr,
            RigTime::from_secs(0.102),
            RigTime::from_secs(0.104),
            RigTime::from_secs(0.2),
        )
        .unwrap();
        assert!((x.onset.secs() - 0.1045).abs() < 2e-4, "{x:?}");
        assert!((x.after - x.before - 0.6).abs() < 0.01, "{x:?}");
    }

    #[test]
    fn a_trigger_edge_is_located_exactly_between_samples() {
        for k in 0..=20 {
            let edge = 0.05 + f64::from(k) * 5e-6;
            let tr = ramp_trace(edge, 0.0, 0.0, 5.0, 0.0, 1);
            let t = locate_rising_edge(&tr, tr.t0, tr.end()).unwrap();
            assert!((t.secs() - edge).abs() < 1e-9, "{k}: {t:?}");
        }
    }
}
