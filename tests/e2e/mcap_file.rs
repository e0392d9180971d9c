//! The run's MCAP file, read back by the `mcap` crate and by an independent reader.

use crate::common::small_run;
use std::collections::BTreeMap;

fn topic_counts(bytes: &[u8]) -> BTreeMap<String, u64> {
    let mut counts = BTreeMap::new();
    for m in mcap::MessageStream::new(bytes).unwrap() {
        let m = m.unwrap();
        *counts.entry(m.channel.topic.clone()).or_insert(0) += 1;
    }
    counts
}

#[test]
fn the_recording_holds_every_topic_and_is_read_whole() {
    let run = small_run();
    let bytes = std::fs::read(&run.mcap).unwrap();
    let counts = topic_counts(&bytes);
    for topic in [
        "/protocol/events",
        "/shaker/command",
        "/shaker/status",
        "/accel",
        "/scope/drive",
        "/scope/trigger",
        "/camera/frames",
        "/analysis/curves",
        "/analysis/results",
    ] {
        assert!(
            counts.get(topic).copied().unwrap_or(0) > 0,
            "{topic} missing: {counts:?}"
        );
    }
    // One drive trace per recorded switch run: the relaxations and the Kovacs runs.
    let n = u64::from(run.protocol.realizations);
    let runs = n + n * run.protocol.gamma_w.len() as u64;
    assert_eq!(counts["/scope/drive"], runs);
    assert_eq!(counts["/scope/trigger"], runs);
    // Every job ends with its shaker stopped, and says so.
    let jobs = 2 + run.protocol.gamma_w.len() as u64 + runs;
    assert_eq!(counts["/shaker/status"], jobs);
    let summary = mcap::Summary::read(&bytes)
        .unwrap()
        .expect("a finished file has a summary");
    let stats = summary.stats.expect("statistics");
    assert_eq!(stats.message_count, counts.values().sum::<u64>());
    assert!(
        summary
            .attachment_indexes
            .iter()
            .any(|a| a.name == "protocol.toml")
    );
    assert!(
        summary
            .attachment_indexes
            .iter()
            .any(|a| a.name == "scene.toml")
    );
}

#[test]
fn every_shaker_ends_stopped() {
    let run = small_run();
    let bytes = std::fs::read(&run.mcap).unwrap();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == "/shaker/status" {
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            assert_eq!(v["running"], false, "{v}");
        }
    }
}

/// Runs `script` (in scripts/) with the project's Python on the small run's recording and
/// `args`, failing on its failure (see [`crate::common::python_check`]).
fn check_with_python(script: &str, args: &[&str]) {
    crate::common::python_check(script, &small_run().mcap, args);
}

/// The Python `mcap` package, an implementation independent of the Rust crate, reads the file
/// whole.
#[test]
fn an_independent_reader_reads_the_file_whole() {
    check_with_python(
        "check_mcap.py",
        &[
            "--expect-topic",
            "/camera/frames",
            "--expect-topic",
            "/scope/drive",
        ],
    );
}

/// The layout rules, checked by independent readers (`scripts/check_recording_layout.py`:
/// Python's `mcap`, `jsonschema` and `mcap-ros2-support`): every JSON message an object that
/// its channel's schema accepts, log times that never decrease within a channel in file
/// order, index records under a fifth of the file, and every `cdr` message decodable.
#[test]
fn the_recording_is_laid_out_for_foxglove() {
    check_with_python(
        "check_recording_layout.py",
        &[
            "--require-topic",
            "/camera/frames",
            "--require-topic",
            "/analysis/results",
            "--decode-ros2",
        ],
    );
}
