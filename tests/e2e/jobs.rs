//! Every protocol kind gives the same bits for any number of rigs at once: a step-down and a
//! manifold protocol through the one executor with `--jobs` 1, 2 and 4, on the kinetic scene
//! with the frame noise of tracking (so that every realization differs and an average in
//! another order would round differently).

use super::common::{block_on, temp_path};
use kovacs_run::executor::{Outcome, RunRequest, execute};
use kovacs_run::{AnyProtocol, AnyResults, RigSpec, Target};
use kovacs_sim::Scene;
use std::path::{Path, PathBuf};
use tokio_util::sync::CancellationToken;

/// The smoke step-down protocol with three realizations per curve and longer steady averages.
fn step_down() -> String {
    include_str!("../../protocols/stepdown-smoke.toml")
        .replace("realizations = 2", "realizations = 3")
        .replace("average = 0.2", "average = 0.3")
}

fn manifold() -> String {
    step_down()
        .replace("\"step-down\"", "\"manifold\"")
        .replace("stepdown-smoke", "manifold-smoke")
        .replace(
            "[collapse]\nskip = 0.02\nfloor = 0.05\nnoise_z = 3.0",
            "[transient]\nskip = 0.02\nbins = 20",
        )
}

fn scene() -> Scene {
    Scene::load(
        &Path::new(env!("CARGO_MANIFEST_DIR")).join("../sim-backend/scenes/kinetic-tracked.toml"),
    )
    .unwrap()
}

/// `results.json` with the recording's path left out (it names the run's folder), and every
/// message of the recording as (topic, log time, payload), in a fixed order: parallel rigs
/// interleave their messages in the file, but must not change one of them.
fn run(scene: &Scene, text: &str, jobs: usize) -> (serde_json::Value, Vec<(String, u64, Vec<u8>)>) {
    let protocol = AnyProtocol::from_toml(text, "jobs-test").unwrap();
    let rig = RigSpec::Scene(Box::new(scene.clone()));
    let dir: PathBuf = temp_path(&format!("jobs-{}-{jobs}", protocol.name()));
    std::fs::create_dir_all(&dir).unwrap();
    let report = block_on(async {
        let target = Target::connect(&rig, jobs, None).await.unwrap();
        execute(
            &target,
            &rig,
            &protocol,
            RunRequest {
                id: "jobs".into(),
                mcap: dir.join("run.mcap"),
                output: dir.join("results.json"),
                cancel: CancellationToken::new(),
                progress: None,
                log_layer: None,
                recorder: kovacs_run::recorder::RecorderOptions::default(),
            },
        )
        .await
        .unwrap()
    });
    assert_eq!(report.outcome, Outcome::Finished, "{:?}", report.error);
    let text = std::fs::read_to_string(dir.join("results.json")).unwrap();
    // Typed results read back to the same file.
    let typed = AnyResults::from_json(&text).unwrap();
    assert_eq!(typed.kind(), protocol.kind());
    let again = serde_json::to_string_pretty(&typed).unwrap();
    if again != text {
        let (a, b): (serde_json::Value, serde_json::Value) = (
            serde_json::from_str(&again).unwrap(),
            serde_json::from_str(&text).unwrap(),
        );
        panic!(
            "typed results differ from the file: {}",
            first_difference(&a, &b, "")
        );
    }
    let mut results: serde_json::Value = serde_json::from_str(&text).unwrap();
    results["mcap"] = serde_json::Value::Null;
    let bytes = std::fs::read(dir.join("run.mcap")).unwrap();
    let mut messages: Vec<(String, u64, Vec<u8>)> = mcap::MessageStream::new(&bytes)
        .unwrap()
        .map(|m| {
            let m = m.unwrap();
            let mut data = m.data.into_owned();
            if m.channel.topic == "/analysis/results" {
                // The results name their recording, as results.json does.
                let mut v: serde_json::Value = serde_json::from_slice(&data).unwrap();
                v["mcap"] = serde_json::Value::Null;
                data = serde_json::to_vec(&v).unwrap();
            }
            // The rig time: log times are the recorder's run clock, which no two runs share.
            (m.channel.topic.clone(), m.publish_time, data)
        })
        .collect();
    messages.sort();
    let _ = std::fs::remove_dir_all(&dir);
    (results, messages)
}

