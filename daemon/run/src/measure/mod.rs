//! What one realization does on one rig, with what it measures with ([`Acquisition`]), never
//! a whole protocol. Every function here leaves the shaker driven as the protocol needs it;
//! stopping it on every way out is the scheduler's job.

pub mod frames;

use crate::analysis::{SteadyDetector, SteadyVerdict, WindowStats};
use crate::context::Ctx;
use crate::error::RunError;
use crate::progress::LayerFrame;
use crate::protocol::sections::Acquisition;
use crate::recorder::Topic;
pub use crate::series::{Series, SteadyValue};
use kovacs_drivers::edges::{locate_rising_edge, locate_transition};
use kovacs_drivers::{
    Accelerometer, Camera, CameraTrigger, Clip, Clock, Drive, DriverError, ErrorKind, FrameData,
    Gamma, Instrument, Oscilloscope, Rig, RigKind, RigTime, ScopeSignal, Shaker,
};
use serde::Serialize;
use std::time::Duration;

/// Seconds the scope keeps recording after the last switch: the level must be flat again in
/// the last tenth of the window around each switch, so a ramp must end within it.
pub const SCOPE_AFTER_SWITCH: f64 = 0.1;

/// Seconds the scope records before the camera trigger fires, so that the trigger edge has a
/// low level before it to be located against.
pub const SCOPE_BEFORE_TRIGGER: f64 = 2e-3;

fn drive(p: &Acquisition, gamma: Gamma) -> Drive {
    Drive {
        frequency: p.frequency,
        gamma,
    }
}

#[derive(Serialize)]
struct ShakerCommand<'a> {
    step: &'a str,
    realization: u32,
    gamma: f64,
    frequency: f64,
    accepted_at: f64,
}

/// Commands a level and records the command.
pub async fn set_level<K: RigKind>(
    rig: &mut Rig<K>,
    ctx: &Ctx,
    step: &str,
    realization: u32,
    gamma: Gamma,
) -> Result<RigTime, RunError> {
    let at = rig.shaker.set_drive(drive(&ctx.acquisition, gamma)).await?;
    if let Some(p) = &ctx.progress {
        p.setpoint(step, realization, at, gamma.value());
    }
    ctx.recorder
        .json(
            Topic::ShakerCommand,
            at,
            &ShakerCommand {
                step,
                realization,
                gamma: gamma.value(),
                frequency: ctx.acquisition.frequency.value(),
                accepted_at: at.secs(),
            },
        )
        .await;
    Ok(at)
}

#[derive(Serialize)]
struct AccelRecord<'a> {
    step: &'a str,
    realization: u32,
    commanded: f64,
    gamma: f64,
    horizontal: [f64; 2],
}

/// Waits for the controller to finish a ramp, then checks with the accelerometer that the
/// plate receives the commanded level, as the lab confirms every change.
pub async fn confirm_level<K: RigKind>(
    rig: &mut Rig<K>,
    ctx: &Ctx,
    step: &str,
    realization: u32,
    gamma: Gamma,
) -> Result<(), RunError> {
    let p = &ctx.acquisition;
    let poll = Duration::from_secs_f64(p.frequency.period() * 8.0);
    let give_up = rig.clock.now() + p.steady.max_wait;
    while rig.shaker.status().await?.ramping {
        if rig.clock.now() > give_up {
            return Err(RunError::Level {
                commanded: gamma.value(),
                measured: f64::NAN,
                message: "the controller is still ramping after steady.max_wait".into(),
            });
        }
        rig.clock.sleep(poll).await?;
    }
    // A closed-loop controller still settles (and may overshoot) when its ramp bit clears:
    // the level is read again until it is within tolerance, for at most `max_wait` of rig
    // time in all, and at most as many readings as fit in that time (a bound that holds even
    // on a clock that does not move).
    let per_reading = f64::from(p.steady.level_cycles) * p.frequency.period();
    let max_readings = (p.steady.max_wait / per_reading).ceil().clamp(1.0, 1e6) as u64;
    let mut readings = 0u64;
    loop {
        let reading = rig
            .accelerometer
            .read(p.frequency, p.steady.level_cycles)
            .await?;
        readings += 1;
        if let Some(progress) = &ctx.progress {
            progress.measured(reading.gamma.value());
        }
        ctx.recorder
            .json(
                Topic::Accel,
                reading.at,
                &AccelRecord {
                    step,
                    realization,
                    commanded: gamma.value(),
                    gamma: reading.gamma.value(),
                    horizontal: reading.horizontal,
                },
            )
            .await;
        let rel = (reading.gamma.value() - gamma.value()).abs() / gamma.value().max(1e-12);
        if rel <= p.steady.level_tolerance {
            return Ok(());
        }
        if rig.clock.now() > give_up || readings >= max_readings {
            return Err(RunError::Level {
                commanded: gamma.value(),
                measured: reading.gamma.value(),
                message: format!(
                    "the accelerometer reads {:.3} for a commanded {:.3} (tolerance {}) after \
                     {readings} readings",
                    reading.gamma.value(),
                    gamma.value(),
                    p.steady.level_tolerance
                ),
            });
        }
    }
}

