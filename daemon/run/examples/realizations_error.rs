//! How the statistical error of H_min falls with the number of realizations, and what each
//! costs: the paper's simulation protocol cut to one Gamma_w, on the kinetic scene with the
//! frame noise of tracking ~4700 spheres (sim-backend/scenes/kinetic-tracked.toml).
//!
//! ```text
//! [SCENE=scene.toml] cargo run --release -p kovacs-run --example realizations_error -- [GAMMA_W] [N...]
//! ```
//!
//! Prints a Markdown table: N_r, H_min, its standard error at the minimum (H_min_err), its
//! bootstrap standard error and 68 % interval (B from the protocol, 200), t_min with its
//! bootstrap error, and the CPU seconds of the whole run (steps 1 to 5 and the bootstrap).

use kovacs_run::experiment::kovacs::run_kovacs;
use kovacs_run::protocol::config::PAPER_SIMULATION;
use kovacs_run::recorder::{Recorder, RunInfo};
use kovacs_run::{Ctx, Protocol};
use kovacs_sim::{Scene, Sim, SimPool};
use std::sync::Arc;
use tokio_util::sync::CancellationToken;

/// User plus system CPU seconds of this process, from /proc (Linux); wall time elsewhere.
fn cpu_seconds(start: std::time::Instant) -> f64 {
    let ticks = std::fs::read_to_string("/proc/self/stat")
        .ok()
        .and_then(|s| {
            let rest = s.rsplit_once(')')?.1;
            let f: Vec<&str> = rest.split_whitespace().collect();
            Some(f.get(11)?.parse::<f64>().ok()? + f.get(12)?.parse::<f64>().ok()?)
        });
    // USER_HZ is 100 on every Linux configuration in use.
    ticks.map_or(start.elapsed().as_secs_f64(), |t| t / 100.0)
}

fn main() {
    let mut args = std::env::args().skip(1);
    let gamma_w: f64 = args.next().map_or(8.5, |a| a.parse().expect("GAMMA_W"));
    let ns: Vec<u32> = args.map(|a| a.parse().expect("N")).collect();
    let ns = if ns.is_empty() {
        vec![10, 25, 50, 100, 200]
    } else {
        ns
    };
    // SCENE=path compares with another scene (e.g. the noise-free kinetic.toml).
    let scene = match std::env::var_os("SCENE") {
        Some(path) => Scene::load(std::path::Path::new(&path)).expect("scene"),
        None => Scene::from_toml(
            include_str!("../../../sim-backend/scenes/kinetic-tracked.toml"),
            "kinetic-tracked",
        )
        .expect("scene"),
    };
    let jobs = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "| N_r | H_min | H_min_err | bootstrap stderr | 68 % interval | t_min (s) | ± bootstrap | CPU s |"
    );
    println!("|---:|---:|---:|---:|---|---:|---:|---:|");
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .expect("runtime");
    for n in ns {
        let text = PAPER_SIMULATION
            .replace("realizations = 100", &format!("realizations = {n}"))
            .replace(
                "gamma_w = [11.5, 10.5, 9.5, 8.5, 7.5, 6.5, 5.5]",
                &format!("gamma_w = [{gamma_w}]"),
            );
        let protocol = Arc::new(Protocol::from_toml(&text, "bench").expect("protocol"));
        let path = std::env::temp_dir().join(format!("realizations-error-{n}.mcap"));
        let start = std::time::Instant::now();
        let cpu0 = cpu_seconds(start);
        let results = runtime.block_on(async {
            let recorder = Recorder::create(
                &path,
                &RunInfo {
                    run_id: format!("bench-{n}"),
                    protocol_name: protocol.name.clone(),
                    protocol_toml: protocol.source.clone(),
                    scene_name: scene.name.clone(),
                    scene_toml: scene.source.clone(),
                    software_version: env!("CARGO_PKG_VERSION").into(),
                },
            )
            .expect("recorder");
            let pool = Arc::new(SimPool::new(Arc::new(scene.clone()), jobs, None));
            let ctx = Ctx::new(
                protocol.acquisition(),
                protocol.seed,
                recorder.clone(),
                CancellationToken::new(),
                scene.name.clone(),
            );
            let r = run_kovacs::<Sim, _>(pool, ctx, &protocol)
                .await
                .expect("run");
            recorder.finish().await.expect("recording");
            r
        });
        let cpu = cpu_seconds(start) - cpu0;
        let _ = std::fs::remove_file(&path);
        let k = &results.kovacs[0];
        let b = k.bootstrap.as_ref().expect("bootstrap");
        let (h, t) = (
            b.h_min.expect("H_min spread"),
            b.t_min.expect("t_min spread"),
        );
        println!(
            "| {n} | {:.3e} | {:.2e} | {:.2e} | [{:.3e}, {:.3e}] | {:.4} | {:.1e} | {:.1} |",
            k.h_min, k.h_min_err, h.stderr, h.lo68, h.hi68, k.t_min, t.stderr, cpu
        );
    }
}
