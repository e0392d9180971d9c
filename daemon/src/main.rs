//! `kovacsd`: runs the Kovacs protocol on a rig, prints the kinetic theory's closed forms, and
//! inspects recorded runs.

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use kovacs_daemon::protocol::{Ctx, Protocol, RunError, run_kovacs};
use kovacs_daemon::recorder::{self, LogLayer, Recorder, RunInfo, Topic};
use kovacs_drivers::RigTime;
use kovacs_drivers::lab::{Lab, RigConfig, SingleRig};
use kovacs_sim::kinetic::LinearTheory;
use kovacs_sim::{Scene, Sim, SimPool};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;
use tokio_util::sync::CancellationToken;
use tracing_subscriber::layer::SubscriberExt;
use tracing_subscriber::util::SubscriberInitExt;

#[derive(Parser)]
#[command(name = "kovacsd", version, about = "The Kovacs rig daemon")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the Kovacs protocol of Appendix C on the simulated rig.
    Run(RunArgs),
    /// Print the linear kinetic theory: r = Tz_s/T_s, lambda_1, lambda_2 and s_min.
    Theory(TheoryArgs),
    /// Serve a simulated rig through the emulators of the lab's instruments.
    Emulate(EmulateArgs),
    /// Summarise a recorded run: topics, message counts, time span, protocol.
    Inspect {
        /// The MCAP file.
        file: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
}

#[derive(Args)]
struct RunArgs {
    /// Protocol file, or the name of an embedded protocol (paper-simulation, paper-experiment).
    #[arg(long, default_value = "paper-simulation")]
    protocol: String,
    /// Scene file of the simulated rig; the embedded kinetic scene by default.
    #[arg(long)]
    scene: Option<PathBuf>,
    /// Rig config file: run on the lab rig through its drivers instead of a simulated rig.
    #[arg(long)]
    rig: Option<PathBuf>,
    /// Directory for the MCAP file and results.json.
    #[arg(long, default_value = "runs")]
    out: PathBuf,
    /// Simulated rigs run at once; the number of CPUs by default.
    #[arg(long)]
    jobs: Option<usize>,
    /// Simulated seconds per wall-clock second, for demos; as fast as possible by default.
    #[arg(long)]
    pace: Option<f64>,
}

#[derive(Args)]
struct EmulateArgs {
    /// Scene of the simulated rig; the embedded kinetic scene by default.
    #[arg(long)]
    scene: Option<PathBuf>,
    /// Rig config whose addresses to serve on (port 0: any free port); the embedded
    /// deploy/lab-emulated.toml by default.
    #[arg(long)]
    rig: Option<PathBuf>,
    /// Write the rig config of the emulators as bound to this file (stdout otherwise).
    #[arg(long)]
    rig_out: Option<PathBuf>,
    /// Seed of the simulated rig's noise.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

#[derive(Args)]
struct TheoryArgs {
    /// Coefficient of normal restitution.
    #[arg(long, default_value_t = 0.95)]
    alpha: f64,
    /// Reduced gap eps = (h - sigma)/sigma.
    #[arg(long, default_value_t = 1.0)]
    eps: f64,
    /// Print JSON instead of text.
    #[arg(long)]
    json: bool,
}

/// The embedded rig config of the emulated rig (`deploy/lab-emulated.toml`).
const LAB_EMULATED: &str = include_str!("../../deploy/lab-emulated.toml");

/// Forwards log events to the recording of the run in progress.
static LOG_LAYER: std::sync::LazyLock<LogLayer> = std::sync::LazyLock::new(LogLayer::new);

fn main() -> Result<ExitCode> {
    let cli = Cli::parse();
    tracing_subscriber::registry()
        .with(
            tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "info".into()),
        )
        .with(tracing_subscriber::fmt::layer().with_writer(std::io::stderr))
        .with(LOG_LAYER.clone())
        .init();
    match cli.command {
        Command::Run(args) => run(args),
        Command::Emulate(args) => emulate(args),
        Command::Theory(args) => theory(args),
        Command::Inspect { file, json } => {
            let report = recorder::inspect(&file)
                .with_context(|| format!("cannot inspect {}", file.display()))?;
            if json {
                println!("{}", serde_json::to_string_pretty(&report)?);
            } else {
                print!("{report}");
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn theory(args: TheoryArgs) -> Result<ExitCode> {
    let t = LinearTheory::new(args.alpha, args.eps)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&t)?);
    } else {
        println!("alpha     = {}", t.alpha);
        println!("eps       = {}", t.eps);
        println!("r         = Tz_s/T_s = {:.12}", t.r);
        println!("lambda_1  = {:.12e}", t.lambda1);
        println!("lambda_2  = {:.12e}", t.lambda2);
        println!("lambda_2/lambda_1 = {:.6e}", t.lambda2 / t.lambda1);
        println!("s_min     = {:.12}", t.s_min);
    }
    Ok(ExitCode::SUCCESS)
}

fn load_protocol(spec: &str) -> Result<Protocol> {
    if let Some(p) = Protocol::named(spec) {
        return Ok(p);
    }
    let path = Path::new(spec);
    if !path.exists() {
        bail!(
            "no protocol file {spec}, and no embedded protocol of that name (paper-simulation, paper-experiment)"
        );
    }
    Ok(Protocol::load(path)?)
}

/// A run name from the UTC time, so that runs sort by start.
fn run_id(protocol: &str) -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let day = doy - (153 * mp + 2) / 5 + 1;
    let month = if mp < 10 { mp + 3 } else { mp - 9 };
    let year = yoe + era * 400 + i64::from(month <= 2);
    format!(
        "{protocol}-{year:04}{month:02}{day:02}-{:02}{:02}{:02}",
        rem / 3600,
        rem / 60 % 60,
        rem % 60
    )
}

