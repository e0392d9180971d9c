//! The operator's panel in a real headless Chromium, driven over WebDriver: `kovacsd serve` on
//! the kinetic scene in real time, a run started from the panel with an uploaded protocol file,
//! the plot and the table seen to update, the run aborted through the confirmation dialog, a
//! step-down run started and listed with its kind and results, and a screenshot saved.
//!
//! Needs Debian's `chromium` and `chromium-driver` (`scripts/test` installs them). Without them
//! the test says so and passes, unless `KOVACS_REQUIRE_BROWSER=1` (set by `scripts/test`, so CI
//! cannot skip it).

use fantoccini::{Client, ClientBuilder, Locator};
use serde_json::{Value, json};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const KOVACSD: &str = env!("CARGO_BIN_EXE_kovacsd");
const TOKEN: &str = "browser-test-token";

/// The cheapest step-down protocol: two curves of two realizations on the kinetic scene.
const STEP_DOWN: &str = include_str!("../../../protocols/stepdown-smoke.toml");

/// Kills a child process when the test ends, however it ends.
struct Reaped(Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn tool(env: &str, default: &str) -> Option<PathBuf> {
    let path = PathBuf::from(std::env::var(env).unwrap_or_else(|_| default.to_string()));
    path.exists().then_some(path)
}

/// Chromium and chromedriver, or `None` (said on stderr) where they are missing and the test
/// may skip: `KOVACS_REQUIRE_BROWSER=1` (set by `scripts/test`) makes a missing one a failure.
fn browser_tools() -> Option<(PathBuf, PathBuf)> {
    let required = std::env::var("KOVACS_REQUIRE_BROWSER").is_ok_and(|v| v == "1");
    match (
        tool("KOVACS_CHROMIUM", "/usr/bin/chromium"),
        tool("KOVACS_CHROMEDRIVER", "/usr/bin/chromedriver"),
    ) {
        (Some(chromium), Some(driver)) => Some((chromium, driver)),
        _ => {
            assert!(
                !required,
                "KOVACS_REQUIRE_BROWSER=1 but chromium or chromedriver is missing"
            );
            eprintln!(
                "skipped: no chromium/chromedriver (apt-get install chromium chromium-driver)"
            );
            None
        }
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Starts `kovacsd serve` and returns it with the URL it printed.
fn serve(data: &Path) -> (Reaped, String) {
    serve_with(data, &[])
}

/// [`serve`] with more arguments (a scene).
fn serve_with(data: &Path, extra: &[&str]) -> (Reaped, String) {
    let mut child = Command::new(KOVACSD)
        .args([
            "serve",
            "--bind",
            "127.0.0.1:0",
            "--pace",
            "1",
            "--token",
            TOKEN,
        ])
        .arg("--data")
        .arg(data)
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("kovacsd starts");
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if let Some(url) = line.strip_prefix("listening on ") {
                let _ = tx.send(url.trim().to_string());
            }
        }
    });
    let url = rx
        .recv_timeout(Duration::from_secs(30))
        .expect("kovacsd serve prints `listening on URL`");
    (Reaped(child), url)
}

