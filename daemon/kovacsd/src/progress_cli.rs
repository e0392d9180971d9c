//! What a long command shows while it works: a progress bar with the step, realizations done,
//! rate and ETA on a terminal, plain lines every few seconds when stderr is not one (CI logs),
//! nothing with `--quiet`. Log lines go through the bar ([`LogWriter`]), so they do not tear
//! it.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
use kovacs_run::eta::EtaReading;
use kovacs_run::progress::Progress;
use std::io::{IsTerminal, Write};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// The bar on screen, if any: log lines are printed above it.
static BAR: Mutex<Option<ProgressBar>> = Mutex::new(None);

/// How this process reports progress (`--quiet`, `--progress-every`), set once by `main`.
static SETTINGS: Mutex<(bool, Option<Duration>)> = Mutex::new((false, None));

/// Sets how every command of this process reports its progress.
pub fn configure(quiet: bool, every: Duration) {
    *SETTINGS.lock().unwrap_or_else(|p| p.into_inner()) = (quiet, Some(every));
}

/// The configured mode and interval between lines.
pub fn settings() -> (Mode, Duration) {
    let (quiet, every) = *SETTINGS.lock().unwrap_or_else(|p| p.into_inner());
    (
        Mode::detect(quiet),
        every.unwrap_or(Duration::from_secs_f64(LINE_EVERY)),
    )
}

/// A bar of `len` ticks on stderr, drawn with `template`, that log lines print above.
fn show_bar(len: u64, template: &str) -> ProgressBar {
    let bar = ProgressBar::with_draw_target(Some(len), ProgressDrawTarget::stderr());
    bar.set_style(
        ProgressStyle::with_template(template)
            .expect("a valid template")
            .progress_chars("=> "),
    );
    *BAR.lock().unwrap_or_else(|p| p.into_inner()) = Some(bar.clone());
    bar
}

fn hide_bar(bar: ProgressBar) {
    *BAR.lock().unwrap_or_else(|p| p.into_inner()) = None;
    bar.finish_and_clear();
}

/// How a command reports its progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    Bar,
    Lines,
    Quiet,
}

impl Mode {
    /// A bar on a terminal, lines elsewhere, nothing when asked.
    pub fn detect(quiet: bool) -> Mode {
        if quiet {
            Mode::Quiet
        } else if std::io::stderr().is_terminal() {
            Mode::Bar
        } else {
            Mode::Lines
        }
    }
}

/// Seconds between plain lines, by default, and the range of `--progress-every`.
pub const LINE_EVERY: f64 = 10.0;
pub const LINE_EVERY_RANGE: (f64, f64) = (0.1, 3600.0);

/// `--progress-every`, checked.
pub fn line_every(seconds: Option<f64>) -> anyhow::Result<Duration> {
    let s = seconds.unwrap_or(LINE_EVERY);
    let (lo, hi) = LINE_EVERY_RANGE;
    if !(s.is_finite() && (lo..=hi).contains(&s)) {
        anyhow::bail!("--progress-every must be in [{lo}, {hi}] s, got {s}");
    }
    Ok(Duration::from_secs_f64(s))
}
const TICKS: u64 = 1000;

/// `1h02m`, `3m20s`, `12s`.
pub fn duration(seconds: f64) -> String {
    if !seconds.is_finite() {
        return "?".into();
    }
    let s = seconds.round() as u64;
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, (s % 3600) / 60)
    } else if s >= 60 {
        format!("{}m{:02}s", s / 60, s % 60)
    } else {
        format!("{s}s")
    }
}

/// The step, realizations, rate and time left, as one line.
pub fn summary(progress: &Progress, eta: Option<EtaReading>, started: Instant) -> String {
    let live = progress.live();
    let mut parts = Vec::new();
    if let Some(step) = &live.step {
        parts.push(step.clone());
    }
    if let (Some(done), Some(n)) = (live.realizations_done, live.realizations) {
        parts.push(format!("{done}/{n} realizations"));
    }
    if let Some(e) = eta {
        parts.push(format!("{:.1} %", 100.0 * e.fraction));
        let minutes = started.elapsed().as_secs_f64() / 60.0;
        if e.measured && minutes > 0.0 {
            parts.push(format!(
                "{}/{} in all, {:.1}/min",
                e.realizations_done,
                e.realizations,
                e.realizations_done as f64 / minutes
            ));
        }
        parts.push(match e.remaining {
            Some(r) if e.measured => format!("ETA {}", duration(r)),
            Some(r) => format!("ETA ~{} (estimate)", duration(r)),
            None => "ETA after the first realization".into(),
        });
    }
    parts.join(" · ")
}

/// Reports `progress` until dropped.
pub struct Reporter {
    task: Option<tokio::task::JoinHandle<()>>,
    bar: Option<ProgressBar>,
}

