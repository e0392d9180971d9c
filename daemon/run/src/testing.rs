//! A stub rig for the scheduler's and the executor's unit tests: a shaker that remembers
//! whether it drives, a clock that never waits, and instruments that refuse everything else,
//! so that scheduling is tested without a simulated run.

use crate::context::Ctx;
use crate::progress::Progress;
use crate::protocol::sections::Acquisition;
use crate::recorder::{Recorder, RunInfo};
use kovacs_drivers::{
    AccelReading, Accelerometer, Camera, CameraTrigger, Clip, Clock, Drive, DriverError, ErrorKind,
    Gamma, Hertz, Instrument, Oscilloscope, Rig, RigKind, RigPool, RigTime, ScopeSignal, Shaker,
    ShakerLimits, ShakerStatus, Trace,
};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;
use tokio_util::sync::CancellationToken;

pub struct StubKind;

impl RigKind for StubKind {
    type Shaker = StubShaker;
    type Accelerometer = StubAccel;
    type Oscilloscope = Idle;
    type Trigger = Idle;
    type Camera = Idle;
    type Clock = StubClock;
}

pub struct StubShaker {
    /// The seed the pool built this rig with.
    pub seed: u64,
    running: bool,
    /// The level last commanded, which the accelerometer reads.
    level: Arc<Mutex<f64>>,
    /// A stop that never reaches the controller: the shaker's state is then unknown.
    stop_fails: bool,
}

impl StubShaker {
    /// Starts driving, as any measurement would.
    pub fn drive(&mut self) {
        self.running = true;
    }
}

impl Shaker for StubShaker {
    fn limits(&self) -> ShakerLimits {
        ShakerLimits {
            max_gamma: Gamma::new(20.0).unwrap(),
            min_frequency: Hertz::new(1.0).unwrap(),
            max_frequency: Hertz::new(1e4).unwrap(),
        }
    }

    async fn set_drive(&mut self, drive: Drive) -> kovacs_drivers::error::Result<RigTime> {
        self.running = true;
        *self.level.lock().unwrap() = drive.gamma.value();
        Ok(RigTime::EPOCH)
    }

    async fn stop(&mut self) -> kovacs_drivers::error::Result<()> {
        if self.stop_fails {
            return Err(DriverError::new(
                Instrument::Shaker,
                ErrorKind::Disconnected,
                "shaker state unknown: the controller did not confirm stop",
            ));
        }
        self.running = false;
        Ok(())
    }

    async fn status(&mut self) -> kovacs_drivers::error::Result<ShakerStatus> {
        Ok(ShakerStatus {
            running: self.running,
            setpoint: None,
            ramping: false,
            alarms: Vec::new(),
        })
    }
}

/// An accelerometer that reads the commanded level times the next factor of a script (a
/// controller settling), then the level itself.
pub struct StubAccel {
    level: Arc<Mutex<f64>>,
    script: Vec<f64>,
}

impl Accelerometer for StubAccel {
    async fn read(
        &mut self,
        _frequency: Hertz,
        _cycles: u32,
    ) -> kovacs_drivers::error::Result<AccelReading> {
        let factor = if self.script.is_empty() {
            1.0
        } else {
            self.script.remove(0)
        };
        let g = *self.level.lock().unwrap() * factor;
        Ok(AccelReading {
            at: RigTime::EPOCH,
            gamma: Gamma::new(g).unwrap(),
            horizontal: [0.0, 0.0],
        })
    }
}

/// Every instrument a stub job never uses: it refuses.
pub struct Idle(Instrument);

fn refuse<T>(i: Instrument) -> kovacs_drivers::error::Result<T> {
    Err(DriverError::new(i, ErrorKind::State, "a stub instrument"))
}

impl Oscilloscope for Idle {
    async fn arm(&mut self, _span: Duration) -> kovacs_drivers::error::Result<()> {
        refuse(self.0)
    }

    async fn fetch(&mut self, _signal: ScopeSignal) -> kovacs_drivers::error::Result<Trace> {
        refuse(self.0)
    }
}

impl CameraTrigger for Idle {
    async fn fire(&mut self) -> kovacs_drivers::error::Result<RigTime> {
        refuse(self.0)
    }
}

impl Camera for Idle {
    async fn start(&mut self, _fps: Hertz) -> kovacs_drivers::error::Result<()> {
        refuse(self.0)
    }

    async fn stop(&mut self) -> kovacs_drivers::error::Result<Clip> {
        refuse(self.0)
    }
}

pub struct StubClock;

