//! `kovacsd run --phase` and `kovacsd merge`: a run split over machines (docs/SLURM.md).

use anyhow::{Context, Result, bail};
use kovacs_run::runner::{self, RigSpec, Target};
use kovacs_run::scaleout::run::{Phase, execute_phase};
use kovacs_run::scaleout::{
    self, KOVACS_FORMAT, KovacsPart, PLAN_FORMAT, Plan, RELAXATION_FORMAT, RelaxationPart,
};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use std::time::SystemTime;
use tokio_util::sync::CancellationToken;

pub fn parse_phase(text: &str) -> Result<Phase> {
    match text {
        "relaxation" => Ok(Phase::Relaxation),
        "kovacs" => Ok(Phase::Kovacs),
        other => bail!("--phase {other}: expected `relaxation` (steps 1-3) or `kovacs` (step 5)"),
    }
}

/// What `kovacsd run --phase` needs.
pub struct PhaseArgs {
    pub phase: String,
    pub realizations: Option<String>,
    pub plan: Option<PathBuf>,
    pub protocol: String,
    pub scene: Option<PathBuf>,
    pub rig: Option<PathBuf>,
    pub out: PathBuf,
    pub jobs: usize,
    pub pace: Option<f64>,
}

pub fn run_phase(args: PhaseArgs) -> Result<ExitCode> {
    let phase = parse_phase(&args.phase)?;
    let protocol = Arc::new(runner::load_protocol(&args.protocol)?);
    let rig = RigSpec::from_paths(args.rig.as_deref(), args.scene.as_deref())?;
    let range = match &args.realizations {
        Some(r) => scaleout::parse_range(r)?,
        None => 0..protocol.realizations,
    };
    let plan: Option<Plan> = match (phase, &args.plan) {
        (Phase::Kovacs, Some(path)) => Some(scaleout::read_file(path, PLAN_FORMAT)?),
        (Phase::Kovacs, None) => {
            bail!("--phase kovacs needs --plan (from kovacsd merge --phase relaxation)")
        }
        (Phase::Relaxation, Some(_)) => bail!("--plan belongs to --phase kovacs"),
        (Phase::Relaxation, None) => None,
    };
    if let Some(plan) = &plan
        && (plan.origin.scene_toml != rig.source() || plan.origin.scene != rig.name())
    {
        bail!(
            "the plan was made on {}, this run drives {}: give the same --scene or --rig",
            plan.origin.scene,
            rig.name()
        );
    }
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async move {
        let target = Target::connect(&rig, args.jobs, args.pace).await?;
        std::fs::create_dir_all(&args.out)
            .with_context(|| format!("cannot create output directory {}", args.out.display()))?;
        let id = format!(
            "{}-{}-{}",
            runner::run_id(&protocol.name, SystemTime::now()),
            match phase {
                Phase::Relaxation => "relaxation",
                Phase::Kovacs => "kovacs",
            },
            format_args!("{}-{}", range.start, range.end)
        );
        let cancel = CancellationToken::new();
        let watcher = {
            let cancel = cancel.clone();
            tokio::spawn(async move {
                let _ = tokio::signal::ctrl_c().await;
                cancel.cancel();
            })
        };
        let report = execute_phase(
            &target,
            &rig,
            protocol,
            phase,
            plan.as_ref(),
            range,
            &args.out,
            &id,
            cancel,
        )
        .await;
        watcher.abort();
        let report = report?;
        println!(
            "recording: {} ({} messages, {:.1} MB)",
            report.recording.path.display(),
            report.recording.messages,
            report.recording.bytes as f64 / 1e6
        );
        match (report.part, report.error) {
            (Some(part), _) => {
                println!("part: {}", part.display());
                Ok(ExitCode::SUCCESS)
            }
            (None, Some(e)) => {
                tracing::error!("{e}");
                Ok(ExitCode::FAILURE)
            }
            (None, None) => Ok(ExitCode::FAILURE),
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
            let parts = parts
                .iter()
                .map(|p| {
                    scaleout::read_file::<RelaxationPart>(
                        &part_path(p, Phase::Relaxation),
                        RELAXATION_FORMAT,
                    )
                })
                .collect::<Result<Vec<_>, _>>()?;
            let plan = scaleout::merge_relaxation(parts)?;
            let path = out.join("plan.json");
            runner::write_atomically(&path, &serde_json::to_vec(&plan)?)?;
            for w in &plan.waiting_times {
                println!(
                    "Gamma_w = {:>6.2}: T_s* = {:.4e} J, t_w = {:.5} s",
                    w.gamma_w, w.t_s_star, w.t_w
                );
            }
            println!("plan: {}", path.display());
        }
        Phase::Kovacs => {
            let mut plan_file = plan.map(Path::to_path_buf);
            let mut kovacs = Vec::new();
            for p in parts {
                let path = part_path(p, Phase::Kovacs);
                match format_of(&path)?.as_str() {
                    PLAN_FORMAT if plan_file.is_none() => plan_file = Some(path),
                    PLAN_FORMAT => bail!("{}: a second plan", path.display()),
                    _ => kovacs.push(scaleout::read_file::<KovacsPart>(&path, KOVACS_FORMAT)?),
                }
            }
            let plan_file =
                plan_file.context("no plan: give --plan or the plan.json among the parts")?;
            let plan: Plan = scaleout::read_file(&plan_file, PLAN_FORMAT)?;
            let mcaps: Vec<String> = kovacs.iter().map(|k| k.mcap.clone()).collect();
            let mut results = scaleout::merge_kovacs(&plan, kovacs)?;
            results.run_id = format!("{}-merged", plan.origin.protocol()?.name);
            results.mcap = mcaps.join(";");
            let path = out.join("results.json");
            runner::write_atomically(&path, serde_json::to_string_pretty(&results)?.as_bytes())?;
            println!("{}", results.table());
            println!("results: {}", path.display());
        }
    }
    Ok(ExitCode::SUCCESS)
}
