//! Recorder tests: a full round trip read back with the `mcap` crate, the file a crash leaves,
//! error keeping, finishing while other handles live, and the `/log` layer.
//!
//! Set `KOVACS_KEEP_MCAP=DIR` to keep a copy of the round-trip file there (e.g. for
//! `scripts/check_mcap.py`).

use super::writer::Sink;
use super::*;
use kovacs_drivers::{FrameData, Moments};
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::io::{self, Cursor, Seek, SeekFrom, Write};
use std::sync::atomic::AtomicUsize;
use std::sync::{Condvar, Mutex};
use std::time::Duration;

/// A file under the temp dir with a name no other test (or test run) uses; removed on drop,
/// so also when the test fails.
struct TempFile(PathBuf);

impl TempFile {
    fn new(name: &str) -> Self {
        static N: AtomicU64 = AtomicU64::new(0);
        let n = N.fetch_add(1, Ordering::Relaxed);
        TempFile(std::env::temp_dir().join(format!(
            "kovacs-recorder-{name}-{}-{}-{n}.mcap",
            std::process::id(),
            unix_ns()
        )))
    }
}

impl Drop for TempFile {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

fn run_info() -> RunInfo {
    RunInfo {
        run_id: "run-42".into(),
        protocol_name: "kovacs-standard".into(),
        protocol_toml: "name = \"kovacs-standard\"\ngamma_0 = 5.0\ngamma_s = 2.5\n\
                        gamma_w = [3.1, 3.3]\nrealizations = 100\nt_w = 0.8\n"
            .into(),
        scene_name: "kinetic-default".into(),
        scene_toml: "physics = \"kinetic\"\n".into(),
        software_version: "0.1.0-test".into(),
    }
}

/// Reads back the CDR the recorder writes, independently of its encoder.
struct Cdr<'a> {
    body: &'a [u8],
    pos: usize,
}

impl<'a> Cdr<'a> {
    fn new(data: &'a [u8]) -> Self {
        assert_eq!(&data[..4], &[0, 1, 0, 0], "CDR little-endian encapsulation");
        Cdr {
            body: &data[4..],
            pos: 0,
        }
    }
    fn take(&mut self, n: usize) -> &'a [u8] {
        let pad = (n - self.pos % n) % n;
        assert!(
            self.body[self.pos..self.pos + pad].iter().all(|&b| b == 0),
            "padding is zero"
        );
        self.pos += pad;
        let s = &self.body[self.pos..self.pos + n];
        self.pos += n;
        s
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take(4).try_into().unwrap())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take(8).try_into().unwrap())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take(8).try_into().unwrap())
    }
    fn f32(&mut self) -> f32 {
        f32::from_le_bytes(self.take(4).try_into().unwrap())
    }
    fn string(&mut self) -> String {
        let len = self.u32() as usize;
        let bytes = &self.body[self.pos..self.pos + len];
        self.pos += len;
        assert_eq!(bytes.last(), Some(&0), "strings end in NUL");
        String::from_utf8(bytes[..len - 1].to_vec()).unwrap()
    }
    fn end(&self) {
        assert_eq!(self.pos, self.body.len(), "no bytes after the last field");
    }
}

#[derive(Debug)]
struct DecodedFrame {
    realization: u32,
    step: String,
    index: u64,
    t: f64,
    temperature: f64,
    tz: f64,
    kurtosis: f64,
}

fn decode_frame(data: &[u8]) -> DecodedFrame {
    let mut c = Cdr::new(data);
    let f = DecodedFrame {
        realization: c.u32(),
        step: c.string(),
        index: c.u64(),
        t: c.f64(),
        temperature: c.f64(),
        tz: c.f64(),
        kurtosis: c.f64(),
    };
    c.end();
    f
}

fn decode_trace(data: &[u8]) -> (u32, String, String, f64, f64, Vec<f32>) {
    let mut c = Cdr::new(data);
    let realization = c.u32();
    let step = c.string();
    let signal = c.string();
    let t0 = c.f64();
    let dt = c.f64();
    let n = c.u32() as usize;
    let volts = (0..n).map(|_| c.f32()).collect();
    c.end();
    (realization, step, signal, t0, dt, volts)
}

