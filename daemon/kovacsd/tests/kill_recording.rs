//! `kovacsd run` killed with SIGKILL at seeded random moments of a paced run (`--pace 1`: the
//! simulated rig follows the wall clock, as the lab's does): the recording it
//! leaves, once recovered, reads whole in the Python `mcap` reader and lacks at most the
//! flush interval plus [`SLACK`] of what the daemon had produced. The killed runs flush every
//! [`INTERVAL`] (set through `KOVACSD_FLUSH_INTERVAL`), well below the length of a step of
//! the protocol (1.5 to 2.2 s), so that flushing at step boundaries alone fails the bound.
//!
//! What was produced before the kill is known two ways, both from outside the file:
//! - log times are the recorder's run clock on the Unix time line, and the paced rig produces
//!   data continuously (a clip every 50 ms at least), so the newest rig message recovered is
//!   at most interval + slack older than the kill;
//! - every line the daemon wrote on stderr is also a `/log` message, so every line the test
//!   had *received* interval + slack before the kill must be in the recovered `/log`.
//!
//! Flushing at step boundaries only fails both (seconds of a step are lost), which is what
//! this test is for. The finished file of an uninterrupted run is checked against the layout
//! rules (`scripts/check_recording_layout.py`).

mod support;

use kovacs_run::recorder::FLUSH_INTERVAL_ENV;
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};
use support::{KOVACSD, python_reads, scratch};

/// The cheapest protocol with all five steps; about 7 s of rig time, followed in wall time.
const PROTOCOL: &str = include_str!("../../../protocols/emulated-smoke.toml");

/// The flush interval of the killed runs, in seconds as `KOVACSD_FLUSH_INTERVAL` takes it.
const INTERVAL_S: &str = "0.25";
const INTERVAL: Duration = Duration::from_millis(250);

/// What the bound allows beyond the interval: a batch's wait in the recorder's channel, the
/// flush itself (compressing a chunk, fsync) and the test's own scheduling on a loaded 2-core
/// machine. docs/RECORDING.md quotes it.
const SLACK: Duration = Duration::from_millis(500);

/// The kills, as fractions of an uninterrupted run's wall time, drawn from this seed.
const SEED: u64 = 0x6b6f_7661_6373;
const KILLS: usize = 3;
/// Kill moments drawn at most: a run that ends (or fails) before its moment is not counted.
const DRAWS: usize = 6;

/// The rig's topics: what a crash must not lose more of than the bound.
const RIG_TOPICS: [&str; 6] = [
    "/camera/frames",
    "/shaker/command",
    "/shaker/status",
    "/accel",
    "/scope/drive",
    "/scope/trigger",
];

fn unix_ns(t: SystemTime) -> u64 {
    t.duration_since(UNIX_EPOCH).unwrap().as_nanos() as u64
}

