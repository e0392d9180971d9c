//! A small run of the whole protocol, shared by the tests that check its results and its
//! recording, so it runs once per test binary.

use kovacs_drivers::{RigKind, RigPool};
use kovacs_run::experiment::kovacs::run_kovacs;
use kovacs_run::protocol::Protocol;
use kovacs_run::protocol::config::PAPER_SIMULATION;
use kovacs_run::recorder::{Recorder, RunInfo};
use kovacs_run::results::Results;
use kovacs_run::{Ctx, RunError};
use kovacs_sim::{Scene, Sim, SimPool};
use std::path::PathBuf;
use std::sync::{Arc, OnceLock};
use tokio_util::sync::CancellationToken;

pub const REALIZATIONS: u32 = 3;

/// The paper's simulation protocol cut to the cheapest run that still exercises every step:
/// three Gamma_w spanning the range and a few realizations.
pub fn small_protocol() -> Protocol {
    let text = PAPER_SIMULATION
        .replace(
            "realizations = 100",
            &format!("realizations = {REALIZATIONS}"),
        )
        .replace(
            "gamma_w = [11.5, 10.5, 9.5, 8.5, 7.5, 6.5, 5.5]",
            "gamma_w = [11.5, 8.5, 5.5]",
        );
    Protocol::from_toml(&text, "small").unwrap()
}

pub fn temp_path(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("kovacs-e2e-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

pub fn recorder(path: &std::path::Path, protocol: &Protocol, scene: &Scene) -> Recorder {
    Recorder::create(
        path,
        &RunInfo {
            run_id: "e2e".into(),
            protocol_name: protocol.name.clone(),
            protocol_toml: protocol.source.clone(),
            scene_name: scene.name.clone(),
            scene_toml: scene.source.clone(),
            software_version: "test".into(),
        },
    )
    .unwrap()
}

/// Runs `protocol` on rigs from `pool`, recording to a fresh temp file named `name`; the
/// recording is finished whatever the outcome. Returns the outcome and the file.
pub async fn run_protocol<K: RigKind, P: RigPool<K> + 'static>(
    pool: Arc<P>,
    protocol: &Protocol,
    scene: &Scene,
    rig_name: &str,
    name: &str,
) -> (Result<Results, RunError>, PathBuf) {
    let path = temp_path(name);
    let recorder = recorder(&path, protocol, scene);
    let ctx = Ctx::new(
        protocol.acquisition(),
        protocol.seed,
        recorder.clone(),
        CancellationToken::new(),
        rig_name.to_string(),
    );
    let outcome = run_kovacs::<K, P>(pool, ctx, protocol).await;
    recorder.finish().await.unwrap();
    (outcome, path)
}

/// A two-worker runtime for the synchronous tests, like the 2-core machines they run on.
pub fn block_on<F: std::future::Future>(f: F) -> F::Output {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
        .block_on(f)
}

pub struct SmallRun {
    pub results: Results,
    pub mcap: PathBuf,
    pub protocol: Protocol,
    pub scene: Scene,
}

pub fn small_run() -> &'static SmallRun {
    static RUN: OnceLock<SmallRun> = OnceLock::new();
    RUN.get_or_init(|| {
        let protocol = small_protocol();
        let scene = Scene::default_kinetic();
        let pool = Arc::new(SimPool::new(Arc::new(scene.clone()), 2, None));
        let (results, mcap) = block_on(run_protocol::<Sim, _>(
            pool,
            &protocol,
            &scene,
            &scene.name,
            "small-run.mcap",
        ));
        SmallRun {
            results: results.unwrap(),
            mcap,
            protocol,
            scene,
        }
    })
}

/// Runs `script` (in scripts/) with the project's Python on `file` and `args`, failing on its
/// failure. `scripts/test` installs the Python tools and sets KOVACS_PYTHON; under CI its
/// absence is a failure, elsewhere the check is skipped.
pub fn python_check(script: &str, file: &std::path::Path, args: &[&str]) {
    let python = match std::env::var("KOVACS_PYTHON") {
        Ok(p) => p,
        Err(_) if std::env::var_os("CI").is_some() => {
            panic!("KOVACS_PYTHON is not set: run the tests through scripts/test")
        }
        Err(_) => {
            eprintln!("skipped {script}: KOVACS_PYTHON not set (scripts/test sets it)");
            return;
        }
    };
    let path = format!("{}/../scripts/{script}", env!("CARGO_MANIFEST_DIR"));
    let out = std::process::Command::new(python)
        .arg(path)
        .arg(file)
        .args(args)
        .output()
        .expect("the Python interpreter runs");
    assert!(
        out.status.success(),
        "{script} failed on {}:\n{}\n{}",
        file.display(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}
