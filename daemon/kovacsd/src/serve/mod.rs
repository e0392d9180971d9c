//! `kovacsd serve`: the daemon as a service. One task owns the rig and carries out the queued
//! protocol runs one after the other; an axum HTTP API (JSON, described by
//! `/api/openapi.json`) shows the rig, the runs and their live state, and takes control
//! requests that carry the control token. The panel of `web/` is embedded in the binary.
//!
//! - [`api`]: routes and handlers; [`openapi`]: the API's description.
//! - [`state`]: run records on disk, the queue, the live state.
//! - [`owner`]: the task that owns the rig.
//! - [`sse`]: the event stream; [`logs`]: the log ring behind `/api/logs` and `log` events.
//! - [`curves`] and [`decimate`]: curves for plotting; [`auth`]: the token; [`assets`]: the
//!   panel's files.
//! - [`error`]: the one shape of every refusal; [`hosts`]: the `Host` and `Origin` a request
//!   may name; [`limits`]: timeouts, the body limit and the queue's cap; [`listen`]: the
//!   server loop that enforces the header timeout.
//!
//! Watching never costs the run anything: the run publishes into a `watch` (live state) and
//! a `broadcast` (events) channel and never waits on a receiver; viewers that fall behind
//! skip. At start, runs a crash left running are marked interrupted, their recordings
//! recovered, and the rig's shaker commanded to stop. See `docs/SERVICE.md`.

pub mod api;
pub mod assets;
pub mod auth;
pub mod curves;
pub mod decimate;
pub mod error;
pub mod hosts;
pub mod limits;
mod listen;
pub mod logs;
pub mod openapi;
mod owner;
pub mod sse;
pub mod state;

use axum::http::StatusCode;
use error::ApiError;
use hosts::HostPolicy;
use kovacs_run::admission::{Budget, Estimate};
use kovacs_run::executor::RunnerError;
use kovacs_run::files;
use kovacs_run::protocol::{AnyProtocol, kinds::NAMED_PROTOCOLS};
use kovacs_run::recorder::RecorderOptions;
use kovacs_run::recorder::{Interruption, LogLayer};
use kovacs_run::target::{RigSpec, Target};
use logs::LogHub;
use serde::{Deserialize, Serialize};
use sse::{ServerEvent, publish};
use state::EstimateView;
use state::{Active, DataDir, PROTOCOL, RECORDING, RunRecord, RunStatus, Runs, now};
use std::fs::File;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;
use tokio::sync::{Notify, broadcast};
use tokio::task::JoinHandle;
use tokio_util::sync::CancellationToken;

/// The default address: this machine only.
pub const DEFAULT_BIND: &str = "127.0.0.1:8470";
/// The default data directory.
pub const DEFAULT_DATA: &str = "kovacsd-data";
/// The lock file that keeps a second daemon off the same data directory.
pub const LOCK_FILE: &str = "kovacsd.lock";

/// How long the HTTP server may take to close its connections after the runs have stopped.
const HTTP_GRACE: Duration = Duration::from_secs(5);

