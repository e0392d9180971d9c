//! `kovacsd run --phase` and `kovacsd merge`: a run split over machines (docs/SLURM.md).

use anyhow::{Context, Result, bail};
use kovacs_run::files::write_atomically;
use kovacs_run::protocol::AnyProtocol;
use kovacs_run::scaleout::phase::{Phase, PhaseRun};
use kovacs_run::scaleout::{
    self, KOVACS_FORMAT, KovacsPart, PLAN_FORMAT, Plan, RELAXATION_FORMAT, RelaxationPart,
};
use kovacs_run::target::RigSpec;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

pub fn parse_phase(text: &str) -> Result<Phase> {
    match text {
        "relaxation" => Ok(Phase::Relaxation),
        "kovacs" => Ok(Phase::Kovacs),
        other => bail!("--phase {other}: expected `relaxation` (steps 1-3) or `kovacs` (step 5)"),
    }
}

/// The phase `kovacsd run --phase` asks for, checked against its protocol, range and plan
/// before anything is created.
pub fn phase_run(
    phase: &str,
    realizations: Option<&str>,
    plan: Option<&Path>,
    protocol: &AnyProtocol,
    rig: &RigSpec,
) -> Result<PhaseRun> {
    let phase = parse_phase(phase)?;
    let Some(protocol) = protocol.as_kovacs().cloned() else {
        bail!(
            "--phase splits a Kovacs protocol; {} is a {} protocol",
            protocol.name(),
            protocol.kind().as_str()
        );
    };
    let range = match realizations {
        Some(r) => scaleout::parse_range(r)?,
        None => 0..protocol.realizations,
    };
    Ok(match (phase, plan) {
        (Phase::Kovacs, Some(path)) => {
            let plan: Plan = scaleout::read_file(path, PLAN_FORMAT)?;
            PhaseRun::kovacs(protocol, range, plan, rig.name(), rig.source())?
        }
        (Phase::Kovacs, None) => {
            bail!("--phase kovacs needs --plan (from kovacsd merge --phase relaxation)")
        }
        (Phase::Relaxation, Some(_)) => bail!("--plan belongs to --phase kovacs"),
        (Phase::Relaxation, None) => {
            PhaseRun::relaxation(protocol, range, rig.name(), rig.source())?
        }
    })
}

/// A part given as its directory means the part file in it.
fn part_path(path: &Path, phase: Phase) -> PathBuf {
    if path.is_dir() {
        path.join(phase.file_name())
    } else {
        path.to_path_buf()
    }
}

fn format_of(path: &Path) -> Result<String> {
    #[derive(serde::Deserialize)]
    struct Format {
        format: String,
    }
    let text = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    Ok(serde_json::from_slice::<Format>(&text)
        .with_context(|| format!("{}: not a part file", path.display()))?
        .format)
}

pub fn merge(phase: &str, parts: &[PathBuf], plan: Option<&Path>, out: &Path) -> Result<ExitCode> {
    let phase = parse_phase(phase)?;
    std::fs::create_dir_all(out)
        .with_context(|| format!("cannot create output directory {}", out.display()))?;
    match phase {
        Phase::Relaxation => {
            let mut counter =
                kovacsd::progress_cli::Counter::new("merge: parts read", parts.len() as u64);
            let parts = parts
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    let part = scaleout::read_file::<RelaxationPart>(
                        &part_path(p, Phase::Relaxation),
                        RELAXATION_FORMAT,
                    );
                    counter.set(i as u64 + 1);
                    part
                })
                .collect::<Result<Vec<_>, _>>()?;
            drop(counter);
            let plan = scaleout::merge_relaxation(parts)?;
            let path = out.join("plan.json");
            write_atomically(&path, &serde_json::to_vec(&plan)?)?;
            for w in &plan.waiting_times {
                kovacsd::outln!(
                    "Gamma_w = {:>6.2}: T_s* = {:.4e} J, t_w = {:.5} s",
                    w.gamma_w,
                    w.t_s_star,
                    w.t_w
                )?;
            }
            kovacsd::outln!("plan: {}", path.display())?;
        }
        Phase::Kovacs => {
            let mut plan_file = plan.map(Path::to_path_buf);
            let mut kovacs = Vec::new();
            let mut counter =
                kovacsd::progress_cli::Counter::new("merge: parts read", parts.len() as u64);
            for (i, p) in parts.iter().enumerate() {
                let path = part_path(p, Phase::Kovacs);
                match format_of(&path)?.as_str() {
                    PLAN_FORMAT if plan_file.is_none() => plan_file = Some(path),
                    PLAN_FORMAT => bail!("{}: a second plan", path.display()),
                    _ => kovacs.push(scaleout::read_file::<KovacsPart>(&path, KOVACS_FORMAT)?),
                }
                counter.set(i as u64 + 1);
            }
            drop(counter);
            let plan_file =
                plan_file.context("no plan: give --plan or the plan.json among the parts")?;
            let plan: Plan = scaleout::read_file(&plan_file, PLAN_FORMAT)?;
            let mcaps: Vec<String> = kovacs.iter().map(|k| k.mcap.clone()).collect();
            let mut results = scaleout::merge_kovacs(&plan, kovacs)?;
            results.run_id = format!("{}-merged", plan.origin.protocol()?.name);
            results.mcap = mcaps.join(";");
            let path = out.join("results.json");
            write_atomically(&path, serde_json::to_string_pretty(&results)?.as_bytes())?;
            kovacsd::outln!("{}", results.table())?;
            kovacsd::outln!("results: {}", path.display())?;
        }
    }
    Ok(ExitCode::SUCCESS)
}
