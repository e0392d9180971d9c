//! The simulated rig: the `kovacs-drivers` instruments over one shared [`World`], and a pool
//! that builds a fresh, independent rig for every realization.
//!
//! All six instruments of one rig hold the same world behind a mutex that is never held
//! across an await; the clock advances the physics on the blocking pool so that a heavy engine
//! never stalls the runtime.

use crate::prepared::SteadyBank;
use crate::scene::{ModelKind, Scene};
use crate::world::{Recording, Schedule, SimError, Truth, World};
use kovacs_rig::error::Result;
use kovacs_rig::{
    AccelReading, Accelerometer, Camera, CameraTrigger, Clip, Clock, Drive, DriverError, ErrorKind,
    Frame, Gamma, Hertz, Instrument, Oscilloscope, Rig, RigKind, RigPool, RigTime, ScopeSignal,
    Shaker, ShakerLimits, ShakerStatus, SteadyStart, Trace,
};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// The simulated rig's instrument types.
#[derive(Debug)]
pub struct Sim;

impl RigKind for Sim {
    type Shaker = SimShaker;
    type Accelerometer = SimAccelerometer;
    type Oscilloscope = SimScope;
    type Trigger = SimTrigger;
    type Camera = SimCamera;
    type Clock = SimClock;
}

/// One rig's world, shared by its instruments, and the wall clock it follows when paced.
#[derive(Clone)]
struct Shared {
    world: Arc<Mutex<World>>,
    wall: Option<Wall>,
    /// The drive as commanded and the world's time, copied out of the world whenever either
    /// changes: what reads the drive only (the time, the plate's level and acceleration for
    /// the emulated controller and DAQ, which run on the async runtime) takes from here, so
    /// that it never waits for an advance holding the world's lock (rendering a clip's frames
    /// takes a while, and a runtime's workers blocked on the lock starve the watchdog's
    /// heartbeat).
    drive: Arc<Mutex<DriveCopy>>,
    /// The world's interrupt flag (see [`Shared::advance_now`]).
    interrupt: Arc<AtomicBool>,
}

/// See [`Shared::drive`].
#[derive(Debug, Clone)]
struct DriveCopy {
    schedule: Schedule,
    running: bool,
    /// The world's time.
    t: f64,
}

impl DriveCopy {
    fn of(w: &World) -> Self {
        DriveCopy {
            schedule: w.schedule().clone(),
            running: w.running,
            t: w.now(),
        }
    }
}

/// A paced rig's tie to the wall clock: rig time `pace * (now - start)`.
#[derive(Debug, Clone, Copy)]
struct Wall {
    start: Instant,
    pace: f64,
}

impl Wall {
    fn rig_now(&self) -> f64 {
        self.start.elapsed().as_secs_f64() * self.pace
    }
}