#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error(transparent)]
    Runner(#[from] RunnerError),
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("another kovacsd serves the data directory {} (it holds {LOCK_FILE})", path.display())]
    Locked { path: PathBuf },
    #[error("config {}: {message}", path.display())]
    Config { path: PathBuf, message: String },
    #[error("cannot listen on {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error(transparent)]
    OutOfRange(#[from] limits::OutOfRange),
    #[error(transparent)]
    Host(#[from] hosts::BadHost),
}

/// The daemon's config file (`deploy/serve.toml`). Command-line options override it; relative
/// paths in it are relative to the file's directory.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConfigFile {
    /// Address to listen on, e.g. `127.0.0.1:8470`.
    pub bind: Option<String>,
    /// Data directory: run records, recordings, results, the generated token.
    pub data: Option<PathBuf>,
    /// The control token; generated and kept in the data directory when absent.
    pub token: Option<String>,
    /// Rig config of the lab rig; excludes `scene`.
    pub rig: Option<PathBuf>,
    /// Scene of the simulated rig; the embedded kinetic scene when neither is given.
    pub scene: Option<PathBuf>,
    /// Simulated seconds per wall second for a simulated rig; 0: as fast as possible.
    pub pace: Option<f64>,
    /// Simulated rigs at once.
    pub jobs: Option<usize>,
    /// More named protocols: every `*.toml` in it.
    pub protocol_dir: Option<PathBuf>,
    /// Host names (or addresses) the daemon answers to besides loopback and the bind address.
    pub allowed_hosts: Option<Vec<String>>,
    /// Seconds a client may take to send a request's head.
    pub header_timeout: Option<u64>,
    /// Seconds a client may take to send a request's body.
    pub body_timeout: Option<u64>,
    /// Runs that may wait in the queue.
    pub queue_cap: Option<u64>,
    /// `[budget]`: max_rig_hours, max_memory_gib, max_recording_gib (docs/PROTOCOLS.md).
    pub budget: Option<Budget>,
}

impl ConfigFile {
    pub fn load(path: &Path) -> Result<ConfigFile, ServeError> {
        let text = std::fs::read_to_string(path).map_err(|source| ServeError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut c: ConfigFile = toml::from_str(&text).map_err(|e| ServeError::Config {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        let base = path.parent().unwrap_or(Path::new("."));
        for p in [&mut c.data, &mut c.rig, &mut c.scene, &mut c.protocol_dir]
            .into_iter()
            .flatten()
        {
            if p.is_relative() {
                *p = base.join(&*p);
            }
        }
        Ok(c)
    }
}

/// What a daemon serves, once its options are settled.
#[derive(Debug, Clone)]
pub struct DaemonOptions {
    pub data: PathBuf,
    pub token: Option<String>,
    pub rig: RigSpec,
    /// `None`: as fast as possible.
    pub pace: Option<f64>,
    pub jobs: usize,
    pub protocol_dir: Option<PathBuf>,
    pub http: HttpOptions,
    /// What one run may cost: a run over it is refused at submission (docs/PROTOCOLS.md).
    pub budget: Budget,
    /// How recordings are written (their flush interval).
    pub recorder: RecorderOptions,
}

/// What the HTTP side allows a client; the numbers are checked against their ranges in
/// [`limits`] when the daemon starts (`None`: the default).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct HttpOptions {
    /// Names the daemon answers to besides loopback and the bind address ([`hosts`]).
    pub allowed_hosts: Vec<String>,
    pub header_timeout_s: Option<u64>,
    pub body_timeout_s: Option<u64>,
    pub queue_cap: Option<u64>,
}

/// [`HttpOptions`] once checked.
#[derive(Debug, Clone)]
pub(crate) struct HttpLimits {
    pub(crate) allowed_hosts: Vec<String>,
    pub(crate) header_timeout: Duration,
    pub(crate) body_timeout: Duration,
    pub(crate) queue_cap: usize,
}

impl HttpOptions {
    fn check(&self) -> Result<HttpLimits, ServeError> {
        HostPolicy::new(&self.allowed_hosts, None)?;
        Ok(HttpLimits {
            allowed_hosts: self.allowed_hosts.clone(),
            header_timeout: Duration::from_secs(
                limits::HEADER_TIMEOUT.check(self.header_timeout_s)?,
            ),
            body_timeout: Duration::from_secs(limits::BODY_TIMEOUT.check(self.body_timeout_s)?),
            queue_cap: limits::QUEUE_CAP.check(self.queue_cap)? as usize,
        })
    }
}

/// A protocol a run may be submitted with by name.
#[derive(Debug, Clone)]
pub struct NamedProtocol {
    pub name: String,
    pub description: String,
    pub protocol: AnyProtocol,
}

impl NamedProtocol {
    fn of(protocol: AnyProtocol) -> NamedProtocol {
        NamedProtocol {
            name: protocol.name().to_string(),
            description: protocol.description().to_string(),
            protocol,
        }
    }
}

/// One instrument's health, as `GET /api/status` shows it.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct InstrumentHealth {
    pub name: &'static str,
    pub healthy: bool,
    pub detail: String,
}

const INSTRUMENTS: [&str; 5] = ["shaker", "accelerometer", "scope", "trigger", "camera"];

fn instrument_name(i: kovacs_drivers::Instrument) -> Option<&'static str> {
    use kovacs_drivers::Instrument as I;
    match i {
        I::Shaker => Some("shaker"),
        I::Accelerometer => Some("accelerometer"),
        I::Oscilloscope => Some("scope"),
        I::CameraTrigger => Some("trigger"),
        I::Camera => Some("camera"),
        I::Clock => None,
    }
}

