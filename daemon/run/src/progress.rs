//! What a run in progress shows to whoever watches it (the HTTP API and its panel), and the
//! gate that pauses it at a step boundary.
//!
//! The run publishes into a [`Progress`] without ever waiting on a watcher: the live
//! state goes to a `watch` channel (watchers see the latest value, never a queue), events go
//! to a `broadcast` channel whose slow receivers skip what they missed, and the curves and
//! table so far are kept in a [`RunData`] behind a mutex that is only held for a copy. So no
//! number of watchers can slow a run down or change what it computes.

use crate::analysis::AveragedCurve;
use crate::error::RunError;
use crate::eta::{Eta, EtaReading};
use crate::results::{KovacsEntry, WaitingTime};
use kovacs_drivers::{Frame, RigTime};
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::{Arc, Mutex, MutexGuard};
use tokio::sync::{broadcast, watch};
use tokio_util::sync::CancellationToken;

/// Events the broadcast channel holds for a slow receiver before it starts skipping.
const EVENT_CAPACITY: usize = 1024;

/// Frames of the realization in progress kept for the live plot; beyond this the oldest half
/// goes, so a very long record costs bounded memory and the recent part stays whole.
const MAX_LIVE_FRAMES: usize = 400_000;

/// Where a run is, as a panel shows it. Every field is `None` until the run gets there.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct LiveState {
    /// The step in progress, e.g. `3-relaxation`.
    pub step: Option<String>,
    /// Its number, 1 to 5.
    pub step_index: Option<u32>,
    /// The latest realization started in this step, from 1.
    pub realization: Option<u32>,
    /// Realizations this step runs.
    pub realizations: Option<u32>,
    /// Realizations of this step that have ended.
    pub realizations_done: Option<u32>,
    /// The Gamma last commanded.
    pub gamma_setpoint: Option<f64>,
    /// The Gamma the accelerometer last read.
    pub gamma_measured: Option<f64>,
    /// The horizontal temperature of the latest frame, J.
    pub latest_t: Option<f64>,
    /// A pause was asked for; the run stops at the next step boundary.
    pub pause_requested: bool,
    /// The run waits at a step boundary.
    pub paused: bool,
    /// The longest clip being recorded now (realizations run in parallel, and a short clip
    /// started beside a long one must not hide it): what the rig is busy with longest.
    pub clip: Option<ClipInProgress>,
}

/// A clip being recorded.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClipInProgress {
    /// The realization's step (`1-steady` for a family's steady state).
    pub step: String,
    pub realization: u32,
    /// Seconds of rig time the clip lasts.
    pub seconds: f64,
}

/// A row of the Kovacs table, as soon as its curve is analysed.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct KovacsRow {
    pub gamma_w: f64,
    pub t_w: f64,
    pub h_min: f64,
    pub h_min_err: f64,
    pub t_min: f64,
    pub t_m: Option<f64>,
    #[serde(rename = "T_s_star")]
    pub t_s_star: f64,
    pub switch_mismatch: f64,
    pub realizations: u32,
}

impl From<&KovacsEntry> for KovacsRow {
    fn from(e: &KovacsEntry) -> Self {
        KovacsRow {
            gamma_w: e.gamma_w,
            t_w: e.t_w,
            h_min: e.h_min,
            h_min_err: e.h_min_err,
            t_min: e.t_min,
            t_m: e.t_m,
            t_s_star: e.t_s_star,
            switch_mismatch: e.switch_mismatch,
            realizations: e.realizations,
        }
    }
}

/// What happened, for watchers that follow events rather than poll.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "kebab-case")]
pub enum ProgressEvent {
    StepStarted {
        step: String,
        index: u32,
        realizations: u32,
    },
    StepDone {
        step: String,
        index: u32,
        detail: String,
    },
    /// A Kovacs row is in [`RunData::rows`].
    Row(KovacsRow),
    /// An averaged curve is in [`RunData`]: `relaxation/T`, `waiting-times`,
    /// `kovacs/<gamma_w>/H`.
    Curve {
        name: String,
    },
    Paused {
        step: String,
    },
    Resumed,
}