impl std::fmt::Debug for Shared {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("World")
    }
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, World> {
        // A panic while holding the lock leaves a world that is still consistent enough to
        // stop the shaker, which is all anyone should do with it then.
        self.world.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn drive(&self) -> MutexGuard<'_, DriveCopy> {
        self.drive.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Copies the drive out of `w` after a command changed it.
    fn publish(&self, w: &World) {
        *self.drive() = DriveCopy::of(w);
    }

    /// Rig time now: the world's own time, or on a paced rig the wall clock's.
    fn now(&self) -> f64 {
        let t = self.drive().t;
        match self.wall {
            Some(w) => w.rig_now().max(t),
            None => t,
        }
    }

    /// Moves the world to `t`. A paced rig never runs ahead of the wall clock: it advances in
    /// slices as wall time passes, so a paced run stays interruptible and looks live, and an
    /// instrument served to real drivers behaves in real time.
    async fn advance_to(&self, t: f64) -> Result<()> {
        let Some(wall) = self.wall else {
            return self.advance_now(t).await;
        };
        loop {
            let allowed = wall.rig_now();
            if t <= allowed {
                return self.advance_now(t).await;
            }
            self.advance_now(allowed).await?;
            let wait = ((t - allowed) / wall.pace).min(0.05);
            tokio::time::sleep(Duration::from_secs_f64(wait)).await;
        }
    }

    /// On a paced rig, brings the world up to the wall clock before an instrument acts, so
    /// that a command takes effect when it is given, not when the world was last advanced.
    async fn catch_up(&self) -> Result<()> {
        match self.wall {
            Some(w) => self.advance_now(w.rig_now()).await,
            None => Ok(()),
        }
    }

    /// Moves the world to `t` on a blocking thread. If this future is dropped before the
    /// world gets there (the realization was cancelled), the world's interrupt flag stops the
    /// physics at its next chunk, so that the rig is free to be stopped at once rather than
    /// after the rest of a long segment. The flag is cleared under the world's lock, so only
    /// after an abandoned advance has let go of it.
    async fn advance_now(&self, t: f64) -> Result<()> {
        if t <= self.drive().t {
            return Ok(());
        }
        let world = self.world.clone();
        let drive = self.drive.clone();
        let mut guard = InterruptOnDrop(Some(self.interrupt.clone()));
        let joined = tokio::task::spawn_blocking(move || {
            let mut w = world.lock().unwrap_or_else(|p| p.into_inner());
            w.interrupt_flag().store(false, Ordering::Relaxed);
            let done = w.advance_to(t);
            drive.lock().unwrap_or_else(|p| p.into_inner()).t = w.now();
            done
        })
        .await;
        guard.0 = None;
        joined
            .map_err(|e| sim_failure(e.to_string()))?
            .map_err(|e: SimError| sim_failure(e.to_string()))
    }
}

/// Raises a flag when dropped while it still holds one: the world's interrupt flag when an
/// advance's future is dropped unfinished, a trajectory's when its realization is cancelled.
struct InterruptOnDrop(Option<Arc<AtomicBool>>);

impl Drop for InterruptOnDrop {
    fn drop(&mut self) {
        if let Some(flag) = &self.0 {
            flag.store(true, Ordering::Relaxed);
        }
    }
}

fn sim_failure(message: String) -> DriverError {
    DriverError::new(Instrument::Clock, ErrorKind::Protocol, message)
}

/// Builds a fresh rig in its own world: the layer nearly at rest, the shaker stopped.
pub fn build_rig(scene: Arc<Scene>, seed: u64, pace: Option<f64>) -> Result<Rig<Sim>> {
    let world = World::new(scene.clone(), seed).map_err(|e| sim_failure(e.to_string()))?;
    rig_of(scene, world, pace)
}

/// The instruments of `world`.
fn rig_of(scene: Arc<Scene>, world: World, pace: Option<f64>) -> Result<Rig<Sim>> {
    let shared = Shared {
        drive: Arc::new(Mutex::new(DriveCopy::of(&world))),
        interrupt: world.interrupt_flag(),
        world: Arc::new(Mutex::new(world)),
        wall: pace.map(|pace| Wall {
            start: Instant::now(),
            pace,
        }),
    };
    let limits = ShakerLimits {
        max_gamma: Gamma::new(scene.shaker.max_gamma).map_err(bad_scene)?,
        min_frequency: Hertz::new(scene.shaker.min_frequency).map_err(bad_scene)?,
        max_frequency: Hertz::new(scene.shaker.max_frequency).map_err(bad_scene)?,
    };
    Ok(Rig {
        shaker: SimShaker {
            world: shared.clone(),
            limits,
        },
        accelerometer: SimAccelerometer {
            world: shared.clone(),
        },
        scope: SimScope {
            world: shared.clone(),
        },
        trigger: SimTrigger {
            world: shared.clone(),
        },
        camera: SimCamera {
            world: shared.clone(),
        },
        clock: SimClock { world: shared },
    })
}

fn bad_scene(e: kovacs_rig::units::UnitError) -> DriverError {
    DriverError::new(Instrument::Shaker, ErrorKind::OutOfRange, e.to_string())
}

/// The simulated clock: time moves only in `sleep_until`, which advances the physics (on a
/// paced rig, no faster than the wall clock).
#[derive(Debug)]
pub struct SimClock {
    world: Shared,
}