impl Clock for StubClock {
    fn now(&self) -> RigTime {
        RigTime::EPOCH
    }

    async fn sleep_until(&self, _t: RigTime) -> kovacs_drivers::error::Result<()> {
        Ok(())
    }
}

/// Fresh stub rigs, `capacity` at once; it counts how many were held at once and whether any
/// came back driven.
pub struct StubPool {
    capacity: usize,
    held: AtomicUsize,
    max_held: AtomicUsize,
    driven_back: AtomicBool,
    stop_fails: AtomicBool,
    accel_script: Mutex<Vec<f64>>,
}

impl StubPool {
    pub fn new(capacity: usize) -> StubPool {
        StubPool {
            capacity,
            held: AtomicUsize::new(0),
            max_held: AtomicUsize::new(0),
            driven_back: AtomicBool::new(false),
            stop_fails: AtomicBool::new(false),
            accel_script: Mutex::new(Vec::new()),
        }
    }

    /// The accelerometers of rigs lent from now on read these factors of the commanded
    /// level first.
    pub fn settle(&self, factors: &[f64]) {
        *self.accel_script.lock().unwrap() = factors.to_vec();
    }

    /// Every rig lent from now on has a shaker whose stop fails.
    pub fn fail_stops(&self) {
        self.stop_fails.store(true, Ordering::SeqCst);
    }

    pub fn max_held(&self) -> usize {
        self.max_held.load(Ordering::SeqCst)
    }

    /// Every rig lent came back, none of them driven.
    pub fn all_stopped(&self) -> bool {
        self.held.load(Ordering::SeqCst) == 0 && !self.driven_back.load(Ordering::SeqCst)
    }
}

impl RigPool<StubKind> for StubPool {
    fn capacity(&self) -> usize {
        self.capacity
    }

    async fn acquire(&self, seed: u64) -> kovacs_drivers::error::Result<Rig<StubKind>> {
        let now = self.held.fetch_add(1, Ordering::SeqCst) + 1;
        self.max_held.fetch_max(now, Ordering::SeqCst);
        let level = Arc::new(Mutex::new(0.0));
        Ok(Rig {
            shaker: StubShaker {
                seed,
                running: false,
                level: level.clone(),
                stop_fails: self.stop_fails.load(Ordering::SeqCst),
            },
            accelerometer: StubAccel {
                level,
                script: self.accel_script.lock().unwrap().clone(),
            },
            scope: Idle(Instrument::Oscilloscope),
            trigger: Idle(Instrument::CameraTrigger),
            camera: Idle(Instrument::Camera),
            clock: StubClock,
        })
    }

    async fn release(&self, rig: Rig<StubKind>) {
        if rig.shaker.running {
            self.driven_back.store(true, Ordering::SeqCst);
        }
        self.held.fetch_sub(1, Ordering::SeqCst);
    }
}

/// A scratch directory of its own for every test, so that tests never share files.
pub fn scratch(name: &str) -> PathBuf {
    static NEXT: AtomicUsize = AtomicUsize::new(0);
    let dir = std::env::temp_dir().join(format!(
        "kovacs-run-{name}-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::SeqCst)
    ));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

pub fn run_info(id: &str) -> RunInfo {
    RunInfo {
        run_id: id.to_string(),
        protocol_name: "stub".into(),
        protocol_toml: String::new(),
        scene_name: "stub".into(),
        scene_toml: String::new(),
        software_version: "test".into(),
    }
}

pub fn acquisition() -> Acquisition {
    crate::protocol::Protocol::paper_simulation().acquisition()
}

/// A context recording to a fresh file, and that file.
pub fn context(name: &str, progress: Option<Progress>) -> (Ctx, PathBuf) {
    let path = scratch(name).join("run.mcap");
    let recorder = Recorder::create(&path, &run_info(name)).unwrap();
    (
        Ctx {
            acquisition: acquisition(),
            seed: 1,
            recorder,
            cancel: CancellationToken::new(),
            rig_name: "stub".into(),
            progress,
        },
        path,
    )
}

/// The JSON messages of `topic` in a finished recording.
pub fn messages(path: &Path, topic: &str) -> Vec<serde_json::Value> {
    let bytes = std::fs::read(path).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| m.unwrap())
        .filter(|m| m.channel.topic == topic)
        .map(|m| serde_json::from_slice(&m.data).unwrap())
        .collect()
}

pub fn stop_records(path: &Path) -> Vec<serde_json::Value> {
    messages(path, "/shaker/status")
}