/// splitmix64: seeded draws without a dependency.
fn draws(seed: u64, n: usize) -> Vec<f64> {
    let mut state = seed;
    (0..n)
        .map(|_| {
            state = state.wrapping_add(0x9e37_79b9_7f4a_7c15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
            (z ^ (z >> 31)) as f64 / u64::MAX as f64
        })
        .collect()
}

/// A `kovacsd run` whose stderr lines are kept with the Unix time the test received each.
struct Run {
    child: Child,
    lines: Arc<Mutex<Vec<(u64, String)>>>,
    reader: Option<std::thread::JoinHandle<()>>,
}

impl Run {
    /// Starts the run, with the default flush interval or `flush` (seconds).
    fn start(protocol: &Path, out: &Path, flush: Option<&str>) -> Run {
        let mut command = Command::new(KOVACSD);
        command
            .args(["run", "--jobs", "2", "--pace", "1", "--protocol"])
            .arg(protocol)
            .arg("--out")
            .arg(out);
        match flush {
            Some(seconds) => command.env(FLUSH_INTERVAL_ENV, seconds),
            None => command.env_remove(FLUSH_INTERVAL_ENV),
        };
        let mut child = command
            .env("RUST_LOG", "info")
            // Plain lines, so that each reads as `target: message`, as `/log` has them.
            .env("NO_COLOR", "1")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let stderr = child.stderr.take().unwrap();
        let lines = Arc::new(Mutex::new(Vec::new()));
        let kept = lines.clone();
        let reader = std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines() {
                let Ok(line) = line else { return };
                let at = unix_ns(SystemTime::now());
                kept.lock().unwrap().push((at, line));
            }
        });
        Run {
            child,
            lines,
            reader: Some(reader),
        }
    }

    fn lines(&mut self) -> Vec<(u64, String)> {
        if let Some(r) = self.reader.take() {
            r.join().unwrap();
        }
        self.lines.lock().unwrap().clone()
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn mcap_in(dir: &Path) -> PathBuf {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .expect("a recording")
}

/// The layout rules on `file`, by the independent readers (`KOVACS_PYTHON`, as `python_reads`).
fn layout_ok(file: &Path, extra: &[&str]) {
    let Ok(python) = std::env::var("KOVACS_PYTHON") else {
        assert!(
            std::env::var_os("CI").is_none(),
            "KOVACS_PYTHON is not set: run the tests through scripts/test"
        );
        eprintln!("skipped the layout check: KOVACS_PYTHON not set");
        return;
    };
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../scripts/check_recording_layout.py"
    );
    let out = Command::new(python)
        .arg(script)
        .arg(file)
        .args(extra)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "check_recording_layout.py failed on {}:\n{}\n{}",
        file.display(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Every message of a recording: topic, log time, JSON body (null for binary ones).
fn messages(file: &Path) -> Vec<(String, u64, serde_json::Value)> {
    let bytes = std::fs::read(file).unwrap();
    mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            let body = if m.channel.message_encoding == "json" {
                serde_json::from_slice(&m.data).unwrap()
            } else {
                serde_json::Value::Null
            };
            (m.channel.topic.clone(), m.log_time, body)
        })
        .collect()
}

