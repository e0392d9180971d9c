//! The HTTP API: the router driven directly (`tower::ServiceExt::oneshot`, no socket) for the
//! contract and every refusal, and over real TCP on 127.0.0.1:0 for the event stream.

mod support;

use axum::Router;
use axum::body::{Body, Bytes};
use axum::http::{HeaderMap, Request, StatusCode, header};
use http_body_util::BodyExt;
use kovacs_run::recorder::LogLayer;
use kovacs_run::target::RigSpec;
use kovacs_sim::Scene;
use kovacsd::serve::logs::LogHub;
use kovacsd::serve::{Daemon, DaemonOptions, HttpOptions, ServeError};
use serde_json::Value;
use std::future::IntoFuture;
use std::path::Path;
use std::time::{Duration, Instant};
use support::{SMOKE, block_on, scratch};
use tower::ServiceExt;

const TOKEN: &str = "api-test-token";
const PROTOCOLS: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../protocols");

fn options(data: &Path, pace: Option<f64>) -> DaemonOptions {
    DaemonOptions {
        data: data.to_path_buf(),
        token: Some(TOKEN.into()),
        rig: RigSpec::Scene(Box::new(Scene::default_kinetic())),
        pace,
        jobs: 2,
        protocol_dir: Some(PROTOCOLS.into()),
        http: HttpOptions::default(),
        budget: Default::default(),
        recorder: Default::default(),
    }
}

async fn start(data: &Path, pace: Option<f64>) -> Daemon {
    Daemon::start(options(data, pace), LogHub::new(), LogLayer::new())
        .await
        .unwrap()
}

struct Answer {
    status: StatusCode,
    headers: HeaderMap,
    body: Bytes,
}

impl Answer {
    fn json(&self) -> Value {
        serde_json::from_slice(&self.body)
            .unwrap_or_else(|e| panic!("not JSON ({e}): {}", String::from_utf8_lossy(&self.body)))
    }

