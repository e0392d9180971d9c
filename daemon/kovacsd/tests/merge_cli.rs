//! `kovacsd run --phase` and `kovacsd merge` from the command line: a split run's
//! results.json equals the one of `kovacsd run`, value for value, but for run id and paths.

use std::path::{Path, PathBuf};
use std::process::Command;

fn kovacsd(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_kovacsd"))
        .args(args)
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "kovacsd {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("kovacs-merge-cli-{}", std::process::id()));
    let d = d.join(name);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn results(path: &Path) -> serde_json::Value {
    let mut v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(path.join("results.json")).unwrap()).unwrap();
    v["run_id"] = "".into();
    v["mcap"] = "".into();
    v
}

#[test]
fn split_run_through_the_cli_equals_one_run() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let protocol = std::fs::read_to_string(root.join("deploy/slurm/smoke.toml"))
        .unwrap()
        .replace("realizations = 8", "realizations = 3")
        .replace("gamma_w = [10.5, 8.5]", "gamma_w = [8.5]")
        .replace("resamples = 200", "resamples = 50");
    let protocol_path = dir("in").join("protocol.toml");
    std::fs::write(&protocol_path, protocol).unwrap();
    let scene = root.join("sim-backend/scenes/kinetic-tracked.toml");
    let (p, s) = (protocol_path.to_str().unwrap(), scene.to_str().unwrap());
    let common = ["--protocol", p, "--scene", s, "--jobs", "2"];

    let single = dir("single");
    kovacsd(&[&["run", "--out", single.to_str().unwrap()], &common[..]].concat());

    let slices = ["0..2", "2..3"];
    let mut parts = Vec::new();
    for r in slices {
        let out = dir(&format!("relax-{r}"));
        let o = out.to_str().unwrap();
        kovacsd(
            &[
                &[
                    "run",
                    "--phase",
                    "relaxation",
                    "--realizations",
                    r,
                    "--out",
                    o,
                ],
                &common[..],
            ]
            .concat(),
        );
        parts.push(out);
    }
    let plan = dir("plan");
    let mut args = vec![
        "merge",
        "--phase",
        "relaxation",
        "--out",
        plan.to_str().unwrap(),
    ];
    args.extend(parts.iter().map(|p| p.to_str().unwrap()));
    assert!(kovacsd(&args).contains("t_w ="));
    let plan_file = plan.join("plan.json");
    let mut parts = Vec::new();
    for r in slices {
        let out = dir(&format!("kovacs-{r}"));
        let o = out.to_str().unwrap();
        kovacsd(
            &[
                &[
                    "run",
                    "--phase",
                    "kovacs",
                    "--plan",
                    plan_file.to_str().unwrap(),
                ],
                &["--realizations", r, "--out", o][..],
                &common[..],
            ]
            .concat(),
        );
        parts.push(out);
    }
    let merged = dir("merged");
    let mut args = vec![
        "merge",
        "--out",
        merged.to_str().unwrap(),
        plan_file.to_str().unwrap(),
    ];
    args.extend(parts.iter().rev().map(|p| p.to_str().unwrap()));
    let table = kovacsd(&args);
    assert!(table.contains("±boot"), "{table}");
    assert_eq!(results(&merged), results(&single));

    // A slice missing is refused, naming the gap.
    let out = Command::new(env!("CARGO_BIN_EXE_kovacsd"))
        .args([
            "merge",
            "--out",
            merged.to_str().unwrap(),
            plan_file.to_str().unwrap(),
        ])
        .arg(&parts[0])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("2..3"));
}