impl SimClock {
    /// What really happened on this rig, for checking what the protocol inferred.
    pub fn truth(&self) -> Truth {
        self.world.lock().truth.clone()
    }

    /// The layer's current (T, Tz), J.
    pub fn moments(&self) -> (f64, f64) {
        self.world.lock().moments()
    }

    /// On a paced rig, the wall-clock instant of rig time 0: what an emulator serving this
    /// rig maps rig instants to real ones with.
    pub fn wall_epoch(&self) -> Option<Instant> {
        self.world.wall.map(|w| w.start)
    }

    /// The plate's motion, for an accelerometer served over the wire by an emulator.
    pub fn plate(&self) -> SimPlate {
        SimPlate {
            world: self.world.clone(),
            horizontal: self.world.lock().scene.accelerometer.horizontal,
        }
    }
}

/// The plate's instantaneous acceleration, as an accelerometer on it feels it.
#[derive(Debug, Clone)]
pub struct SimPlate {
    world: Shared,
    /// The scene's levelling error (x, y) per unit of vertical acceleration.
    horizontal: [f64; 2],
}

impl SimPlate {
    /// The level the plate is driven at now, in Gamma (what a controller's own
    /// accelerometer measures).
    pub fn level(&self) -> f64 {
        let t = self.world.now();
        let d = self.world.drive();
        if d.running || d.schedule.ramping_at(d.t) {
            d.schedule.level_at(t)
        } else {
            0.0
        }
    }

    /// (z, x, y) in m/s^2 at the current rig time: the drive Gamma g sin(omega t) on z, and on
    /// x and y the scene's levelling error in phase with it. Reads the drive as commanded
    /// (levels are known ahead of the physics), so it never advances the world.
    pub fn acceleration(&self) -> [f64; 3] {
        let t = self.world.now();
        let d = self.world.drive();
        let level = if d.running || d.schedule.ramping_at(d.t) {
            d.schedule.level_at(t)
        } else {
            0.0
        };
        let phase = (std::f64::consts::TAU * d.schedule.frequency_at(t) * t).sin();
        let h = self.horizontal;
        let g = kovacs_rig::units::G0;
        let tilt = if level > 0.0 { g * phase } else { 0.0 };
        [level * g * phase, h[0] * tilt, h[1] * tilt]
    }
}

impl Clock for SimClock {
    fn now(&self) -> RigTime {
        RigTime::from_secs(self.world.now())
    }

    async fn sleep_until(&self, t: RigTime) -> Result<()> {
        self.world.advance_to(t.secs()).await
    }
}

/// The simulated vibration controller.
#[derive(Debug)]
pub struct SimShaker {
    world: Shared,
    limits: ShakerLimits,
}

impl Shaker for SimShaker {
    fn limits(&self) -> ShakerLimits {
        self.limits
    }

    async fn set_drive(&mut self, drive: Drive) -> Result<RigTime> {
        self.limits.check(&drive)?;
        self.world.catch_up().await?;
        let mut w = self.world.lock();
        w.command_level(drive.gamma.value(), Some(drive.frequency.value()));
        w.running = true;
        w.setpoint = Some(drive);
        self.world.publish(&w);
        Ok(RigTime::from_secs(w.now()))
    }

    async fn stop(&mut self) -> Result<()> {
        self.world.catch_up().await?;
        let mut w = self.world.lock();
        if w.running || w.level_at(w.now()) > 0.0 {
            w.command_level(0.0, None);
        }
        w.running = false;
        w.setpoint = None;
        self.world.publish(&w);
        Ok(())
    }

    async fn status(&mut self) -> Result<ShakerStatus> {
        self.world.catch_up().await?;
        let w = self.world.lock();
        Ok(ShakerStatus {
            running: w.running,
            setpoint: w.setpoint,
            ramping: w.ramping(),
            alarms: Vec::new(),
        })
    }
}