fn all_healthy(detail: &str) -> Vec<InstrumentHealth> {
    INSTRUMENTS
        .iter()
        .map(|&name| InstrumentHealth {
            name,
            healthy: true,
            detail: detail.to_string(),
        })
        .collect()
}

/// What every handler and task shares.
pub struct Shared {
    pub(crate) data: DataDir,
    pub(crate) token: String,
    pub(crate) rig: RigSpec,
    pub(crate) target: Target,
    pub(crate) health: Mutex<Vec<InstrumentHealth>>,
    pub(crate) protocols: Vec<NamedProtocol>,
    pub(crate) http: HttpLimits,
    pub(crate) budget: Budget,
    /// Simulated rigs at once: what the memory estimate multiplies by.
    pub(crate) jobs: usize,
    /// Simulated seconds per wall second; `None`: as fast as possible.
    pub(crate) pace: Option<f64>,
    pub(crate) recorder: RecorderOptions,
    runs: Mutex<Runs>,
    pub(crate) events: broadcast::Sender<ServerEvent>,
    wake: Notify,
    /// The owner takes no more runs.
    stopping: CancellationToken,
    /// The server is going down: event streams end.
    pub(crate) shutdown: CancellationToken,
    pub(crate) logs: LogHub,
    pub(crate) log_layer: LogLayer,
    owner: Mutex<Option<JoinHandle<()>>>,
    tasks: Mutex<Vec<JoinHandle<()>>>,
    /// The data directory's lock, held until [`Daemon::shutdown`].
    dir_lock: Mutex<Option<File>>,
}

impl Shared {
    pub(crate) fn lock(&self) -> MutexGuard<'_, Runs> {
        self.runs.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub(crate) fn publish_run(&self, record: &RunRecord) {
        publish(&self.events, ServerEvent::new("run", record));
    }

    /// The live state now, out of the sampler's turn: at a run's start and end, so that a
    /// run shorter than the sampling period is seen too.
    pub(crate) fn publish_live(&self) {
        let live = self.lock().live();
        publish(&self.events, ServerEvent::new("live", &live));
    }

    fn save(&self, record: &RunRecord) {
        if let Err(e) = self.data.save(record) {
            tracing::error!("cannot save the record of run {}: {e}", record.id);
        }
    }

    /// Queues a run of `protocol`, unless the queue is full.
    pub(crate) fn enqueue(
        &self,
        protocol: AnyProtocol,
        estimate: &Estimate,
    ) -> Result<RunRecord, ApiError> {
        let record = {
            let mut runs = self.lock();
            if runs.queue.len() >= self.http.queue_cap {
                return Err(ApiError::new(
                    StatusCode::TOO_MANY_REQUESTS,
                    format!(
                        "the queue is full ({} runs wait): try again when one has started",
                        runs.queue.len()
                    ),
                )
                .with_code("queue_full")
                .with_retry_after(limits::QUEUE_FULL_RETRY_S));
            }
            let id = runs.fresh_id(protocol.name(), &self.data);
            let record = RunRecord {
                id: id.clone(),
                protocol: protocol.name().to_string(),
                kind: protocol.kind().as_str().to_string(),
                status: RunStatus::Queued,
                submitted: now(),
                started: None,
                ended: None,
                error: None,
                has_results: false,
                has_recording: false,
                rig: self.rig.name().to_string(),
                estimate: Some(EstimateView::of(estimate)),
                recovery: None,
            };
            let saved = self.data.save(&record).and_then(|()| {
                files::write_atomically(
                    &self.data.file(&id, PROTOCOL),
                    protocol.source().as_bytes(),
                )
            });
            if let Err(e) = saved {
                // Nothing half-made is left to look like a run at the next start.
                let _ = std::fs::remove_dir_all(self.data.run_dir(&id));
                return Err(ApiError::internal("cannot queue the run", e));
            }
            runs.insert(record.clone());
            runs.queue.push_back(id.clone());
            runs.protocols.insert(id, protocol);
            record
        };
        tracing::info!("run {} queued (protocol {})", record.id, record.protocol);
        self.publish_run(&record);
        self.wake.notify_one();
        Ok(record)
    }

