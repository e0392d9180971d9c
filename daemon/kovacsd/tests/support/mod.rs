//! What the service tests share: a small HTTP/1.1 client over real TCP (hyper), the
//! `kovacsd serve` child process, scratch directories, and checks of a recording.

#![allow(dead_code)]

use http_body_util::{BodyExt, Full};
use hyper::body::{Bytes, Incoming};
use hyper::{Request, Response};
use hyper_util::rt::TokioIo;
use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub const KOVACSD: &str = env!("CARGO_BIN_EXE_kovacsd");
pub const SMOKE: &str = include_str!("../../../../protocols/emulated-smoke.toml");

pub fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("kovacsd-svc-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Sends one request on a fresh connection; returns the response with its body unread.
pub async fn send(
    addr: SocketAddr,
    method: &str,
    path: &str,
    token: Option<&str>,
    body: Option<&str>,
) -> Response<Incoming> {
    let stream = tokio::net::TcpStream::connect(addr).await.unwrap();
    let (mut sender, conn) = hyper::client::conn::http1::handshake(TokioIo::new(stream))
        .await
        .unwrap();
    tokio::spawn(async move {
        let _ = conn.await;
    });
    let mut req = Request::builder()
        .method(method)
        .uri(path)
        .header("host", addr.to_string());
    if let Some(t) = token {
        req = req.header("authorization", format!("Bearer {t}"));
    }
    if body.is_some() {
        req = req.header("content-type", "application/json");
    }
    let req = req
        .body(Full::new(Bytes::from(body.unwrap_or("").to_string())))
        .unwrap();
    sender.send_request(req).await.unwrap()
}

/// One request, its status and its whole body.
pub async fn call(
    addr: SocketAddr,
    method: &str,
    path: &str,
    token: Option<&str>,
    body: Option<&str>,
) -> (u16, Vec<u8>) {
    let res = send(addr, method, path, token, body).await;
    let status = res.status().as_u16();
    let bytes = res.into_body().collect().await.unwrap().to_bytes();
    (status, bytes.to_vec())
}

pub async fn get_json(addr: SocketAddr, path: &str) -> serde_json::Value {
    let (status, body) = call(addr, "GET", path, None, None).await;
    assert_eq!(
        status,
        200,
        "GET {path}: {}",
        String::from_utf8_lossy(&body)
    );
    serde_json::from_slice(&body).unwrap()
}

/// Submits a protocol's text; returns the run id.
pub async fn submit_toml(addr: SocketAddr, token: &str, toml: &str) -> String {
    let body = serde_json::json!({ "protocol_toml": toml }).to_string();
    let (status, bytes) = call(addr, "POST", "/api/runs", Some(token), Some(&body)).await;
    assert_eq!(status, 201, "{}", String::from_utf8_lossy(&bytes));
    let run: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
    run["id"].as_str().unwrap().to_string()
}

/// Polls a run until its status is one of `statuses`; gives up after `limit`.
pub async fn wait_status(
    addr: SocketAddr,
    id: &str,
    statuses: &[&str],
    limit: Duration,
) -> serde_json::Value {
    let start = Instant::now();
    loop {
        let run = get_json(addr, &format!("/api/runs/{id}")).await;
        if statuses.iter().any(|s| run["status"] == *s) {
            return run;
        }
        assert!(
            start.elapsed() < limit,
            "run {id} still {} after {limit:?}",
            run["status"]
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// A child process killed when the test ends, however it ends.
pub struct Reaped(pub Child);

impl Drop for Reaped {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `kovacsd serve` as a child process.
pub struct Served {
    pub child: Child,
    pub addr: SocketAddr,
}

impl Drop for Served {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Starts `kovacsd serve --bind 127.0.0.1:0 ARGS` and reads the address it prints.
pub fn serve(args: &[&str]) -> Served {
    let mut child = Command::new(KOVACSD)
        .args(["serve", "--bind", "127.0.0.1:0"])
        .args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines() {
            let Ok(line) = line else { return };
            if let Some(addr) = line.strip_prefix("listening on http://") {
                let _ = tx.send(addr.parse::<SocketAddr>().unwrap());
            }
        }
    });
    let addr = rx
        .recv_timeout(Duration::from_secs(30))
        .expect("kovacsd serve printed its address");
    Served { child, addr }
}

/// Sends a signal by name (`TERM`, `KILL`) to a process.
pub fn signal(child: &Child, name: &str) {
    let ok = Command::new("kill")
        .args([&format!("-{name}"), &child.id().to_string()])
        .status()
        .unwrap()
        .success();
    assert!(ok, "kill -{name}");
}

/// Waits for a child to exit, up to `limit`.
pub fn wait_exit(child: &mut Child, limit: Duration) -> std::process::ExitStatus {
    let start = Instant::now();
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        assert!(start.elapsed() < limit, "the process did not exit");
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The JSON messages of a finished recording, by topic, read back with the `mcap` crate;
/// fails if the file has no summary or any message does not read.
pub fn json_messages(bytes: &[u8]) -> Vec<(String, serde_json::Value)> {
    let summary = mcap::Summary::read(bytes).unwrap();
    assert!(
        summary.is_some(),
        "the recording is finished (it has a summary)"
    );
    let mut out = Vec::new();
    for m in mcap::MessageStream::new(bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.message_encoding == "json" {
            out.push((
                m.channel.topic.clone(),
                serde_json::from_slice(&m.data).unwrap(),
            ));
        }
    }
    out
}

/// The independent Python reader on `file`, when `KOVACS_PYTHON` is set (`scripts/test` sets
/// it; under CI its absence is a failure).
pub fn python_reads(file: &Path) {
    let python = match std::env::var("KOVACS_PYTHON") {
        Ok(p) => p,
        Err(_) if std::env::var_os("CI").is_some() => {
            panic!("KOVACS_PYTHON is not set: run the tests through scripts/test")
        }
        Err(_) => {
            eprintln!("skipped the Python reader: KOVACS_PYTHON not set (scripts/test sets it)");
            return;
        }
    };
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../../scripts/check_mcap.py");
    let out = Command::new(python).arg(script).arg(file).output().unwrap();
    assert!(
        out.status.success(),
        "check_mcap.py failed on {}:\n{}\n{}",
        file.display(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// A two-worker runtime, like the 2-core machines the tests run on.
pub fn block_on<F: std::future::Future>(f: F) -> F::Output {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
        .block_on(f)
}

/// Reads server-sent events off a response body.
pub struct EventStream {
    body: Incoming,
    buf: String,
}

impl EventStream {
    pub fn new(body: Incoming) -> Self {
        EventStream {
            body,
            buf: String::new(),
        }
    }

    /// The next event's name and data; `None` once the stream ends.
    pub async fn next(&mut self) -> Option<(String, String)> {
        loop {
            while let Some(pos) = self.buf.find("\n\n") {
                let block: String = self.buf.drain(..pos + 2).collect();
                let (mut name, mut data) = (String::from("message"), Vec::new());
                let mut any = false;
                for line in block.lines() {
                    if let Some(v) = line.strip_prefix("event:") {
                        name = v.trim().to_string();
                        any = true;
                    } else if let Some(v) = line.strip_prefix("data:") {
                        data.push(v.strip_prefix(' ').unwrap_or(v).to_string());
                        any = true;
                    }
                }
                if any {
                    return Some((name, data.join("\n")));
                }
            }
            match self.body.frame().await {
                Some(Ok(frame)) => {
                    if let Ok(bytes) = frame.into_data() {
                        self.buf.push_str(&String::from_utf8_lossy(&bytes));
                    }
                }
                _ => return None,
            }
        }
    }
}