/// The realization whose frames the live plot shows.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LiveCurve {
    /// (step, realization index from 0) of the realization followed.
    pub followed: Option<(String, u32)>,
    /// Rig time of each frame, s, and its T, J.
    pub at: Vec<f64>,
    pub temperature: Vec<f64>,
    /// Rig time of the followed realization's latest trigger: the plot's t = 0.
    pub trigger: Option<f64>,
    /// (rig time, Gamma) of every level commanded on the followed realization.
    pub setpoint: Vec<(f64, f64)>,
}

/// The spheres of one frame, as a view of the layer draws them: the last frame of the latest
/// clip that had positions.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LayerFrame {
    pub step: String,
    /// From 0.
    pub realization: u32,
    /// Frame number and seconds from its clip's trigger.
    pub index: u64,
    pub t: f64,
    /// The view, m: the periodic box on the MD scenes, the image on tracked frames.
    pub width: f64,
    pub height: f64,
    /// A sphere's diameter, m.
    pub diameter: f64,
    /// Centres, m from the view's corner.
    pub x: Vec<f32>,
    pub y: Vec<f32>,
}

/// The curves and the table so far.
#[derive(Debug, Clone, Default)]
pub struct RunData {
    pub live: LiveCurve,
    /// The layer as last seen.
    pub layer: Option<std::sync::Arc<LayerFrame>>,
    /// Step 3's averaged T.
    pub relaxation: Option<AveragedCurve>,
    pub waiting_times: Vec<WaitingTime>,
    /// Step 5: H(t) by Gamma_w index.
    pub kovacs: BTreeMap<usize, (f64, AveragedCurve)>,
    /// Step 5: the table, by Gamma_w index.
    pub rows: BTreeMap<usize, KovacsRow>,
    /// (rig time, Gamma) of the levels commanded on each realization under way, by (step,
    /// realization): the live plot can take a realization up halfway through (when the
    /// one it followed ends first, on another rig), and its setpoint curve then starts
    /// with the levels already commanded.
    pub levels: BTreeMap<(String, u32), Vec<(f64, f64)>>,
}

struct Inner {
    live: watch::Sender<LiveState>,
    events: broadcast::Sender<ProgressEvent>,
    data: Mutex<RunData>,
    pause: watch::Sender<bool>,
    eta: Mutex<Option<Eta>>,
}

/// The publishing end of a run's progress, shared by the run's tasks and the watchers.
/// Clones are cheap.
#[derive(Clone)]
pub struct Progress {
    inner: Arc<Inner>,
}

impl std::fmt::Debug for Progress {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Progress")
            .field("live", &*self.inner.live.borrow())
            .finish_non_exhaustive()
    }
}

impl Default for Progress {
    fn default() -> Self {
        Self::new()
    }
}

impl Progress {
    pub fn new() -> Progress {
        Progress {
            inner: Arc::new(Inner {
                live: watch::channel(LiveState::default()).0,
                events: broadcast::channel(EVENT_CAPACITY).0,
                data: Mutex::new(RunData::default()),
                pause: watch::channel(false).0,
                eta: Mutex::new(None),
            }),
        }
    }

    /// The run's plan of work, from its cost estimate (`crate::admission::eta_of`): what
    /// [`Progress::eta`] counts finished realizations against.
    pub fn set_plan(&self, eta: Eta) {
        *self.inner.eta.lock().unwrap_or_else(|p| p.into_inner()) = Some(eta);
    }

    /// How far the run is and the time it has left; `None` without a plan.
    pub fn eta(&self) -> Option<EtaReading> {
        self.inner
            .eta
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .as_ref()
            .map(Eta::reading)
    }

    /// The live state now.
    pub fn live(&self) -> LiveState {
        self.inner.live.borrow().clone()
    }

    /// Follows the live state: a receiver sees the latest value, never a backlog.
    pub fn watch_live(&self) -> watch::Receiver<LiveState> {
        self.inner.live.subscribe()
    }

    /// Follows the events. A receiver that falls more than a thousand events behind gets
    /// `Lagged` and skips ahead; the run never waits for it.
    pub fn subscribe(&self) -> broadcast::Receiver<ProgressEvent> {
        self.inner.events.subscribe()
    }

    /// Reads the curves and table so far. `f` runs under the lock: copy or reduce, no more.
    pub fn with_data<R>(&self, f: impl FnOnce(&RunData) -> R) -> R {
        f(&self.data())
    }