async fn chromedriver(driver: &Path) -> (Reaped, String) {
    let port = free_port();
    let child = Command::new(driver)
        .arg(format!("--port={port}"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("chromedriver starts");
    let url = format!("http://127.0.0.1:{port}");
    let deadline = Instant::now() + Duration::from_secs(20);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(Instant::now() < deadline, "chromedriver did not listen");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    (Reaped(child), url)
}

async fn browser(webdriver: &str, chromium: &Path, profile: &Path) -> Client {
    let mut caps = serde_json::Map::new();
    caps.insert(
        "goog:chromeOptions".into(),
        json!({
            "binary": chromium,
            // The flags of a closed lab network: no background connections to anywhere.
            "args": [
                "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                "--disable-quic", "--no-first-run", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--window-size=1280,1500",
                format!("--user-data-dir={}", profile.display()),
            ],
        }),
    );
    let connector = hyper_util::client::legacy::connect::HttpConnector::new();
    ClientBuilder::new(connector)
        .capabilities(caps)
        .connect(webdriver)
        .await
        .expect("a Chromium session")
}

/// Polls a JavaScript expression until it is truthy; returns its value.
async fn until(c: &Client, what: &str, script: &str, within: Duration) -> Value {
    let deadline = Instant::now() + within;
    loop {
        let v = c
            .execute(&format!("return ({script});"), vec![])
            .await
            .unwrap();
        let truthy = match &v {
            Value::Null => false,
            Value::Bool(b) => *b,
            Value::Number(n) => n.as_f64() != Some(0.0),
            Value::String(s) => !s.is_empty(),
            _ => true,
        };
        if truthy {
            return v;
        }
        if Instant::now() > deadline {
            let page = c
                .execute(
                    "return document.getElementById('message').textContent + ' | state ' + \
                     document.getElementById('state').textContent;",
                    vec![],
                )
                .await
                .unwrap_or_default();
            panic!("timed out waiting for {what} ({script}); panel says {page}");
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

async fn number(c: &Client, script: &str) -> f64 {
    c.execute(&format!("return Number({script});"), vec![])
        .await
        .unwrap()
        .as_f64()
        .unwrap_or(f64::NAN)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_panel_starts_shows_and_aborts_a_run_in_chromium() {
    let Some((chromium, driver)) = browser_tools() else {
        return;
    };
    let dir = scratch("browser");
    let (_serve, url) = serve(&dir.join("data"));
    let (_driver, webdriver) = chromedriver(&driver).await;
    let c = browser(&webdriver, &chromium, &dir.join("profile")).await;

    c.goto(&url).await.unwrap();
    // The page is the embedded panel and talks to the daemon.
    until(
        &c,
        "the protocol list",
        "document.querySelectorAll('#protocol option').length",
        Duration::from_secs(10),
    )
    .await;
    until(
        &c,
        "the instruments",
        "document.querySelectorAll('#instruments li').length",
        Duration::from_secs(10),
    )
    .await;

    // A wrong token is refused with the daemon's message, and nothing starts.
    let token = c.find(Locator::Id("token")).await.unwrap();
    token.send_keys("not-the-token").await.unwrap();
    c.find(Locator::Id("start"))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
    let refused = until(
        &c,
        "the refusal",
        "document.getElementById('message').classList.contains('error') && \
         document.getElementById('message').textContent",
        Duration::from_secs(10),
    )
    .await;
    assert!(refused.as_str().unwrap().starts_with("401"), "{refused}");

    // Start with the right token and a protocol file.
    token.clear().await.unwrap();
    token.send_keys(TOKEN).await.unwrap();
    let protocol = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../protocols/panel-demo.toml");
    c.find(Locator::Id("protocol-file"))
        .await
        .unwrap()
        .send_keys(&protocol.canonicalize().unwrap().display().to_string())
        .await
        .unwrap();
    c.find(Locator::Id("start"))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
    until(
        &c,
        "the run to start",
        "document.getElementById('state').textContent === 'running'",
        Duration::from_secs(20),
    )
    .await;

    // The live plot grows as frames arrive.
    until(
        &c,
        "points on the plot",
        "Number(document.getElementById('plot').dataset.points) > 10",
        Duration::from_secs(30),
    )
    .await;
    let first = number(&c, "document.getElementById('latest-t').textContent.length").await;
    assert!(first > 0.0);

    // The admission's estimate is shown.
    until(
        &c,
        "the admission estimate",
        "Number(document.getElementById('estimate').dataset.rigMax) > 0 && \
         document.getElementById('estimate').textContent.includes('rig time')",
        Duration::from_secs(20),
    )
    .await;

    // T(t) of the realization in progress arrives while its clip runs, not only when it ends:
    // the live curve's last frame, counted from its clip's trigger, is seen part way into a
    // clip. No clip of this protocol ends between 0.15 s and 0.7 s (steady windows 0.05 s,
    // averages 0.1 s, relaxations 0.82 s, Kovacs runs 1.52 s and more), so only a clip
    // streamed as it runs shows such a time.
    let partial = until(
        &c,
        "T(t) of a clip in progress",
        "(() => { const c = state.curves; if (!c || !c.live || !c.live.t.length) return false; \
          const t = Math.max(...c.live.t); return t > 0.15 && t < 0.7 ? t : false; })()",
        Duration::from_secs(60),
    )
    .await;
    eprintln!("live T(t) seen {partial} s into a clip");

    // The time left is shown, and counts down.
    until(
        &c,
        "the time left",
        "Number(document.getElementById('eta').dataset.remaining) > 0 && \
         document.getElementById('eta').textContent.includes('left')",
        Duration::from_secs(30),
    )
    .await;
    let left = number(
        &c,
        "Number(document.getElementById('eta').dataset.remaining)",
    )
    .await;
    until(
        &c,
        "the time left to count down",
        &format!("Number(document.getElementById('eta').dataset.remaining) < {left}"),
        Duration::from_secs(30),
    )
    .await;

    // The table fills as the waiting times are found (step 4), while the Kovacs runs go on.
    until(
        &c,
        "rows in the table",
        "document.querySelectorAll('#table tbody tr').length >= 3",
        Duration::from_secs(90),
    )
    .await;
    let state = c
        .execute(
            "return document.getElementById('state').textContent;",
            vec![],
        )
        .await
        .unwrap();
    assert_eq!(state, json!("running"), "the run should still be going");
    let plotted = number(&c, "document.getElementById('plot').dataset.points").await;
    assert!(plotted > 10.0);
    // The humps fill in while step 5 goes on: H(t) averaged over the realizations done so
    // far, drawn before the step (and the run) ends.
    until(
        &c,
        "a hump drawn during step 5",
        "Number(document.getElementById('humps').dataset.points) > 10 && \
         document.getElementById('state').textContent === 'running'",
        Duration::from_secs(60),
    )
    .await;
    // The axes read as a plotting library labels them: round numbers of one step, no
    // floating-point residue (the time axis, which spans the switch, reads 0 there).
    for axis in ["xticks", "yticks"] {
        let labels = c
            .execute(
                &format!("return document.getElementById('plot').dataset.{axis};"),
                vec![],
            )
            .await
            .unwrap();
        let labels: Vec<&str> = labels.as_str().unwrap().split(' ').collect();
        assert!(labels.len() >= 2, "{axis}: {labels:?}");
        for l in &labels {
            assert!(
                l.parse::<f64>().is_ok() && l.len() <= 8,
                "{axis}: {l} in {labels:?}"
            );
        }
        if axis == "xticks" {
            assert!(labels.contains(&"0"), "{labels:?}");
        }
    }

    // Abort, through the confirmation.
    c.find(Locator::Id("abort"))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
    until(
        &c,
        "the confirmation dialog",
        "document.getElementById('confirm-abort').open",
        Duration::from_secs(5),
    )
    .await;
    let shot = c.screenshot().await.unwrap();
    std::fs::write(dir.join("panel-running.png"), &shot).unwrap();
    c.find(Locator::Css("[data-testid=abort-confirm]"))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
    let ended = until(
        &c,
        "the run marked aborted in the history",
        "(() => { const td = document.querySelector('#history tbody tr td:nth-child(2)'); \
          return td && td.textContent.startsWith('aborted') && td.textContent; })()",
        Duration::from_secs(30),
    )
    .await;
    assert!(ended.as_str().unwrap().starts_with("aborted"), "{ended}");
    until(
        &c,
        "the panel to show the rig idle",
        "document.getElementById('state').textContent === 'idle'",
        Duration::from_secs(15),
    )
    .await;

    // A step-down protocol is started, followed and listed like a Kovacs run.
    let step_down = dir.join("step-down.toml");
    std::fs::write(&step_down, STEP_DOWN).unwrap();
    c.execute(
        "document.getElementById('protocol-file').value = '';",
        vec![],
    )
    .await
    .unwrap();
    c.find(Locator::Id("protocol-file"))
        .await
        .unwrap()
        .send_keys(&step_down.canonicalize().unwrap().display().to_string())
        .await
        .unwrap();
    c.find(Locator::Id("start"))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
    let listed = until(
        &c,
        "the step-down run finished in the history, with its kind and its results",
        "(() => { const tr = document.querySelector('#history tbody tr'); if (!tr) return ''; \
          const [id, st, , links] = tr.querySelectorAll('td'); \
          return id.textContent.includes('step-down') && st.textContent.startsWith('finished') \
            && links.textContent.includes('results') && id.textContent; })()",
        Duration::from_secs(60),
    )
    .await;
    assert!(
        listed.as_str().unwrap().starts_with("stepdown-smoke"),
        "{listed}"
    );

    let shot = c.screenshot().await.unwrap();
    assert!(shot.starts_with(b"\x89PNG"), "a PNG screenshot");
    let path = dir.join("panel.png");
    std::fs::write(&path, &shot).unwrap();
    eprintln!("screenshot: {}", path.display());
    c.close().await.unwrap();

    // What the panel showed is what the daemon recorded: the run is aborted, its recording
    // finished and downloadable.
    let runs: Value =
        serde_json::from_str(&http_get(&url, "/api/runs").expect("the run list")).unwrap();
    assert_eq!(runs[1]["status"], json!("aborted"), "{runs}");
    assert_eq!(runs[1]["has_recording"], json!(true), "{runs}");
    assert_eq!(runs[0]["kind"], json!("step-down"), "{runs}");
    assert_eq!(runs[0]["has_results"], json!(true), "{runs}");
}

/// The view of the layer on the MD scene: every sphere of the latest frame drawn as a disc
/// of its true size in the periodic box, and redrawn as the run goes on.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_layer_view_draws_every_sphere_at_its_size() {
    let Some((chromium, driver)) = browser_tools() else {
        return;
    };
    let scene =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../sim-backend/scenes/md-small.toml");
    let scene_text = std::fs::read_to_string(&scene).unwrap();
    let dir = scratch("browser-layer");
    let scene_arg = scene.canonicalize().unwrap().display().to_string();
    let (_serve, url) = serve_with(&dir.join("data"), &["--scene", &scene_arg]);
    let (_driver, webdriver) = chromedriver(&driver).await;
    let c = browser(&webdriver, &chromium, &dir.join("profile")).await;
    c.goto(&url).await.unwrap();
    until(
        &c,
        "the protocol list",
        "document.querySelectorAll('#protocol option').length",
        Duration::from_secs(10),
    )
    .await;
    c.find(Locator::Id("token"))
        .await
        .unwrap()
        .send_keys(TOKEN)
        .await
        .unwrap();
    let protocol = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../protocols/md-smoke.toml");
    c.find(Locator::Id("protocol-file"))
        .await
        .unwrap()
        .send_keys(&protocol.canonicalize().unwrap().display().to_string())
        .await
        .unwrap();
    c.find(Locator::Id("start"))
        .await
        .unwrap()
        .click()
        .await
        .unwrap();
    let n: usize = scene_text
        .lines()
        .find_map(|l| l.trim().strip_prefix("n = "))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .expect("the scene's `n`");
    let drawn = until(
        &c,
        "the layer drawn",
        "Number(document.getElementById('layer').dataset.count)",
        Duration::from_secs(60),
    )
    .await;
    assert_eq!(drawn.as_f64(), Some(n as f64), "every sphere is drawn");
    assert_eq!(
        number(&c, "document.querySelectorAll('#layer circle').length").await,
        n as f64
    );
    // Discs at their true size: the scene's sigma, in the box's metres.
    let sigma: f64 = scene_text
        .lines()
        .find_map(|l| l.trim().strip_prefix("sigma = "))
        .and_then(|v| v.split_whitespace().next())
        .and_then(|v| v.parse().ok())
        .expect("the scene's `sigma`");
    let r = number(
        &c,
        "document.querySelector('#layer circle').getAttribute('r')",
    )
    .await;
    assert!(
        (r / (sigma / 2.0) - 1.0).abs() < 1e-6,
        "r = {r}, sigma = {sigma}"
    );
    // Every centre lies in the view.
    let outside = number(
        &c,
        "(() => { const s = document.getElementById('layer'); const [, , w, h] = \
          s.getAttribute('viewBox').split(' ').map(Number); return [...s.querySelectorAll('circle')] \
          .filter(c => { const x = +c.getAttribute('cx'), y = +c.getAttribute('cy'); \
            return !(x >= 0 && x <= w && y >= 0 && y <= h); }).length; })()",
    )
    .await;
    assert_eq!(outside, 0.0, "centres outside the view");
    // It is redrawn from later frames as the run goes on.
    let first = c
        .execute(
            "return document.getElementById('layer-caption').textContent;",
            vec![],
        )
        .await
        .unwrap();
    let script = format!("document.getElementById('layer-caption').textContent !== {first}");
    until(&c, "the layer redrawn", &script, Duration::from_secs(30)).await;

    let shot = c.screenshot().await.unwrap();
    assert!(shot.starts_with(b"\x89PNG"), "a PNG screenshot");
    let path = dir.join("panel-layer.png");
    std::fs::write(&path, &shot).unwrap();
    eprintln!("screenshot: {}", path.display());
    c.close().await.unwrap();
}

/// A plain HTTP/1.1 GET on loopback, enough for the daemon's JSON.
fn http_get(base: &str, path: &str) -> std::io::Result<String> {
    use std::io::{Read, Write};
    let host = base.trim_start_matches("http://").trim_end_matches('/');
    let mut s = std::net::TcpStream::connect(host)?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n"
    )?;
    let mut text = String::new();
    s.read_to_string(&mut text)?;
    let body = text.split_once("\r\n\r\n").map_or("", |(_, b)| b);
    Ok(body.to_string())
}
