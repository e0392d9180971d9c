//! The protocol end to end through the lab's real drivers (Modbus controller and DAQ, SCPI
//! scope, serial trigger box, frame link) against the simulated rig served by the emulators,
//! in real time.

use crate::common::{recorder, temp_path};
use kovacs_daemon::emulate;
use kovacs_daemon::protocol::{Ctx, Protocol, run_kovacs};
use kovacs_drivers::lab::{Lab, RigConfig, SingleRig, connect};
use kovacs_sim::Scene;
use std::sync::Arc;
use tokio_util::sync::CancellationToken;

/// The cheapest protocol that still takes every step: one realization, one Gamma_w, short
/// records; a few seconds of rig time, since the emulated rig runs in real time.
const TINY: &str = r#"
name = "tiny"
frequency = 643.217
gamma_0 = 12.5
gamma_s = 5.0
gamma_w = [8.5]
realizations = 1
camera_fps = 1000.0
[steady]
window = 0.05
rel_tol = 3e-3
z = 3.0
consecutive = 2
max_wait = 20.0
average = 0.1
level_cycles = 64
level_tolerance = 0.05
[relaxation]
pre = 0.02
record = 0.8
[kovacs]
record = 0.4
"#;

fn template() -> String {
    let link = temp_path("trigger-link");
    include_str!("../../deploy/lab-emulated.toml")
        .replace("127.0.0.1:15020", "127.0.0.1:0")
        .replace("127.0.0.1:15021", "127.0.0.1:0")
        .replace("127.0.0.1:15025", "127.0.0.1:0")
        .replace("127.0.0.1:15026", "127.0.0.1:0")
        .replace("/tmp/kovacs-emulated-trigger", &link.display().to_string())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_protocol_runs_through_the_real_drivers_against_the_emulated_rig() {
    let scene = Arc::new(Scene::default_kinetic());
    let emulation = emulate::start(scene.clone(), &template(), 3).await.unwrap();
    let config = RigConfig::from_toml(&emulation.rig_toml, "emulated").unwrap();
    let rig = connect(&config).await.unwrap();
    let protocol = Protocol::from_toml(TINY, "tiny").unwrap();
    let path = temp_path("lab-emulated.mcap");
    let rec = recorder(&path, &protocol, &scene);
    let ctx = Ctx {
        protocol: Arc::new(protocol.clone()),
        recorder: rec.clone(),
        cancel: CancellationToken::new(),
        rig_name: config.name.clone(),
    };
    let run = tokio::time::timeout(
        std::time::Duration::from_secs(60),
        run_kovacs::<Lab, _>(Arc::new(SingleRig::new(rig)), ctx),
    )
    .await
    .expect("the emulated run finishes in bounded time")
    .unwrap();
    rec.finish().await.unwrap();
    let k = &run.kovacs[0];
    assert!(k.h_min < 0.0, "{k:?}");
    assert!(k.switch_mismatch.abs() <= k.switch_tolerance, "{k:?}");
    // Located through the real scope driver: the realized waiting time is the commanded one
    // to within a frame.
    assert!((k.t_w_located - k.t_w).abs() < 1e-3, "{k:?}");
    // The steady temperature measured through the wire agrees with the kinetic model's.
    let p = scene.kinetic;
    let (t_s, _) = p.stationary(p.wall_velocity(12.5, protocol.frequency.value()));
    let t0 = run.steady[0].temperature;
    assert!(
        (t0 / t_s - 1.0).abs() < 0.01,
        "T_0 = {t0:e}, closed form {t_s:e}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_failing_scope_ends_the_run_with_its_error_the_recording_whole_and_the_shaker_stopped() {
    use kovacs_daemon::protocol::RunError;
    use kovacs_drivers::keysight::Fault;
    use kovacs_drivers::{ErrorKind, Instrument};
    let scene = Arc::new(Scene::default_kinetic());
    let emulation = emulate::start(scene.clone(), &template(), 4).await.unwrap();
    // Every waveform block the scope sends from now on is malformed.
    emulation.scope_faults().always(Fault::MalformedBlockHeader);
    let config = RigConfig::from_toml(&emulation.rig_toml, "emulated").unwrap();
    let rig = connect(&config).await.unwrap();
    let protocol = Protocol::from_toml(TINY, "tiny").unwrap();
    let path = temp_path("lab-emulated-fault.mcap");
    let rec = recorder(&path, &protocol, &scene);
    let ctx = Ctx {
        protocol: Arc::new(protocol.clone()),
        recorder: rec.clone(),
        cancel: CancellationToken::new(),
        rig_name: config.name.clone(),
    };
    let err = tokio::time::timeout(
        std::time::Duration::from_secs(60),
        run_kovacs::<Lab, _>(Arc::new(SingleRig::new(rig)), ctx),
    )
    .await
    .expect("bounded")
    .unwrap_err();
    match &err {
        RunError::Driver(e) => {
            assert_eq!(e.instrument, Instrument::Oscilloscope, "{e}");
            assert_eq!(e.kind, ErrorKind::Protocol, "{e}");
        }
        other => panic!("expected the scope's error, got {other}"),
    }
    assert!(!emulation.shaker_running(), "the shaker is left driven");
    rec.finish().await.unwrap();
    // Steps 1 and 2 finished before the scope was first needed: they are in the file.
    let bytes = std::fs::read(&path).unwrap();
    let mut done = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == "/protocol/events" {
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            if v["event"] == "step-done" {
                done.push(v["step"].as_str().unwrap().to_string());
            }
        }
    }
    assert_eq!(done, ["1-steady", "2-steady-gamma_w"]);
}