    /// Asks the run to pause at its next step boundary.
    pub fn request_pause(&self) {
        self.inner.pause.send_replace(true);
        self.inner.live.send_modify(|l| l.pause_requested = true);
    }

    /// Lets a paused (or pausing) run go on.
    pub fn resume(&self) {
        self.inner.pause.send_replace(false);
        self.inner.live.send_modify(|l| l.pause_requested = false);
    }

    pub fn pause_requested(&self) -> bool {
        *self.inner.pause.borrow()
    }

    /// Whether the run waits at a step boundary now.
    pub fn is_paused(&self) -> bool {
        self.inner.live.borrow().paused
    }

    fn data(&self) -> MutexGuard<'_, RunData> {
        self.inner.data.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn event(&self, e: ProgressEvent) {
        // No receiver is not an error: nobody watches.
        let _ = self.inner.events.send(e);
    }

    pub(crate) fn step_started(&self, step: &str, index: u32, realizations: u32) {
        self.inner.live.send_modify(|l| {
            l.step = Some(step.to_string());
            l.step_index = Some(index);
            l.realizations = (realizations > 0).then_some(realizations);
            l.realization = None;
            l.realizations_done = (realizations > 0).then_some(0);
        });
        self.event(ProgressEvent::StepStarted {
            step: step.to_string(),
            index,
            realizations,
        });
    }

    pub(crate) fn step_done(&self, step: &str, detail: &str) {
        let index = self.inner.live.borrow().step_index.unwrap_or(0);
        self.event(ProgressEvent::StepDone {
            step: step.to_string(),
            index,
            detail: detail.to_string(),
        });
    }

    /// Realization `index` (from 0) of the step in progress has its rig.
    pub(crate) fn realization_started(&self, index: u32) {
        self.inner.live.send_if_modified(|l| {
            let k = index + 1;
            if l.realization.is_some_and(|r| r >= k) {
                return false;
            }
            l.realization = Some(k);
            true
        });
    }

    pub(crate) fn realization_done(&self, step: &str, index: u32) {
        if let Some(eta) = self
            .inner
            .eta
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .as_mut()
        {
            eta.realization_done(step);
        }
        self.inner
            .live
            .send_modify(|l| l.realizations_done = Some(l.realizations_done.unwrap_or(0) + 1));
        let mut data = self.data();
        data.levels.remove(&(step.to_string(), index));
        if data
            .live
            .followed
            .as_ref()
            .is_some_and(|(s, r)| s == step && *r == index)
        {
            // The curve stays on show until another realization delivers something.
            data.live.followed = None;
        }
    }

    /// Whether the live plot follows this realization, claiming it when none is followed
    /// (with the levels commanded on it so far).
    fn follows(data: &mut RunData, step: &str, realization: u32) -> bool {
        match &data.live.followed {
            Some((s, r)) => s == step && *r == realization,
            None => {
                let key = (step.to_string(), realization);
                data.live = LiveCurve {
                    setpoint: data.levels.get(&key).cloned().unwrap_or_default(),
                    followed: Some(key),
                    ..LiveCurve::default()
                };
                true
            }
        }
    }

    pub(crate) fn setpoint(&self, step: &str, realization: u32, at: RigTime, gamma: f64) {
        self.inner
            .live
            .send_modify(|l| l.gamma_setpoint = Some(gamma));
        let mut data = self.data();
        let followed = Self::follows(&mut data, step, realization);
        let level = (at.secs(), gamma);
        if followed {
            data.live.setpoint.push(level);
        }
        data.levels
            .entry((step.to_string(), realization))
            .or_default()
            .push(level);
    }

    pub(crate) fn clip_started(&self, step: &str, realization: u32, seconds: f64) {
        self.inner.live.send_if_modified(|l| {
            let longer = l.clip.as_ref().is_none_or(|c| seconds >= c.seconds);
            if longer {
                l.clip = Some(ClipInProgress {
                    step: step.to_string(),
                    realization,
                    seconds,
                });
            }
            longer
        });
    }

    pub(crate) fn clip_ended(&self, step: &str, realization: u32) {
        self.inner.live.send_if_modified(|l| {
            let ours = l
                .clip
                .as_ref()
                .is_some_and(|c| c.step == step && c.realization == realization);
            if ours {
                l.clip = None;
            }
            ours
        });
    }

