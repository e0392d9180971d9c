//! What a run will cost, estimated before it starts, and whether the daemon takes it.
//!
//! Each realization's rig time is bounded from the protocol alone: a steady state is given up
//! after `steady.max_wait` (plus the window in progress, the level check and a poll), a record
//! lasts exactly what it says. The bounds of every realization, counted per step as the
//! executor runs them, give the run's rig time at least and at most, its frames, the memory its
//! largest clips and kept series take, and the size of its recording. A run whose worst case
//! exceeds the daemon's [`Budget`] is refused before anything moves, the error naming the field
//! to change; the rig's rated levels and frequency band are checked here too. The same
//! estimate gives the first ETA, which the measured rate then refines.

use crate::eta::Eta;
use crate::measure::{SCOPE_AFTER_SWITCH, SCOPE_BEFORE_TRIGGER};
use crate::protocol::sections::{Acquisition, Fields};
use crate::protocol::{AnyProtocol, Protocol, ProtocolError};
use serde::Serialize;

/// What one frame costs on the target: in memory while its clip is taken, and in the
/// recording; and the scope's sampling, whose traces a record keeps.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TargetCost {
    pub frame_bytes: f64,
    pub recorded_frame_bytes: f64,
    /// Scope samples per second of trace, per signal, and the most one trace holds.
    pub scope_rate: f64,
    pub scope_max_points: f64,
    /// Sphere-steps per rig second where the target is an MD scene (its compute).
    pub md_work_per_second: Option<f64>,
    /// The rig's rated range: the protocol's levels and frequency must lie inside it.
    pub max_gamma: f64,
    pub min_frequency: f64,
    pub max_frequency: f64,
    /// A camera that records at a rate and length set outside the daemon (the lab's Phantom,
    /// set in its own software): the protocol must ask that rate, and no clip longer.
    pub camera: Option<CameraLimits>,
}

/// What a camera set outside the daemon records.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CameraLimits {
    pub fps: f64,
    /// The longest clip it keeps from the trigger on, s.
    pub longest_clip: f64,
}

/// Bytes one recorded sphere position takes (x and y as f32).
pub const RECORDED_POSITION_BYTES: f64 = 8.0;

/// Bytes a recorded frame takes at most: its message (t, T, Tz, K, realization, step) and its
/// share of the index, and the exact moments recorded beside it where the source knows them.
pub const RECORDED_FRAME_BYTES: f64 = 100.0;
pub const RECORDED_EXACT_BYTES: f64 = 64.0;

/// Sphere-steps per CPU second of the MD engine (BENCHMARKS.md, N = 1000 on this project's
/// CI machine): the compute estimate of an MD run.
pub const MD_WORK_PER_CPU_SECOND: f64 = 1.0e8;

/// How much one run may take, as the daemon is configured.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Budget {
    /// Rig time of the worst case, hours.
    pub max_rig_hours: f64,
    /// Peak memory of the run's data (clips in flight, series kept, bootstrap), GiB.
    pub max_memory_gib: f64,
    /// Recording size of the worst case, GiB.
    pub max_recording_gib: f64,
}

impl Default for Budget {
    /// Two days of rig time: the longest the lab leaves one run unattended; memory that a lab
    /// PC or a CI runner has to spare; a recording that fits a day's disk.
    fn default() -> Self {
        Budget {
            max_rig_hours: 48.0,
            max_memory_gib: 4.0,
            max_recording_gib: 64.0,
        }
    }
}

/// The ranges of the budget's own numbers.
pub const BUDGET_RIG_HOURS: (f64, f64) = (1e-3, 24.0 * 365.0);
pub const BUDGET_MEMORY_GIB: (f64, f64) = (0.01, 1024.0);
pub const BUDGET_RECORDING_GIB: (f64, f64) = (0.01, 100_000.0);

const GIB: f64 = (1u64 << 30) as f64;

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("budget `{field}` must be in [{min}, {max}], got {value}")]
pub struct BudgetError {
    pub field: &'static str,
    pub value: f64,
    pub min: f64,
    pub max: f64,
}

