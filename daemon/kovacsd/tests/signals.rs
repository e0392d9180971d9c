//! SIGTERM, as a service manager sends it, ends `kovacsd run` within 5 s in every step that
//! drives the rig, for every protocol kind: the shakers stopped, the run recorded as
//! aborted, the recording finished. The cases (tests/e2e/abort_cases.rs) give the step under
//! test a clip of a minute of rig time on the small MD scene, tens of seconds of compute.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

#[path = "../../../tests/e2e/abort_cases.rs"]
mod abort_cases;
mod support;

use support::KOVACSD;

fn recording(dir: &Path) -> PathBuf {
    std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .expect("a recording")
}

/// The run is recorded as aborted (the recording finished), and every shaker stop it
/// recorded says stopped.
fn check_recording(name: &str, path: &Path) {
    let (mut aborted, mut stops) = (false, 0);
    for (topic, v) in support::json_messages(&std::fs::read(path).unwrap()) {
        match topic.as_str() {
            "/protocol/events" if v["event"] == "aborted" => aborted = true,
            "/shaker/status" => {
                assert_eq!(v["running"], false, "{name}: {v}");
                stops += 1;
            }
            _ => {}
        }
    }
    assert!(aborted, "{name}: the run is not marked aborted");
    assert!(stops > 0, "{name}: no shaker stop recorded");
}

#[test]
fn sigterm_ends_a_run_within_five_seconds_in_every_step_of_every_kind() {
    for case in abort_cases::cases() {
        let dir = support::scratch(&format!("signals-{}", case.name.replace(' ', "-")));
        let file = dir.join("protocol.toml");
        std::fs::write(&file, &case.protocol).unwrap();
        let scene = dir.join("scene.toml");
        std::fs::write(&scene, abort_cases::MD_SMALL).unwrap();
        let out_dir = dir.join("out");
        let mut child = Command::new(KOVACSD)
            .args(["run", "--jobs", "2", "--scene"])
            .arg(&scene)
            .arg("--protocol")
            .arg(&file)
            .arg("--out")
            .arg(&out_dir)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let (tx, rx) = mpsc::channel();
        let stderr = child.stderr.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let started = Instant::now();
        loop {
            let line = rx
                .recv_timeout(Duration::from_secs(120))
                .unwrap_or_else(|_| panic!("{}: never logged {:?}", case.name, case.log_line));
            if line.contains(case.log_line) {
                break;
            }
            assert!(started.elapsed() < Duration::from_secs(120));
        }
        // The step's minute-long clip is under way a fraction of a second after its start.
        std::thread::sleep(Duration::from_millis(1000));
        assert!(
            child.try_wait().unwrap().is_none(),
            "{}: ended before the signal",
            case.name
        );
        let sent = Instant::now();
        support::signal(&child, "TERM");
        let code = support::wait_exit(&mut child, Duration::from_secs(5));
        eprintln!("{}: exited {:?} after SIGTERM", case.name, sent.elapsed());
        assert_eq!(code.code(), Some(130), "{}: exit status", case.name);
        check_recording(case.name, &recording(&out_dir));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