    pub(crate) fn measured(&self, gamma: f64) {
        self.inner
            .live
            .send_modify(|l| l.gamma_measured = Some(gamma));
    }

    /// Frames of a clip whose trigger fired at `trigger`: the whole clip once it has ended,
    /// which replaces what [`Self::live_frames`] showed of it.
    pub(crate) fn frames(&self, step: &str, realization: u32, trigger: RigTime, frames: &[Frame]) {
        self.add_frames(step, realization, trigger, frames, true);
    }

    /// Frames of a clip still being recorded, as the camera streams them.
    pub(crate) fn live_frames(
        &self,
        step: &str,
        realization: u32,
        trigger: RigTime,
        frames: &[Frame],
    ) {
        self.add_frames(step, realization, trigger, frames, false);
    }

    fn add_frames(
        &self,
        step: &str,
        realization: u32,
        trigger: RigTime,
        frames: &[Frame],
        whole: bool,
    ) {
        let Some(last) = frames.iter().rev().find_map(|f| f.moments()) else {
            return;
        };
        let latest = last.temperature;
        self.inner.live.send_modify(|l| l.latest_t = Some(latest));
        let mut data = self.data();
        if !Self::follows(&mut data, step, realization) {
            return;
        }
        let live = &mut data.live;
        if whole && live.trigger == Some(trigger.secs()) {
            // What was streamed of this clip gives way to the clip as measured.
            let keep = live.at.partition_point(|&a| a < trigger.secs());
            live.at.truncate(keep);
            live.temperature.truncate(keep);
        }
        live.trigger = Some(trigger.secs());
        for f in frames {
            if let Some(m) = f.moments() {
                live.at.push((trigger + f.t).secs());
                live.temperature.push(m.temperature);
            }
        }
        if live.at.len() > MAX_LIVE_FRAMES {
            let cut = live.at.len() - MAX_LIVE_FRAMES / 2;
            live.at.drain(..cut);
            live.temperature.drain(..cut);
        }
    }

    /// The latest frame with positions, for the view of the layer.
    pub(crate) fn layer(&self, frame: LayerFrame) {
        self.data().layer = Some(std::sync::Arc::new(frame));
    }

    /// The layer as last seen, if any clip had positions.
    pub fn latest_layer(&self) -> Option<std::sync::Arc<LayerFrame>> {
        self.data().layer.clone()
    }

    pub(crate) fn relaxation(&self, curve: &AveragedCurve) {
        self.data().relaxation = Some(curve.clone());
        self.event(ProgressEvent::Curve {
            name: "relaxation/T".into(),
        });
    }

    pub(crate) fn waiting_times(&self, waiting: &[WaitingTime]) {
        self.data().waiting_times = waiting.to_vec();
        self.event(ProgressEvent::Curve {
            name: "waiting-times".into(),
        });
    }

    /// Gamma_w number `index`: its row and its H(t).
    pub(crate) fn kovacs(&self, index: usize, entry: &KovacsEntry, h: &AveragedCurve) {
        let row = KovacsRow::from(entry);
        {
            let mut data = self.data();
            data.rows.insert(index, row.clone());
            data.kovacs.insert(index, (entry.gamma_w, h.clone()));
        }
        self.event(ProgressEvent::Row(row));
        self.event(ProgressEvent::Curve {
            name: format!("kovacs/{}/H", entry.gamma_w),
        });
    }

    /// H(t) of Gamma_w number `index` averaged over its realizations so far: the hump as it
    /// fills in during step 5, before its row is known.
    pub(crate) fn kovacs_curve(&self, index: usize, gamma_w: f64, h: &AveragedCurve) {
        self.data().kovacs.insert(index, (gamma_w, h.clone()));
        self.event(ProgressEvent::Curve {
            name: format!("kovacs/{gamma_w}/H"),
        });
    }