/// Equal, or both absent (NaN on the wire).
fn same(recorded: f64, expected: Option<f64>) -> bool {
    match expected {
        Some(x) => recorded.to_bits() == x.to_bits(),
        None => recorded.is_nan(),
    }
}

fn frames(n: usize, with_extras: bool, seed: f64) -> Vec<Frame> {
    (0..n)
        .map(|i| {
            let x = i as f64;
            Frame {
                index: i as u64,
                t: x / 2000.0,
                data: FrameData::Moments(Moments {
                    temperature: 1e-7 * (1.0 + seed + (x * 0.37).sin()),
                    tz: with_extras.then(|| 3e-8 * (x * 0.11).cos()),
                    kurtosis: with_extras.then(|| 2.0 + 0.01 * x.sqrt()),
                }),
            }
        })
        .collect()
}

fn trace(signal: ScopeSignal, t0: f64, n: usize) -> Trace {
    Trace {
        signal,
        t0: RigTime::from_secs(t0),
        dt: 1e-6,
        volts: (0..n).map(|i| (i as f32 * 0.01).sin() * 2.5).collect(),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn round_trip_every_topic() {
    let file = TempFile::new("round-trip");
    let rec = Recorder::create(&file.0, &run_info()).unwrap();

    // JSON: two realizations per topic whose clocks overlap (both start at 0).
    let mut expected_json: BTreeMap<&str, Vec<(u64, Value)>> = BTreeMap::new();
    for topic in Topic::ALL {
        for realization in 0..2u32 {
            let t = RigTime::from_secs(0.25 + topic as u32 as f64);
            let body = json!({ "realization": realization, "step": "quench", "topic": topic.name(), "x": 1.5 });
            rec.json(topic, t, &body).await;
            expected_json
                .entry(topic.name())
                .or_default()
                .push((t.as_nanos(), body));
        }
    }

    // Frames: more than a batch, from parallel realizations, with and without the extras.
    let with = frames(2500, true, 0.0);
    let without = frames(1500, false, 0.5);
    let trigger = RigTime::from_secs(10.0);
    let (a, b) = (rec.clone(), rec.clone());
    let (w1, w2) = (with.clone(), without.clone());
    let t1 = tokio::spawn(async move { a.frames_at(0, "quench", trigger, &w1).await });
    let t2 = tokio::spawn(async move { b.frames(1, "steady", &w2).await });
    t1.await.unwrap();
    t2.await.unwrap();
    let handed_over_at = rec.latest_time().as_nanos();

    let drive = trace(ScopeSignal::Drive, 9.5, 5000);
    let trig = trace(ScopeSignal::Trigger, 9.75, 0);
    rec.trace(0, "quench", &drive).await;
    rec.trace(1, "quench", &trig).await;

    rec.flush().await.unwrap();
    let summary = rec.finish().await.unwrap();
    let json_total = 2 * Topic::ALL.len() as u64;
    let total = json_total + 2500 + 1500 + 2;
    assert_eq!(summary.messages, total);
    assert_eq!(summary.path, file.0);
    let buf = std::fs::read(&file.0).unwrap();
    assert_eq!(summary.bytes, buf.len() as u64);
    if let Ok(dir) = std::env::var("KOVACS_KEEP_MCAP") {
        std::fs::copy(&file.0, Path::new(&dir).join("round_trip.mcap")).unwrap();
    }

    // Every message, with its channel's topic and encodings.
    // Log times are the run clock: never back in file order, within the run's wall time.
    let mut by_topic: BTreeMap<String, Vec<mcap::Message>> = BTreeMap::new();
    let (mut previous, mut last) = (0, 0);
    let started: u64 = inspect(&file.0).unwrap().run()["started_unix_ns"]
        .parse()
        .unwrap();
    for m in mcap::MessageStream::new(&buf).unwrap() {
        let m = m.unwrap();
        assert!(m.log_time >= previous && m.log_time >= started);
        previous = m.log_time;
        last = last.max(m.log_time);
        by_topic.entry(m.channel.topic.clone()).or_default().push(m);
    }
    assert!(u128::from(last) <= unix_ns());
    let n: usize = by_topic.values().map(Vec::len).sum();
    assert_eq!(n as u64, total);
    for topic in Topic::ALL {
        let msgs = &by_topic[topic.name()];
        let schema = msgs[0].channel.schema.as_ref().unwrap();
        assert_eq!(msgs[0].channel.message_encoding, "json");
        assert_eq!(schema.encoding, "jsonschema");
        assert_eq!(schema.name, topic.schema_name());
        let got: Vec<(u64, Value)> = msgs
            .iter()
            .map(|m| (m.publish_time, serde_json::from_slice(&m.data).unwrap()))
            .collect();
        assert_eq!(got, expected_json[topic.name()], "{topic}");
    }

    let camera = &by_topic[CAMERA_FRAMES];
    assert_eq!(camera.len(), 4000);
    let schema = camera[0].channel.schema.as_ref().unwrap();
    assert_eq!(
        (schema.name.as_str(), schema.encoding.as_str()),
        (CAMERA_FRAME_SCHEMA, "ros2msg")
    );
    assert_eq!(camera[0].channel.message_encoding, "cdr");
    assert_eq!(&schema.data[..], topics::CAMERA_FRAME_MSG.as_bytes());
    let (mut r0, mut r1) = (Vec::new(), Vec::new());
    for m in camera {
        let d = decode_frame(&m.data);
        if d.realization == 0 {
            r0.push((m.publish_time, d))
        } else {
            r1.push((m.publish_time, d))
        }
    }
    assert_eq!((r0.len(), r1.len()), (2500, 1500));
    for ((log_time, d), f) in r0.iter().zip(&with) {
        let m = f.moments().unwrap();
        assert_eq!((d.step.as_str(), d.index), ("quench", f.index));
        assert_eq!(*log_time, (trigger + f.t).as_nanos());
        assert_eq!(d.t.to_bits(), f.t.to_bits());
        assert!(
            same(d.temperature, Some(m.temperature))
                && same(d.tz, m.tz)
                && same(d.kurtosis, m.kurtosis),
            "{d:?}"
        );
    }
    for ((log_time, d), f) in r1.iter().zip(&without) {
        let m = f.moments().unwrap();
        assert_eq!((d.step.as_str(), d.index), ("steady", f.index));
        assert!(*log_time <= handed_over_at);
        assert!(
            same(d.temperature, Some(m.temperature)) && d.tz.is_nan() && d.kurtosis.is_nan(),
            "{d:?}"
        );
    }

    for (topic, sent, realization) in [(SCOPE_DRIVE, &drive, 0), (SCOPE_TRIGGER, &trig, 1)] {
        let msgs = &by_topic[topic];
        assert_eq!(msgs.len(), 1);
        let schema = msgs[0].channel.schema.as_ref().unwrap();
        assert_eq!(
            (schema.name.as_str(), schema.encoding.as_str()),
            (SCOPE_TRACE_SCHEMA, "ros2msg")
        );
        assert_eq!(msgs[0].publish_time, sent.t0.as_nanos());
        let (r, step, signal, t0, dt, volts) = decode_trace(&msgs[0].data);
        assert_eq!((r, step.as_str()), (realization, "quench"));
        assert_eq!(signal, cdr::signal_name(sent.signal));
        assert_eq!(
            (t0.to_bits(), dt.to_bits()),
            (sent.t0.secs().to_bits(), sent.dt.to_bits())
        );
        assert_eq!(volts, sent.volts);
    }

    // Metadata and attachments, through the summary's indexes.
    let s = mcap::Summary::read(&buf).unwrap().unwrap();
    let run = s.metadata_indexes.iter().find(|i| i.name == "run").unwrap();
    let run = mcap::read::metadata(&buf, run).unwrap().metadata;
    assert_eq!(run["run_id"], "run-42");
    assert_eq!(run["protocol"], "kovacs-standard");
    assert_eq!(run["scene"], "kinetic-default");
    assert_eq!(run["software_version"], "0.1.0-test");
    assert!(run["started_unix_ns"].parse::<u128>().unwrap() > 1_600_000_000_000_000_000);
    let info = run_info();
    for (name, text) in [
        ("protocol.toml", &info.protocol_toml),
        ("scene.toml", &info.scene_toml),
    ] {
        let index = s
            .attachment_indexes
            .iter()
            .find(|i| i.name == name)
            .unwrap();
        let a = mcap::read::attachment(&buf, index).unwrap();
        assert_eq!(a.media_type, "application/toml");
        assert_eq!(&a.data[..], text.as_bytes());
    }

    // inspect agrees.
    let i = inspect(&file.0).unwrap();
    assert!(i.finished && i.stopped_at.is_none());
    assert_eq!(i.messages, total);
    for (topic, msgs) in &by_topic {
        assert_eq!(i.count(topic), msgs.len() as u64, "{topic}");
    }
    assert_eq!(i.topics.len(), by_topic.len());
    let camera_info = i.topics.iter().find(|t| t.topic == CAMERA_FRAMES).unwrap();
    assert_eq!(
        (
            camera_info.schema_name.as_str(),
            camera_info.schema_encoding.as_str(),
            camera_info.message_encoding.as_str()
        ),
        (CAMERA_FRAME_SCHEMA, "ros2msg", "cdr")
    );
    let first = by_topic.values().flatten().map(|m| m.log_time).min();
    assert_eq!(i.first_log_time_s, first.map(|t| t as f64 * 1e-9));
    assert_eq!(i.last_log_time_s, Some(last as f64 * 1e-9));
    assert_eq!(run["log_time"], LOG_TIME_CLOCK);
    assert_eq!(run["flush_interval_s"], "1");
    assert_eq!(i.run(), run);
    assert_eq!(i.metadata["run_end"]["messages"], total.to_string());
    assert_eq!(i.attachments.len(), 2);
    assert_eq!(i.attachments[0].size, info.protocol_toml.len() as u64);
    assert_eq!(i.protocol["name"].as_str(), Some("kovacs-standard"));
    assert_eq!(i.protocol["gamma_0"].as_float(), Some(5.0));
    assert_eq!(i.protocol["realizations"].as_integer(), Some(100));
    assert!(!i.protocol.contains_key("t_w"), "only the summary keys");
    let text = i.to_string();
    for needle in [
        "(finished)",
        "/camera/frames",
        "kovacs/ScopeTrace (ros2msg, cdr)",
        "4000  kovacs/CameraFrame",
        "run_id: run-42",
        "gamma_s = 2.5",
        "protocol.toml (application/toml",
    ] {
        assert!(text.contains(needle), "{needle:?} missing from\n{text}");
    }
    serde_json::to_string(&i).unwrap();
}

/// Sends `n` frames and one event; returns how many messages that was.
async fn send_some(rec: &Recorder, realization: u32, n: usize) -> u64 {
    rec.frames(realization, "steady", &frames(n, true, realization as f64))
        .await;
    rec.json(
        Topic::ProtocolEvents,
        RigTime::from_secs(1.0),
        &json!({"realization": realization, "step": "steady"}),
    )
    .await;
    n as u64 + 1
}

#[tokio::test]
async fn a_crash_after_flush_loses_nothing_before_it() {
    let file = TempFile::new("crash");
    let snapshot = TempFile::new("crash-snapshot");
    let rec = Recorder::create(&file.0, &run_info()).unwrap();
    let mut before = send_some(&rec, 0, 3000).await;
    rec.flush().await.unwrap();
    before += send_some(&rec, 1, 700).await;
    rec.flush().await.unwrap();
    // What is on disk right after the flush returned.
    std::fs::copy(&file.0, &snapshot.0).unwrap();
    // Then more, in a chunk the crash cuts short.
    send_some(&rec, 2, 500).await;
    rec.abandon().await;

    for path in [&snapshot.0, &file.0] {
        let i = inspect(path).unwrap();
        assert!(!i.finished, "{}", path.display());
        assert_eq!(i.messages, before, "{}", path.display());
        assert_eq!(i.count(CAMERA_FRAMES), 3700);
        assert_eq!(i.count(Topic::ProtocolEvents.name()), 2);
        assert_eq!(i.run()["run_id"], "run-42");
        assert_eq!(i.attachments.len(), 2);
        assert_eq!(i.protocol["gamma_s"].as_float(), Some(2.5));
        assert!(i.to_string().contains("UNFINISHED"));
    }
    // The snapshot ends at a chunk boundary; the abandoned file in a half-written chunk.
    assert!(inspect(&snapshot.0).unwrap().stopped_at.is_none());
    assert!(inspect(&file.0).unwrap().stopped_at.is_some());
}

#[tokio::test]
async fn a_finished_file_cut_short_reads_as_unfinished() {
    let file = TempFile::new("truncated");
    let rec = Recorder::create(&file.0, &run_info()).unwrap();
    let sent = send_some(&rec, 0, 100).await;
    rec.finish().await.unwrap();
    let bytes = std::fs::read(&file.0).unwrap();
    // Drop the footer and the end of the summary section.
    std::fs::write(&file.0, &bytes[..bytes.len() - 40]).unwrap();
    let i = inspect(&file.0).unwrap();
    assert!(!i.finished);
    assert_eq!(i.messages, sent);
}

#[test]
fn inspect_refuses_what_is_not_mcap() {
    let file = TempFile::new("not-mcap");
    std::fs::write(&file.0, b"hello, not an mcap file").unwrap();
    assert!(matches!(inspect(&file.0), Err(RecorderError::Parse { .. })));
    assert!(matches!(
        inspect(&file.0.with_extension("absent")),
        Err(RecorderError::Read { .. })
    ));
}

/// A sink whose writes start failing, as a full disk's do, once `limit` bytes were written.
struct FailingSink {
    inner: Cursor<Vec<u8>>,
    written: usize,
    limit: Arc<AtomicUsize>,
}

impl Write for FailingSink {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        if self.written + buf.len() > self.limit.load(Ordering::Relaxed) {
            return Err(io::Error::new(
                io::ErrorKind::StorageFull,
                "disk full (test)",
            ));
        }
        self.written += buf.len();
        self.inner.write(buf)
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

impl Seek for FailingSink {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        self.inner.seek(pos)
    }
}

impl Sink for FailingSink {
    fn close(self) -> io::Result<()> {
        Ok(())
    }
}

#[tokio::test]
async fn a_writer_error_is_kept_for_the_next_flush_and_finish() {
    let limit = Arc::new(AtomicUsize::new(usize::MAX));
    let sink = FailingSink {
        inner: Cursor::new(Vec::new()),
        written: 0,
        limit: limit.clone(),
    };
    let path = Path::new("/nonexistent/disk-full.mcap");
    let rec = Recorder::with_sink(path, sink, &run_info(), RecorderOptions::default()).unwrap();
    rec.flush().await.unwrap();
    limit.store(0, Ordering::Relaxed); // the disk is full from now on

    send_some(&rec, 0, 10).await;
    let first = rec.flush().await.unwrap_err();
    assert!(matches!(&first, RecorderError::Mcap { .. }), "{first:?}");
    assert!(with_causes(&first).contains("disk full (test)"), "{first}");

    // Records after the failure are dropped (and logged once), never blocking.
    let t0 = rec.dropped_messages();
    send_some(&rec, 1, 10).await;
    assert_eq!(rec.dropped_messages(), t0 + 11);
    let again = rec.flush().await.unwrap_err();
    assert!(
        matches!(&again, RecorderError::Failed { message, .. } if message.contains("disk full")),
        "{again:?}"
    );
    let finish = rec.finish().await.unwrap_err();
    assert!(matches!(finish, RecorderError::Failed { .. }), "{finish:?}");
}

#[tokio::test]
async fn finish_does_not_wait_for_other_handles() {
    let file = TempFile::new("clones");
    let rec = Recorder::create(&file.0, &run_info()).unwrap();
    let other = rec.clone();
    let sent = send_some(&other, 0, 10).await;
    let summary = tokio::time::timeout(Duration::from_secs(30), rec.finish())
        .await
        .expect("finish returned while a clone lives")
        .unwrap();
    assert_eq!(summary.messages, sent);

    // The clone's sends are dropped, its flush and finish say why.
    tokio::time::timeout(Duration::from_secs(30), send_some(&other, 1, 5))
        .await
        .unwrap();
    assert_eq!(other.dropped_messages(), 6);
    assert!(matches!(
        other.flush().await,
        Err(RecorderError::Finished { .. })
    ));
    assert!(matches!(
        other.clone().finish().await,
        Err(RecorderError::Finished { .. })
    ));
    let i = inspect(&file.0).unwrap();
    assert!(i.finished);
    assert_eq!(i.messages, sent);
}

#[tokio::test]
async fn dropping_every_handle_still_finishes_the_file() {
    let file = TempFile::new("dropped");
    let rec = Recorder::create(&file.0, &run_info()).unwrap();
    let sent = send_some(&rec, 0, 10).await;
    drop(rec);
    // The writer thread finishes on its own; wait for the footer to appear.
    let deadline = std::time::Instant::now() + Duration::from_secs(30);
    loop {
        let i = inspect(&file.0).unwrap();
        if i.finished {
            assert_eq!(i.messages, sent);
            break;
        }
        assert!(std::time::Instant::now() < deadline, "never finished");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

#[test]
fn recorder_and_its_futures_are_send_and_sync() {
    fn send_sync<T: Send + Sync>() {}
    fn send<T: Send>(_: &T) {}
    send_sync::<Recorder>();
    send_sync::<LogLayer>();
    let file = TempFile::new("send");
    let rec = Recorder::create(&file.0, &run_info()).unwrap();
    let v = json!({});
    send(&rec.json(Topic::Log, RigTime::EPOCH, &v));
    send(&rec.frames(0, "", &[]));
    send(&rec.flush());
    send(&rec.clone().finish());
}

/// Records `/log` through a subscriber local to this test's thread.
fn log_messages(buf: &[u8]) -> Vec<(u64, Value)> {
    mcap::MessageStream::new(buf)
        .unwrap()
        .map(Result::unwrap)
        .filter(|m| m.channel.topic == "/log")
        .map(|m| (m.publish_time, serde_json::from_slice(&m.data).unwrap()))
        .collect()
}

#[tokio::test]
async fn log_layer_records_events_with_their_fields_and_rig_time() {
    use tracing_subscriber::layer::SubscriberExt;
    let file = TempFile::new("log");
    let rec = Recorder::create(&file.0, &run_info()).unwrap();
    let layer = LogLayer::new();
    let subscriber = tracing_subscriber::registry().with(layer.clone());
    rec.json(Topic::ShakerCommand, RigTime::from_secs(3.5), &json!({}))
        .await;
    {
        let _default = tracing::subscriber::set_default(subscriber);
        tracing::info!(target: "kovacs_run::protocol", "before attaching: not recorded");
        layer.attach(&rec);
        let span = tracing::info_span!("realization", realization = 5u32, step = "quench");
        let _enter = span.enter();
        tracing::info!(target: "kovacs_run::protocol", answer = 42, ratio = 0.5, flag = true, "hello {}", "world");
        tracing::warn!(target: "kovacs_run::protocol", realization = 7u32, "own realization wins");
        // The recorder's own events never reach /log.
        tracing::warn!(target: "kovacs_run::recorder::writer", "recorder internals");
        tracing::error!(target: "kovacs_run::recorder", "recorder internals");
        drop(_enter);
        layer.detach();
        tracing::info!(target: "kovacs_run::protocol", "after detaching: not recorded");
    }
    rec.finish().await.unwrap();
    let buf = std::fs::read(&file.0).unwrap();
    let logs = log_messages(&buf);
    assert_eq!(logs.len(), 2, "{logs:?}");
    let (t, first) = &logs[0];
    assert_eq!(*t, 3_500_000_000);
    assert_eq!(first["level"], 2, "foxglove's INFO");
    assert_eq!(first["message"], "hello world");
    assert_eq!(first["name"], "kovacs_run::protocol");
    assert_eq!(first["file"], file!());
    assert!(first["line"].as_u64().unwrap() > 0);
    let stamp = first["timestamp"]["sec"].as_u64().unwrap() as u128 * 1_000_000_000
        + first["timestamp"]["nsec"].as_u64().unwrap() as u128;
    assert!(stamp > 1_600_000_000_000_000_000 && stamp <= unix_ns());
    assert_eq!(
        first["fields"],
        json!({"answer": 42, "ratio": 0.5, "flag": true})
    );
    assert_eq!(
        (&first["realization"], &first["step"]),
        (&json!(5), &json!("quench"))
    );
    assert_eq!(first["spans"], json!(["realization"]));
    let (_, second) = &logs[1];
    assert_eq!(
        (&second["level"], &second["realization"], &second["step"]),
        (&json!(3), &json!(7), &json!("quench"))
    );
    let schema = mcap::MessageStream::new(&buf)
        .unwrap()
        .map(Result::unwrap)
        .find(|m| m.channel.topic == "/log")
        .unwrap()
        .channel
        .schema
        .clone()
        .unwrap();
    assert_eq!(schema.name, "foxglove.Log");
}

/// A sink whose writes wait while its gate is closed: a disk that stalls.
struct StallingSink {
    inner: Cursor<Vec<u8>>,
    gate: Arc<(Mutex<bool>, Condvar)>,
}

impl StallingSink {
    fn wait_open(&self) {
        let (open, cv) = &*self.gate;
        let mut open = open.lock().unwrap();
        while !*open {
            open = cv.wait(open).unwrap();
        }
    }
}

impl Write for StallingSink {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.wait_open();
        self.inner.write(buf)
    }
    fn flush(&mut self) -> io::Result<()> {
        Ok(())
    }
}

impl Seek for StallingSink {
    fn seek(&mut self, pos: SeekFrom) -> io::Result<u64> {
        self.inner.seek(pos)
    }
}

impl Sink for StallingSink {
    fn close(self) -> io::Result<()> {
        Ok(())
    }
}

#[tokio::test]
async fn log_layer_never_blocks_on_a_stalled_writer() {
    use tracing_subscriber::layer::SubscriberExt;
    let gate = Arc::new((Mutex::new(true), Condvar::new()));
    let sink = StallingSink {
        inner: Cursor::new(Vec::new()),
        gate: gate.clone(),
    };
    let rec = Recorder::with_sink(
        Path::new("stalled.mcap"),
        sink,
        &run_info(),
        RecorderOptions::default(),
    )
    .unwrap();
    *gate.0.lock().unwrap() = false;
    // The writer thread opens a chunk for this and stalls in the write.
    rec.json(Topic::ProtocolEvents, RigTime::EPOCH, &json!({}))
        .await;

    // More than the channel and the parking space together hold.
    const EXTRA: u64 = 500;
    const EVENTS: u64 = CHANNEL_CAPACITY as u64 + super::LOG_BACKLOG as u64 + EXTRA;
    let subscriber = tracing_subscriber::registry().with(LogLayer::for_recorder(&rec));
    let started = std::time::Instant::now();
    tracing::subscriber::with_default(subscriber, || {
        for i in 0..EVENTS {
            tracing::info!(target: "kovacs_run::protocol", i, "event");
        }
    });
    // Returning at all shows it did not block. What the channel cannot hold is parked, and
    // only what exceeds the parking space too is dropped.
    assert!(started.elapsed() < Duration::from_secs(20));
    let dropped = rec.dropped_log_events();
    // (How many the writer absorbed before it stalled depends on scheduling, so only the
    // bound and the accounting below are certain.)
    assert!(dropped <= EXTRA + 1, "dropped {dropped}");

    {
        let (open, cv) = &*gate;
        *open.lock().unwrap() = true;
        cv.notify_all();
    }
    let summary = tokio::time::timeout(Duration::from_secs(30), rec.finish())
        .await
        .unwrap()
        .unwrap();
    assert_eq!(summary.messages, 1 + EVENTS - dropped);
}

/// Messages whose top level is not an object are wrapped into one; objects pass unchanged.
#[tokio::test]
async fn json_messages_are_always_objects() {
    let file = TempFile::new("objects");
    let rec = Recorder::create(&file.0, &run_info()).unwrap();
    rec.json(
        Topic::AnalysisResults,
        RigTime::EPOCH,
        &json!([1, {"a": 2}]),
    )
    .await;
    rec.json(Topic::AnalysisResults, RigTime::EPOCH, &json!(3.5))
        .await;
    rec.json(Topic::AnalysisResults, RigTime::EPOCH, &json!({"k": [1]}))
        .await;
    rec.finish().await.unwrap();
    let got: Vec<Value> = mcap::MessageStream::new(&std::fs::read(&file.0).unwrap())
        .unwrap()
        .map(|m| serde_json::from_slice(&m.unwrap().data).unwrap())
        .collect();
    assert_eq!(
        got,
        [
            json!({"items": [1, {"a": 2}]}),
            json!({"value": 3.5}),
            json!({"k": [1]})
        ]
    );
}

/// Messages on disk, as a crash would leave the file: what `inspect` reads of it.
fn on_disk(path: &Path) -> u64 {
    inspect(path).unwrap().messages
}

/// The writer flushes by time on its own, with no step boundary: what was written is on disk
/// within about the interval. Without the timed flush, nothing is (the control).
#[tokio::test]
async fn the_writer_flushes_by_time_without_a_boundary() {
    let timed = TempFile::new("timed");
    let options = RecorderOptions::with_flush_interval(0.05).unwrap();
    let rec = Recorder::create_with(&timed.0, &run_info(), options).unwrap();
    let control = TempFile::new("untimed");
    let untimed =
        Recorder::create_with(&control.0, &run_info(), RecorderOptions::boundaries_only()).unwrap();
    for r in [&rec, &untimed] {
        send_some(r, 0, 100).await;
    }
    // Generous: the bound is 50 ms, a loaded CI machine may take longer to schedule it.
    let start = std::time::Instant::now();
    while on_disk(&timed.0) < 101 {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "never flushed by time"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    // A second burst after an idle writer is flushed too: the deadline restarts with it.
    send_some(&rec, 1, 50).await;
    while on_disk(&timed.0) < 152 {
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "the second burst never flushed"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert_eq!(on_disk(&control.0), 0, "nothing flushes the control");
    rec.finish().await.unwrap();
    untimed.finish().await.unwrap();
    let i = inspect(&timed.0).unwrap();
    assert!(
        i.metadata["run_end"]["timed_flushes"]
            .parse::<u64>()
            .unwrap()
            >= 2
    );
    assert_eq!(i.run()["flush_interval_s"], "0.05");
    assert_eq!(
        inspect(&control.0).unwrap().run()["flush_interval_s"],
        "none"
    );
}

/// Log times never decrease in file order, with many tasks sending at once, and chunks carry
/// no message indexes (see `write_options`).
#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn log_times_never_decrease_in_file_order() {
    let file = TempFile::new("order");
    let rec = Recorder::create(&file.0, &run_info()).unwrap();
    let tasks: Vec<_> = (0..8u32)
        .map(|r| {
            let rec = rec.clone();
            tokio::spawn(async move {
                for _ in 0..20 {
                    send_some(&rec, r, 300).await;
                }
            })
        })
        .collect();
    for t in tasks {
        t.await.unwrap();
    }
    rec.finish().await.unwrap();
    let buf = std::fs::read(&file.0).unwrap();
    let mut previous = 0;
    let mut n = 0;
    for m in mcap::MessageStream::new(&buf).unwrap() {
        let m = m.unwrap();
        assert!(m.log_time >= previous, "a log time went back");
        previous = m.log_time;
        n += 1;
    }
    assert_eq!(n, 8 * 20 * 301);
    let summary = mcap::Summary::read(&buf).unwrap().unwrap();
    assert!(
        summary
            .chunk_indexes
            .iter()
            .all(|c| c.message_index_length == 0 && c.message_index_offsets.is_empty())
    );
}
