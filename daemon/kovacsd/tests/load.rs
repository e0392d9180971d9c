//! Fifty live viewers on the event stream, over loopback, change nothing about a run: it
//! completes, every viewer gets its events, and the results are exactly those of the same run
//! with nobody watching (runs are deterministic per seed).

mod support;

use kovacs_run::recorder::LogLayer;
use kovacs_run::target::RigSpec;
use kovacs_sim::Scene;
use kovacsd::serve::logs::LogHub;
use kovacsd::serve::{Daemon, DaemonOptions, HttpOptions};
use serde_json::Value;
use std::future::IntoFuture;
use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};
use support::{SMOKE, block_on, scratch};

const TOKEN: &str = "load-test-token";
const VIEWERS: usize = 50;

/// What one viewer saw.
#[derive(Debug, Default)]
struct Seen {
    events: usize,
    live_of_run: usize,
    run_events: usize,
    finished: bool,
}

async fn viewer(
    addr: SocketAddr,
    connected: Arc<AtomicUsize>,
    run: Arc<std::sync::OnceLock<String>>,
) -> Seen {
    let res = support::send(addr, "GET", "/api/events", None, None).await;
    assert_eq!(res.status(), 200);
    let mut stream = support::EventStream::new(res.into_body());
    let mut seen = Seen::default();
    let mut first = true;
    while let Some((name, data)) = stream.next().await {
        seen.events += 1;
        if first {
            connected.fetch_add(1, Ordering::SeqCst);
            first = false;
        }
        let Some(id) = run.get() else { continue };
        let v: Value = serde_json::from_str(&data).unwrap();
        match name.as_str() {
            "live" if v["run_id"] == id.as_str() => seen.live_of_run += 1,
            "run" if v["id"] == id.as_str() => {
                seen.run_events += 1;
                if v["status"] == "finished" {
                    seen.finished = true;
                    break;
                }
            }
            _ => {}
        }
    }
    seen
}

/// Results without what differs between two runs by construction (name and file).
fn comparable(mut results: Value) -> Value {
    let o = results.as_object_mut().unwrap();
    o.remove("run_id");
    o.remove("mcap");
    results
}

async fn run_to_end(addr: SocketAddr, toml: &str) -> (String, Value) {
    let id = support::submit_toml(addr, TOKEN, toml).await;
    let run = support::wait_status(
        addr,
        &id,
        &["finished", "failed", "aborted"],
        Duration::from_secs(60),
    )
    .await;
    assert_eq!(run["status"], "finished", "{run}");
    let results = support::get_json(addr, &format!("/api/runs/{id}/results.json")).await;
    (id, results)
}

#[test]
fn fifty_viewers_change_nothing_about_a_run() {
    block_on(async {
        let dir = scratch("load");
        let daemon = Daemon::start(
            DaemonOptions {
                data: dir.clone(),
                token: Some(TOKEN.into()),
                rig: RigSpec::Scene(Box::new(Scene::default_kinetic())),
                // Unpaced: a paced rig follows the wall clock, so only an unpaced run is
                // reproducible to the last bit.
                pace: None,
                jobs: 2,
                protocol_dir: None,
                http: HttpOptions::default(),
                budget: Default::default(),
                recorder: Default::default(),
            },
            LogHub::new(),
            LogLayer::new(),
        )
        .await
        .unwrap();
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let server = tokio::spawn(axum::serve(listener, daemon.router()).into_future());
        let protocol = SMOKE.replace("realizations = 1", "realizations = 400");

        let t0 = Instant::now();
        let (_, alone) = run_to_end(addr, &protocol).await;
        eprintln!("the run alone took {:?}", t0.elapsed());

        let connected = Arc::new(AtomicUsize::new(0));
        let run = Arc::new(std::sync::OnceLock::new());
        let viewers: Vec<_> = (0..VIEWERS)
            .map(|_| tokio::spawn(viewer(addr, connected.clone(), run.clone())))
            .collect();
        let start = Instant::now();
        while connected.load(Ordering::SeqCst) < VIEWERS {
            assert!(
                start.elapsed() < Duration::from_secs(30),
                "viewers did not connect"
            );
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        // The id is known only once submitted; viewers count events of this run from then on.
        let id = support::submit_toml(addr, TOKEN, &protocol).await;
        run.set(id.clone()).unwrap();
        let finished = support::wait_status(
            addr,
            &id,
            &["finished", "failed", "aborted"],
            Duration::from_secs(60),
        )
        .await;
        assert_eq!(finished["status"], "finished", "{finished}");
        let watched = support::get_json(addr, &format!("/api/runs/{id}/results.json")).await;

        let mut seen = Vec::new();
        for v in viewers {
            seen.push(
                tokio::time::timeout(Duration::from_secs(30), v)
                    .await
                    .expect("every viewer saw the run finish")
                    .unwrap(),
            );
        }
        for (i, s) in seen.iter().enumerate() {
            assert!(s.finished, "viewer {i} did not see the run finish: {s:?}");
            assert!(s.run_events >= 1 && s.live_of_run >= 1, "viewer {i}: {s:?}");
        }
        eprintln!("the run with {VIEWERS} viewers took {:?}", start.elapsed());
        assert_eq!(
            comparable(watched),
            comparable(alone),
            "viewers changed the results"
        );
        daemon.shutdown().await;
        server.abort();
        let _ = std::fs::remove_dir_all(&dir);
    });
}
