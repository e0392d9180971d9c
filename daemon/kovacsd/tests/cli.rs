//! The `kovacsd` binary from the outside: refusals of bad input before anything runs, the
//! theory command, and an interrupted run.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

const KOVACSD: &str = env!("CARGO_BIN_EXE_kovacsd");
const PAPER: &str = include_str!("../../../protocols/paper-simulation.toml");

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("kovacsd-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn mcap_files(dir: &Path) -> Vec<PathBuf> {
    std::fs::read_dir(dir)
        .map(|d| {
            d.filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
                .collect()
        })
        .unwrap_or_default()
}

/// Runs `kovacsd run` on a protocol text; returns (success, stderr, output dir).
fn run_protocol(name: &str, text: &str) -> (bool, String, PathBuf) {
    let dir = scratch(name);
    let file = dir.join("protocol.toml");
    std::fs::write(&file, text).unwrap();
    let out_dir = dir.join("out");
    let out = Command::new(KOVACSD)
        .args(["run", "--protocol"])
        .arg(&file)
        .arg("--out")
        .arg(&out_dir)
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
        out_dir,
    )
}

fn assert_refused(name: &str, text: &str, field: &str) {
    let (ok, stderr, out_dir) = run_protocol(name, text);
    assert!(!ok, "{name}: accepted");
    assert!(
        stderr.contains(field),
        "{name}: message does not name {field}: {stderr}"
    );
    assert!(
        mcap_files(&out_dir).is_empty(),
        "{name}: a recording was started for a refused protocol"
    );
}

#[test]
fn bad_protocols_are_refused_before_anything_runs() {
    assert_refused(
        "unknown-key",
        &PAPER.replace("seed = 1", "seed = 1\nspeed = 2"),
        "speed",
    );
    assert_refused(
        "negative-gamma",
        &PAPER.replace("gamma_s = 5.0", "gamma_s = -5.0"),
        "gamma_s",
    );
    assert_refused(
        "non-finite-gamma",
        &PAPER.replace("gamma_0 = 12.5", "gamma_0 = nan"),
        "gamma_0",
    );
    assert_refused(
        "empty-gamma-w",
        &PAPER.replace("[11.5, 10.5, 9.5, 8.5, 7.5, 6.5, 5.5]", "[]"),
        "gamma_w",
    );
    assert_refused(
        "gamma-w-outside",
        &PAPER.replace("6.5, 5.5]", "6.5, 4.0]"),
        "gamma_w[6]",
    );
    // Numbers past their documented range (docs/PROTOCOLS.md), each of which once took a
    // daemon down or never ended.
    for (name, from, to, field) in [
        (
            "a-billion-realizations",
            "realizations = 100 ",
            "realizations = 1000000000 ",
            "`realizations`",
        ),
        (
            "giga-fps",
            "camera_fps = 1000.0",
            "camera_fps = 1e9",
            "`camera_fps`",
        ),
        (
            "huge-fps",
            "camera_fps = 1000.0",
            "camera_fps = 1e308",
            "`camera_fps`",
        ),
        (
            "endless-window",
            "window = 0.1 ",
            "window = 1e308 ",
            "`steady.window`",
        ),
        (
            "endless-wait",
            "max_wait = 60.0",
            "max_wait = 1e308",
            "`steady.max_wait`",
        ),
        (
            "endless-record",
            "record = 2.5 ",
            "record = 1e308 ",
            "record`",
        ),
        (
            "long-name",
            "name = \"paper-simulation\"",
            &format!("name = \"{}\"", "x".repeat(240)),
            "`name`",
        ),
    ] {
        let text = PAPER.replace(from, to);
        assert_ne!(text, PAPER, "{name}: {from:?} not in the protocol");
        assert_refused(name, &text, field);
    }
}

#[test]
fn a_run_over_the_budget_is_refused_naming_the_field() {
    let dir = scratch("budget");
    let out_dir = dir.join("out");
    let out = Command::new(KOVACSD)
        .args(["run", "--max-rig-hours", "0.5", "--out"])
        .arg(&out_dir)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "accepted: {stderr}");
    assert!(
        stderr.contains("`realizations`") && stderr.contains("per curve fit"),
        "{stderr}"
    );
    assert!(mcap_files(&out_dir).is_empty());
    let out = Command::new(KOVACSD)
        .args(["run", "--max-memory-gib", "0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--max-memory-gib"));
}