    fn content_type(&self) -> &str {
        self.headers
            .get(header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .unwrap_or("")
    }

    /// A refusal: the expected status, with a JSON body of the one error shape; its message.
    fn refused(&self, status: StatusCode) -> String {
        assert_eq!(
            self.status,
            status,
            "{}",
            String::from_utf8_lossy(&self.body)
        );
        assert!(self.content_type().starts_with("application/json"));
        let v = self.json();
        assert_eq!(v["status"], status.as_u16());
        assert!(v["code"].is_string(), "a code: {v}");
        for key in v.as_object().unwrap().keys() {
            assert!(
                ["error", "status", "code", "field"].contains(&key.as_str()),
                "{key} is not of the error shape: {v}"
            );
        }
        v["error"].as_str().expect("an error message").to_string()
    }

    /// The refusal's `code` and `field`, after [`Answer::refused`].
    fn code_and_field(&self, status: StatusCode) -> (String, Option<String>) {
        self.refused(status);
        let v = self.json();
        (
            v["code"].as_str().unwrap().to_string(),
            v["field"].as_str().map(str::to_string),
        )
    }

    fn header(&self, name: header::HeaderName) -> &str {
        self.headers
            .get(name)
            .and_then(|v| v.to_str().ok())
            .unwrap_or("")
    }
}

async fn ask(
    router: &Router,
    method: &str,
    path: &str,
    token: Option<&str>,
    body: Option<Vec<u8>>,
) -> Answer {
    let auth = token.map(|t| format!("Bearer {t}"));
    let mut headers = vec![("host", "127.0.0.1:8470")];
    if let Some(a) = &auth {
        headers.push(("authorization", a));
    }
    if body.is_some() {
        headers.push(("content-type", "application/json"));
    }
    ask_with(router, method, path, &headers, body).await
}

/// A request with exactly `headers`.
async fn ask_with(
    router: &Router,
    method: &str,
    path: &str,
    headers: &[(&str, &str)],
    body: Option<Vec<u8>>,
) -> Answer {
    let mut req = Request::builder().method(method).uri(path);
    for (name, value) in headers {
        req = req.header(*name, *value);
    }
    let body = body.map(Body::from).unwrap_or_else(Body::empty);
    let res = router
        .clone()
        .oneshot(req.body(body).unwrap())
        .await
        .unwrap();
    let status = res.status();
    let headers = res.headers().clone();
    let body = res.into_body().collect().await.unwrap().to_bytes();
    Answer {
        status,
        headers,
        body,
    }
}

async fn get(router: &Router, path: &str) -> Value {
    let a = ask(router, "GET", path, None, None).await;
    assert_eq!(a.status, StatusCode::OK, "GET {path}");
    a.json()
}

fn submit_body(toml: &str) -> Vec<u8> {
    serde_json::json!({ "protocol_toml": toml })
        .to_string()
        .into_bytes()
}

/// `POST /api/runs` of a protocol file's text, with the token.
async fn post_protocol(router: &Router, toml: &str) -> Answer {
    ask(
        router,
        "POST",
        "/api/runs",
        Some(TOKEN),
        Some(submit_body(toml)),
    )
    .await
}

async fn submit(router: &Router, toml: &str) -> Value {
    let a = post_protocol(router, toml).await;
    assert_eq!(
        a.status,
        StatusCode::CREATED,
        "{}",
        String::from_utf8_lossy(&a.body)
    );
    a.json()
}

async fn wait_for(
    router: &Router,
    what: &str,
    limit: Duration,
    test: impl Fn(&Value) -> bool,
    path: &str,
) -> Value {
    let start = Instant::now();
    loop {
        let v = get(router, path).await;
        if test(&v) {
            return v;
        }
        assert!(start.elapsed() < limit, "{what}: still {v}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

async fn wait_run(router: &Router, id: &str, status: &str) -> Value {
    wait_for(
        router,
        &format!("run {id} {status}"),
        Duration::from_secs(60),
        |r| r["status"] == status,
        &format!("/api/runs/{id}"),
    )
    .await
}

/// The smoke protocol with `n` realizations.
fn smoke(n: u32) -> String {
    SMOKE.replace("realizations = 1", &format!("realizations = {n}"))
}

#[test]
fn the_panel_the_document_and_the_status_are_served() {
    block_on(async {
        let dir = scratch("api-static");
        let daemon = start(&dir, None).await;
        let router = daemon.router();
        for (path, ty) in [
            ("/", "text/html"),
            ("/app.js", "text/javascript"),
            ("/style.css", "text/css"),
        ] {
            let a = ask(&router, "GET", path, None, None).await;
            assert_eq!(a.status, StatusCode::OK, "{path}");
            assert!(
                a.content_type().starts_with(ty),
                "{path}: {}",
                a.content_type()
            );
            let text = String::from_utf8_lossy(&a.body).to_lowercase();
            // The panel loads nothing from elsewhere: it must work on an air-gapped network.
            for external in [
                "src=\"http",
                "src='http",
                "href=\"http",
                "href='http",
                "url(http",
                "@import \"http",
            ] {
                assert!(!text.contains(external), "{path} loads {external}...");
            }
        }
        let index = ask(&router, "GET", "/", None, None).await;
        assert!(String::from_utf8_lossy(&index.body).contains("<html"));

        let doc = get(&router, "/api/openapi.json").await;
        assert_eq!(doc["openapi"], "3.1.0");
        for (method, path) in kovacsd::serve::api::route_table() {
            assert!(
                doc["paths"][path][method].is_object(),
                "{method} {path} is not in the OpenAPI document"
            );
        }

        let status = get(&router, "/api/status").await;
        assert_eq!(status["rig"]["kind"], "simulated");
        assert_eq!(status["rig"]["name"], "kinetic");
        let names: Vec<&str> = status["rig"]["instruments"]
            .as_array()
            .unwrap()
            .iter()
            .map(|i| {
                assert_eq!(i["healthy"], true, "{i}");
                i["name"].as_str().unwrap()
            })
            .collect();
        assert_eq!(
            names,
            ["shaker", "accelerometer", "scope", "trigger", "camera"]
        );
        assert_eq!(status["live"]["state"], "idle");
        assert!(status["live"]["run_id"].is_null());

        let protocols = get(&router, "/api/protocols").await;
        let names: Vec<&str> = protocols
            .as_array()
            .unwrap()
            .iter()
            .map(|p| p["name"].as_str().unwrap())
            .collect();
        for name in ["paper-simulation", "paper-experiment", "emulated-smoke"] {
            assert!(names.contains(&name), "{names:?}");
        }
        assert!(
            protocols[0]["description"]
                .as_str()
                .unwrap()
                .contains("Gamma_0")
        );
        assert_eq!(get(&router, "/api/runs").await, serde_json::json!([]));
        let logs = get(&router, "/api/logs?n=5").await;
        assert!(logs.as_array().unwrap().len() <= 5);
        daemon.shutdown().await;
        let _ = std::fs::remove_dir_all(&dir);
    });
}

#[test]
fn every_bad_request_gets_a_json_4xx_and_queues_nothing() {
    block_on(async {
        let dir = scratch("api-refusals");
        let daemon = start(&dir, None).await;
        let r = daemon.router();
        let good = submit_body(SMOKE);

        let m = ask(&r, "POST", "/api/runs", None, Some(good.clone()))
            .await
            .refused(StatusCode::UNAUTHORIZED);
        assert!(m.contains("token"), "{m}");
        ask(&r, "POST", "/api/runs", Some("wrong"), Some(good.clone()))
            .await
            .refused(StatusCode::UNAUTHORIZED);

        let m = ask(
            &r,
            "POST",
            "/api/runs",
            Some(TOKEN),
            Some(b"{\"protocol\": ".to_vec()),
        )
        .await
        .refused(StatusCode::BAD_REQUEST);
        assert!(m.contains("JSON"), "{m}");

        let m = ask(
            &r,
            "POST",
            "/api/runs",
            Some(TOKEN),
            Some(br#"{"protocol": "paper-simulaton"}"#.to_vec()),
        )
        .await
        .refused(StatusCode::NOT_FOUND);
        assert!(
            m.contains("paper-simulaton") && m.contains("paper-simulation"),
            "{m}"
        );

        let bad = SMOKE.replace("gamma_s = 5.0", "gamma_s = -5.0");
        let m = post_protocol(&r, &bad)
            .await
            .refused(StatusCode::BAD_REQUEST);
        assert!(m.contains("gamma_s"), "{m}");
        let m = post_protocol(&r, "name = ")
            .await
            .refused(StatusCode::BAD_REQUEST);
        assert!(m.contains("protocol"), "{m}");
        let both =
            serde_json::json!({"protocol": "paper-simulation", "protocol_toml": SMOKE}).to_string();
        ask(
            &r,
            "POST",
            "/api/runs",
            Some(TOKEN),
            Some(both.into_bytes()),
        )
        .await
        .refused(StatusCode::BAD_REQUEST);

        let huge = submit_body(&format!("{SMOKE}\n# {}\n", "x".repeat(300 * 1024)));
        let m = ask(&r, "POST", "/api/runs", Some(TOKEN), Some(huge))
            .await
            .refused(StatusCode::PAYLOAD_TOO_LARGE);
        assert!(m.contains("256"), "{m}");

        ask(&r, "GET", "/api/runs/nope", None, None)
            .await
            .refused(StatusCode::NOT_FOUND);
        ask(&r, "GET", "/api/runs/nope/curves", None, None)
            .await
            .refused(StatusCode::NOT_FOUND);
        ask(&r, "GET", "/api/runs/nope/results.json", None, None)
            .await
            .refused(StatusCode::NOT_FOUND);
        ask(&r, "POST", "/api/runs/nope/pause", Some(TOKEN), None)
            .await
            .refused(StatusCode::NOT_FOUND);
        ask(&r, "POST", "/api/runs/nope/abort", None, None)
            .await
            .refused(StatusCode::UNAUTHORIZED);
        ask(&r, "DELETE", "/api/runs/nope", Some("wrong"), None)
            .await
            .refused(StatusCode::UNAUTHORIZED);
        ask(&r, "GET", "/api/logs?n=many", None, None)
            .await
            .refused(StatusCode::BAD_REQUEST);
        ask(&r, "PUT", "/api/runs", Some(TOKEN), None)
            .await
            .refused(StatusCode::METHOD_NOT_ALLOWED);
        ask(&r, "GET", "/api/nothing-here", None, None)
            .await
            .refused(StatusCode::NOT_FOUND);

        assert_eq!(
            get(&r, "/api/runs").await,
            serde_json::json!([]),
            "nothing was queued"
        );
        daemon.shutdown().await;
        let _ = std::fs::remove_dir_all(&dir);
    });
}

/// A run submitted, carried out and read back; its history after a restart; the data
/// directory kept from a second daemon.
#[test]
fn a_run_finishes_with_its_files_and_its_history_survives_a_restart() {
    block_on(async {
        let dir = scratch("api-run");
        let daemon = start(&dir, None).await;
        let r = daemon.router();
        let run = submit(&r, &smoke(2)).await;
        let id = run["id"].as_str().unwrap().to_string();
        assert!(
            run["status"] == "queued" || run["status"] == "running",
            "{run}"
        );
        assert_eq!(run["protocol"], "emulated-smoke");
        for key in [
            "submitted",
            "started",
            "ended",
            "error",
            "has_results",
            "has_recording",
        ] {
            assert!(run.get(key).is_some(), "RUN lacks {key}");
        }
        let run = wait_run(&r, &id, "finished").await;
        assert_eq!(run["has_results"], true);
        assert_eq!(run["has_recording"], true);
        assert!(run["started"].as_str().unwrap() >= run["submitted"].as_str().unwrap());
        assert!(run["ended"].as_str().unwrap().ends_with('Z'));
        assert_eq!(get(&r, "/api/runs").await[0]["id"], id.as_str());

        let results = get(&r, &format!("/api/runs/{id}/results.json")).await;
        let h_min = results["kovacs"][0]["H_min"].as_f64().unwrap();
        // The Kovacs hump of a granular gas is anomalous: T first falls below T_s*.
        assert!(h_min < 0.0, "H_min = {h_min}");

        let table = get(&r, &format!("/api/runs/{id}/table")).await;
        assert_eq!(table.as_array().unwrap().len(), 1);
        assert_eq!(table[0]["h_min"].as_f64().unwrap(), h_min);
        assert_eq!(table[0]["gamma_w"], 8.5);
        for key in ["t_w", "h_min_err", "t_min", "t_m"] {
            assert!(table[0].get(key).is_some(), "row lacks {key}");
        }

        let curves = get(&r, &format!("/api/runs/{id}/curves")).await;
        let relax = &curves["relaxation"];
        let (t, temp) = (
            relax["t"].as_array().unwrap(),
            relax["T"].as_array().unwrap(),
        );
        assert_eq!(t.len(), temp.len());
        assert_eq!(relax["stderr"].as_array().unwrap().len(), t.len());
        assert!(!t.is_empty() && t.len() <= 1000);
        // The quench from Gamma_0 to Gamma_s cools the layer.
        assert!(temp.last().unwrap().as_f64() < temp.first().unwrap().as_f64());
        assert!(curves["waiting_times"][0]["t_w"].as_f64().unwrap() > 0.0);
        let h = curves["kovacs"][0]["H"].as_array().unwrap();
        let lowest = h
            .iter()
            .filter_map(Value::as_f64)
            .fold(f64::INFINITY, f64::min);
        // The decimated curve keeps the hump's minimum (H_min refines it between samples).
        assert!(
            lowest
                <= h_min + results["kovacs"][0]["H_min_err"].as_f64().unwrap() + 1e-3 * h_min.abs(),
            "{lowest} vs {h_min}"
        );
        assert!(!curves["live"]["T"].as_array().unwrap().is_empty());
        assert!(!curves["setpoint"].as_array().unwrap().is_empty());
        let small = get(&r, &format!("/api/runs/{id}/curves?points=10")).await;
        assert!(
            small["relaxation"]["t"].as_array().unwrap().len() <= 10,
            "at most 10 points"
        );
        // Below the documented minimum is refused, not quietly raised to it.
        ask(
            &r,
            "GET",
            &format!("/api/runs/{id}/curves?points=3"),
            None,
            None,
        )
        .await
        .refused(StatusCode::BAD_REQUEST);

        let a = ask(
            &r,
            "GET",
            &format!("/api/runs/{id}/recording.mcap"),
            None,
            None,
        )
        .await;
        assert_eq!(a.status, StatusCode::OK);
        assert_eq!(a.content_type(), "application/octet-stream");
        let messages = support::json_messages(&a.body);
        assert!(
            messages
                .iter()
                .any(|(t, v)| t == "/protocol/events" && v["event"] == "finished")
        );
        let copy = dir.join("downloaded.mcap");
        std::fs::write(&copy, &a.body).unwrap();
        support::python_reads(&copy);

        // One daemon per data directory.
        match Daemon::start(options(&dir, None), LogHub::new(), LogLayer::new()).await {
            Err(ServeError::Locked { .. }) => {}
            Err(e) => panic!("unexpected error: {e}"),
            Ok(_) => panic!("a second daemon took the same data directory"),
        }
        daemon.shutdown().await;
        drop(daemon);

        let again = start(&dir, None).await;
        let r = again.router();
        let runs = get(&r, "/api/runs").await;
        assert_eq!(runs[0]["id"], id.as_str());
        assert_eq!(runs[0]["status"], "finished");
        // Curves and table now come from results.json.
        let table = get(&r, &format!("/api/runs/{id}/table")).await;
        assert_eq!(table[0]["h_min"].as_f64().unwrap(), h_min);
        let curves = get(&r, &format!("/api/runs/{id}/curves")).await;
        assert_eq!(curves["kovacs"].as_array().unwrap().len(), 1);
        again.shutdown().await;
        let _ = std::fs::remove_dir_all(&dir);
    });
}

#[test]
fn pause_resume_abort_and_cancel() {
    block_on(async {
        let dir = scratch("api-control");
        // Paced: the run takes long enough to be paused and aborted on the way.
        let daemon = start(&dir, Some(1.0)).await;
        let r = daemon.router();
        let a = submit(&r, &smoke(1)).await["id"]
            .as_str()
            .unwrap()
            .to_string();
        let b = submit(&r, &smoke(1)).await["id"]
            .as_str()
            .unwrap()
            .to_string();
        assert_ne!(a, b);
        wait_run(&r, &a, "running").await;
        assert_eq!(get(&r, &format!("/api/runs/{b}")).await["status"], "queued");

        // The queued run is cancelled without ever starting.
        let cancelled = ask(&r, "DELETE", &format!("/api/runs/{b}"), Some(TOKEN), None).await;
        assert_eq!(cancelled.status, StatusCode::OK);
        let cancelled = cancelled.json();
        assert_eq!(cancelled["status"], "aborted");
        assert_eq!(cancelled["has_recording"], false);
        assert!(cancelled["started"].is_null());

        let paused = ask(
            &r,
            "POST",
            &format!("/api/runs/{a}/pause"),
            Some(TOKEN),
            None,
        )
        .await;
        assert_eq!(paused.status, StatusCode::OK);
        let status = wait_for(
            &r,
            "paused",
            Duration::from_secs(30),
            |s| s["live"]["state"] == "paused",
            "/api/status",
        )
        .await;
        let step = status["live"]["step_index"].as_u64().unwrap();
        assert!(
            (1..=4).contains(&step),
            "paused at a step boundary, not after the last: {status}"
        );
        wait_run(&r, &a, "paused").await;
        let m = ask(
            &r,
            "POST",
            &format!("/api/runs/{a}/pause"),
            Some(TOKEN),
            None,
        )
        .await
        .refused(StatusCode::CONFLICT);
        assert!(m.contains("already"), "{m}");
        // While paused the run stays where it is.
        tokio::time::sleep(Duration::from_millis(300)).await;
        let still = get(&r, "/api/status").await;
        assert_eq!(still["live"]["step_index"].as_u64().unwrap(), step);
        assert_eq!(still["live"]["state"], "paused");

        let resumed = ask(
            &r,
            "POST",
            &format!("/api/runs/{a}/resume"),
            Some(TOKEN),
            None,
        )
        .await;
        assert_eq!(resumed.status, StatusCode::OK);
        wait_run(&r, &a, "running").await;
        ask(
            &r,
            "POST",
            &format!("/api/runs/{a}/resume"),
            Some(TOKEN),
            None,
        )
        .await
        .refused(StatusCode::CONFLICT);

        let aborting = ask(
            &r,
            "POST",
            &format!("/api/runs/{a}/abort"),
            Some(TOKEN),
            None,
        )
        .await;
        assert_eq!(aborting.status, StatusCode::OK);
        let run = wait_run(&r, &a, "aborted").await;
        assert_eq!(run["error"], "aborted by the operator");
        assert_eq!(run["has_results"], false);
        assert_eq!(get(&r, "/api/status").await["live"]["state"], "idle");
        ask(
            &r,
            "GET",
            &format!("/api/runs/{a}/results.json"),
            None,
            None,
        )
        .await
        .refused(StatusCode::NOT_FOUND);
        for action in ["pause", "resume", "abort"] {
            ask(
                &r,
                "POST",
                &format!("/api/runs/{a}/{action}"),
                Some(TOKEN),
                None,
            )
            .await
            .refused(StatusCode::CONFLICT);
        }

        // The abort left the recording finished, marked aborted, with every shaker stopped.
        let bytes = std::fs::read(dir.join("runs").join(&a).join("recording.mcap")).unwrap();
        let messages = support::json_messages(&bytes);
        assert!(
            messages
                .iter()
                .any(|(t, v)| t == "/protocol/events" && v["event"] == "aborted")
        );
        let stops: Vec<_> = messages
            .iter()
            .filter(|(t, _)| t == "/shaker/status")
            .collect();
        assert!(!stops.is_empty());
        assert!(
            stops.iter().all(|(_, v)| v["running"] == false),
            "{stops:?}"
        );
        daemon.shutdown().await;
        let _ = std::fs::remove_dir_all(&dir);
    });
}

/// Over a real socket: the status, a run started, and its progress seen on the event stream.
#[test]
fn the_api_and_its_event_stream_over_tcp() {
    block_on(async {
        let dir = scratch("api-tcp");
        let daemon = start(&dir, None).await;
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let server = tokio::spawn(axum::serve(listener, daemon.router()).into_future());

        let status = support::get_json(addr, "/api/status").await;
        assert_eq!(status["live"]["state"], "idle");
        let (code, _) = support::call(addr, "POST", "/api/runs", Some("wrong"), Some("{}")).await;
        assert_eq!(code, 401);

        let res = support::send(addr, "GET", "/api/events", None, None).await;
        assert_eq!(res.status(), 200);
        assert!(
            res.headers()["content-type"]
                .to_str()
                .unwrap()
                .starts_with("text/event-stream")
        );
        let mut stream = support::EventStream::new(res.into_body());
        let first = stream.next().await.unwrap();
        assert_eq!(first.0, "live", "a new viewer gets the live state first");

        let id = support::submit_toml(addr, TOKEN, SMOKE).await;
        let mut names = std::collections::BTreeSet::new();
        let finished = tokio::time::timeout(Duration::from_secs(60), async {
            while let Some((name, data)) = stream.next().await {
                let v: Value = serde_json::from_str(&data).unwrap();
                names.insert(name.clone());
                if name == "row" {
                    assert_eq!(v["run_id"], id.as_str());
                    assert!(v["h_min"].as_f64().unwrap() < 0.0);
                }
                if name == "run" && v["id"] == id.as_str() && v["status"] == "finished" {
                    return true;
                }
            }
            false
        })
        .await
        .expect("the run finished within a minute");
        assert!(finished);
        for name in ["live", "run", "row", "curve"] {
            assert!(names.contains(name), "no {name} event: {names:?}");
        }
        daemon.shutdown().await;
        // Shutdown ends the event streams (after what was already sent), so the server can
        // close.
        tokio::time::timeout(Duration::from_secs(10), async {
            while stream.next().await.is_some() {}
        })
        .await
        .expect("the event stream ends at shutdown");
        server.abort();
        let _ = std::fs::remove_dir_all(&dir);
    });
}

/// The cheapest family run: two curves of two realizations on the kinetic scene.
const STEP_DOWN: &str = include_str!("../../../protocols/stepdown-smoke.toml");

#[test]
fn a_step_down_protocol_is_queued_run_and_downloaded_like_a_kovacs_run() {
    block_on(async {
        let dir = scratch("api-stepdown");
        let daemon = start(&dir, None).await;
        let r = daemon.router();
        // The protocol directory's step-down and manifold files are served by name.
        let protocols = get(&r, "/api/protocols").await;
        let kind_of = |name: &str| {
            protocols
                .as_array()
                .unwrap()
                .iter()
                .find(|p| p["name"] == name)
                .map(|p| p["kind"].clone())
        };
        assert_eq!(kind_of("md-stepdown"), Some("step-down".into()));
        assert_eq!(kind_of("md-manifold"), Some("manifold".into()));
        assert_eq!(kind_of("paper-simulation"), Some("kovacs".into()));

        let run = submit(&r, STEP_DOWN).await;
        let id = run["id"].as_str().unwrap().to_string();
        assert_eq!(run["kind"], "step-down");
        let run = wait_run(&r, &id, "finished").await;
        assert_eq!(run["has_results"], true, "{run}");
        assert_eq!(run["has_recording"], true);
        let results = get(&r, &format!("/api/runs/{id}/results.json")).await;
        assert_eq!(results["kind"], "step-down");
        assert_eq!(results["run_id"], id.as_str());
        let shifts = results["collapse"]["shifts"].as_array().unwrap();
        assert_eq!(shifts.len(), 2);
        // Relaxing from lower down takes less time: the curve from 10.5 is shifted later.
        assert!(shifts[1]["t_gamma"].as_f64().unwrap() > 0.0, "{shifts:?}");
        let mcap = ask(
            &r,
            "GET",
            &format!("/api/runs/{id}/recording.mcap"),
            None,
            None,
        )
        .await;
        assert_eq!(mcap.status, StatusCode::OK);
        let messages = support::json_messages(&mcap.body);
        assert!(messages.iter().any(|(t, v)| t == "/protocol/events"
            && v["step"] == "run"
            && v["event"] == "finished"));
        assert!(
            messages
                .iter()
                .filter(|(t, _)| t == "/shaker/status")
                .all(|(_, v)| v["running"] == false)
        );
        daemon.shutdown().await;
        let _ = std::fs::remove_dir_all(&dir);
    });
}

#[test]
fn a_step_down_run_pauses_between_curves_resumes_and_aborts() {
    block_on(async {
        let dir = scratch("api-stepdown-control");
        // Paced: the run takes long enough to be paused and aborted on the way.
        let daemon = start(&dir, Some(1.0)).await;
        let r = daemon.router();
        let id = submit(&r, STEP_DOWN).await["id"]
            .as_str()
            .unwrap()
            .to_string();
        wait_run(&r, &id, "running").await;
        let paused = ask(
            &r,
            "POST",
            &format!("/api/runs/{id}/pause"),
            Some(TOKEN),
            None,
        )
        .await;
        assert_eq!(paused.status, StatusCode::OK);
        // The pause takes effect at the boundary after the first curve.
        wait_run(&r, &id, "paused").await;
        let resumed = ask(
            &r,
            "POST",
            &format!("/api/runs/{id}/resume"),
            Some(TOKEN),
            None,
        )
        .await;
        assert_eq!(resumed.status, StatusCode::OK);
        let run = wait_run(&r, &id, "finished").await;
        assert_eq!(run["has_results"], true);
        let events = support::json_messages(
            &ask(
                &r,
                "GET",
                &format!("/api/runs/{id}/recording.mcap"),
                None,
                None,
            )
            .await
            .body,
        );
        assert!(
            events
                .iter()
                .any(|(t, v)| t == "/protocol/events" && v["event"] == "paused"),
            "the pause is recorded"
        );

        // Aborted mid-run: the abort is told by the run's state, every shaker ends stopped.
        let id = submit(&r, STEP_DOWN).await["id"]
            .as_str()
            .unwrap()
            .to_string();
        wait_run(&r, &id, "running").await;
        let aborted = ask(&r, "DELETE", &format!("/api/runs/{id}"), Some(TOKEN), None).await;
        assert_eq!(aborted.status, StatusCode::OK);
        let run = wait_run(&r, &id, "aborted").await;
        assert_eq!(run["error"], "aborted by the operator");
        assert_eq!(run["has_results"], false);
        let messages = support::json_messages(
            &ask(
                &r,
                "GET",
                &format!("/api/runs/{id}/recording.mcap"),
                None,
                None,
            )
            .await
            .body,
        );
        assert!(messages.iter().any(|(t, v)| t == "/protocol/events"
            && v["step"] == "run"
            && v["event"] == "aborted"));
        assert!(
            messages
                .iter()
                .filter(|(t, _)| t == "/shaker/status")
                .all(|(_, v)| v["running"] == false)
        );
        daemon.shutdown().await;
        let _ = std::fs::remove_dir_all(&dir);
    });
}

/// RFC 6750 and 7235: the scheme is matched without regard to case, and every 401 says how
/// to authenticate.
#[test]
fn a_401_carries_its_challenge_and_the_bearer_scheme_is_case_insensitive() {
    block_on(async {
        let dir = scratch("api-auth");
        let daemon = start(&dir, None).await;
        let r = daemon.router();
        let host = ("host", "127.0.0.1:8470");
        let missing = ask_with(&r, "POST", "/api/runs/nope/pause", &[host], None).await;
        assert_eq!(
            missing.code_and_field(StatusCode::UNAUTHORIZED).0,
            "token_required"
        );
        assert_eq!(
            missing.header(header::WWW_AUTHENTICATE),
            "Bearer realm=\"kovacsd\""
        );
        let wrong = ask(&r, "DELETE", "/api/runs/nope", Some("wrong"), None).await;
        assert_eq!(
            wrong.code_and_field(StatusCode::UNAUTHORIZED).0,
            "invalid_token"
        );
        assert!(
            wrong
                .header(header::WWW_AUTHENTICATE)
                .contains("error=\"invalid_token\""),
            "{:?}",
            wrong.headers
        );
        let basic = format!("Basic {TOKEN}");
        let other_scheme = ask_with(
            &r,
            "POST",
            "/api/runs/nope/abort",
            &[host, ("authorization", &basic)],
            None,
        )
        .await;
        other_scheme.refused(StatusCode::UNAUTHORIZED);
        assert!(other_scheme.headers.contains_key(header::WWW_AUTHENTICATE));
        // Past the token, the unknown run is what is refused.
        for scheme in ["bearer", "BEARER", "bEaReR"] {
            let auth = format!("{scheme} {TOKEN}");
            ask_with(
                &r,
                "POST",
                "/api/runs/nope/pause",
                &[host, ("authorization", &auth)],
                None,
            )
            .await
            .refused(StatusCode::NOT_FOUND);
        }
        daemon.shutdown().await;
        let _ = std::fs::remove_dir_all(&dir);
    });
}

/// A page of another site that points its name at 127.0.0.1 (DNS rebinding) gets nothing.
#[test]
fn only_allowed_hosts_and_origins_are_answered() {
    block_on(async {
        let dir = scratch("api-hosts");
        let mut opts = options(&dir, None);
        opts.http.allowed_hosts = vec!["rig-pc.lab".into()];
        let daemon = Daemon::start(opts, LogHub::new(), LogLayer::new())
            .await
            .unwrap();
        let r = daemon.router();
        for host in [
            "127.0.0.1:8470",
            "localhost:8470",
            "[::1]:8470",
            "RIG-PC.lab:8470",
        ] {
            let a = ask_with(&r, "GET", "/api/status", &[("host", host)], None).await;
            assert_eq!(a.status, StatusCode::OK, "{host}");
        }
        for path in ["/api/status", "/api/logs", "/", "/api/nothing-here"] {
            let a = ask_with(&r, "GET", path, &[("host", "evil.example:8470")], None).await;
            assert_eq!(
                a.code_and_field(StatusCode::FORBIDDEN).0,
                "host_not_allowed",
                "{path}"
            );
        }
        let a = ask_with(
            &r,
            "GET",
            "/api/logs",
            &[
                ("host", "127.0.0.1:8470"),
                ("origin", "http://evil.example"),
            ],
            None,
        )
        .await;
        assert_eq!(
            a.code_and_field(StatusCode::FORBIDDEN).0,
            "origin_not_allowed"
        );
        let a = ask_with(
            &r,
            "GET",
            "/api/logs",
            &[
                ("host", "127.0.0.1:8470"),
                ("origin", "http://127.0.0.1:8470"),
            ],
            None,
        )
        .await;
        assert_eq!(a.status, StatusCode::OK);
        let a = ask_with(&r, "GET", "/api/status", &[], None).await;
        assert_eq!(a.code_and_field(StatusCode::BAD_REQUEST).0, "missing_host");
        daemon.shutdown().await;
        let _ = std::fs::remove_dir_all(&dir);
    });
}

/// What the OpenAPI document allows is accepted, what it does not is refused, and refusals
/// name the field at fault.
#[test]
fn the_server_accepts_what_the_document_allows_and_names_the_field_it_refuses() {
    block_on(async {
        let dir = scratch("api-fields");
        let daemon = start(&dir, None).await;
        let r = daemon.router();
        let doc = get(&r, "/api/openapi.json").await;
        let schemas = &doc["components"]["schemas"];
        assert_eq!(
            schemas["Submit"]["oneOf"][0]["required"],
            serde_json::json!(["protocol"])
        );
        let logs_n = &doc["paths"]["/api/logs"]["get"]["parameters"][0]["schema"];
        assert_eq!(logs_n["maximum"], 2000);
        for (path, ops) in doc["paths"].as_object().unwrap() {
            for (method, op) in ops.as_object().unwrap() {
                for status in ["400", "403"] {
                    assert!(
                        op["responses"].get(status).is_some(),
                        "{method} {path} does not document {status}"
                    );
                }
                if op.get("security").is_some() {
                    let h = &op["responses"]["401"]["headers"]["WWW-Authenticate"];
                    assert_eq!(h["required"], true, "{method} {path}");
                }
            }
        }
        for code in ["408", "413", "415", "429"] {
            assert!(
                doc["paths"]["/api/runs"]["post"]["responses"]
                    .get(code)
                    .is_some(),
                "POST /api/runs does not document {code}"
            );
        }

        // The schema has no body without exactly one of the two keys: neither does the server.
        let body = |b: &str| Some(b.as_bytes().to_vec());
        for b in [
            "{}",
            r#"{"protocol": null}"#,
            r#"{"protocol": "x", "extra": 1}"#,
            "[]",
        ] {
            let a = ask(&r, "POST", "/api/runs", Some(TOKEN), body(b)).await;
            assert_eq!(
                a.code_and_field(StatusCode::BAD_REQUEST).0,
                "invalid_body",
                "{b}"
            );
        }
        let a = ask(
            &r,
            "POST",
            "/api/runs",
            Some(TOKEN),
            body(r#"{"protocol": "nope"}"#),
        )
        .await;
        assert_eq!(
            a.code_and_field(StatusCode::NOT_FOUND),
            ("unknown_protocol".into(), Some("protocol".into()))
        );
        let bad = SMOKE.replace("gamma_s = 5.0", "gamma_s = -5.0");
        let a = post_protocol(&r, &bad).await;
        assert_eq!(
            a.code_and_field(StatusCode::BAD_REQUEST),
            ("invalid_protocol".into(), Some("gamma_s".into()))
        );
        // The inputs that once took a daemon down or never ended: each refused naming its
        // field, before anything is queued, and the daemon goes on serving.
        for (from, to, code, field) in [
            (
                "realizations = 1",
                "realizations = 1000000000",
                "invalid_protocol",
                "realizations",
            ),
            (
                "realizations = 1",
                "realizations = 100000",
                "not_admitted",
                "realizations",
            ),
            (
                "camera_fps = 1000.0",
                "camera_fps = 1e9",
                "invalid_protocol",
                "camera_fps",
            ),
            (
                "camera_fps = 1000.0",
                "camera_fps = 1e308",
                "invalid_protocol",
                "camera_fps",
            ),
            (
                "window = 0.05",
                "window = 1e308",
                "invalid_protocol",
                "steady.window",
            ),
            (
                "max_wait = 20.0",
                "max_wait = 1e308",
                "invalid_protocol",
                "steady.max_wait",
            ),
            (
                "average = 0.1",
                "average = 1e308",
                "invalid_protocol",
                "steady.average",
            ),
            (
                "record = 0.8",
                "record = 1e308",
                "invalid_protocol",
                "relaxation.record",
            ),
            (
                "record = 0.4",
                "record = 1e308",
                "invalid_protocol",
                "kovacs.record",
            ),
            (
                "pre = 0.02",
                "pre = 1e308",
                "invalid_protocol",
                "relaxation.pre",
            ),
            (
                "gamma_0 = 12.5",
                "gamma_0 = 30.0",
                "not_admitted",
                "gamma_0",
            ),
        ] {
            let bad = SMOKE.replace(from, to);
            assert_ne!(bad, SMOKE, "{from}");
            let a = post_protocol(&r, &bad).await;
            assert_eq!(
                a.code_and_field(StatusCode::BAD_REQUEST),
                (code.into(), Some(field.into())),
                "{to}"
            );
        }
        assert!(get(&r, "/api/runs").await.as_array().unwrap().is_empty());
        let auth = format!("Bearer {TOKEN}");
        let a = ask_with(
            &r,
            "POST",
            "/api/runs",
            &[
                ("host", "127.0.0.1:8470"),
                ("authorization", &auth),
                ("content-type", "text/plain"),
            ],
            Some(submit_body(SMOKE)),
        )
        .await;
        a.refused(StatusCode::UNSUPPORTED_MEDIA_TYPE);

        // Query parameters: documented bounds, refused beyond them, naming the parameter.
        for (path, field) in [
            ("/api/logs?n=null", "n"),
            ("/api/logs?n=0", "n"),
            ("/api/logs?n=2001", "n"),
            ("/api/logs?n=99999999999999999999999", "n"),
            ("/api/logs?n=1&n=2", "n"),
            ("/api/runs/x/curves?points=9", "points"),
            ("/api/runs/x/curves?points=20001", "points"),
        ] {
            let a = ask(&r, "GET", path, None, None).await;
            assert_eq!(
                a.code_and_field(StatusCode::BAD_REQUEST),
                ("invalid_query".into(), Some(field.into())),
                "{path}"
            );
        }
        for path in ["/api/logs?n=1", "/api/logs?n=2000", "/api/logs"] {
            let a = ask(&r, "GET", path, None, None).await;
            assert_eq!(a.status, StatusCode::OK, "{path}");
        }
        let a = ask(&r, "PATCH", "/api/status", None, None).await;
        a.refused(StatusCode::METHOD_NOT_ALLOWED);
        assert!(a.header(header::ALLOW).contains("GET"), "{:?}", a.headers);
        assert_eq!(get(&r, "/api/runs").await, serde_json::json!([]));
        daemon.shutdown().await;
        let _ = std::fs::remove_dir_all(&dir);
    });
}

/// A protocol name past its documented length is refused naming `name`; the longest allowed
/// makes a run whose id is still a short file name; a failure of the daemon itself answers
/// 500 without the local paths behind it.
#[test]
fn a_long_name_makes_a_run_and_internal_errors_show_no_path() {
    block_on(async {
        let dir = scratch("api-paths");
        let daemon = start(&dir, Some(1.0)).await;
        let r = daemon.router();
        let named = |n: usize| {
            let long = "n".repeat(n);
            let toml = SMOKE.replacen(
                "name = \"emulated-smoke\"",
                &format!("name = \"{long}\""),
                1,
            );
            assert!(toml.contains(&long));
            (long, toml)
        };
        let (_, too_long) = named(300);
        let a = post_protocol(&r, &too_long).await;
        assert_eq!(
            a.code_and_field(StatusCode::BAD_REQUEST),
            ("invalid_protocol".into(), Some("name".into()))
        );
        let (long, toml) = named(64);
        let run = submit(&r, &toml).await;
        assert!(run["id"].as_str().unwrap().len() < 100, "{run}");
        assert_eq!(run["protocol"].as_str().unwrap(), long);
        let id = run["id"].as_str().unwrap().to_string();
        // Aborted, or finished already: either way it leaves the data directory alone after.
        ask(&r, "DELETE", &format!("/api/runs/{id}"), Some(TOKEN), None).await;
        wait_for(
            &r,
            "the run ended",
            Duration::from_secs(60),
            |v| v["status"] == "aborted" || v["status"] == "finished",
            &format!("/api/runs/{id}"),
        )
        .await;

        // The runs directory is made unusable: queueing fails inside the daemon.
        let runs = dir.join("runs");
        let aside = dir.join("runs-aside");
        std::fs::rename(&runs, &aside).unwrap();
        std::fs::write(&runs, b"not a directory").unwrap();
        let a = post_protocol(&r, SMOKE).await;
        let m = a.refused(StatusCode::INTERNAL_SERVER_ERROR);
        let text = String::from_utf8_lossy(&a.body);
        assert!(!text.contains(dir.to_str().unwrap()), "{text}");
        assert!(!text.contains("/runs"), "{text}");
        assert!(m.contains("log"), "{m}");
        std::fs::remove_file(&runs).unwrap();
        std::fs::rename(&aside, &runs).unwrap();
        daemon.shutdown().await;
        let _ = std::fs::remove_dir_all(&dir);
    });
}

#[test]
fn beyond_the_queue_cap_a_run_is_refused_with_retry_after() {
    block_on(async {
        let dir = scratch("api-cap");
        let mut opts = options(&dir, Some(1.0));
        opts.http.queue_cap = Some(1);
        let daemon = Daemon::start(opts, LogHub::new(), LogLayer::new())
            .await
            .unwrap();
        let r = daemon.router();
        let a = submit(&r, &smoke(1)).await["id"]
            .as_str()
            .unwrap()
            .to_string();
        wait_run(&r, &a, "running").await;
        let b = submit(&r, &smoke(1)).await["id"]
            .as_str()
            .unwrap()
            .to_string();
        let full = post_protocol(&r, SMOKE).await;
        assert_eq!(
            full.code_and_field(StatusCode::TOO_MANY_REQUESTS).0,
            "queue_full"
        );
        assert_eq!(full.header(header::RETRY_AFTER), "60");
        assert_eq!(get(&r, "/api/runs").await.as_array().unwrap().len(), 2);
        // A place freed is a place to take.
        ask(&r, "DELETE", &format!("/api/runs/{b}"), Some(TOKEN), None).await;
        submit(&r, &smoke(1)).await;
        daemon.shutdown().await;
        let _ = std::fs::remove_dir_all(&dir);
    });
}

#[test]
fn options_out_of_range_keep_the_daemon_from_starting() {
    block_on(async {
        let dir = scratch("api-ranges");
        type Set = fn(&mut HttpOptions);
        let cases: [(Set, &str); 4] = [
            (|h| h.header_timeout_s = Some(0), "--header-timeout"),
            (|h| h.body_timeout_s = Some(601), "--body-timeout"),
            (|h| h.queue_cap = Some(0), "--queue-cap"),
            (
                |h| h.allowed_hosts = vec!["http://x".into()],
                "allowed_hosts",
            ),
        ];
        for (set, option) in cases {
            let mut opts = options(&dir, None);
            set(&mut opts.http);
            match Daemon::start(opts, LogHub::new(), LogLayer::new()).await {
                Err(e) => assert!(e.to_string().contains(option), "{e}"),
                Ok(_) => panic!("{option}: out of range, yet the daemon started"),
            }
        }
        let _ = std::fs::remove_dir_all(&dir);
    });
}

/// Over the real server: a client that stalls in the head or the body is cut off.
#[test]
fn a_stalled_request_is_cut_off() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    block_on(async {
        let dir = scratch("api-stall");
        let data = dir.to_str().unwrap();
        let served = support::serve(&[
            "--data",
            data,
            "--token",
            TOKEN,
            "--header-timeout",
            "1",
            "--body-timeout",
            "1",
        ]);
        let addr = served.addr;
        // Half a request head, then nothing.
        let mut half = tokio::net::TcpStream::connect(addr).await.unwrap();
        half.write_all(b"GET /api/status HTTP/1.1\r\nHost: 127.0.0.1\r\n")
            .await
            .unwrap();
        let mut buf = Vec::new();
        let closed = tokio::time::timeout(Duration::from_secs(20), half.read_to_end(&mut buf))
            .await
            .expect("the server closed a connection whose head never ended");
        assert!(
            closed.is_err() || !String::from_utf8_lossy(&buf).contains("200 OK"),
            "{}",
            String::from_utf8_lossy(&buf)
        );

        // A whole head, half a body.
        let mut slow = tokio::net::TcpStream::connect(addr).await.unwrap();
        let head = format!(
            "POST /api/runs HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {TOKEN}\r\n\
             Content-Type: application/json\r\nContent-Length: 100\r\n\r\n{{\"protocol\""
        );
        slow.write_all(head.as_bytes()).await.unwrap();
        let mut buf = Vec::new();
        tokio::time::timeout(Duration::from_secs(20), slow.read_to_end(&mut buf))
            .await
            .expect("the server answered a body that never ended")
            .unwrap();
        let text = String::from_utf8_lossy(&buf);
        assert!(text.starts_with("HTTP/1.1 408"), "{text}");
        assert!(text.contains("\"code\":\"request_timeout\""), "{text}");

        // Others are served all along.
        let status = support::get_json(addr, "/api/status").await;
        assert_eq!(status["live"]["state"], "idle");
        drop(served);
        let _ = std::fs::remove_dir_all(&dir);
    });
}