impl Budget {
    pub fn validate(&self) -> Result<(), BudgetError> {
        for (field, value, (min, max)) in [
            ("max_rig_hours", self.max_rig_hours, BUDGET_RIG_HOURS),
            ("max_memory_gib", self.max_memory_gib, BUDGET_MEMORY_GIB),
            (
                "max_recording_gib",
                self.max_recording_gib,
                BUDGET_RECORDING_GIB,
            ),
        ] {
            if !(value.is_finite() && value >= min && value <= max) {
                return Err(BudgetError {
                    field,
                    value,
                    min,
                    max,
                });
            }
        }
        Ok(())
    }
}

/// One step's realizations and their bounds.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StepCost {
    pub step: &'static str,
    pub realizations: u64,
    /// Rig seconds of one realization, at least and at most.
    pub each_min: f64,
    pub each_max: f64,
    /// Frames of one realization at most, and of its longest clip.
    pub frames_each: f64,
    pub clip_frames: f64,
    /// Seconds of scope trace per realization.
    pub trace_seconds: f64,
    /// Whether the step's series are kept until its analysis (records), or only their mean.
    pub kept: bool,
}

impl StepCost {
    pub fn rig_min(&self) -> f64 {
        self.realizations as f64 * self.each_min
    }
    pub fn rig_max(&self) -> f64 {
        self.realizations as f64 * self.each_max
    }
}

/// What a run costs, estimated before it starts.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Estimate {
    pub steps: Vec<StepCost>,
    pub realizations: u64,
    /// Rig seconds, at least (every steady state detected as early as it can be) and at most
    /// (every one given up at `steady.max_wait`).
    pub rig_seconds_min: f64,
    pub rig_seconds_max: f64,
    pub frames_max: f64,
    pub memory_bytes: f64,
    pub recording_bytes: f64,
    /// CPU seconds of an MD scene's worst case, from [`MD_WORK_PER_CPU_SECOND`].
    pub md_cpu_seconds: Option<f64>,
}

/// The realizations' bounds, from the acquisition's steady criteria.
struct Bounds<'a> {
    a: &'a Acquisition,
}

impl Bounds<'_> {
    /// A level set and confirmed, then test windows until steady (or given up).
    fn prepare(&self) -> (f64, f64, f64) {
        let s = &self.a.steady;
        let period = self.a.frequency.period();
        let check = f64::from(s.level_cycles) * period;
        let min = check + f64::from(s.consecutive + 1) * s.window;
        let max = s.max_wait + s.window + check + 8.0 * period;
        (min, max, s.window)
    }

    fn steady(&self, step: &'static str, n: u64) -> StepCost {
        let (min, max, clip) = self.prepare();
        let avg = self.a.steady.average;
        let fps = self.a.camera_fps.value();
        StepCost {
            step,
            realizations: n,
            each_min: min + avg,
            each_max: max + avg,
            frames_each: fps * (max + avg),
            clip_frames: fps * clip.max(avg),
            trace_seconds: 0.0,
            kept: false,
        }
    }

    /// A steady state, then a clip of `pre + delay + post` with the scope armed around it;
    /// `delay` (a waiting time) lies anywhere in `[0, delay]`.
    fn record(&self, step: &'static str, n: u64, pre: f64, delay: f64, post: f64) -> StepCost {
        let (min, max, window) = self.prepare();
        let clip = SCOPE_BEFORE_TRIGGER + pre + delay + post;
        let fps = self.a.camera_fps.value();
        StepCost {
            step,
            realizations: n,
            each_min: min + clip - delay,
            each_max: max + clip,
            frames_each: fps * (max + clip),
            clip_frames: fps * clip.max(window),
            trace_seconds: SCOPE_BEFORE_TRIGGER + pre + delay + SCOPE_AFTER_SWITCH,
            kept: true,
        }
    }
}

fn kovacs_steps(p: &Protocol) -> Vec<StepCost> {
    let a = p.acquisition();
    let b = Bounds { a: &a };
    let n = u64::from(p.realizations);
    let w = p.gamma_w.len() as u64;
    let (pre, relax) = (p.relaxation.pre, p.relaxation.record);
    vec![
        b.steady("1-steady", 2),
        b.steady("2-steady-gamma_w", w),
        b.record("3-relaxation", n, pre, 0.0, relax),
        // The waiting time lies inside the relaxation's record.
        b.record("5-kovacs", w * n, pre, relax, p.kovacs.record),
    ]
}

