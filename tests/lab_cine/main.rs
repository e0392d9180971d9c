//! The lab's image chain end to end on the emulated rig: the emulated Phantom saves a rendered
//! .cine clip at every trigger, and the daemon finds it, reads it, locates and links the
//! spheres, and runs the protocol on the tracked temperatures. A test binary of its own: the
//! emulated Phantom renders its clips on all but one core, and the other real-time emulated tests
//! (`tests/lab`) must not run beside it.

#[allow(dead_code)]
#[path = "../e2e/common.rs"]
mod common;

use common::{run_protocol, temp_path};
use kovacs_drivers::lab::{Lab, RigConfig, SingleRig, connect};
use kovacs_run::Protocol;
use kovacs_sim::Scene;
use kovacsd::emulate;
use std::path::PathBuf;
use std::sync::Arc;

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
    let config = RigConfig::from_toml(&emulation.rig_toml, "emulated").unwrap();
    let rig = connect(&config).await.unwrap();
    let (run, path) = tokio::time::timeout(
        std::time::Duration::from_secs(240),
        run_protocol::<Lab, _>(
            Arc::new(SingleRig::new(rig)),
            &protocol,
            &scene,
            &config.name,
            "lab-emulated-cine.mcap",
        ),
    )
    .await
    .expect("the emulated run finishes in bounded time");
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
    // Standard readers take the new topics too: the positions decode with their ros2msg
    // schema, the clip references validate against their JSON Schema.
    let mut args = vec!["--decode-ros2"];
    for topic in ["/camera/positions", "/camera/clips", "/camera/frames"] {
        args.extend(["--require-topic", topic]);
    }
    common::python_check("check_recording_layout.py", &path, &args);
}