    /// Cancels a queued run, or aborts the run in progress.
    pub(crate) fn abort(&self, id: &str) -> Result<RunRecord, ApiError> {
        let mut runs = self.lock();
        if let Some(pos) = runs.queue.iter().position(|q| q == id) {
            runs.queue.remove(pos);
            runs.protocols.remove(id);
            let record = runs.records.get_mut(id).expect("queued runs have records");
            record.status = RunStatus::Aborted;
            record.ended = Some(now());
            record.error = Some("cancelled before it started".into());
            let record = record.clone();
            drop(runs);
            tracing::info!("run {id} cancelled before it started");
            self.save(&record);
            self.publish_run(&record);
            return Ok(record);
        }
        let record = runs
            .records
            .get(id)
            .cloned()
            .ok_or_else(|| ApiError::new(StatusCode::NOT_FOUND, format!("no run {id}")))?;
        match runs.active.as_mut() {
            Some(a) if a.id == id => {
                if !a.aborting {
                    a.aborting = true;
                    a.cancel.cancel();
                    tracing::warn!("run {id}: abort asked for; stopping every shaker");
                }
                Ok(record)
            }
            _ => Err(ApiError::new(
                StatusCode::CONFLICT,
                format!("run {id} is not queued or running: nothing to abort"),
            )),
        }
    }
}

/// A running daemon: its state and its tasks. [`Daemon::router`] is its HTTP API.
pub struct Daemon {
    shared: Arc<Shared>,
    token_generated: bool,
}