/// Ctrl-C, or the SIGTERM a service manager sends: both end a run the same safe way.
async fn shutdown_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

/// The rig a run drives: fresh simulated rigs, or the lab's one rig through its drivers.
enum Target {
    Sim(Arc<SimPool>),
    Lab(Arc<SingleRig<Lab>>),
}

fn run(args: RunArgs) -> Result<ExitCode> {
    // Everything that can be wrong with the input is refused before anything is created.
    let protocol = Arc::new(load_protocol(&args.protocol)?);
    if args.rig.is_some() && args.scene.is_some() {
        bail!("--rig and --scene exclude each other: a run drives the lab rig or a simulated one");
    }
    let rig_config = match &args.rig {
        Some(path) => Some(RigConfig::load(path)?),
        None => None,
    };
    let scene = match &args.scene {
        Some(path) => Scene::load(path)?,
        None => Scene::default_kinetic(),
    };
    if let Some(pace) = args.pace
        && !(pace.is_finite() && pace > 0.0)
    {
        bail!("--pace must be a positive number of simulated seconds per second, got {pace}");
    }
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let (rig_name, rig_toml) = match &rig_config {
        Some(c) => (c.name.clone(), c.source.clone()),
        None => (scene.name.clone(), scene.source.clone()),
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async move {
        let target = match &rig_config {
            Some(config) => {
                let rig = kovacs_drivers::lab::connect(config)
                    .await
                    .with_context(|| format!("cannot connect the rig {}", config.name))?;
                Target::Lab(Arc::new(SingleRig::new(rig)))
            }
            None => Target::Sim(Arc::new(SimPool::new(
                Arc::new(scene.clone()),
                jobs,
                args.pace,
            ))),
        };
        std::fs::create_dir_all(&args.out)
            .with_context(|| format!("cannot create output directory {}", args.out.display()))?;
        let id = run_id(&protocol.name);
        let mcap_path = args.out.join(format!("{id}.mcap"));
        let recorder = Recorder::create(
            &mcap_path,
            &RunInfo {
                run_id: id.clone(),
                protocol_name: protocol.name.clone(),
                protocol_toml: protocol.source.clone(),
                scene_name: rig_name.clone(),
                scene_toml: rig_toml,
                software_version: env!("CARGO_PKG_VERSION").to_string(),
            },
        )
        .with_context(|| format!("cannot create {}", mcap_path.display()))?;
        LOG_LAYER.attach(&recorder);
        tracing::info!(
            "run {id}: protocol {} on {rig_name}, recording to {}",
            protocol.name,
            mcap_path.display()
        );
        let cancel = CancellationToken::new();
        let watcher = {
            let cancel = cancel.clone();
            tokio::spawn(async move {
                shutdown_signal().await;
                tracing::warn!("interrupted: stopping every shaker and closing the recording");
                cancel.cancel();
            })
        };
        let ctx = Ctx {
            protocol: protocol.clone(),
            recorder: recorder.clone(),
            cancel: cancel.clone(),
            rig_name,
        };
        let outcome = match target {
            Target::Sim(pool) => run_kovacs::<Sim, _>(pool, ctx).await,
            Target::Lab(pool) => run_kovacs::<Lab, _>(pool, ctx).await,
        };
        watcher.abort();
        let (status, code) = match &outcome {
            Ok(_) => ("finished", ExitCode::SUCCESS),
            Err(RunError::Cancelled) => ("aborted", ExitCode::from(130)),
            Err(_) => ("failed", ExitCode::FAILURE),
        };
        let detail = match &outcome {
            Ok(_) => String::new(),
            Err(e) => e.to_string(),
        };
        recorder
            .json(
                Topic::ProtocolEvents,
                RigTime::EPOCH,
                &serde_json::json!({"step": "run", "event": status, "detail": detail}),
            )
            .await;
        let results = match outcome {
            Ok(mut results) => {
                results.run_id = id.clone();
                results.mcap = mcap_path.display().to_string();
                recorder
                    .json(Topic::AnalysisResults, RigTime::EPOCH, &results.kovacs)
                    .await;
                Some(results)
            }
            Err(e) => {
                tracing::error!("run {status}: {e}");
                None
            }
        };
        LOG_LAYER.detach();
        let summary = recorder
            .finish()
            .await
            .context("cannot finish the recording")?;
        if let Some(results) = results {
            let path = args.out.join("results.json");
            std::fs::write(&path, serde_json::to_string_pretty(&results)?)
                .with_context(|| format!("cannot write {}", path.display()))?;
            println!("{}", results.table());
            println!("results: {}", path.display());
        }
        println!(
            "recording: {} ({} messages, {:.1} MB)",
            summary.path.display(),
            summary.messages,
            summary.bytes as f64 / 1e6
        );
        Ok(code)
    })
}

fn emulate(args: EmulateArgs) -> Result<ExitCode> {
    let scene = Arc::new(match &args.scene {
        Some(path) => Scene::load(path)?,
        None => Scene::default_kinetic(),
    });
    let template = match &args.rig {
        Some(path) => std::fs::read_to_string(path)
            .with_context(|| format!("cannot read rig config {}", path.display()))?,
        None => LAB_EMULATED.to_string(),
    };
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async move {
        let emulation = kovacs_daemon::emulate::start(scene, &template, args.seed).await?;
        if let Some(out) = &args.rig_out {
            std::fs::write(out, &emulation.rig_toml)
                .with_context(|| format!("cannot write {}", out.display()))?;
            tracing::info!("rig config of the emulators written to {}", out.display());
        } else {
            println!("{}", emulation.rig_toml);
        }
        shutdown_signal().await;
        tracing::info!("emulators stopped");
        drop(emulation);
        Ok(ExitCode::SUCCESS)
    })
}