impl Drop for SimShaker {
    /// A rig dropped mid-run (a panicking task) still ends with its drive off.
    fn drop(&mut self) {
        let mut w = self.world.lock();
        if w.running {
            w.command_level(0.0, None);
            w.running = false;
            w.setpoint = None;
            self.world.publish(&w);
        }
    }
}

/// The simulated plate accelerometer: the delivered level with a configurable noise.
#[derive(Debug)]
pub struct SimAccelerometer {
    world: Shared,
}

impl Accelerometer for SimAccelerometer {
    async fn read(&mut self, frequency: Hertz, cycles: u32) -> Result<AccelReading> {
        if cycles == 0 {
            return Err(DriverError::new(
                Instrument::Accelerometer,
                ErrorKind::OutOfRange,
                "an acquisition needs at least one cycle",
            ));
        }
        self.world.catch_up().await?;
        let start = self.world.lock().now();
        let end = start + f64::from(cycles) * frequency.period();
        self.world.advance_to(end).await?;
        let mut w = self.world.lock();
        let fidelity = w.scene.accelerometer;
        let mean = w.mean_level(start, end);
        // The noise is that of one cycle's amplitude; a fit over whole cycles averages it.
        let noise = fidelity.noise / f64::from(cycles).sqrt();
        let gamma = (mean * (1.0 + noise * w.gaussian())).max(0.0);
        let horizontal = [
            fidelity.horizontal[0] + noise * mean * 0.1 * w.gaussian(),
            fidelity.horizontal[1] + noise * mean * 0.1 * w.gaussian(),
        ];
        Ok(AccelReading {
            at: RigTime::from_secs(end),
            gamma: Gamma::new(gamma).map_err(|e| {
                DriverError::new(
                    Instrument::Accelerometer,
                    ErrorKind::Protocol,
                    e.to_string(),
                )
            })?,
            horizontal,
        })
    }
}

/// The simulated oscilloscope: single captures of the drive signal and the trigger line.
#[derive(Debug)]
pub struct SimScope {
    world: Shared,
}

impl Oscilloscope for SimScope {
    async fn arm(&mut self, span: Duration) -> Result<()> {
        self.world.catch_up().await?;
        let mut w = self.world.lock();
        let now = w.now();
        w.capture = Some((now, now + span.as_secs_f64()));
        Ok(())
    }

    async fn fetch(&mut self, signal: ScopeSignal) -> Result<Trace> {
        let Some((start, end)) = self.world.lock().capture else {
            return Err(DriverError::new(
                Instrument::Oscilloscope,
                ErrorKind::State,
                "fetch without an armed capture",
            ));
        };
        self.world.advance_to(end).await?;
        let mut w = self.world.lock();
        let s = w.scene.scope;
        let dt = 1.0 / s.sample_rate;
        let n = ((end - start) * s.sample_rate).floor() as usize;
        let mut volts = Vec::with_capacity(n);
        for i in 0..n {
            let t = start + i as f64 * dt;
            let v = match signal {
                ScopeSignal::Drive => w.drive_volts(t, dt) + s.noise * w.gaussian(),
                ScopeSignal::Trigger => w.trigger_volts(t),
            };
            volts.push(v as f32);
        }
        Ok(Trace {
            signal,
            t0: RigTime::from_secs(start),
            dt,
            volts,
        })
    }
}

/// The simulated trigger box.
#[derive(Debug)]
pub struct SimTrigger {
    world: Shared,
}

impl CameraTrigger for SimTrigger {
    async fn fire(&mut self) -> Result<RigTime> {
        self.world.catch_up().await?;
        let mut w = self.world.lock();
        let now = w.now();
        w.truth.trigger_edges.push(now);
        if let Some(rec) = w.camera.as_mut()
            && rec.trigger.is_none()
        {
            rec.trigger = Some(now);
        }
        w.emit_due_frames_now();
        Ok(RigTime::from_secs(now))
    }
}

/// The simulated high-speed camera.
#[derive(Debug)]
pub struct SimCamera {
    world: Shared,
}

