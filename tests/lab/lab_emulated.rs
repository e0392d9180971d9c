//! The protocol end to end through the lab's real drivers (Modbus controller and DAQ, SCPI
//! scope, serial trigger box, frame link) against the simulated rig served by the emulators,
//! in real time.

use crate::common::{run_protocol, temp_path};
use kovacs_drivers::lab::{Lab, RigConfig, SingleRig, connect};
use kovacs_run::results::Results;
use kovacs_run::{Protocol, RunError};
use kovacs_sim::Scene;
use kovacsd::emulate;
use std::path::PathBuf;
use std::sync::Arc;

/// The cheapest protocol that takes every step: the emulated rig runs in real time.
const SMOKE: &str = include_str!("../../protocols/emulated-smoke.toml");

/// Connects the lab rig to the emulators and runs `protocol` on it, in bounded time.
async fn run_emulated(
    emulation: &emulate::Emulation,
    protocol: &Protocol,
    scene: &Scene,
    name: &str,
) -> (Result<Results, RunError>, PathBuf) {
    run_emulated_within(emulation, protocol, scene, name, 60).await
}

async fn run_emulated_within(
    emulation: &emulate::Emulation,
    protocol: &Protocol,
    scene: &Scene,
    name: &str,
    seconds: u64,
) -> (Result<Results, RunError>, PathBuf) {
    let config = RigConfig::from_toml(&emulation.rig_toml, "emulated").unwrap();
    let rig = connect(&config).await.unwrap();
    tokio::time::timeout(
        std::time::Duration::from_secs(seconds),
        run_protocol::<Lab, _>(
            Arc::new(SingleRig::new(rig)),
            protocol,
            scene,
            &config.name,
            name,
        ),
    )
    .await
    .expect("the emulated run finishes in bounded time")
}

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
    let protocol = Protocol::from_toml(SMOKE, "emulated-smoke").unwrap();
    let (run, _) = run_emulated(&emulation, &protocol, &scene, "lab-emulated.mcap").await;
    let run = run.unwrap();
    let k = &run.kovacs[0];
    assert!(k.h_min < 0.0, "{k:?}");
    // Over the wire every switch has a latency that varies by a millisecond or two, so the
    // realized waiting time (located in the scope trace) differs a little from the planned
    // one, and T(t_w) from T_s* by what the relaxation does in between: the mismatch must be
    // that, to within the steady-state tolerance.
    assert!((k.t_w_located - k.t_w).abs() < 1e-2, "{k:?}");
    let relaxation = &run.curves.relaxation["T"];
    let expected = relaxation.at(k.t_w_located).unwrap() / k.t_s_star - 1.0;
    assert!(
        (k.switch_mismatch - expected).abs() <= k.switch_tolerance,
        "mismatch {:e}, expected {expected:e} from the realized t_w: {k:?}",
        k.switch_mismatch
    );
    // The steady temperature measured through the wire agrees with the kinetic model's.
    let p = scene.kinetic;
    let (t_s, _) = p.stationary(p.wall_velocity(12.5, protocol.frequency.value()));
    let t0 = run.steady[0].temperature;
    assert!(
        (t0 / t_s - 1.0).abs() < 0.01,
        "T_0 = {t0:e}, closed form {t_s:e}"
    );
}

/// The emulated rig with the lab's camera: clips saved as .cine files into `clips`.
fn cine_template(clips: &std::path::Path) -> String {
    let link = temp_path("trigger-link-cine");
    include_str!("../../deploy/lab-emulated-cine.toml")
        .replace("127.0.0.1:15020", "127.0.0.1:0")
        .replace("127.0.0.1:15021", "127.0.0.1:0")
        .replace("127.0.0.1:15025", "127.0.0.1:0")
        .replace("/tmp/kovacs-emulated-trigger", &link.display().to_string())
        .replace("/tmp/kovacs-emulated-clips", &clips.display().to_string())
}

