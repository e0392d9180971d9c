//! The budget a run is admitted against (`kovacs_run::admission`), as `kovacsd run` and
//! `kovacsd serve` take it, and the line that reports a run's estimate.

use clap::Args;
use kovacs_run::admission::{self, Budget, Estimate};

/// `--max-rig-hours`, `--max-memory-gib`, `--max-recording-gib` (docs/PROTOCOLS.md).
#[derive(Args, Debug, Clone, Default)]
pub struct BudgetArgs {
    /// Refuse a run whose worst case takes longer on the rig, hours [default: 48; 0.001..=8760].
    #[arg(long)]
    pub max_rig_hours: Option<f64>,
    /// Refuse a run whose data would need more memory, GiB [default: 4; 0.01..=1024].
    #[arg(long)]
    pub max_memory_gib: Option<f64>,
    /// Refuse a run whose recording could grow larger, GiB [default: 64; 0.01..=100000].
    #[arg(long)]
    pub max_recording_gib: Option<f64>,
}

impl BudgetArgs {
    /// The options over `base` (the defaults, or a config file's), validated.
    pub fn over(&self, base: Budget) -> anyhow::Result<Budget> {
        let b = Budget {
            max_rig_hours: self.max_rig_hours.unwrap_or(base.max_rig_hours),
            max_memory_gib: self.max_memory_gib.unwrap_or(base.max_memory_gib),
            max_recording_gib: self.max_recording_gib.unwrap_or(base.max_recording_gib),
        };
        b.validate()
            .map_err(|e| anyhow::anyhow!("--{}: {e}", e.field.replace('_', "-")))?;
        Ok(b)
    }
}

/// One line for the log: what the run will take.
pub fn describe(e: &Estimate) -> String {
    let span = admission::hours;
    let mut line = format!(
        "estimate: {} realizations, {} to {} of rig time, recording up to {:.1} MB, data in \
         memory up to {:.1} MB",
        e.realizations,
        span(e.rig_seconds_min),
        span(e.rig_seconds_max),
        e.recording_bytes / 1e6,
        e.memory_bytes / 1e6
    );
    if let Some(cpu) = e.md_cpu_seconds {
        line.push_str(&format!(", MD compute up to {} of CPU", span(cpu)));
    }
    line
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_override_and_are_checked() {
        let args = BudgetArgs {
            max_rig_hours: Some(2.0),
            ..BudgetArgs::default()
        };
        let b = args.over(Budget::default()).unwrap();
        assert_eq!(b.max_rig_hours, 2.0);
        assert_eq!(b.max_memory_gib, Budget::default().max_memory_gib);
        let bad = BudgetArgs {
            max_memory_gib: Some(0.0),
            ..BudgetArgs::default()
        };
        let e = bad.over(Budget::default()).unwrap_err().to_string();
        assert!(e.contains("--max-memory-gib"), "{e}");
    }
}