/// Runs `text` with 1, 2 and 4 rigs at once; `kind`: the results' `kind` (a Kovacs run's
/// results carry none). Returns the messages of the run on one rig.
fn same_bits_for_any_jobs(
    scene: &Scene,
    text: &str,
    kind: Option<&str>,
) -> Vec<(String, u64, Vec<u8>)> {
    let (one, one_messages) = run(scene, text, 1);
    assert_eq!(one["kind"].as_str(), kind, "{one}");
    for jobs in [2, 4] {
        let (other, other_messages) = run(scene, text, jobs);
        assert!(
            one == other,
            "results.json differs between --jobs 1 and {jobs}"
        );
        assert_eq!(one_messages.len(), other_messages.len());
        assert!(
            one_messages == other_messages,
            "the recordings' messages differ between --jobs 1 and {jobs}"
        );
    }
    one_messages
}

#[test]
fn a_step_down_gives_the_same_bits_for_any_jobs() {
    same_bits_for_any_jobs(&scene(), &step_down(), Some("step-down"));
}

#[test]
fn a_manifold_gives_the_same_bits_for_any_jobs() {
    same_bits_for_any_jobs(&scene(), &manifold(), Some("manifold"));
}

/// Layers branched from steady trajectories (the MD scene's `[branching]`): every recording
/// starts from the branch its index names, so any number of rigs at once gives the same bits;
/// each recording starts at once from its prepared layer, and the steady jobs still prepare
/// theirs from rest and detect it.
#[test]
fn branched_md_realizations_give_the_same_bits_for_any_jobs() {
    let text = format!(
        "{}\n[branching]\nchain = 2\nspacing_factor = 1.0\npilot_cycles = 64\n",
        include_str!("../../sim-backend/scenes/md-small.toml")
    );
    let scene = Scene::from_toml(&text, "md-small-branched").unwrap();
    let protocol = include_str!("md_smoke.toml").replace("realizations = 2", "realizations = 3");
    let messages = same_bits_for_any_jobs(&scene, &protocol, None);
    let mut events = std::collections::BTreeMap::<(String, String), usize>::new();
    for (topic, _, data) in &messages {
        if topic == "/protocol/events" {
            let v: serde_json::Value = serde_json::from_slice(data).unwrap();
            if let (Some(step), Some(event)) = (v["step"].as_str(), v["event"].as_str()) {
                *events.entry((step.into(), event.into())).or_default() += 1;
            }
        }
    }
    let count = |step: &str, event: &str| events.get(&(step.into(), event.into())).copied();
    // Three relaxations and three Kovacs runs from prepared layers, none detected.
    assert_eq!(count("3-relaxation", "prepared"), Some(3), "{events:?}");
    assert_eq!(count("5-kovacs", "prepared"), Some(3), "{events:?}");
    assert_eq!(count("3-relaxation", "steady"), None, "{events:?}");
    assert_eq!(count("5-kovacs", "steady"), None, "{events:?}");
    // Steps 1 and 2 (T_0, T_s, T_s*): detected from rest.
    assert!(
        count("1-steady", "steady").is_some_and(|n| n >= 2),
        "{events:?}"
    );
    assert!(count("2-steady-gamma_w", "steady").is_some(), "{events:?}");
}

/// Where two JSON documents first differ, as a path.
fn first_difference(a: &serde_json::Value, b: &serde_json::Value, at: &str) -> String {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            for k in x.keys().chain(y.keys()) {
                match (x.get(k), y.get(k)) {
                    (Some(p), Some(q)) if p != q => {
                        return first_difference(p, q, &format!("{at}.{k}"));
                    }
                    (Some(_), Some(_)) => {}
                    _ => return format!("{at}.{k} is only on one side"),
                }
            }
            format!("{at}: key order")
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => {
            let i = x.iter().zip(y).position(|(p, q)| p != q).unwrap_or(0);
            first_difference(&x[i], &y[i], &format!("{at}[{i}]"))
        }
        _ => format!(
            "{at}: {} against {}",
            a.to_string().chars().take(80).collect::<String>(),
            b.to_string().chars().take(80).collect::<String>()
        ),
    }
}
