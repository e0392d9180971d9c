//! `kovacsd serve` killed with SIGKILL in the middle of a paced run: the recording it leaves is
//! recovered (by `kovacsd recover` and by the restarted daemon) into a finished MCAP file that
//! the `mcap` crate and the Python reader both read, the run is marked interrupted, and the
//! restart commands the shaker to stop.

mod support;

use std::process::Command;
use std::time::{Duration, Instant};
use support::{SMOKE, block_on, get_json, json_messages, python_reads, scratch, serve};

const TOKEN: &str = "recover-test-token";

fn ends_with_magic(bytes: &[u8]) -> bool {
    bytes.ends_with(mcap::MAGIC)
}

#[test]
fn a_killed_daemon_recovers_the_run_it_was_doing() {
    let dir = scratch("sigkill");
    let data = dir.join("data");
    let data_arg = data.to_str().unwrap();
    let args = [
        "--data", data_arg, "--token", TOKEN, "--pace", "1", "--jobs", "2",
    ];
    let mut first = serve(&args);
    let addr = first.addr;
    let id = block_on(async {
        let id = support::submit_toml(addr, TOKEN, SMOKE).await;
        // Step 1 has ended, so its boundary flushed the recording: kill after that.
        let start = Instant::now();
        loop {
            let live = get_json(addr, "/api/status").await["live"].clone();
            if live["run_id"] == id.as_str() && live["step_index"].as_u64() >= Some(2) {
                break;
            }
            assert!(
                start.elapsed() < Duration::from_secs(60),
                "step 1 did not end: {live}"
            );
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        id
    });
    first.child.kill().unwrap(); // SIGKILL
    first.child.wait().unwrap();
    drop(first);

    let run_dir = data.join("runs").join(&id);
    let record: serde_json::Value =
        serde_json::from_slice(&std::fs::read(run_dir.join("run.json")).unwrap()).unwrap();
    assert!(
        record["status"] == "running" || record["status"] == "paused",
        "{record}"
    );
    let original = std::fs::read(run_dir.join("recording.mcap")).unwrap();
    assert!(
        !ends_with_magic(&original),
        "the killed daemon did not finish the file"
    );

    // `kovacsd recover` on a copy: a finished file, the original kept beside it.
    let copy_dir = dir.join("copy");
    std::fs::create_dir_all(&copy_dir).unwrap();
    let copy = copy_dir.join("run.mcap");
    std::fs::write(&copy, &original).unwrap();
    let out = Command::new(support::KOVACSD)
        .args(["recover", "--json"])
        .arg(&copy_dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let recovered = &report["recordings"][0]["recovery"];
    assert!(recovered["messages"].as_u64().unwrap() > 0, "{report}");
    assert_eq!(
        std::fs::read(copy_dir.join("run.mcap.partial")).unwrap(),
        original,
        "the original bytes are kept"
    );
    let bytes = std::fs::read(&copy).unwrap();
    let messages = json_messages(&bytes);
    let events: Vec<&serde_json::Value> = messages
        .iter()
        .filter(|(t, _)| t == "/protocol/events")
        .map(|(_, v)| v)
        .collect();
    assert!(
        events
            .iter()
            .any(|v| v["event"] == "step-done" && v["step"] == "1-steady"),
        "everything up to the flush at the end of step 1 is there"
    );
    assert!(events.iter().any(|v| v["event"] == "interrupted"));
    python_reads(&copy);
    // A second recovery finds nothing to do.
    let again = Command::new(support::KOVACSD)
        .arg("recover")
        .arg(&copy_dir)
        .output()
        .unwrap();
    assert!(again.status.success());
    assert!(String::from_utf8_lossy(&again.stdout).contains("no unfinished recording"));

    // The restarted daemon recovers the run itself, and stops the shaker.
    let mut second = serve(&args);
    let addr = second.addr;
    block_on(async {
        let run = get_json(addr, &format!("/api/runs/{id}")).await;
        assert_eq!(run["status"], "interrupted", "{run}");
        assert!(run["error"].as_str().unwrap().contains("interrupted"));
        assert!(run["ended"].is_string());
        let stop = &run["recovery"]["shaker_stop"];
        assert_eq!(stop["accepted"], true, "{run}");
        assert_eq!(stop["running"], false, "{run}");
        let (code, bytes) = support::call(
            addr,
            "GET",
            &format!("/api/runs/{id}/recording.mcap"),
            None,
            None,
        )
        .await;
        assert_eq!(code, 200);
        let messages = json_messages(&bytes);
        assert!(
            messages
                .iter()
                .any(|(t, v)| t == "/protocol/events" && v["event"] == "interrupted")
        );
        assert!(
            messages.iter().any(|(t, v)| t == "/shaker/status"
                && v["step"] == "recovery"
                && v["accepted"] == true
                && v["running"] == false),
            "the stop commanded at the restart is recorded"
        );
        // Every job that ended before the kill reported its shaker stopped.
        assert!(
            messages
                .iter()
                .filter(|(t, v)| t == "/shaker/status" && v["step"] != "recovery")
                .all(|(_, v)| v["running"] == false)
        );
        // The daemon is free to run again.
        let next = support::submit_toml(addr, TOKEN, SMOKE).await;
        support::wait_status(
            addr,
            &next,
            &["running", "finished"],
            Duration::from_secs(30),
        )
        .await;
    });
    assert!(run_dir.join("recording.mcap.partial").exists());
    python_reads(&run_dir.join("recording.mcap"));

    // SIGTERM: the run in progress is aborted safely and the daemon exits 0.
    support::signal(&second.child, "TERM");
    let status = support::wait_exit(&mut second.child, Duration::from_secs(30));
    assert!(status.success(), "exit status after SIGTERM: {status}");
    let runs: Vec<serde_json::Value> = std::fs::read_dir(data.join("runs"))
        .unwrap()
        .map(|e| {
            serde_json::from_slice(&std::fs::read(e.unwrap().path().join("run.json")).unwrap())
                .unwrap()
        })
        .collect();
    assert!(
        runs.iter()
            .all(|r| r["status"] != "running" && r["status"] != "paused"),
        "no run is left marked running: {runs:?}"
    );
    for r in runs.iter().filter(|r| r["status"] == "aborted") {
        let file = data
            .join("runs")
            .join(r["id"].as_str().unwrap())
            .join("recording.mcap");
        let messages = json_messages(&std::fs::read(file).unwrap());
        assert!(messages.iter().any(|(_, v)| v["event"] == "aborted"));
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `kovacsd run` finds a recording an earlier run left unfinished in its output directory,
/// recovers it and stops the shaker before its own run; finished recordings stay as they are.
#[test]
fn kovacsd_run_recovers_what_an_earlier_run_left_behind() {
    let dir = scratch("run-out");
    let out = dir.join("out");
    let protocol = dir.join("smoke.toml");
    std::fs::write(&protocol, SMOKE).unwrap();
    let run = || {
        let o = Command::new(support::KOVACSD)
            .args(["run", "--jobs", "2", "--protocol"])
            .arg(&protocol)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    };
    run();
    let finished = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .unwrap();
    let whole = std::fs::read(&finished).unwrap();
    // As a kill would leave it: cut in the middle of the data.
    let cut = &whole[..whole.len() * 6 / 10];
    let torn = out.join("torn.mcap");
    std::fs::write(&torn, cut).unwrap();

    run();
    assert_eq!(
        std::fs::read(&finished).unwrap(),
        whole,
        "a finished file is left alone"
    );
    assert_eq!(std::fs::read(out.join("torn.mcap.partial")).unwrap(), cut);
    let messages = json_messages(&std::fs::read(&torn).unwrap());
    assert!(
        messages
            .iter()
            .any(|(t, v)| t == "/protocol/events" && v["event"] == "interrupted")
    );
    assert!(messages.iter().any(|(t, v)| t == "/shaker/status"
        && v["step"] == "recovery"
        && v["accepted"] == true
        && v["running"] == false));
    python_reads(&torn);
    let recordings = std::fs::read_dir(&out)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "mcap")
        })
        .count();
    assert_eq!(recordings, 3, "two runs and the recovered file");
    let _ = std::fs::remove_dir_all(&dir);
}

const LAB_EMULATED: &str = include_str!("../../../deploy/lab-emulated.toml");

/// The same crash on the lab rig, through the real drivers against `kovacsd emulate`: the
/// restarted daemon reconnects, and the stop it commands reaches the Modbus controller, which
/// reports itself stopped.
#[test]
fn a_killed_daemon_on_the_lab_rig_stops_the_shaker_at_restart() {
    let dir = scratch("lab");
    let template = dir.join("template.toml");
    let mut text = LAB_EMULATED.replace(
        "/tmp/kovacs-emulated-trigger",
        &dir.join("trigger").display().to_string(),
    );
    for port in [":15020", ":15021", ":15025", ":15026"] {
        text = text.replace(port, ":0");
    }
    std::fs::write(&template, text).unwrap();
    let rig = dir.join("rig.toml");
    let emulator = Command::new(support::KOVACSD)
        .args(["emulate", "--rig"])
        .arg(&template)
        .arg("--rig-out")
        .arg(&rig)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let emulator = support::Reaped(emulator);
    let start = Instant::now();
    while !rig.exists() {
        assert!(start.elapsed() < Duration::from_secs(30), "no emulators");
        std::thread::sleep(Duration::from_millis(20));
    }
    let data = dir.join("data");
    let args = [
        "--rig",
        rig.to_str().unwrap(),
        "--data",
        data.to_str().unwrap(),
        "--token",
        TOKEN,
    ];
    let mut first = serve(&args);
    let addr = first.addr;
    let id = block_on(async {
        let status = get_json(addr, "/api/status").await;
        assert_eq!(status["rig"]["kind"], "lab");
        assert_eq!(status["rig"]["name"], "lab-emulated");
        assert!(
            status["rig"]["instruments"]
                .as_array()
                .unwrap()
                .iter()
                .all(|i| i["healthy"] == true)
        );
        let id = support::submit_toml(addr, TOKEN, SMOKE).await;
        let start = Instant::now();
        loop {
            let live = get_json(addr, "/api/status").await["live"].clone();
            if live["step_index"].as_u64() >= Some(2) && live["gamma_setpoint"].is_number() {
                break;
            }
            assert!(start.elapsed() < Duration::from_secs(60), "{live}");
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        id
    });
    first.child.kill().unwrap();
    first.child.wait().unwrap();
    drop(first);

    let second = serve(&args);
    block_on(async {
        let run = get_json(second.addr, &format!("/api/runs/{id}")).await;
        assert_eq!(run["status"], "interrupted", "{run}");
        let stop = &run["recovery"]["shaker_stop"];
        assert_eq!(stop["rig"], "lab-emulated");
        assert_eq!(stop["accepted"], true, "{run}");
        assert_eq!(stop["running"], false, "{run}");
    });
    python_reads(&data.join("runs").join(&id).join("recording.mcap"));
    drop(second);
    drop(emulator);
    let _ = std::fs::remove_dir_all(&dir);
}