/// The view's width and height and a sphere's diameter, m, from the first frame that has
/// positions.
fn extent(clip: &Clip) -> ([f64; 2], f64) {
    for f in &clip.frames {
        match &f.data {
            FrameData::Particles(p) => return ([p.box_size, p.box_size], p.sphere_diameter),
            FrameData::Image(i) => {
                return (
                    [
                        i.width as f64 * i.pixel_size_m,
                        i.height as f64 * i.pixel_size_m,
                    ],
                    i.sphere_diameter_px * i.pixel_size_m,
                );
            }
            FrameData::Located(l) => {
                return (
                    [
                        l.width as f64 * l.pixel_size_m,
                        l.height as f64 * l.pixel_size_m,
                    ],
                    l.sphere_diameter_px * l.pixel_size_m,
                );
            }
            _ => {}
        }
    }
    ([0.0, 0.0], 0.0)
}

/// Stops the camera and turns its clip into moments (see [`frames`]); every frame's positions
/// are recorded, the clip's source file referenced, and where the source knows the exact
/// moments too, they are recorded beside, with the bias of T.
async fn stop_camera<K: RigKind>(
    rig: &mut Rig<K>,
    ctx: &Ctx,
    step: &str,
    realization: u32,
    fired: RigTime,
) -> Result<Clip, RunError> {
    let clip = rig.camera.stop().await?;
    let (view, diameter) = extent(&clip);
    let frames_in_clip = clip.frames.len();
    let measured = frames::measured(clip)
        .map_err(|e| RunError::Task(format!("realization {realization} of {step}: {e}")))?;
    if !measured.positions.is_empty() || measured.clip.source.is_some() {
        ctx.recorder
            .json(
                Topic::CameraClips,
                fired,
                &serde_json::json!({
                    "realization": realization,
                    "step": step,
                    "fps": measured.clip.fps,
                    "frames": frames_in_clip,
                    "positions": measured.positions.len(),
                    "width": view[0],
                    "height": view[1],
                    "source": measured.clip.source,
                }),
            )
            .await;
    }
    if !measured.positions.is_empty() {
        ctx.recorder
            .positions_at(realization, step, fired, view, &measured.positions)
            .await;
    }
    if let (Some(progress), Some(last)) = (&ctx.progress, measured.positions.last()) {
        progress.layer(LayerFrame {
            step: step.to_string(),
            realization,
            index: last.index,
            t: last.t,
            width: view[0],
            height: view[1],
            diameter,
            x: last.x.clone(),
            y: last.y.clone(),
        });
    }
    if !measured.exact.is_empty() {
        let exact = &measured.exact;
        ctx.recorder
            .json(
                Topic::CameraExact,
                fired,
                &serde_json::json!({
                    "realization": realization,
                    "step": step,
                    "bias": frames::temperature_bias(exact),
                    "t": exact.iter().map(|e| e.t).collect::<Vec<_>>(),
                    "measured": exact.iter().map(|e| e.measured).collect::<Vec<_>>(),
                    "exact": exact.iter().map(|e| e.exact).collect::<Vec<_>>(),
                }),
            )
            .await;
    }
    Ok(measured.clip)
}