/// The steps of any protocol kind, as the executor runs them.
pub fn steps(protocol: &AnyProtocol) -> Vec<StepCost> {
    match protocol {
        AnyProtocol::Kovacs(p) => kovacs_steps(p),
        AnyProtocol::Family(f) => {
            let a = f.acquisition();
            let b = Bounds { a: &a };
            let n = u64::from(f.realizations) * f.gamma_0.len() as u64;
            vec![
                b.steady("1-steady", 1),
                b.record(
                    "3-relaxation",
                    n,
                    f.relaxation.pre,
                    0.0,
                    f.relaxation.record,
                ),
            ]
        }
    }
}

/// Bytes of a series point kept per frame: t, T, Tz, K.
const SERIES_POINT_BYTES: f64 = 32.0;
/// Bytes per point of an averaged curve a bootstrap resample keeps: t, mean, stderr, count.
const CURVE_POINT_BYTES: f64 = 32.0;

/// Bytes of the two traces (drive and trigger) of one realization of `s`.
fn trace_bytes(target: &TargetCost, s: &StepCost) -> f64 {
    2.0 * 8.0 * (target.scope_rate * s.trace_seconds).min(target.scope_max_points)
}

/// The cost of `protocol` on a target, run `jobs` realizations at a time.
pub fn estimate(protocol: &AnyProtocol, target: &TargetCost, jobs: usize) -> Estimate {
    let steps = steps(protocol);
    let jobs = jobs.max(1) as f64;
    let realizations = steps.iter().map(|s| s.realizations).sum();
    let rig_seconds_min = steps.iter().map(StepCost::rig_min).sum();
    let rig_seconds_max: f64 = steps.iter().map(StepCost::rig_max).sum();
    let frames_max = steps
        .iter()
        .map(|s| s.realizations as f64 * s.frames_each)
        .sum();
    // Clips in flight (the world's and the measured copy), with their traces; then the
    // largest step's kept series; then a bootstrap's resampled curves of one group.
    let in_flight = steps
        .iter()
        .map(|s| {
            let concurrent = jobs.min(s.realizations as f64);
            concurrent * (2.0 * s.clip_frames * target.frame_bytes + trace_bytes(target, s))
        })
        .fold(0.0, f64::max);
    let kept = steps
        .iter()
        .filter(|s| s.kept)
        .map(|s| s.realizations as f64 * s.clip_frames * SERIES_POINT_BYTES)
        .fold(0.0, f64::max);
    let resamples = match protocol {
        AnyProtocol::Kovacs(p) => f64::from(p.bootstrap.resamples),
        AnyProtocol::Family(_) => 0.0,
    };
    let curve_points = steps.iter().map(|s| s.clip_frames).fold(0.0, f64::max);
    let bootstrap = resamples * curve_points * CURVE_POINT_BYTES;
    let recording_bytes = frames_max * target.recorded_frame_bytes
        + steps
            .iter()
            .map(|s| s.realizations as f64 * trace_bytes(target, s))
            .sum::<f64>();
    Estimate {
        realizations,
        rig_seconds_min,
        rig_seconds_max,
        frames_max,
        memory_bytes: in_flight + kept + bootstrap,
        recording_bytes,
        md_cpu_seconds: target
            .md_work_per_second
            .map(|w| w * rig_seconds_max / MD_WORK_PER_CPU_SECOND),
        steps,
    }
}

/// The ETA's plan of a run: each realization weighted by its least rig time; the prior is
/// the lab's rig time (one rig, in real time), a paced twin's (`pace` rig seconds per wall
/// second on each of `jobs` rigs), or an MD scene's compute spread over `jobs`.
pub fn eta_of(e: &Estimate, target: &TargetCost, lab: bool, jobs: usize, pace: Option<f64>) -> Eta {
    let jobs = jobs.max(1) as f64;
    let prior = if lab {
        Some(e.rig_seconds_min)
    } else if let Some(pace) = pace {
        Some(e.rig_seconds_min / pace / jobs)
    } else {
        target
            .md_work_per_second
            .map(|w| w * e.rig_seconds_min / MD_WORK_PER_CPU_SECOND / jobs)
    };
    Eta::new(
        e.steps
            .iter()
            .map(|s| (s.step.to_string(), s.realizations, s.each_min)),
        prior,
    )
}

