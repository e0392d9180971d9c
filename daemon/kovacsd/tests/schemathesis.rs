//! The API against its own description: schemathesis (scripts/requirements-test.txt) reads
//! `/api/openapi.json` from a running `kovacsd serve` and sends what the document allows and
//! what it does not, with every check on (`--checks all`): status codes, content types,
//! headers and bodies must be as documented, valid requests accepted, invalid ones refused,
//! control refused without the token. Any failure fails the test.
//!
//! One finished run (the cheap step-down protocol) is made first and its id given to
//! schemathesis, so that the run's record, results, recording, curves and table are checked
//! against their schemas with real data, and control on a finished run must answer 409.
//! Bounded to stay cheap: a few examples per operation, a fixed seed, one job.

mod support;

use std::process::Command;
use std::time::{Duration, Instant};
use support::{block_on, scratch, serve, submit_toml, wait_status};

const TOKEN: &str = "schemathesis-test-token";
const STEP_DOWN: &str = include_str!("../../../protocols/stepdown-smoke.toml");

/// Where the document cannot say all the server checks. A protocol file's text is a string
/// in JSON Schema, but whether it is a valid protocol only the protocol parser knows: a
/// well-formed request with a string that is not a protocol is rightly a 400. `RUN_ID` is
/// replaced by the finished run's id.
const CONFIG: &str = r#"
[parameters]
"path.id" = "RUN_ID"

[[operations]]
include-path = "/api/runs"
include-method = "POST"

[operations.checks.positive_data_acceptance]
expected-statuses = ["2xx", "400", "401", "403", "404", "409", "429"]
"#;

fn python() -> Option<String> {
    match std::env::var("KOVACS_PYTHON") {
        Ok(p) => Some(p),
        Err(_) if std::env::var_os("CI").is_some() => {
            panic!("KOVACS_PYTHON is not set: run the tests through scripts/test")
        }
        Err(_) => {
            eprintln!("skipped schemathesis: KOVACS_PYTHON not set (scripts/test sets it)");
            None
        }
    }
}

#[test]
fn the_api_passes_schemathesis_with_every_check() {
    let Some(python) = python() else { return };
    let dir = scratch("schemathesis");
    let protocols = dir.join("protocols");
    std::fs::create_dir_all(&protocols).unwrap();
    std::fs::write(protocols.join("stepdown-smoke.toml"), STEP_DOWN).unwrap();
    let served = serve(&[
        "--data",
        dir.join("data").to_str().unwrap(),
        "--token",
        TOKEN,
        "--protocol-dir",
        protocols.to_str().unwrap(),
        "--jobs",
        "1",
        "--queue-cap",
        "5",
        "--pace",
        "0",
    ]);
    let addr = served.addr;
    let id = block_on(async {
        let id = submit_toml(addr, TOKEN, STEP_DOWN).await;
        wait_status(addr, &id, &["finished"], Duration::from_secs(120)).await;
        id
    });
    let config = dir.join("schemathesis.toml");
    std::fs::write(&config, CONFIG.replace("RUN_ID", &id)).unwrap();
    let base = format!("http://{addr}");
    let started = Instant::now();
    let out = Command::new(python)
        .current_dir(&dir)
        .args(["-m", "schemathesis.cli", "--config-file"])
        .arg(&config)
        .args(["run", &format!("{base}/api/openapi.json"), "--url", &base])
        .args(["--checks", "all"])
        .args(["--header", &format!("Authorization: Bearer {TOKEN}")])
        .args(["--max-examples", "25", "--seed", "20261218"])
        .args(["--workers", "1", "--generation-database", "none"])
        .args(["--request-timeout", "10", "--no-color"])
        // The event stream never ends by design; its answer is checked in api.rs and load.rs.
        .args(["--exclude-path", "/api/events"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!("schemathesis took {:.1?}", started.elapsed());
    let summary: Vec<&str> = stdout.lines().rev().take(12).collect();
    for line in summary.into_iter().rev() {
        eprintln!("{line}");
    }
    assert!(
        out.status.success(),
        "schemathesis found failures:\n{stdout}\n{stderr}"
    );
    // It ran and tested operations, rather than stopping early with nothing to do.
    assert!(stdout.contains("passed"), "{stdout}\n{stderr}");
    drop(served);
    let _ = std::fs::remove_dir_all(&dir);
}
