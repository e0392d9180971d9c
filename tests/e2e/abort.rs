//! Bounded stopping: an abort ends the run within 2 s in every step that drives the rig, for
//! every protocol kind, on the MD scene, whose long clips are minutes of compute. Each case
//! makes the clip of the step under test a minute of rig time (tens of seconds of compute),
//! waits until the camera records it, and cancels: without an abort that reaches into the
//! physics, the run would wait for the clip.

use kovacs_run::executor::{self, Outcome, RunRequest};
use kovacs_run::progress::Progress;
use kovacs_run::protocol::AnyProtocol;
use kovacs_run::target::{RigSpec, Target};
use kovacs_sim::{Scene, SimPool};
use std::sync::Arc;
use std::time::{Duration, Instant};
use tokio_util::sync::CancellationToken;

#[path = "abort_cases.rs"]
mod abort_cases;
use abort_cases::{Case, MD_SMALL, cases};

/// Whether the camera records a clip of at least 10 s in `step`.
pub fn in_long_clip(p: &Progress, step: &str) -> bool {
    p.live()
        .clip
        .is_some_and(|c| c.step == step && c.seconds >= 10.0)
}

async fn abort_case(case: &Case) -> (Duration, Outcome, usize) {
    let protocol = AnyProtocol::from_toml(&case.protocol, case.name).unwrap();
    let scene = Scene::from_toml(MD_SMALL, "md-small").unwrap();
    let spec = RigSpec::Scene(Box::new(scene.clone()));
    let target = Target::Sim(Arc::new(SimPool::new(Arc::new(scene), 2, None)));
    let file = case.name.replace(' ', "-");
    let cancel = CancellationToken::new();
    let progress = Progress::new();
    let run = {
        let (cancel, progress) = (cancel.clone(), progress.clone());
        let mcap = crate::common::temp_path(&format!("abort-{file}.mcap"));
        let output = crate::common::temp_path(&format!("abort-{file}.json"));
        async move {
            executor::execute(
                &target,
                &spec,
                &protocol,
                RunRequest {
                    id: "abort".into(),
                    mcap,
                    output,
                    cancel,
                    progress: Some(progress),
                    log_layer: None,
                    recorder: kovacs_run::recorder::RecorderOptions::default(),
                },
            )
            .await
        }
    };
    let watcher = async {
        let started = Instant::now();
        while !in_long_clip(&progress, case.step) {
            assert!(
                started.elapsed() < Duration::from_secs(120),
                "{}: never reached a long clip in {}",
                case.name,
                case.step
            );
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        // Well inside the clip.
        tokio::time::sleep(Duration::from_millis(100)).await;
        cancel.cancel();
        Instant::now()
    };
    let (report, cancelled_at) = tokio::join!(run, watcher);
    let took = cancelled_at.elapsed();
    let report = report.unwrap();
    let stops = report.recording.messages;
    (took, report.outcome, stops as usize)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_abort_ends_the_run_within_two_seconds_in_every_step_of_every_kind() {
    for case in cases() {
        let (took, outcome, messages) = abort_case(&case).await;
        assert_eq!(outcome, Outcome::Aborted, "{}", case.name);
        assert!(messages > 0, "{}: the recording is empty", case.name);
        assert!(
            took < Duration::from_secs(2),
            "{}: the run ended {took:?} after the abort",
            case.name
        );
        eprintln!("{}: aborted in {took:?}", case.name);
    }
}