impl SimCamera {
    /// Rig time of the trigger edge that started the armed recording, once it has come: what
    /// a camera that records on its own trigger input (the emulated Phantom) polls for. Never
    /// waits: while an advance holds the world, it answers `None` and the caller looks again.
    pub fn triggered_at(&self) -> Option<f64> {
        let w = self.world.world.try_lock().ok()?;
        w.camera.as_ref().and_then(|r| r.trigger)
    }

    /// Brings a paced world up to the wall clock now. A camera that records on its own calls
    /// this every few milliseconds, so that the world advances (and renders) in short steps
    /// and never holds its lock for long against the other instruments.
    pub async fn catch_up(&self) -> Result<()> {
        self.world.catch_up().await
    }
}

impl Camera for SimCamera {
    async fn start(&mut self, fps: Hertz) -> Result<()> {
        self.world.catch_up().await?;
        self.world.lock().camera = Some(Recording {
            fps: fps.value(),
            trigger: None,
            next_index: 0,
            frames: Vec::new(),
        });
        Ok(())
    }

    /// What the world has exposed so far: a paced world advances in slices as the wall clock
    /// goes, so its frames come in as the clip runs. Nothing while an advance holds the world.
    async fn peek(&mut self, from: usize) -> Result<Vec<Frame>> {
        let Ok(w) = self.world.world.try_lock() else {
            return Ok(Vec::new());
        };
        Ok(w.camera
            .as_ref()
            .map(|r| r.frames.get(from..).unwrap_or_default().to_vec())
            .unwrap_or_default())
    }

    async fn stop(&mut self) -> Result<Clip> {
        self.world.catch_up().await?;
        let rec = self.world.lock().camera.take().ok_or_else(|| {
            DriverError::new(
                Instrument::Camera,
                ErrorKind::State,
                "stop without a recording",
            )
        })?;
        Ok(Clip {
            fps: rec.fps,
            frames: rec.frames,
            source: None,
        })
    }
}

/// Builds an independent simulated rig for every realization; on a scene with `[branching]`,
/// a recording's rig holds a layer branched from a steady trajectory ([`crate::prepared`]).
#[derive(Clone)]
pub struct SimPool {
    scene: Arc<Scene>,
    capacity: usize,
    pace: Option<f64>,
    bank: Option<Arc<SteadyBank>>,
}

impl std::fmt::Debug for SimPool {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimPool")
            .field("scene", &self.scene.name)
            .field("capacity", &self.capacity)
            .field("pace", &self.pace)
            .field("branching", &self.bank.is_some())
            .finish()
    }
}

impl SimPool {
    /// `capacity` rigs may run at once; `pace` is simulated seconds per wall second, `None`
    /// for as fast as possible.
    pub fn new(scene: Arc<Scene>, capacity: usize, pace: Option<f64>) -> SimPool {
        let bank = match scene.model {
            ModelKind::Md => SteadyBank::new(&scene.md, scene.branching).map(Arc::new),
            ModelKind::Kinetic => None,
        };
        SimPool {
            scene,
            capacity: capacity.max(1),
            pace,
            bank,
        }
    }

    pub fn scene(&self) -> &Scene {
        &self.scene
    }
}

impl RigPool<Sim> for SimPool {
    fn capacity(&self) -> usize {
        self.capacity
    }

    async fn acquire(&self, seed: u64) -> Result<Rig<Sim>> {
        build_rig(self.scene.clone(), seed, self.pace)
    }