impl Daemon {
    /// Takes the data directory (refusing one another daemon holds), settles the token,
    /// connects the rig, recovers what a crash left behind, and starts the rig's owner.
    pub async fn start(
        opts: DaemonOptions,
        logs: LogHub,
        log_layer: LogLayer,
    ) -> Result<Daemon, ServeError> {
        let http = opts.http.check()?;
        let data = DataDir {
            root: opts.data.clone(),
        };
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| ServeError::Io { path, source }
        };
        std::fs::create_dir_all(data.runs()).map_err(io(&data.runs()))?;
        let lock_path = data.root.join(LOCK_FILE);
        let lock = File::create(&lock_path).map_err(io(&lock_path))?;
        match lock.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                return Err(ServeError::Locked {
                    path: data.root.clone(),
                });
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(io(&lock_path)(e)),
        }
        let (token, token_generated) = auth::load_or_create(&data.root, opts.token.as_deref())
            .map_err(io(&data.root.join(auth::TOKEN_FILE)))?;
        let protocols = named_protocols(opts.protocol_dir.as_deref());
        let target = Target::connect(&opts.rig, opts.jobs, opts.pace).await?;
        let health = if opts.rig.is_lab() {
            all_healthy("connected")
        } else {
            all_healthy(&format!("simulated (scene {})", opts.rig.name()))
        };
        let mut runs = Runs::default();
        for record in recover_at_start(&data, &opts.rig, &target).await {
            runs.insert(record);
        }
        let shared = Arc::new(Shared {
            data,
            token,
            rig: opts.rig,
            target,
            health: Mutex::new(health),
            protocols,
            http,
            budget: opts.budget,
            jobs: opts.jobs,
            pace: opts.pace,
            recorder: opts.recorder,
            runs: Mutex::new(runs),
            events: broadcast::channel(sse::EVENT_CAPACITY).0,
            wake: Notify::new(),
            stopping: CancellationToken::new(),
            shutdown: CancellationToken::new(),
            logs,
            log_layer,
            owner: Mutex::new(None),
            tasks: Mutex::new(Vec::new()),
            dir_lock: Mutex::new(Some(lock)),
        });
        let owner = tokio::spawn(owner::run(shared.clone()));
        *shared.owner.lock().unwrap_or_else(|p| p.into_inner()) = Some(owner);
        let tasks = vec![
            tokio::spawn(owner::sample_live(shared.clone())),
            tokio::spawn(owner::forward_logs(shared.clone())),
        ];
        *shared.tasks.lock().unwrap_or_else(|p| p.into_inner()) = tasks;
        tracing::info!(
            "serving rig {} ({}), data in {}",
            shared.rig.name(),
            if shared.rig.is_lab() {
                "lab"
            } else {
                "simulated"
            },
            shared.data.root.display()
        );
        Ok(Daemon {
            shared,
            token_generated,
        })
    }

    /// The HTTP API, answering to loopback names and the `allowed_hosts`.
    pub fn router(&self) -> axum::Router {
        self.router_on(None)
    }

    /// The HTTP API as served on `addr`: its address is an allowed host too.
    pub fn router_on(&self, addr: Option<SocketAddr>) -> axum::Router {
        let hosts = HostPolicy::new(&self.shared.http.allowed_hosts, addr)
            .expect("the allowed hosts were checked at start");
        api::router(self.shared.clone(), hosts)
    }

    /// The limit on the time a client may take to send a request's head.
    pub fn header_timeout(&self) -> Duration {
        self.shared.http.header_timeout
    }

    pub fn token(&self) -> &str {
        &self.shared.token
    }

    /// Whether the token was generated at this start (and should be shown to the operator).
    pub fn token_generated(&self) -> bool {
        self.token_generated
    }

    pub fn data_dir(&self) -> &Path {
        &self.shared.data.root
    }

    /// Stops safely: the run in progress is aborted (every shaker stopped, the recording
    /// finished, the run marked aborted), queued runs are cancelled, and the event streams end.
    pub async fn shutdown(&self) {
        let s = &self.shared;
        s.stopping.cancel();
        {
            let mut runs = s.lock();
            if let Some(a) = runs.active.as_mut() {
                a.aborting = true;
                a.cancel.cancel();
            }
        }
        let owner = s.owner.lock().unwrap_or_else(|p| p.into_inner()).take();
        if let Some(owner) = owner {
            let _ = owner.await;
        }
        let queued: Vec<RunRecord> = {
            let mut runs = s.lock();
            let ids: Vec<String> = runs.queue.drain(..).collect();
            ids.iter()
                .filter_map(|id| {
                    runs.protocols.remove(id);
                    let r = runs.records.get_mut(id)?;
                    r.status = RunStatus::Aborted;
                    r.ended = Some(now());
                    r.error = Some("not started: the daemon stopped before its turn".into());
                    Some(r.clone())
                })
                .collect()
        };
        for r in &queued {
            s.save(r);
            s.publish_run(r);
        }
        s.shutdown.cancel();
        for t in s.tasks.lock().unwrap_or_else(|p| p.into_inner()).drain(..) {
            t.abort();
        }
        // Another daemon may take the directory from here on.
        s.dir_lock.lock().unwrap_or_else(|p| p.into_inner()).take();
    }
}