#[test]
fn a_missing_protocol_file_is_named() {
    let out = Command::new(KOVACSD)
        .args(["run", "--protocol", "/nonexistent/p.toml"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/p.toml"));
}

#[test]
fn theory_prints_the_closed_forms() {
    let out = Command::new(KOVACSD)
        .args(["theory", "--alpha", "0.95", "--eps", "1", "--json"])
        .output()
        .unwrap();
    assert!(out.status.success());
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // r = (12 (1 - alpha)/eps^2 + 5 alpha - 1) / (3 alpha + 1).
    let r = (12.0 * 0.05 + 5.0 * 0.95 - 1.0) / (3.0 * 0.95 + 1.0);
    assert!((v["r"].as_f64().unwrap() / r - 1.0).abs() < 1e-12, "{v}");
    let (l1, l2) = (
        v["lambda1"].as_f64().unwrap(),
        v["lambda2"].as_f64().unwrap(),
    );
    assert!(l2 < l1 && l1 < 0.0);
    let s_min = (l2 / l1).ln() / (l1 - l2);
    assert!((v["s_min"].as_f64().unwrap() / s_min - 1.0).abs() < 1e-12);
    let bad = Command::new(KOVACSD)
        .args(["theory", "--alpha", "1.5"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("alpha"));
}

/// Ctrl-C in the middle of a run: the shaker of every rig ends stopped, the run is marked
/// aborted, and the MCAP file is finished and readable.
#[test]
fn an_interrupted_run_leaves_a_readable_file_and_stopped_shakers() {
    let dir = scratch("sigint");
    let out_dir = dir.join("out");
    let file = dir.join("protocol.toml");
    std::fs::write(
        &file,
        PAPER.replace("realizations = 100", "realizations = 4"),
    )
    .unwrap();
    let mut child = Command::new(KOVACSD)
        .args(["run", "--pace", "1", "--jobs", "2", "--protocol"])
        .arg(&file)
        .arg("--out")
        .arg(&out_dir)
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Wait until the run is under way: the recording exists.
    let start = Instant::now();
    while mcap_files(&out_dir).is_empty() {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "no recording started"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(1500));
    let status = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
    let deadline = Instant::now() + Duration::from_secs(30);
    let code = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            Instant::now() < deadline,
            "kovacsd did not stop after SIGINT"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(code.code(), Some(130), "exit status of an aborted run");
    assert!(
        !out_dir.join("results.json").exists(),
        "no results for an aborted run"
    );
    let path = mcap_files(&out_dir).pop().unwrap();
    let bytes = std::fs::read(&path).unwrap();
    let summary = mcap::Summary::read(&bytes).unwrap();
    assert!(summary.is_some(), "the recording was finished");
    let mut aborted = false;
    let mut stops = 0;
    let mut commands = std::collections::BTreeSet::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let v: serde_json::Value = match m.channel.message_encoding.as_str() {
            "json" => serde_json::from_slice(&m.data).unwrap(),
            _ => continue,
        };
        match m.channel.topic.as_str() {
            "/protocol/events" if v["event"] == "aborted" => aborted = true,
            "/shaker/status" => {
                assert_eq!(v["running"], false, "{v}");
                stops += 1;
            }
            "/shaker/command" => {
                commands.insert((v["step"].to_string(), v["realization"].to_string()));
            }
            _ => {}
        }
    }
    assert!(aborted, "the run is marked aborted");
    // Every rig that was driven reported its shaker stopped.
    assert!(
        stops >= commands.len() && stops > 0,
        "{stops} stops for {} rigs",
        commands.len()
    );
}

const LAB_EMULATED: &str = include_str!("../../../deploy/lab-emulated.toml");

const SMOKE: &str = include_str!("../../../protocols/emulated-smoke.toml");

#[test]
fn a_bad_rig_config_is_refused_at_start() {
    let dir = scratch("bad-rig");
    for (name, text, field) in [
        (
            "driver",
            LAB_EMULATED.replace("driver = \"labjack\"", "driver = \"ni-daq\""),
            "ni-daq",
        ),
        (
            "address",
            LAB_EMULATED.replace("address = \"127.0.0.1:15020\"\n", ""),
            "shaker.address",
        ),
        (
            "limit",
            LAB_EMULATED.replace("max_gamma = 20.0", "max_gamma = 40.0"),
            "shaker.limits.max_gamma",
        ),
    ] {
        let file = dir.join(format!("{name}.toml"));
        std::fs::write(&file, text).unwrap();
        let out_dir = dir.join(format!("out-{name}"));
        let out = Command::new(KOVACSD)
            .args(["run", "--rig"])
            .arg(&file)
            .arg("--out")
            .arg(&out_dir)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{name}: accepted");
        assert!(
            stderr.contains(field),
            "{name}: does not name {field}: {stderr}"
        );
        assert!(
            mcap_files(&out_dir).is_empty(),
            "{name}: a recording was started"
        );
    }
}

/// `kovacsd emulate` serves the simulated rig; `kovacsd run --rig` runs the protocol through
/// the real drivers against it, as it would in the lab.
#[test]
fn run_through_the_drivers_against_kovacsd_emulate() {
    let dir = scratch("emulate");
    let template = dir.join("template.toml");
    std::fs::write(
        &template,
        LAB_EMULATED
            .replace(":15020", ":0")
            .replace(":15021", ":0")
            .replace(":15025", ":0")
            .replace(":15026", ":0")
            .replace(
                "/tmp/kovacs-emulated-trigger",
                &dir.join("trigger").display().to_string(),
            ),
    )
    .unwrap();
    let rig = dir.join("rig.toml");
    let mut emulator = Command::new(KOVACSD)
        .args(["emulate", "--rig"])
        .arg(&template)
        .arg("--rig-out")
        .arg(&rig)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let start = Instant::now();
    while !rig.exists() {
        assert!(
            start.elapsed() < Duration::from_secs(30),
            "the emulators did not start"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    let protocol = dir.join("tiny.toml");
    std::fs::write(&protocol, SMOKE).unwrap();
    let out_dir = dir.join("out");
    let out = Command::new(KOVACSD)
        .args(["run", "--rig"])
        .arg(&rig)
        .arg("--protocol")
        .arg(&protocol)
        .arg("--out")
        .arg(&out_dir)
        .output()
        .unwrap();
    let _ = Command::new("kill")
        .args(["-INT", &emulator.id().to_string()])
        .status();
    let _ = emulator.wait();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let results: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out_dir.join("results.json")).unwrap()).unwrap();
    let k = &results["kovacs"][0];
    assert!(k["H_min"].as_f64().unwrap() < 0.0, "{k}");
    assert_eq!(results["scene"], "lab-emulated");
}

#[test]
fn a_bad_scene_is_refused_before_anything_runs() {
    let dir = scratch("bad-scene");
    let scene = include_str!("../../../sim-backend/scenes/kinetic.toml");
    for (name, text, field) in [
        (
            "alpha",
            scene.replace("alpha = 0.95", "alpha = 1.5"),
            "alpha",
        ),
        (
            "unknown",
            scene.replace("[camera]", "[camera]\nexposure = 1e-4"),
            "exposure",
        ),
        (
            "noise",
            scene.replace("noise = 0.002", "noise = -0.002"),
            "scope.noise",
        ),
    ] {
        let file = dir.join(format!("{name}.toml"));
        std::fs::write(&file, text).unwrap();
        let out_dir = dir.join(format!("out-{name}"));
        let out = Command::new(KOVACSD)
            .args(["run", "--scene"])
            .arg(&file)
            .arg("--out")
            .arg(&out_dir)
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{name}: accepted");
        assert!(
            stderr.contains(field),
            "{name}: does not name {field}: {stderr}"
        );
        assert!(
            mcap_files(&out_dir).is_empty(),
            "{name}: a recording was started"
        );
    }
}

/// A reader that goes away (`kovacsd inspect FILE | head -1`) ends the command quietly, with
/// success: the pipe's read end is closed before the command writes at all.
#[test]
fn printing_to_a_closed_pipe_ends_quietly() {
    let (ok, _, dir) = run_protocol(
        "pipe",
        &PAPER.replace("realizations = 100", "realizations = 2"),
    );
    assert!(ok);
    let mcap = mcap_files(&dir).pop().expect("a recording");
    for args in [
        vec!["theory".into()],
        vec!["inspect".into(), mcap.display().to_string()],
    ] {
        let (reader, writer) = std::io::pipe().unwrap();
        drop(reader);
        let out = Command::new(KOVACSD)
            .args(&args)
            .stdout(writer)
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
            .wait_with_output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{args:?}: {:?} {stderr}", out.status);
        assert!(!stderr.contains("panicked"), "{args:?}: {stderr}");
    }
}

/// Away from a terminal (CI logs), `kovacsd run` reports its progress in plain lines with the
/// realizations done and the time left; `--quiet` silences them.
#[test]
fn progress_is_reported_in_lines_and_silenced_by_quiet() {
    let scene = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../sim-backend/scenes/md-small.toml"
    );
    let protocol = concat!(env!("CARGO_MANIFEST_DIR"), "/../../protocols/md-smoke.toml");
    let run = |extra: &[&str]| {
        let dir = scratch(&format!("progress{}", extra.len()));
        let out = Command::new(KOVACSD)
            .args([
                "run",
                "--jobs",
                "2",
                "--scene",
                scene,
                "--protocol",
                protocol,
            ])
            .args(["--progress-every", "0.1"])
            .args(extra)
            .arg("--out")
            .arg(dir.join("out"))
            .output()
            .unwrap();
        assert!(out.status.success());
        String::from_utf8_lossy(&out.stderr).to_string()
    };
    let stderr = run(&[]);
    let lines: Vec<&str> = stderr
        .lines()
        .filter(|l| l.contains("progress: "))
        .collect();
    assert!(!lines.is_empty(), "no progress lines:\n{stderr}");
    assert!(
        lines
            .iter()
            .any(|l| l.contains("realizations") && l.contains("ETA")),
        "{lines:?}"
    );
    assert!(stderr.contains("estimate: 7 realizations"), "{stderr}");
    let quiet = run(&["--quiet"]);
    assert!(!quiet.contains("progress: "), "{quiet}");
    let out = Command::new(KOVACSD)
        .args(["run", "--progress-every", "0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--progress-every"));
}

/// Every number `kovacsd serve` takes is checked before it serves, on the command line and in
/// the config file alike, and the refusal names the option.
#[test]
fn serve_options_out_of_range_are_refused_by_name() {
    let dir = scratch("serve-ranges");
    let config = dir.join("serve.toml");
    std::fs::write(&config, "queue_cap = 5000\n").unwrap();
    let data = dir.join("data");
    let cases: [(&[&str], &str); 6] = [
        (&["--jobs", "0"], "--jobs"),
        (&["--queue-cap", "0"], "--queue-cap"),
        (&["--header-timeout", "301"], "--header-timeout"),
        (&["--body-timeout", "0"], "--body-timeout"),
        (&["--allowed-host", "http://rig.lab/"], "allowed_hosts"),
        (&["--config", config.to_str().unwrap()], "queue_cap"),
    ];
    for (args, option) in cases {
        let out = Command::new(KOVACSD)
            .args(["serve", "--bind", "127.0.0.1:0", "--data"])
            .arg(&data)
            .args(args)
            .stdin(Stdio::null())
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?}: it served");
        assert!(stderr.contains(option), "{args:?}: {stderr}");
        assert!(
            !String::from_utf8_lossy(&out.stdout).contains("listening"),
            "{args:?}"
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// `md steady --seeds` on the small MD scene: every seed reported, the ensemble line and the
/// chi^2 of the seeds, as JSON too; a seed count out of range refused before anything runs.
#[test]
fn md_steady_reports_an_ensemble_of_seeds() {
    let scene = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../sim-backend/scenes/md-small.toml"
    );
    let args = [
        "md",
        "steady",
        "--scene",
        scene,
        "--gamma",
        "12.5",
        "--cycles",
        "64",
        "--seeds",
        "3",
        "--threads",
        "2",
    ];
    let out = Command::new(KOVACSD).args(args).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for row in ["   1  ", "   2  ", "   3  ", "ensemble", "chi^2/dof"] {
        assert!(text.contains(row), "no {row:?} in:\n{text}");
    }
    let out = Command::new(KOVACSD)
        .args(args)
        .arg("--json")
        .output()
        .unwrap();
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["seeds"], serde_json::json!([1, 2, 3]));
    assert_eq!(v["members"].as_array().unwrap().len(), 3);
    let t: Vec<f64> = (0..3)
        .map(|i| v["members"][i]["si"]["T"]["value"].as_f64().unwrap())
        .collect();
    let mean = t.iter().sum::<f64>() / 3.0;
    assert!((v["si"]["T"]["value"].as_f64().unwrap() / mean - 1.0).abs() < 1e-12);
    assert!(v["si"]["T"]["tau"].as_f64().unwrap() >= 0.5);

    let out = Command::new(KOVACSD)
        .args(["md", "steady", "--gamma", "5", "--seeds", "0"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--seeds"));
}

/// `md bench` reports the settings it ran with (skin, vector width, steps per rebuild) and the
/// f32 storage experiment runs; a skin out of range, and f32 storage over several seeds of
/// `md steady`, are refused by name before anything runs.
#[test]
fn md_bench_reports_its_settings_and_refuses_bad_ones() {
    let bench = |extra: &[&str]| {
        Command::new(KOVACSD)
            .args([
                "md",
                "bench",
                "--n",
                "600",
                "--steps",
                "400",
                "--warmup-cycles",
                "1",
            ])
            .args(["-q", "--json"])
            .args(extra)
            .output()
            .unwrap()
    };
    let out = bench(&[
        "--skin",
        "0.2",
        "--baseline-vectors",
        "--storage",
        "f32-positions",
    ]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_str(text.trim()).unwrap();
    assert_eq!(v["skin"].as_f64(), Some(0.2));
    assert_eq!(v["avx512"].as_bool(), Some(false));
    let per_rebuild = v["steps_per_rebuild"].as_f64().unwrap();
    assert!((1.0..=400.0).contains(&per_rebuild), "{per_rebuild}");
    assert!(v["atom_steps_per_second"].as_f64().unwrap() > 0.0);

    let out = bench(&["--skin", "1.5"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("skin_over_sigma"));

    let out = Command::new(KOVACSD)
        .args([
            "md",
            "steady",
            "--gamma",
            "5",
            "--seeds",
            "2",
            "--storage",
            "f32-state",
        ])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--storage"));
}