impl Reporter {
    /// Starts reporting on the current tokio runtime.
    pub fn start(progress: Progress, mode: Mode, every: Duration) -> Reporter {
        let started = Instant::now();
        match mode {
            Mode::Quiet => Reporter {
                task: None,
                bar: None,
            },
            Mode::Lines => {
                let task = tokio::spawn(async move {
                    let mut tick = tokio::time::interval(every);
                    tick.tick().await;
                    loop {
                        tick.tick().await;
                        tracing::info!("progress: {}", summary(&progress, progress.eta(), started));
                    }
                });
                Reporter {
                    task: Some(task),
                    bar: None,
                }
            }
            Mode::Bar => {
                let bar = show_bar(TICKS, "{bar:30.cyan/blue} {msg}");
                let shown = bar.clone();
                let task = tokio::spawn(async move {
                    let mut tick = tokio::time::interval(Duration::from_millis(200));
                    loop {
                        tick.tick().await;
                        let eta = progress.eta();
                        if let Some(e) = eta {
                            shown.set_position((e.fraction * TICKS as f64) as u64);
                        }
                        shown.set_message(summary(&progress, eta, started));
                    }
                });
                Reporter {
                    task: Some(task),
                    bar: Some(bar),
                }
            }
        }
    }
}

impl Drop for Reporter {
    fn drop(&mut self) {
        if let Some(t) = self.task.take() {
            t.abort();
        }
        if let Some(bar) = self.bar.take() {
            hide_bar(bar);
        }
    }
}

/// A count towards a known total (cycles, frames, steps), shown as the configured mode says:
/// for the commands whose work is one loop.
pub struct Counter {
    label: String,
    total: u64,
    done: u64,
    started: Instant,
    every: Duration,
    last_line: Instant,
    mode: Mode,
    bar: Option<ProgressBar>,
}

impl Counter {
    pub fn new(label: &str, total: u64) -> Counter {
        let (mode, every) = settings();
        let bar = (mode == Mode::Bar).then(|| {
            let bar = show_bar(
                total,
                "{bar:30.cyan/blue} {msg} {pos}/{len} · {per_sec} · ETA {eta}",
            );
            bar.set_message(label.to_string());
            bar
        });
        let now = Instant::now();
        Counter {
            label: label.to_string(),
            total,
            done: 0,
            started: now,
            every,
            last_line: now,
            mode,
            bar,
        }
    }

    /// `done` of the total are done now.
    pub fn set(&mut self, done: u64) {
        self.done = done.min(self.total);
        if let Some(bar) = &self.bar {
            bar.set_position(self.done);
        } else if self.mode == Mode::Lines && self.last_line.elapsed() >= self.every {
            self.last_line = Instant::now();
            tracing::info!("progress: {}", self.line());
        }
    }

    /// `label: done/total · rate/s · ETA`.
    pub fn line(&self) -> String {
        let elapsed = self.started.elapsed().as_secs_f64();
        let rate = self.done as f64 / elapsed.max(1e-9);
        let eta = if self.done > 0 {
            duration((self.total - self.done) as f64 / rate)
        } else {
            "?".into()
        };
        format!(
            "{}: {}/{} · {:.1}/s · ETA {eta}",
            self.label, self.done, self.total, rate
        )
    }
}

impl Drop for Counter {
    fn drop(&mut self) {
        if let Some(bar) = self.bar.take() {
            hide_bar(bar);
        }
    }
}

/// stderr for the log, printing above the bar while one is shown. Each event's bytes are
/// gathered and written at once, so the bar is hidden and redrawn once per line.
#[derive(Default)]
pub struct LogWriter {
    buf: Vec<u8>,
}

impl Write for LogWriter {
    fn write(&mut self, data: &[u8]) -> std::io::Result<usize> {
        self.buf.extend_from_slice(data);
        Ok(data.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Drop for LogWriter {
    fn drop(&mut self) {
        let bytes = std::mem::take(&mut self.buf);
        let write = || {
            let _ = std::io::stderr().write_all(&bytes);
        };
        match BAR.lock().unwrap_or_else(|p| p.into_inner()).as_ref() {
            Some(bar) => bar.suspend(write),
            None => write(),
        }
    }
}

/// The `MakeWriter` of the log's stderr layer.
pub fn log_writer() -> LogWriter {
    LogWriter::default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_read_as_people_write_them() {
        assert_eq!(duration(12.4), "12s");
        assert_eq!(duration(200.0), "3m20s");
        assert_eq!(duration(3720.0), "1h02m");
        assert_eq!(duration(f64::NAN), "?");
    }

    #[test]
    fn the_summary_names_step_realizations_and_eta() {
        let p = Progress::new();
        let started = Instant::now();
        assert_eq!(summary(&p, None, started), "");
        let eta = EtaReading {
            fraction: 0.25,
            elapsed: 60.0,
            remaining: Some(180.0),
            measured: true,
            realizations_done: 3,
            realizations: 12,
        };
        let line = summary(&p, Some(eta), started);
        assert!(
            line.contains("25.0 %") && line.contains("ETA 3m00s") && line.contains("3/12 in all"),
            "{line}"
        );
        let prior = EtaReading {
            measured: false,
            ..eta
        };
        assert!(summary(&p, Some(prior), started).contains("(estimate)"));
    }
}