/// The embedded protocols, then those of `dir`; a file that does not load is logged and
/// skipped, a name already taken too.
fn named_protocols(dir: Option<&Path>) -> Vec<NamedProtocol> {
    let mut out: Vec<NamedProtocol> = NAMED_PROTOCOLS
        .iter()
        .filter_map(|n| AnyProtocol::named(n))
        .map(NamedProtocol::of)
        .collect();
    let Some(dir) = dir else { return out };
    let mut files: Vec<PathBuf> = match std::fs::read_dir(dir) {
        Ok(d) => d
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "toml"))
            .collect(),
        Err(e) => {
            tracing::warn!("cannot read the protocol directory {}: {e}", dir.display());
            return out;
        }
    };
    files.sort();
    for path in files {
        match AnyProtocol::load(&path) {
            Ok(p) if out.iter().any(|o| o.name == p.name()) => {
                tracing::warn!(
                    "{}: a protocol named {} exists already; skipped",
                    path.display(),
                    p.name()
                )
            }
            Ok(p) => out.push(NamedProtocol::of(p)),
            Err(e) => tracing::warn!("skipping {}: {e}", path.display()),
        }
    }
    out
}

/// The records on disk after what a crash left: runs still marked running or paused are
/// interrupted (their recordings recovered, the shaker commanded to stop once), and runs
/// still queued are cancelled, since nothing should start on a rig by itself after a restart.
async fn recover_at_start(data: &DataDir, rig: &RigSpec, target: &Target) -> Vec<RunRecord> {
    let mut records = data.load_all();
    let unfinished = files::unfinished_recordings(&data.runs(), 1);
    let interrupted: Vec<usize> = (0..records.len())
        .filter(|&i| records[i].status.is_active())
        .collect();
    if !interrupted.is_empty() || !unfinished.is_empty() {
        let stop = target.stop_shaker(rig.name()).await;
        if stop.accepted && stop.running != Some(true) {
            tracing::warn!(
                "an interrupted run was found: the shaker of {} was commanded to stop (stopped)",
                rig.name()
            );
        } else {
            tracing::error!(
                "an interrupted run was found: the shaker of {} was commanded to stop, but it \
                 is not confirmed stopped ({:?}): check the rig",
                rig.name(),
                stop
            );
        }
        let note = Interruption {
            detail: "the daemon stopped during the run (crash or kill); recovered at its next \
                     start up to the last flush"
                .into(),
            shaker_stop: Some(stop.clone()),
        };
        let recovered = files::recover_all(&unfinished, &note);
        for &i in &interrupted {
            let path = data.file(&records[i].id, RECORDING);
            let recording = recovered.iter().find(|r| r.path == path);
            let recovery = serde_json::json!({
                "recording": recording,
                "shaker_stop": stop,
            });
            let record = &mut records[i];
            state::interrupt(record, recovery);
            record.has_recording = path.exists();
            tracing::warn!("run {} marked interrupted", record.id);
            if let Err(e) = data.save(record) {
                tracing::error!("cannot save the record of run {}: {e}", record.id);
            }
        }
    }
    for record in records.iter_mut().filter(|r| r.status == RunStatus::Queued) {
        record.status = RunStatus::Aborted;
        record.ended = Some(now());
        record.error = Some("not started: the daemon stopped before its turn".into());
        if let Err(e) = data.save(record) {
            tracing::error!("cannot save the record of run {}: {e}", record.id);
        }
    }
    records
}