/// How often the frames of a clip in progress are taken from the camera for the live view.
const LIVE_PERIOD: Duration = Duration::from_millis(200);

/// What the live view has been shown of the clip in progress.
#[derive(Default)]
struct LiveClip {
    /// Frames taken from the camera so far.
    seen: usize,
    /// The latest position frame, to difference the next one against.
    last: Option<(u64, f64, kovacs_drivers::Particles)>,
}

impl LiveClip {
    /// Moment frames of what the camera streamed: moments as they are, positions differenced
    /// frame to frame (as [`frames::measured`] does). Images are left to the clip's end: they
    /// need the tracker.
    fn moments(&mut self, new: Vec<kovacs_drivers::Frame>) -> Vec<kovacs_drivers::Frame> {
        let mut out = Vec::with_capacity(new.len());
        for f in new {
            match f.data {
                FrameData::Moments(_) => out.push(f),
                FrameData::Particles(p) => {
                    if let Some((index, t, before)) = &self.last
                        && let Some(m) = frames::displacement_moments(before, &p, f.t - t)
                    {
                        out.push(kovacs_drivers::Frame {
                            index: *index,
                            t: 0.5 * (t + f.t),
                            data: FrameData::Moments(m),
                        });
                    }
                    self.last = Some((f.index, f.t, p));
                }
                _ => {}
            }
        }
        out
    }
}

/// Waits until `until` on the rig clock; meanwhile, where someone watches, hands the frames
/// the camera streams of the clip in progress to the live view. Taking them never moves the
/// world (see [`kovacs_drivers::Camera::peek`]): a watched run measures what an unwatched
/// one does.
async fn sleep_watching<K: RigKind>(
    rig: &mut Rig<K>,
    ctx: &Ctx,
    step: &str,
    realization: u32,
    fired: RigTime,
    until: RigTime,
    live: &mut LiveClip,
) -> Result<(), RunError> {
    let Some(progress) = &ctx.progress else {
        rig.clock.sleep_until(until).await?;
        return Ok(());
    };
    let sleep = rig.clock.sleep_until(until);
    tokio::pin!(sleep);
    let mut tick = tokio::time::interval(LIVE_PERIOD);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    tick.tick().await;
    loop {
        tokio::select! {
            done = &mut sleep => {
                done?;
                return Ok(());
            }
            _ = tick.tick() => {
                let new = rig.camera.peek(live.seen).await?;
                live.seen += new.len();
                let moments = live.moments(new);
                progress.live_frames(step, realization, fired, &moments);
            }
        }
    }
}

/// Records a clip of `duration` (camera armed, trigger fired, wait, stop) and logs its frames.
async fn record_clip<K: RigKind>(
    rig: &mut Rig<K>,
    ctx: &Ctx,
    step: &str,
    realization: u32,
    duration: f64,
) -> Result<Clip, RunError> {
    rig.camera.start(ctx.acquisition.camera_fps).await?;
    let fired = rig.trigger.fire().await?;
    if let Some(progress) = &ctx.progress {
        progress.clip_started(step, realization, duration);
    }
    let until = rig.clock.now() + duration;
    let mut live = LiveClip::default();
    sleep_watching(rig, ctx, step, realization, fired, until, &mut live).await?;
    let clip = stop_camera(rig, ctx, step, realization, fired).await?;
    if let Some(progress) = &ctx.progress {
        progress.clip_ended(step, realization);
        progress.frames(step, realization, fired, &clip.frames);
    }
    ctx.recorder
        .frames_at(realization, step, fired, &clip.frames)
        .await;
    still_driven(rig, step).await?;
    Ok(clip)
}

/// Fails unless the shaker is still driven, once a clip is recorded. A controller that
/// stopped on its own (its watchdog, an alarm) or no longer answers ends the realization at
/// once, rather than after `steady.max_wait` of measuring a layer nobody drives; what was
/// measured so far is in the recording already.
async fn still_driven<K: RigKind>(rig: &mut Rig<K>, step: &str) -> Result<(), RunError> {
    let status = rig.shaker.status().await?;
    if status.running {
        return Ok(());
    }
    let alarms = if status.alarms.is_empty() {
        "no alarm reported".to_string()
    } else {
        format!("alarms: {}", status.alarms.join(", "))
    };
    Err(RunError::Driver(DriverError::new(
        Instrument::Shaker,
        ErrorKind::State,
        format!(
            "the shaker stopped on its own during step {step}, which needs it driven ({alarms})"
        ),
    )))
}