#[test]
fn a_kill_loses_at_most_the_flush_interval() {
    let dir = scratch("kill9");
    let protocol = dir.join("emulated-smoke.toml");
    std::fs::write(&protocol, PROTOCOL).unwrap();

    // An uninterrupted run: how long a run takes, and the layout of its finished file. A
    // paced run on a loaded machine can fail now and then (the scope trace misses the
    // trigger when the rig falls behind the wall clock): that is not what this test is
    // about, so a failed run is tried again.
    let mut attempt = 0;
    let (whole_dir, length) = loop {
        attempt += 1;
        let whole_dir = dir.join(format!("whole-{attempt}"));
        let started = Instant::now();
        let mut whole = Run::start(&protocol, &whole_dir, None);
        let status = whole.child.wait().unwrap();
        let length = started.elapsed();
        if status.success() {
            break (whole_dir, length);
        }
        assert!(attempt < 3, "three runs failed: {:?}", whole.lines());
    };
    let whole_file = mcap_in(&whole_dir);
    let bytes = std::fs::read(&whole_file).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let run = summary
        .metadata_indexes
        .iter()
        .find(|m| m.name == "run")
        .unwrap();
    let run = mcap::read::metadata(&bytes, run).unwrap().metadata;
    assert_eq!(run["flush_interval_s"], "1", "the default");
    layout_ok(
        &whole_file,
        &[
            "--require-topic",
            "/log",
            "--require-topic",
            "/camera/frames",
            "--decode-ros2",
        ],
    );
    assert!(
        length > Duration::from_secs(4),
        "the paced run ({length:?}) is too short to kill in the middle"
    );

    let bound = INTERVAL + SLACK;
    let mut killed = 0;
    for (i, u) in draws(SEED, DRAWS).into_iter().enumerate() {
        if killed == KILLS {
            break;
        }
        // Inside the run, clear of its start and its end.
        let at = length.mul_f64(0.2 + 0.6 * u);
        let out = dir.join(format!("kill-{i}"));
        let started = Instant::now();
        let mut run = Run::start(&protocol, &out, Some(INTERVAL_S));
        std::thread::sleep(at.saturating_sub(started.elapsed()));
        if run.child.try_wait().unwrap().is_some() {
            eprintln!("kill {i}: the run ended before {at:?}; not counted");
            continue;
        }
        run.child.kill().unwrap(); // SIGKILL
        let kill_ns = unix_ns(SystemTime::now());
        run.child.wait().unwrap();
        let lines = run.lines();

        let recovered = Command::new(KOVACSD)
            .args(["recover", "--json"])
            .arg(&out)
            .output()
            .unwrap();
        assert!(
            recovered.status.success(),
            "{}",
            String::from_utf8_lossy(&recovered.stderr)
        );
        let file = mcap_in(&out);
        // (a) The recovered file reads whole in the independent reader.
        python_reads(&file);
        layout_ok(&file, &[]);

        // (b) The newest rig data recovered is at most the bound older than the kill.
        let messages = messages(&file);
        let newest = messages
            .iter()
            .filter(|(t, _, _)| RIG_TOPICS.contains(&t.as_str()))
            .map(|(_, log_time, _)| *log_time)
            .max()
            .expect("rig data before the kill");
        let lost = Duration::from_nanos(kill_ns.saturating_sub(newest));
        assert!(
            lost <= bound,
            "kill {i} at {at:?}: the newest rig message recovered is {lost:?} older than the \
             kill (bound {bound:?})"
        );

        // Every line the daemon had written bound before the kill is in `/log`.
        let mut log: Vec<String> = messages
            .iter()
            .filter(|(t, _, _)| t == "/log")
            .map(|(_, _, v)| {
                format!(
                    "{}: {}",
                    v["name"].as_str().unwrap(),
                    v["message"].as_str().unwrap()
                )
            })
            .collect();
        // What is logged before the recording exists (the admission's estimate) is not in it.
        let recorded_from = lines
            .iter()
            .position(|(_, line)| line.contains("recording to"))
            .unwrap_or(0);
        let early: Vec<&String> = lines[recorded_from..]
            .iter()
            .filter(|(received, _)| *received + bound.as_nanos() as u64 <= kill_ns)
            .map(|(_, line)| line)
            .collect();
        for line in &early {
            let found = log.iter().position(|entry| line.contains(entry.as_str()));
            match found {
                Some(k) => {
                    log.swap_remove(k);
                }
                None => panic!(
                    "kill {i} at {at:?}: a line written at least {bound:?} before the kill is \
                     not in the recovered /log: {line}"
                ),
            }
        }
        eprintln!(
            "kill {i} at {at:?}: newest rig data {lost:?} before the kill, {} early log lines \
             all recovered",
            early.len()
        );
        killed += 1;
    }
    assert_eq!(killed, KILLS, "kills that landed inside a run");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A flush interval outside its range is refused before the run records anything.
#[test]
fn an_invalid_flush_interval_is_refused() {
    let dir = scratch("bad-flush");
    let protocol = dir.join("emulated-smoke.toml");
    std::fs::write(&protocol, PROTOCOL).unwrap();
    for bad in ["0.01", "61", "soon"] {
        let out = Command::new(KOVACSD)
            .args(["run", "--protocol"])
            .arg(&protocol)
            .arg("--out")
            .arg(dir.join("out"))
            .env(FLUSH_INTERVAL_ENV, bad)
            .output()
            .unwrap();
        assert!(!out.status.success(), "{bad} accepted");
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(
            stderr.contains("KOVACSD_FLUSH_INTERVAL") && stderr.contains(bad),
            "{bad}: {stderr}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}