/// `kovacsd serve` as a whole: starts the daemon, listens on `bind`, prints the address (and
/// a generated token), and serves until `signal`; then stops the daemon safely.
pub async fn serve(
    opts: DaemonOptions,
    bind: SocketAddr,
    logs: LogHub,
    log_layer: LogLayer,
    signal: impl std::future::Future<Output = ()>,
) -> Result<(), ServeError> {
    let daemon = Daemon::start(opts, logs, log_layer).await?;
    let listener = tokio::net::TcpListener::bind(bind)
        .await
        .map_err(|source| ServeError::Bind { addr: bind, source })?;
    let addr = listener
        .local_addr()
        .map_err(|source| ServeError::Bind { addr: bind, source })?;
    if daemon.token_generated() {
        println!("control token: {}", daemon.token());
        tracing::info!(
            "control token generated and kept in {}",
            daemon.data_dir().join(auth::TOKEN_FILE).display()
        );
    }
    println!("listening on http://{addr}");
    if !addr.ip().is_loopback() {
        tracing::warn!(
            "listening on {addr}, beyond this machine: anyone who reaches it can read the rig's \
             state and runs; control still needs the token"
        );
    }
    if addr.ip().is_unspecified() && daemon.shared.http.allowed_hosts.is_empty() {
        tracing::warn!(
            "listening on every address, but only loopback names are allowed as Host: list \
             the names clients use in allowed_hosts (--allowed-host)"
        );
    }
    let server = listen::serve(
        listener,
        daemon.router_on(Some(addr)),
        daemon.header_timeout(),
        daemon.shared.shutdown.clone(),
    );
    let mut server = tokio::spawn(server);
    tokio::select! {
        r = &mut server => {
            daemon.shutdown().await;
            return match r {
                Ok(()) => Ok(()),
                Err(e) => Err(ServeError::Bind { addr, source: std::io::Error::other(e) }),
            };
        }
        _ = signal => {}
    }
    tracing::warn!("stopping: aborting the run in progress, if any, and closing the recording");
    daemon.shutdown().await;
    if tokio::time::timeout(HTTP_GRACE, &mut server).await.is_err() {
        tracing::warn!("connections still open after {HTTP_GRACE:?}; closing them");
        server.abort();
    }
    tracing::info!("stopped");
    Ok(())
}

/// The rig owner's view of the run it starts: what the owner needs from [`Shared`].
impl Shared {
    fn begin(&self, id: &str, active: Active) -> Option<(AnyProtocol, RunRecord)> {
        let mut runs = self.lock();
        let protocol = runs.protocols.remove(id)?;
        let record = runs.records.get_mut(id)?;
        record.status = RunStatus::Running;
        record.started = Some(now());
        record.has_recording = true;
        let record = record.clone();
        runs.active = Some(active);
        runs.recent = None;
        Some((protocol, record))
    }

    fn set_health(&self, health: Vec<InstrumentHealth>) {
        *self.health.lock().unwrap_or_else(|p| p.into_inner()) = health;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_example_config_reads() {
        let path = Path::new(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/../../deploy/serve.toml"
        ));
        let c = ConfigFile::load(path).unwrap();
        assert_eq!(c.bind.as_deref(), Some(DEFAULT_BIND));
        assert!(
            c.bind
                .unwrap()
                .parse::<SocketAddr>()
                .unwrap()
                .ip()
                .is_loopback()
        );
        assert_eq!(c.data.as_deref(), Some(Path::new("/var/lib/kovacsd")));
        assert_eq!(c.pace, Some(1.0));
        assert!(c.rig.is_some() && c.scene.is_none());
        assert_eq!(c.budget, Some(Budget::default()));
        assert!(
            c.token.is_none(),
            "the example leaves the token to be generated"
        );
        // The commented keys are the defaults they show.
        let text = std::fs::read_to_string(path).unwrap();
        for b in [
            limits::HEADER_TIMEOUT,
            limits::BODY_TIMEOUT,
            limits::QUEUE_CAP,
        ] {
            let line = format!("# {} = {}", b.key, b.default);
            assert!(text.contains(&line), "the example shows {line}");
            let range = format!("{} to {}", b.min, b.max);
            assert!(text.contains(&range), "the example shows the range {range}");
        }
    }

    #[test]
    fn config_paths_are_relative_to_the_file_and_unknown_keys_refused() {
        let dir = std::env::temp_dir().join(format!("kovacs-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("serve.toml");
        std::fs::write(&file, "data = \"state\"\nscene = \"s.toml\"\n").unwrap();
        let c = ConfigFile::load(&file).unwrap();
        assert_eq!(c.data.unwrap(), dir.join("state"));
        assert_eq!(c.scene.unwrap(), dir.join("s.toml"));
        std::fs::write(&file, "bnid = \"127.0.0.1:1\"\n").unwrap();
        let e = ConfigFile::load(&file).unwrap_err().to_string();
        assert!(e.contains("bnid"), "{e}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