fn temperatures(clip: &Clip) -> Vec<f64> {
    clip.frames
        .iter()
        .filter_map(|f| f.moments().map(|m| m.temperature))
        .collect()
}

#[derive(Serialize)]
struct SteadyEvent<'a> {
    step: &'a str,
    event: &'static str,
    realization: u32,
    gamma: f64,
    temperature: f64,
    windows: u32,
    detected_after: f64,
}

/// A recording that starts from a layer the rig handed over steady (no detection to record).
#[derive(Serialize)]
struct PreparedEvent<'a> {
    step: &'a str,
    event: &'static str,
    realization: u32,
    gamma: f64,
}

/// Drives at `gamma` and records test windows until the layer is statistically steady.
/// Returns the rig seconds it took and the windows used.
pub async fn prepare_steady<K: RigKind>(
    rig: &mut Rig<K>,
    ctx: &Ctx,
    step: &str,
    realization: u32,
    gamma: Gamma,
) -> Result<(f64, u32), RunError> {
    let p = ctx.acquisition;
    let start = set_level(rig, ctx, step, realization, gamma).await?;
    confirm_level(rig, ctx, step, realization, gamma).await?;
    let mut detector = SteadyDetector::new(p.steady);
    let mut last = f64::NAN;
    loop {
        let elapsed = rig.clock.now() - start;
        if elapsed > p.steady.max_wait {
            return Err(RunError::NotSteady {
                gamma: gamma.value(),
                waited: elapsed,
                relative_drift: last,
            });
        }
        let clip = record_clip(rig, ctx, step, realization, p.steady.window).await?;
        let stats = WindowStats::of(&temperatures(&clip));
        match detector.push(stats) {
            SteadyVerdict::Steady => {
                let detected_after = rig.clock.now() - start;
                ctx.recorder
                    .json(
                        Topic::ProtocolEvents,
                        rig.clock.now(),
                        &SteadyEvent {
                            step,
                            event: "steady",
                            realization,
                            gamma: gamma.value(),
                            temperature: stats.mean,
                            windows: detector.windows,
                            detected_after,
                        },
                    )
                    .await;
                return Ok((detected_after, detector.windows));
            }
            SteadyVerdict::Drifting { relative_drift } => last = relative_drift,
        }
    }
}

/// Steps 1 and 2: a steady state, detected and then averaged over `steady.average`.
pub async fn measure_steady<K: RigKind>(
    rig: &mut Rig<K>,
    ctx: &Ctx,
    step: &str,
    realization: u32,
    gamma: Gamma,
) -> Result<SteadyValue, RunError> {
    let (detected_after, windows) = prepare_steady(rig, ctx, step, realization, gamma).await?;
    let clip = record_clip(rig, ctx, step, realization, ctx.acquisition.steady.average).await?;
    // Frames of one layer are correlated over many cycles: the error is that of a correlated
    // series (blocking or tau_int, the larger), not sigma / sqrt(frames).
    let stats = kovacs_drivers::stats::estimate(&temperatures(&clip));
    let mean_of = |f: &dyn Fn(&kovacs_drivers::Moments) -> Option<f64>| {
        let v: Vec<f64> = clip
            .frames
            .iter()
            .filter_map(|fr| fr.moments().and_then(f))
            .collect();
        (!v.is_empty() && v.len() == clip.frames.len()).then(|| WindowStats::of(&v).mean)
    };
    Ok(SteadyValue {
        gamma: gamma.value(),
        temperature: stats.value,
        temperature_err: stats.stderr,
        tz: mean_of(&|m| m.tz),
        kurtosis: mean_of(&|m| m.kurtosis),
        detected_after,
        windows,
        temperature_tau: stats.tau / clip.fps,
        ensemble: 1,
        temperature_spread: None,
    })
}