    async fn acquire_prepared(&self, seed: u64, start: &SteadyStart) -> Result<(Rig<Sim>, bool)> {
        let Some(bank) = self.bank.clone() else {
            return Ok((build_rig(self.scene.clone(), seed, self.pace)?, false));
        };
        let (gamma, frequency) = (start.gamma.value(), start.frequency.value());
        let (family, index) = (start.family, start.index);
        // Raised when this future is dropped (the realization cancelled): the trajectory's
        // pilot stops at its next pilot or branch instead of holding up the run's end.
        let abandoned = Arc::new(AtomicBool::new(false));
        let _abandon_on_drop = InterruptOnDrop(Some(abandoned.clone()));
        let layer = tokio::task::spawn_blocking(move || {
            let keep_going = || !abandoned.load(Ordering::Relaxed);
            bank.layer(gamma, frequency, family, index, seed, &keep_going)
        })
        .await
        .map_err(|e| sim_failure(e.to_string()))?
        .map_err(|e| sim_failure(format!("branching a steady layer at Gamma = {gamma}: {e}")))?;
        let Some(sys) = layer else {
            return Ok((build_rig(self.scene.clone(), seed, self.pace)?, false));
        };
        let drive = Drive {
            gamma: start.gamma,
            frequency: start.frequency,
        };
        let world = World::with_layer(self.scene.clone(), seed, sys, drive)
            .map_err(|e| sim_failure(e.to_string()))?;
        Ok((rig_of(self.scene.clone(), world, self.pace)?, true))
    }

    async fn release(&self, rig: Rig<Sim>) {
        drop(rig);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn a_paced_rig_never_runs_ahead_of_the_wall_clock() {
        let mut rig = build_rig(Arc::new(Scene::default_kinetic()), 1, Some(20.0)).unwrap();
        let start = Instant::now();
        // One simulated second at 20 simulated seconds per second is 50 ms of wall time,
        // whichever instrument asks for it.
        rig.scope.arm(Duration::from_secs(1)).await.unwrap();
        rig.scope.fetch(ScopeSignal::Drive).await.unwrap();
        assert!(start.elapsed() >= Duration::from_millis(50));
        assert!(rig.clock.now().secs() >= 1.0);
        // A command given later takes effect when it is given.
        tokio::time::sleep(Duration::from_millis(20)).await;
        let accepted = rig
            .shaker
            .set_drive(Drive {
                frequency: Hertz::new(643.217).unwrap(),
                gamma: Gamma::new(5.0).unwrap(),
            })
            .await
            .unwrap();
        assert!(accepted.secs() >= 20.0 * start.elapsed().as_secs_f64() - 0.5);
        rig.shaker.stop().await.unwrap();
    }

    #[tokio::test]
    async fn an_unpaced_rig_moves_only_when_waited_on() {
        let mut rig = build_rig(Arc::new(Scene::default_kinetic()), 1, None).unwrap();
        tokio::time::sleep(Duration::from_millis(20)).await;
        assert_eq!(rig.clock.now().secs(), 0.0);
        rig.accelerometer
            .read(Hertz::new(100.0).unwrap(), 10)
            .await
            .unwrap();
        assert!((rig.clock.now().secs() - 0.1).abs() < 1e-12);
    }

    /// An MD world asked for an hour of rig time (hours of compute) and then abandoned is free
    /// again at once: the physics stops at its next chunk, and the shaker can be stopped.
    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn an_abandoned_advance_lets_go_of_the_rig_at_once() {
        let text = include_str!("../scenes/md-small.toml");
        let scene = Arc::new(Scene::from_toml(text, "md-small").unwrap());
        let mut rig = build_rig(scene, 1, None).unwrap();
        rig.shaker
            .set_drive(Drive {
                frequency: Hertz::new(643.217).unwrap(),
                gamma: Gamma::new(5.0).unwrap(),
            })
            .await
            .unwrap();
        let long = rig.clock.sleep(Duration::from_secs(3600));
        assert!(
            tokio::time::timeout(Duration::from_millis(200), long)
                .await
                .is_err(),
            "an hour of MD cannot have run in 200 ms"
        );
        let abandoned_at = Instant::now();
        rig.shaker.stop().await.unwrap();
        let t = rig.clock.now().secs();
        assert!(t > 0.0 && t < 3600.0, "the world stopped part way, at {t}");
        assert!(
            abandoned_at.elapsed() < Duration::from_secs(2),
            "the stop waited {:?} for the abandoned advance",
            abandoned_at.elapsed()
        );
        assert!(!rig.shaker.status().await.unwrap().running);
        // And the world goes on from where it stopped when asked again.
        rig.clock.sleep(Duration::from_millis(10)).await.unwrap();
        assert!(rig.clock.now().secs() > t);
    }
}
