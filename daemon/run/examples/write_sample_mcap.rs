//! Writes a sample recording with every topic, and reports how fast frames are written, what
//! the file costs, and how fast it reads back.
//!
//! `cargo run --release -p kovacs-run --example write_sample_mcap -- OUT.mcap [FRAMES]
//! [REALIZATIONS] [FLUSH] [INDEXES]`
//!
//! The frames are split over REALIZATIONS tasks sending in parallel, as a sweep does; the
//! time reported runs from the first send to the end of `finish`, so it includes compression
//! and the final fsync. FLUSH is the recorder's flush interval in seconds, or `none` for
//! boundaries only (default 1); INDEXES `indexes` writes MCAP message indexes (default none).
//! Then the file is read whole with the `mcap` crate's linear reader and with `inspect` on a
//! copy cut short (the streaming path of `kovacsd inspect` on an unfinished file). Check the
//! file with `python3 scripts/check_mcap.py OUT.mcap`.

use kovacs_drivers::{Frame, FrameData, Moments, RigTime, ScopeSignal, Trace};
use kovacs_run::recorder::{Recorder, RecorderOptions, RunInfo, Topic, inspect};
use std::path::PathBuf;
use std::time::Instant;

fn frames(realization: u32, n: usize) -> Vec<Frame> {
    (0..n)
        .map(|i| {
            let x = i as f64;
            Frame {
                index: i as u64,
                t: x / 2000.0,
                data: FrameData::Moments(Moments {
                    temperature: 1e-7
                        * (1.2
                            + (x * 1e-3).exp().recip()
                            + 0.05 * (x * 0.7 + realization as f64).sin()),
                    tz: Some(4e-8 * (1.0 + 0.1 * (x * 0.31).cos())),
                    kurtosis: (i % 2 == 0).then_some(2.0 + 0.02 * (x * 0.13).sin()),
                }),
            }
        })
        .collect()
}

#[tokio::main]
async fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let path = PathBuf::from(args.next().unwrap_or_else(|| "sample.mcap".into()));
    let total: usize = args
        .next()
        .map(|s| s.parse())
        .transpose()?
        .unwrap_or(100_000);
    let realizations: u32 = args.next().map(|s| s.parse()).transpose()?.unwrap_or(4);
    let mut options = match args.next().as_deref() {
        None => RecorderOptions::default(),
        Some("none") => RecorderOptions::boundaries_only(),
        Some(s) => RecorderOptions::with_flush_interval(s.parse()?)?,
    };
    options.message_indexes = args.next().as_deref() == Some("indexes");

    let info = RunInfo {
        run_id: "sample".into(),
        protocol_name: "kovacs-sample".into(),
        protocol_toml: format!(
            "name = \"kovacs-sample\"\ngamma_0 = 5.0\ngamma_s = 2.5\ngamma_w = 3.2\nrealizations = {realizations}\n"
        ),
        scene_name: "kinetic".into(),
        scene_toml: "physics = \"kinetic\"\n".into(),
        software_version: env!("CARGO_PKG_VERSION").into(),
    };
    let recorder = Recorder::create_with(&path, &info, options)?;
    let per = total / realizations as usize;
    let clips: Vec<Vec<Frame>> = (0..realizations).map(|r| frames(r, per)).collect();

    let started = Instant::now();
    let mut tasks = Vec::new();
    for (r, clip) in clips.into_iter().enumerate() {
        let rec = recorder.clone();
        tasks.push(tokio::spawn(async move {
            let r = r as u32;
            let t = RigTime::from_secs(1.0);
            let event = serde_json::json!({ "realization": r, "step": "quench", "event": "trigger" });
            rec.json(Topic::ProtocolEvents, t, &event).await;
            let command = serde_json::json!({ "realization": r, "step": "quench", "gamma": 2.5, "frequency_hz": 50.0 });
            rec.json(Topic::ShakerCommand, t, &command).await;
            rec.json(Topic::ShakerStatus, t, &serde_json::json!({ "realization": r, "step": "quench", "running": true })).await;
            rec.json(Topic::Accel, t, &serde_json::json!({ "realization": r, "step": "quench", "gamma": 2.49 })).await;
            let volts: Vec<f32> = (0..10_000).map(|i| (i as f32 * 0.0314).sin()).collect();
            let drive = Trace { signal: ScopeSignal::Drive, t0: RigTime::from_secs(0.9), dt: 2e-5, volts };
            rec.trace(r, "quench", &drive).await;
            let trigger = Trace { signal: ScopeSignal::Trigger, t0: RigTime::from_secs(0.9), dt: 2e-5, volts: vec![0.0, 5.0, 5.0, 0.0] };
            rec.trace(r, "quench", &trigger).await;
            rec.frames_at(r, "quench", t, &clip).await;
            rec.flush().await
        }));
    }
    for task in tasks {
        task.await??;
    }
    let t = RigTime::from_secs(2.0);
    recorder
        .json(
            Topic::AnalysisCurve,
            t,
            &serde_json::json!({ "step": "analysis", "t": [0.0, 0.1], "T": [1e-7, 0.9e-7] }),
        )
        .await;
    recorder
        .json(
            Topic::AnalysisResults,
            t,
            &serde_json::json!({ "step": "analysis", "h_min": -0.05 }),
        )
        .await;
    recorder
        .json(
            Topic::Log,
            t,
            &serde_json::json!({
                "timestamp": { "sec": 0, "nsec": 0 }, "level": 2, "message": "done",
                "name": "sample", "file": "", "line": 0
            }),
        )
        .await;
    let summary = recorder.finish().await?;
    let secs = started.elapsed().as_secs_f64();
    let frames_written = per * realizations as usize;
    println!(
        "{} frames in {secs:.3} s: {:.0} frames/s; {} messages, {:.1} MB ({:.1} B/frame)",
        frames_written,
        frames_written as f64 / secs,
        summary.messages,
        summary.bytes as f64 / 1e6,
        summary.bytes as f64 / frames_written.max(1) as f64,
    );
    let started = Instant::now();
    let bytes = std::fs::read(&summary.path)?;
    let mut read = 0u64;
    for m in mcap::MessageStream::new(&bytes)? {
        m?;
        read += 1;
    }
    let linear = started.elapsed().as_secs_f64();
    let cut = path.with_extension("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() - 64])?;
    let started = Instant::now();
    let streamed = inspect(&cut)?;
    let streaming = started.elapsed().as_secs_f64();
    std::fs::remove_file(&cut)?;
    let summary_section = mcap::Summary::read(&bytes)?.expect("finished");
    let index_bytes: u64 = summary_section
        .chunk_indexes
        .iter()
        .map(|c| c.message_index_length)
        .sum();
    println!(
        "flush {:?}, message indexes {}: {} chunks, message indexes {:.1} % of the file; \
         read whole (mcap crate, linear) in {linear:.3} s ({read} messages), \
         inspect of the file cut short in {streaming:.3} s ({} messages)",
        options.flush_interval,
        options.message_indexes,
        summary_section.chunk_indexes.len(),
        100.0 * index_bytes as f64 / bytes.len() as f64,
        streamed.messages,
    );
    print!("{}", inspect(&summary.path)?);
    Ok(())
}