/// The levels and the frequency of `protocol`, which the rig must be rated for.
fn levels(protocol: &AnyProtocol) -> (Vec<(String, f64)>, f64) {
    match protocol {
        AnyProtocol::Kovacs(p) => {
            let mut v = vec![
                ("gamma_0".to_string(), p.gamma_0.value()),
                ("gamma_s".to_string(), p.gamma_s.value()),
            ];
            v.extend(
                p.gamma_w
                    .iter()
                    .enumerate()
                    .map(|(i, g)| (format!("gamma_w[{i}]"), g.value())),
            );
            (v, p.frequency.value())
        }
        AnyProtocol::Family(f) => {
            let mut v = vec![("gamma_s".to_string(), f.gamma_s.value())];
            v.extend(
                f.gamma_0
                    .iter()
                    .enumerate()
                    .map(|(i, g)| (format!("gamma_0[{i}]"), g.value())),
            );
            (v, f.frequency.value())
        }
    }
}

/// Estimates the run and takes it, or refuses it naming the field to change: a level or a
/// frequency the rig is not rated for, or a worst case over the budget.
pub fn admit(
    protocol: &AnyProtocol,
    target: &TargetCost,
    jobs: usize,
    budget: &Budget,
) -> Result<Estimate, ProtocolError> {
    let f = Fields {
        origin: protocol.name(),
    };
    let (levels, frequency) = levels(protocol);
    for (field, g) in levels {
        if g > target.max_gamma {
            return Err(f.bad(
                &field,
                format!(
                    "= {g} is above the rig's rated Gamma of {}",
                    target.max_gamma
                ),
            ));
        }
    }
    if !(frequency >= target.min_frequency && frequency <= target.max_frequency) {
        return Err(f.bad(
            "frequency",
            format!(
                "= {frequency} Hz is outside the rig's rated band [{}, {}] Hz",
                target.min_frequency, target.max_frequency
            ),
        ));
    }
    if let Some(camera) = target.camera {
        check_camera(protocol, &camera, &f)?;
    }
    let e = estimate(protocol, target, jobs);
    let max_rig = budget.max_rig_hours * 3600.0;
    if e.rig_seconds_max > max_rig {
        let (field, advice) = over_time(protocol, &e, max_rig);
        return Err(f.bad(
            field,
            format!(
                "makes the run take up to {} of rig time (at least {}), over the budget of {} \
                 (max_rig_hours = {}){advice}",
                hours(e.rig_seconds_max),
                hours(e.rig_seconds_min),
                hours(max_rig),
                budget.max_rig_hours
            ),
        ));
    }
    let max_memory = budget.max_memory_gib * GIB;
    if e.memory_bytes > max_memory {
        return Err(f.bad(
            "camera_fps",
            format!(
                "with the records and realizations asked for needs about {:.1} GiB of memory, \
                 over the budget of {} GiB (max_memory_gib): fewer frames per second, shorter \
                 records or fewer realizations",
                e.memory_bytes / GIB,
                budget.max_memory_gib
            ),
        ));
    }
    let max_recording = budget.max_recording_gib * GIB;
    if e.recording_bytes > max_recording {
        return Err(f.bad(
            "realizations",
            format!(
                "with camera_fps and the records asked for makes a recording of up to {:.1} GiB, \
                 over the budget of {} GiB (max_recording_gib)",
                e.recording_bytes / GIB,
                budget.max_recording_gib
            ),
        ));
    }
    Ok(e)
}

/// The longest clip of each kind the protocol records, with the field that sets it: the
/// steady windows and averages, the relaxation (`pre` + `record`), and the Kovacs runs, whose
/// clip spans `pre`, the waiting time (at most the relaxation record, where t_w is found)
/// and `kovacs.record`.
fn clips(protocol: &AnyProtocol) -> Vec<(&'static str, f64)> {
    let a = match protocol {
        AnyProtocol::Kovacs(p) => p.acquisition(),
        AnyProtocol::Family(f) => f.acquisition(),
    };
    let mut v = vec![
        ("steady.window", a.steady.window),
        ("steady.average", a.steady.average),
    ];
    match protocol {
        AnyProtocol::Kovacs(p) => v.extend([
            ("relaxation.record", p.relaxation.pre + p.relaxation.record),
            (
                "kovacs.record",
                p.relaxation.pre + p.relaxation.record + p.kovacs.record,
            ),
        ]),
        AnyProtocol::Family(f) => {
            v.push(("relaxation.record", f.relaxation.pre + f.relaxation.record))
        }
    }
    v
}