/// Steps 3 and 5: from a freshly prepared steady state at `from` (Gamma_0), records `pre` seconds,
/// then applies each `(delay, gamma)` switch `delay` seconds after the previous one, and
/// records `post` seconds after the last. The instants of the trigger and of every switch are
/// located in the scope trace, and the frames' time axis is zeroed at the last switch.
#[allow(clippy::too_many_arguments)]
pub async fn record_switches<K: RigKind>(
    rig: &mut Rig<K>,
    ctx: &Ctx,
    step: &str,
    realization: u32,
    from: Gamma,
    prepared: bool,
    switches: &[(f64, Gamma)],
    pre: f64,
    post: f64,
) -> Result<Series, RunError> {
    let p = ctx.acquisition;
    if prepared {
        // The twin's branched layer: steady at `from` by construction (crate::prepared in
        // kovacs-sim), its shaker already there.
        ctx.recorder
            .json(
                Topic::ProtocolEvents,
                rig.clock.now(),
                &PreparedEvent {
                    step,
                    event: "prepared",
                    realization,
                    gamma: from.value(),
                },
            )
            .await;
    } else {
        prepare_steady(rig, ctx, step, realization, from).await?;
    }
    let total_delay: f64 = switches.iter().map(|s| s.0).sum();
    rig.scope
        .arm(Duration::from_secs_f64(
            SCOPE_BEFORE_TRIGGER + pre + total_delay + SCOPE_AFTER_SWITCH,
        ))
        .await?;
    rig.camera.start(p.camera_fps).await?;
    rig.clock
        .sleep(Duration::from_secs_f64(SCOPE_BEFORE_TRIGGER))
        .await?;
    let fired = rig.trigger.fire().await?;
    if let Some(progress) = &ctx.progress {
        progress.clip_started(step, realization, pre + total_delay + post);
    }
    let mut at = rig.clock.now() + pre;
    let mut commanded = Vec::with_capacity(switches.len());
    let mut live = LiveClip::default();
    for (i, &(delay, gamma)) in switches.iter().enumerate() {
        if i > 0 {
            at = at + delay;
        }
        sleep_watching(rig, ctx, step, realization, fired, at, &mut live).await?;
        commanded.push(set_level(rig, ctx, step, realization, gamma).await?);
    }
    let last = *commanded
        .last()
        .ok_or(RunError::Internal("no switch to record"))?;
    sleep_watching(rig, ctx, step, realization, fired, last + post, &mut live).await?;
    let clip = stop_camera(rig, ctx, step, realization, fired).await?;
    if let Some(progress) = &ctx.progress {
        progress.clip_ended(step, realization);
        progress.frames(step, realization, fired, &clip.frames);
    }
    ctx.recorder
        .frames_at(realization, step, fired, &clip.frames)
        .await;
    let drive_trace = rig.scope.fetch(ScopeSignal::Drive).await?;
    let trigger_trace = rig.scope.fetch(ScopeSignal::Trigger).await?;
    ctx.recorder.trace(realization, step, &drive_trace).await;
    ctx.recorder.trace(realization, step, &trigger_trace).await;
    still_driven(rig, step).await?;

    let trigger = locate_rising_edge(
        &trigger_trace,
        trigger_trace.t0,
        trigger_trace.t0 + SCOPE_BEFORE_TRIGGER + pre,
    )
    .map_err(|e| RunError::Locate {
        what: "the camera trigger".into(),
        source: e,
    })?;
    let mut series = Series::default();
    for (i, &c) in commanded.iter().enumerate() {
        let from = if i == 0 {
            drive_trace.t0
        } else {
            // Half way back to the previous command, at most `pre`.
            c - pre.min((c - commanded[i - 1]) / 2.0)
        };
        let to = match commanded.get(i + 1) {
            Some(&next) => c + SCOPE_AFTER_SWITCH.min((next - c) / 2.0),
            None => drive_trace.end(),
        };
        let x = locate_transition(&drive_trace, from, c, to).map_err(|e| RunError::Locate {
            what: format!("switch {} to Gamma = {}", i + 1, switches[i].1.value()),
            source: e,
        })?;
        series.switches.push(x.onset - trigger);
        series.ramps.push(x.duration);
    }
    let zero = *series.switches.last().expect("one switch at least");
    let frames = &clip.frames;
    let all_tz = frames
        .iter()
        .all(|f| f.moments().is_some_and(|m| m.tz.is_some()));
    let all_k = frames
        .iter()
        .all(|f| f.moments().is_some_and(|m| m.kurtosis.is_some()));
    for f in frames {
        let Some(m) = f.moments() else { continue };
        series.t.push(f.t - zero);
        series.temperature.push(m.temperature);
        if all_tz {
            series.tz.push(m.tz.unwrap_or(f64::NAN));
        }
        if all_k {
            series.kurtosis.push(m.kurtosis.unwrap_or(f64::NAN));
        }
    }
    Ok(series)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::progress::Progress;
    use crate::testing::{StubPool, context};
    use kovacs_drivers::RigPool;
    use std::sync::Arc;

    /// On a paced simulated rig the live view gets a clip's frames while it is recorded, and
    /// the clip as measured then takes their place: as many live points as moment frames.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_clip_in_progress_streams_to_the_live_view_and_its_end_replaces_it() {
        let scene = Arc::new(kovacs_sim::Scene::default_kinetic());
        let mut rig = kovacs_sim::build_rig(scene, 1, Some(1.0)).unwrap();
        let progress = Progress::new();
        let (ctx, _) = context("live-clip", Some(progress.clone()));
        set_level(&mut rig, &ctx, "1-steady", 0, level())
            .await
            .unwrap();
        let watcher = {
            let progress = progress.clone();
            tokio::spawn(async move {
                // The most points seen while the clip was still in progress.
                let mut during = 0;
                for _ in 0..100 {
                    tokio::time::sleep(Duration::from_millis(20)).await;
                    if progress.live().clip.is_some() {
                        during = during.max(progress.with_data(|d| d.live.at.len()));
                    }
                }
                during
            })
        };
        let clip = record_clip(&mut rig, &ctx, "1-steady", 0, 1.0)
            .await
            .unwrap();
        let during = watcher.await.unwrap();
        let moments = clip.frames.iter().filter(|f| f.moments().is_some()).count();
        assert!(moments > 900, "{moments} frames in 1 s at 1000 fps");
        assert!(
            during > 100 && during < moments,
            "{during} live points while the clip ran, of {moments}"
        );
        assert_eq!(progress.with_data(|d| d.live.at.len()), moments);
    }

    fn level() -> Gamma {
        Gamma::new(5.0).unwrap()
    }

    /// A controller that stops under the run (its watchdog, an alarm) ends the realization
    /// at the end of the clip in progress, naming the shaker, instead of leaving the steady
    /// detection to measure a layer nobody drives until `max_wait`.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_shaker_that_stopped_on_its_own_ends_the_realization_at_the_clip_end() {
        let scene = Arc::new(kovacs_sim::Scene::default_kinetic());
        let mut rig = kovacs_sim::build_rig(scene, 1, None).unwrap();
        let (ctx, _) = context("stopped-under-the-run", None);
        set_level(&mut rig, &ctx, "1-steady", 0, level())
            .await
            .unwrap();
        let clip = record_clip(&mut rig, &ctx, "1-steady", 0, 0.05).await;
        assert!(clip.is_ok(), "driven: {clip:?}");
        rig.shaker.stop().await.unwrap();
        let e = record_clip(&mut rig, &ctx, "1-steady", 0, 0.05)
            .await
            .unwrap_err();
        match &e {
            RunError::Driver(d) => {
                assert_eq!(d.instrument, Instrument::Shaker, "{e}");
                assert_eq!(d.kind, ErrorKind::State, "{e}");
                assert!(d.message.contains("stopped on its own"), "{e}");
            }
            other => panic!("expected the shaker's error, got {other}"),
        }
    }

    /// A controller that overshoots and settles is confirmed once it has settled, not
    /// refused at the first reading after its ramp bit cleared.
    #[tokio::test]
    async fn a_settling_level_is_confirmed_once_settled() {
        let pool = StubPool::new(1);
        pool.settle(&[1.3, 0.9, 1.03]);
        let (ctx, _path) = context("settle", None);
        let mut rig = pool.acquire(1).await.unwrap();
        set_level(&mut rig, &ctx, "1-steady", 0, level())
            .await
            .unwrap();
        confirm_level(&mut rig, &ctx, "1-steady", 0, level())
            .await
            .unwrap();
        pool.release(rig).await;
    }

    /// One that never gets there is refused, in a bounded number of readings.
    #[tokio::test]
    async fn a_level_that_never_settles_is_refused() {
        let pool = StubPool::new(1);
        pool.settle(&[1.3; 100_000]);
        let (ctx, _path) = context("unsettled", None);
        let mut rig = pool.acquire(1).await.unwrap();
        set_level(&mut rig, &ctx, "1-steady", 0, level())
            .await
            .unwrap();
        let e = confirm_level(&mut rig, &ctx, "1-steady", 0, level())
            .await
            .unwrap_err();
        assert!(
            matches!(&e, RunError::Level { measured, .. } if (*measured - 6.5).abs() < 1e-9),
            "{e}"
        );
        pool.release(rig).await;
    }

    /// The level check through the real Modbus drivers: the controller emulator's closed
    /// loop overshoots and settles, the DAQ emulator reads the plate like a noisy T7.
    mod on_the_wire {
        use super::*;
        use kovacs_drivers::lab::clock::MonotonicClock;
        use kovacs_drivers::modbus::emulator::{
            AnalogSource, ControllerEmulator, ControllerEmulatorConfig, DaqEmulator,
            DaqEmulatorConfig, IdealShaker, IdealShakerProbe, Settling, ShakerBackend,
        };
        use kovacs_drivers::modbus::{
            AxisCalibration, LabJackAccelerometer, LabJackConfig, ModbusShaker, ModbusShakerConfig,
            ModbusShakerLimits,
        };
        use kovacs_drivers::{
            Camera, CameraTrigger, Clip, DriverError, ErrorKind, Hertz, Instrument, Oscilloscope,
            Rig, RigKind, RigTime, ScopeSignal, Trace,
        };

        struct Wired;

        impl RigKind for Wired {
            type Shaker = ModbusShaker;
            type Accelerometer = LabJackAccelerometer;
            type Oscilloscope = Unused;
            type Trigger = Unused;
            type Camera = Unused;
            type Clock = MonotonicClock;
        }

        /// The instruments a level check never touches.
        struct Unused;

        fn unused<T>() -> kovacs_drivers::error::Result<T> {
            Err(DriverError::new(
                Instrument::Camera,
                ErrorKind::State,
                "not part of a level check",
            ))
        }

        impl Oscilloscope for Unused {
            async fn arm(&mut self, _span: Duration) -> kovacs_drivers::error::Result<()> {
                unused()
            }
            async fn fetch(&mut self, _s: ScopeSignal) -> kovacs_drivers::error::Result<Trace> {
                unused()
            }
        }

        impl CameraTrigger for Unused {
            async fn fire(&mut self) -> kovacs_drivers::error::Result<RigTime> {
                unused()
            }
        }

        impl Camera for Unused {
            async fn start(&mut self, _fps: Hertz) -> kovacs_drivers::error::Result<()> {
                unused()
            }
            async fn stop(&mut self) -> kovacs_drivers::error::Result<Clip> {
                unused()
            }
        }

        /// The plate's vertical accelerometer at 10 mV/g: the level the controller delivers
        /// to its shaker, at the drive's frequency.
        struct Plate {
            probe: IdealShakerProbe,
            epoch: tokio::time::Instant,
        }

        impl AnalogSource for Plate {
            fn volts(&self, channel: u16) -> f64 {
                let t = self.epoch.elapsed().as_secs_f64();
                match (channel, self.probe.drive()) {
                    (0, Some(d)) => {
                        0.01 * d.gamma.value()
                            * (std::f64::consts::TAU * d.frequency.value() * t).sin()
                    }
                    _ => 0.0,
                }
            }
        }

        /// A rig whose controller settles in `settling`, with the level check reading 20
        /// cycles at 180 Hz to 1 %, for at most `max_wait` seconds.
        async fn rig(
            settling: Settling,
            max_wait: f64,
        ) -> (
            Rig<Wired>,
            Ctx,
            ControllerEmulator<IdealShaker>,
            DaqEmulator,
        ) {
            let (shaker, probe) = IdealShaker::new();
            let controller = ControllerEmulator::start(
                ShakerBackend::new(shaker),
                ControllerEmulatorConfig {
                    settling,
                    tick: Duration::from_millis(1),
                    ..ControllerEmulatorConfig::default()
                },
            )
            .await
            .unwrap();
            let plate = Plate {
                probe,
                epoch: tokio::time::Instant::now(),
            };
            let daq = DaqEmulator::start(Arc::new(plate), DaqEmulatorConfig::t7_ethernet())
                .await
                .unwrap();
            let mut config = ModbusShakerConfig::new(ModbusShakerLimits {
                max_gamma: Gamma::new(10.0).unwrap(),
                min_frequency: Hertz::new(5.0).unwrap(),
                max_frequency: Hertz::new(1000.0).unwrap(),
                max_step: None,
                max_ramp_rate: None,
            });
            config.ramp_rate = 0.0;
            let epoch = std::time::Instant::now();
            let shaker = ModbusShaker::connect_tcp(controller.address(), config)
                .await
                .unwrap();
            let cal = |ch| AxisCalibration::mv_per_g(ch, 10.0);
            let accelerometer = LabJackAccelerometer::connect_tcp(
                daq.address(),
                LabJackConfig::new(cal(0), cal(1), cal(2)),
            )
            .await
            .unwrap();
            let rig = Rig {
                shaker,
                accelerometer,
                scope: Unused,
                trigger: Unused,
                camera: Unused,
                clock: MonotonicClock::new(epoch),
            };
            let (mut ctx, _path) = context("on-the-wire", None);
            ctx.acquisition.frequency = Hertz::new(180.0).unwrap();
            ctx.acquisition.steady.level_cycles = 20;
            ctx.acquisition.steady.level_tolerance = 0.01;
            ctx.acquisition.steady.max_wait = max_wait;
            (rig, ctx, controller, daq)
        }

        #[tokio::test]
        async fn an_overshooting_controller_is_confirmed_once_it_settled() {
            let settling = Settling {
                time: Duration::from_millis(150),
                overshoot: 0.1,
            };
            let (mut rig, ctx, controller, _daq) = rig(settling, 3.0).await;
            let check = async {
                set_level(&mut rig, &ctx, "1-steady", 0, level())
                    .await
                    .unwrap();
                // The ramp bit is clear at once: a step, no ramp. The level is not there yet.
                assert!(!rig.shaker.status().await.unwrap().ramping);
                assert!((controller.snapshot().level - 5.0).abs() > 0.05);
                confirm_level(&mut rig, &ctx, "1-steady", 0, level())
                    .await
                    .unwrap();
                assert!((controller.snapshot().level - 5.0).abs() < 0.05);
                rig.shaker.stop().await.unwrap();
            };
            tokio::time::timeout(Duration::from_secs(20), check)
                .await
                .expect("bounded");
        }

        #[tokio::test]
        async fn a_controller_that_does_not_settle_in_time_is_refused() {
            let settling = Settling {
                time: Duration::from_secs(10),
                overshoot: 0.05,
            };
            let (mut rig, ctx, _controller, _daq) = rig(settling, 0.3).await;
            let check = async {
                set_level(&mut rig, &ctx, "1-steady", 0, level())
                    .await
                    .unwrap();
                let e = confirm_level(&mut rig, &ctx, "1-steady", 0, level())
                    .await
                    .unwrap_err();
                assert!(
                    matches!(&e, RunError::Level { measured, .. } if *measured < 4.5),
                    "{e}"
                );
                assert!(e.to_string().contains("accelerometer reads"), "{e}");
                rig.shaker.stop().await.unwrap();
            };
            tokio::time::timeout(Duration::from_secs(20), check)
                .await
                .expect("bounded");
        }
    }
}