/// The lab's image chain end to end: the emulated Phantom saves a rendered .cine clip at every
/// trigger, and the daemon finds it, reads it, locates and links the spheres, and runs the
/// protocol on the tracked temperatures; positions and the clips' references are recorded.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_protocol_runs_on_cine_clips_found_read_and_tracked() {
    let scene: Scene = Scene::from_toml(
        include_str!("../../sim-backend/scenes/md-small-images.toml"),
        "md-small-images",
    )
    .unwrap();
    let scene = Arc::new(scene);
    let clips = temp_path("cine-clips");
    let _ = std::fs::remove_dir_all(&clips);
    let emulation = emulate::start(scene.clone(), &cine_template(&clips), 5)
        .await
        .unwrap();
    // The calibration written in deploy/lab-emulated-cine.toml is the scene's camera's.
    let camera = |text: &str| match RigConfig::from_toml(text, "cine").unwrap().camera {
        kovacs_drivers::lab::config::CameraSection::PhantomFolder(c) => {
            [c.pixel_size, c.sphere_diameter, c.sphere_mass]
        }
        other => panic!("not the Phantom's folder: {other:?}"),
    };
    let (served, written) = (camera(&emulation.rig_toml), camera(&cine_template(&clips)));
    for (key, (a, b)) in ["pixel_size", "sphere_diameter", "sphere_mass"]
        .iter()
        .zip(served.iter().zip(&written))
    {
        assert!(
            (a / b - 1.0).abs() < 1e-5,
            "camera.{key}: served {a}, written {b}"
        );
    }
    let protocol = Protocol::from_toml(
        include_str!("../../protocols/emulated-md-smoke.toml"),
        "emulated-md-smoke",
    )
    .unwrap();
    let (run, path) =
        run_emulated_within(&emulation, &protocol, &scene, "lab-emulated-cine.mcap", 240).await;
    let run = run.unwrap_or_else(|e| panic!("{e}; controller: {:?}", emulation.controller()));
    let k = &run.kovacs[0];
    assert!(k.h_min < 0.0, "{k:?}");
    assert!(!emulation.shaker_running(), "the shaker is left driven");

    // Every clip is referenced by a file of the folder, with its size and SHA-256.
    let bytes = std::fs::read(&path).unwrap();
    let (mut referenced, mut positions) = (0, 0);
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        match m.channel.topic.as_str() {
            "/camera/clips" => {
                let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
                let source = &v["source"];
                let file = PathBuf::from(source["path"].as_str().unwrap());
                assert!(file.starts_with(&clips), "{v}");
                let data = std::fs::read(&file).unwrap();
                assert_eq!(source["size"].as_u64().unwrap(), data.len() as u64);
                assert_eq!(source["sha256"].as_str().unwrap().len(), 64);
                assert!(v["positions"].as_u64().unwrap() > 0, "{v}");
                referenced += 1;
            }
            "/camera/positions" => positions += 1,
            _ => {}
        }
    }
    let saved = std::fs::read_dir(&clips)
        .unwrap()
        .filter(|e| {
            e.as_ref()
                .unwrap()
                .path()
                .extension()
                .is_some_and(|x| x == "cine")
        })
        .count();
    assert!(
        referenced > 0 && referenced <= saved,
        "{referenced} of {saved}"
    );
    assert!(positions > 100 * referenced, "{positions} position frames");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_failing_scope_ends_the_run_with_its_error_the_recording_whole_and_the_shaker_stopped() {
    use kovacs_drivers::keysight::Fault;
    use kovacs_drivers::{ErrorKind, Instrument};
    let scene = Arc::new(Scene::default_kinetic());
    let emulation = emulate::start(scene.clone(), &template(), 4).await.unwrap();
    // Every waveform block the scope sends from now on is malformed.
    emulation.scope_faults().always(Fault::MalformedBlockHeader);
    let protocol = Protocol::from_toml(SMOKE, "emulated-smoke").unwrap();
    let (outcome, path) =
        run_emulated(&emulation, &protocol, &scene, "lab-emulated-fault.mcap").await;
    let err = outcome.unwrap_err();
    match &err {
        RunError::Driver(e) => {
            assert_eq!(e.instrument, Instrument::Oscilloscope, "{e}");
            assert_eq!(e.kind, ErrorKind::Protocol, "{e}");
        }
        other => panic!("expected the scope's error, got {other}"),
    }
    assert!(!emulation.shaker_running(), "the shaker is left driven");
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