fn check_camera(
    protocol: &AnyProtocol,
    camera: &CameraLimits,
    f: &Fields<'_>,
) -> Result<(), ProtocolError> {
    let fps = match protocol {
        AnyProtocol::Kovacs(p) => p.acquisition().camera_fps.value(),
        AnyProtocol::Family(p) => p.acquisition().camera_fps.value(),
    };
    if (fps - camera.fps).abs() > 0.5 {
        return Err(f.bad(
            "camera_fps",
            format!(
                "= {fps} is not the {} fps the camera is set to (the rig's                  `camera.recording.fps`)",
                camera.fps
            ),
        ));
    }
    for (field, seconds) in clips(protocol) {
        if seconds > camera.longest_clip {
            return Err(f.bad(
                field,
                format!(
                    "makes a clip of up to {seconds} s, longer than the {} s the camera keeps                      after its trigger (the rig's `camera.recording.post_trigger_frames`)",
                    camera.longest_clip
                ),
            ));
        }
    }
    Ok(())
}

/// Which field to name when the worst case is too long: the realizations when a run of one
/// realization per curve fits (with how many do), else the longest wait or record.
fn over_time(protocol: &AnyProtocol, e: &Estimate, max_rig: f64) -> (&'static str, String) {
    let n = f64::from(protocol.realizations());
    // Rig time = fixed + n * per_realization (steady steps do not scale with n).
    let scaled: f64 = e
        .steps
        .iter()
        .filter(|s| s.kept)
        .map(StepCost::rig_max)
        .sum();
    let fixed = e.rig_seconds_max - scaled;
    let per = scaled / n;
    if fixed + per <= max_rig {
        let fits = ((max_rig - fixed) / per).floor().max(1.0);
        return (
            "realizations",
            format!(": at most {fits} realizations per curve fit"),
        );
    }
    let a = match protocol {
        AnyProtocol::Kovacs(p) => p.acquisition(),
        AnyProtocol::Family(f) => f.acquisition(),
    };
    let mut durations = vec![
        ("steady.max_wait", a.steady.max_wait),
        ("steady.average", a.steady.average),
    ];
    match protocol {
        AnyProtocol::Kovacs(p) => durations.extend([
            ("relaxation.record", p.relaxation.record),
            ("kovacs.record", p.kovacs.record),
        ]),
        AnyProtocol::Family(f) => durations.push(("relaxation.record", f.relaxation.record)),
    }
    let longest = durations
        .into_iter()
        .reduce(|best, d| if d.1 > best.1 { d } else { best });
    (longest.map_or("steady.max_wait", |d| d.0), String::new())
}