    /// Waits here while a pause is asked for; the run's cancellation ends the wait.
    pub(crate) async fn gate(
        &self,
        step: &str,
        cancel: &CancellationToken,
    ) -> Result<(), RunError> {
        let mut rx = self.inner.pause.subscribe();
        if !*rx.borrow_and_update() {
            return Ok(());
        }
        self.inner.live.send_modify(|l| l.paused = true);
        self.event(ProgressEvent::Paused {
            step: step.to_string(),
        });
        tracing::info!("paused after {step}");
        let outcome = loop {
            tokio::select! {
                changed = rx.changed() => {
                    if changed.is_err() || !*rx.borrow_and_update() {
                        break Ok(());
                    }
                }
                _ = cancel.cancelled() => break Err(RunError::Cancelled),
            }
        };
        self.inner.live.send_modify(|l| l.paused = false);
        if outcome.is_ok() {
            tracing::info!("resumed");
            self.event(ProgressEvent::Resumed);
        }
        outcome
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use kovacs_drivers::{FrameData, Moments};
    use std::time::Duration;

    fn frame(index: u64, t: f64, temperature: f64) -> Frame {
        Frame {
            index,
            t,
            data: FrameData::Moments(Moments {
                temperature,
                tz: None,
                kurtosis: None,
            }),
        }
    }

    #[test]
    fn the_live_curve_follows_one_realization_until_it_ends() {
        let p = Progress::new();
        p.step_started("3-relaxation", 3, 2);
        p.realization_started(0);
        p.realization_started(1);
        p.setpoint("3-relaxation", 0, RigTime::from_secs(1.0), 12.5);
        p.frames(
            "3-relaxation",
            0,
            RigTime::from_secs(2.0),
            &[frame(0, 0.5, 1.0), frame(1, 1.5, 2.0)],
        );
        // The other realization's frames set the latest T but not the followed curve.
        p.frames(
            "3-relaxation",
            1,
            RigTime::from_secs(0.0),
            &[frame(0, 0.1, 9.0)],
        );
        let live = p.live();
        assert_eq!(live.realization, Some(2));
        assert_eq!(live.latest_t, Some(9.0));
        assert_eq!(live.gamma_setpoint, Some(12.5));
        p.with_data(|d| {
            assert_eq!(d.live.at, vec![2.5, 3.5]);
            assert_eq!(d.live.temperature, vec![1.0, 2.0]);
            assert_eq!(d.live.trigger, Some(2.0));
            assert_eq!(d.live.setpoint, vec![(1.0, 12.5)]);
        });
        // A level commanded on the other realization while it is not followed.
        p.setpoint("3-relaxation", 1, RigTime::from_secs(0.05), 8.5);
        p.realization_done("3-relaxation", 0);
        p.frames(
            "3-relaxation",
            1,
            RigTime::from_secs(0.0),
            &[frame(1, 0.2, 8.0)],
        );
        p.with_data(|d| {
            assert_eq!(d.live.followed, Some(("3-relaxation".to_string(), 1)));
            assert_eq!(d.live.temperature, vec![8.0]);
            // Taken up halfway, it brings the levels already commanded on it.
            assert_eq!(d.live.setpoint, vec![(0.05, 8.5)]);
            assert!(!d.levels.contains_key(&("3-relaxation".to_string(), 0)));
        });
        assert_eq!(p.live().realizations_done, Some(1));
    }

    #[tokio::test]
    async fn the_gate_holds_until_resumed_or_cancelled() {
        let p = Progress::new();
        let cancel = CancellationToken::new();
        // No pause asked: passes at once.
        p.gate("1-steady", &cancel).await.unwrap();
        p.request_pause();
        let waiting = {
            let (p, cancel) = (p.clone(), cancel.clone());
            tokio::spawn(async move { p.gate("1-steady", &cancel).await })
        };
        let mut live = p.watch_live();
        live.wait_for(|l| l.paused).await.unwrap();
        assert!(!waiting.is_finished());
        p.resume();
        waiting.await.unwrap().unwrap();
        assert!(!p.is_paused());

        p.request_pause();
        let waiting = {
            let (p, cancel) = (p.clone(), cancel.clone());
            tokio::spawn(async move { p.gate("2-steady-gamma_w", &cancel).await })
        };
        live.wait_for(|l| l.paused).await.unwrap();
        cancel.cancel();
        let r = tokio::time::timeout(Duration::from_secs(5), waiting)
            .await
            .unwrap()
            .unwrap();
        assert!(matches!(r, Err(RunError::Cancelled)));
        assert!(!p.is_paused());
    }
}