/// A span of seconds as people read it: `12.3 s`, `4.5 min`, `6.7 h`.
pub fn hours(seconds: f64) -> String {
    if seconds < 120.0 {
        format!("{seconds:.1} s")
    } else if seconds < 7200.0 {
        format!("{:.1} min", seconds / 60.0)
    } else {
        format!("{:.1} h", seconds / 3600.0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::config::PAPER_SIMULATION;

    fn kinetic() -> TargetCost {
        TargetCost {
            frame_bytes: 96.0,
            recorded_frame_bytes: RECORDED_FRAME_BYTES,
            scope_rate: 20_000.0,
            scope_max_points: f64::INFINITY,
            md_work_per_second: None,
            max_gamma: 25.0,
            min_frequency: 10.0,
            max_frequency: 5000.0,
            camera: None,
        }
    }

    fn kovacs(text: &str) -> AnyProtocol {
        AnyProtocol::from_toml(text, "t").unwrap()
    }

    /// The bounds by hand for the paper's protocol: 2 + 7 steady states, 100 relaxations, 700
    /// Kovacs runs, each bounded by its waits and records.
    #[test]
    fn the_paper_protocol_by_hand() {
        let p = kovacs(PAPER_SIMULATION);
        let AnyProtocol::Kovacs(k) = &p else {
            unreachable!()
        };
        let e = estimate(&p, &kinetic(), 2);
        let s = &k.steady;
        let period = 1.0 / k.frequency.value();
        let check = f64::from(s.level_cycles) * period;
        let prep_max = s.max_wait + s.window + check + 8.0 * period;
        let n = f64::from(k.realizations);
        let w = k.gamma_w.len() as f64;
        let clip3 = SCOPE_BEFORE_TRIGGER + k.relaxation.pre + k.relaxation.record;
        let clip5 = clip3 + k.kovacs.record;
        let want = (2.0 + w) * (prep_max + s.average)
            + n * (prep_max + clip3)
            + w * n * (prep_max + clip5);
        assert!((e.rig_seconds_max - want).abs() < 1e-9 * want, "{e:?}");
        // At least: every steady state detected at once, every waiting time 0.
        let prep_min = check + f64::from(s.consecutive + 1) * s.window;
        let clip5_min = clip3 - k.relaxation.record + k.kovacs.record;
        let least = (2.0 + w) * (prep_min + s.average)
            + n * (prep_min + clip3)
            + w * n * (prep_min + clip5_min);
        assert!((e.rig_seconds_min - least).abs() < 1e-9 * least, "{e:?}");
        assert_eq!(e.realizations, 2 + 7 + k.realizations as u64 * 8);
        assert!(e.rig_seconds_min < e.rig_seconds_max);
        admit(&p, &kinetic(), 2, &Budget::default()).unwrap();
    }

    #[test]
    fn a_billion_realizations_is_refused_naming_them() {
        let text = PAPER_SIMULATION.replace("realizations = 100 ", "realizations = 100000 ");
        let p = kovacs(&text);
        let budget = Budget {
            max_rig_hours: 1.0,
            ..Budget::default()
        };
        let e = admit(&p, &kinetic(), 2, &budget).unwrap_err().to_string();
        assert!(
            e.contains("`realizations`") && e.contains("per curve fit"),
            "{e}"
        );
    }

    #[test]
    fn long_waits_are_named_when_one_realization_is_too_long() {
        let text = PAPER_SIMULATION.replace("max_wait = 60.0", "max_wait = 3600.0");
        let p = kovacs(&text);
        let budget = Budget {
            max_rig_hours: 0.5,
            ..Budget::default()
        };
        let e = admit(&p, &kinetic(), 2, &budget).unwrap_err().to_string();
        assert!(e.contains("`steady.max_wait`"), "{e}");
    }

    #[test]
    fn memory_and_recording_budgets() {
        let p = kovacs(PAPER_SIMULATION);
        let mut images = kinetic();
        images.frame_bytes = 2.0 * 1024.0 * 1024.0;
        let e = admit(&p, &images, 16, &Budget::default())
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("`camera_fps`") && e.contains("GiB of memory"),
            "{e}"
        );
        let tiny = Budget {
            max_recording_gib: 0.01,
            ..Budget::default()
        };
        let e = admit(&p, &kinetic(), 2, &tiny).unwrap_err().to_string();
        assert!(
            e.contains("`realizations`") && e.contains("recording"),
            "{e}"
        );
    }

    #[test]
    fn rated_range_is_checked() {
        let p = kovacs(PAPER_SIMULATION);
        let mut low = kinetic();
        low.max_gamma = 10.0;
        let e = admit(&p, &low, 2, &Budget::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("`gamma_0`") && e.contains("rated"), "{e}");
        let mut band = kinetic();
        band.max_frequency = 500.0;
        let e = admit(&p, &band, 2, &Budget::default())
            .unwrap_err()
            .to_string();
        assert!(e.contains("`frequency`"), "{e}");
    }

    #[test]
    fn every_shipped_protocol_fits_the_default_budget() {
        let dir = concat!(env!("CARGO_MANIFEST_DIR"), "/../../protocols");
        for entry in std::fs::read_dir(dir).unwrap() {
            let path = entry.unwrap().path();
            let p = AnyProtocol::load(&path).unwrap();
            let e = admit(&p, &kinetic(), 2, &Budget::default());
            assert!(e.is_ok(), "{}: {e:?}", path.display());
        }
    }

    #[test]
    fn budget_ranges() {
        assert!(Budget::default().validate().is_ok());
        let b = Budget {
            max_memory_gib: f64::NAN,
            ..Budget::default()
        };
        assert_eq!(b.validate().unwrap_err().field, "max_memory_gib");
    }
}
