//! How a run goes wrong: during it ([`RunError`], one type for every protocol kind, so that an
//! abort is told from a failure by its variant, [`RunError::Cancelled`], never by its
//! message), and around it ([`RunnerError`]: its inputs, its files).

use crate::protocol::ProtocolError;
use crate::recorder::RecorderError;
use kovacs_drivers::DriverError;
use kovacs_drivers::edges::EdgeError;
use kovacs_drivers::lab::RigConfigError;
use kovacs_sim::scene::SceneError;
use std::path::PathBuf;

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Driver(#[from] DriverError),
    #[error("cannot locate {what} in the scope trace: {source}")]
    Locate { what: String, source: EdgeError },
    #[error(
        "no steady state at Gamma = {gamma} after {waited:.2} s (last relative drift between windows {relative_drift:.2e})"
    )]
    NotSteady {
        gamma: f64,
        waited: f64,
        relative_drift: f64,
    },
    #[error("level check failed at Gamma = {commanded}: {message}")]
    Level {
        commanded: f64,
        measured: f64,
        message: String,
    },
    #[error(
        "T_s*(Gamma_w = {gamma_w}) = {t_star:.4e} J is not crossed by the averaged relaxation \
         (T from {t_first:.4e} to {t_last:.4e} J): Gamma_w must give a steady temperature \
         between T_s and T_0, and relaxation.record must be long enough"
    )]
    NoCrossing {
        gamma_w: f64,
        t_star: f64,
        t_first: f64,
        t_last: f64,
    },
    /// The measurements are in, but their analysis found nothing to report (a step-down
    /// collapse with no curve above the noise, a manifold with no overlap, a plan that does
    /// not fit the protocol).
    #[error("{0}")]
    Analysis(String),
    /// The recording could not be written; what it holds so far is kept.
    #[error("recorder: {0}")]
    Recorder(String),
    /// The run's cancellation token fired: the operator, a signal or a shutdown asked for it.
    #[error("the run was cancelled")]
    Cancelled,
    #[error("a realization task failed: {0}")]
    Task(String),
    /// The stop that followed a realization (finished, failed or cancelled) was not
    /// confirmed: what the operator must hear first, whatever else went wrong.
    #[error("{stop}{ended}", ended = ended(.cause))]
    ShakerUnknown {
        stop: DriverError,
        /// Why the realization had ended, where it failed.
        cause: Option<Box<RunError>>,
    },
    #[error("internal error: {0}")]
    Internal(&'static str),
}

fn ended(cause: &Option<Box<RunError>>) -> String {
    cause
        .as_ref()
        .map(|c| format!("; the realization had ended: {c}"))
        .unwrap_or_default()
}

impl RunError {
    /// The instrument a driver failure came from.
    pub fn instrument(&self) -> Option<kovacs_drivers::Instrument> {
        match self {
            RunError::Driver(e) => Some(e.instrument),
            RunError::ShakerUnknown { stop, .. } => Some(stop.instrument),
            _ => None,
        }
    }
}

/// What goes wrong around a run: its inputs before it starts, its files after it ends. What
/// goes wrong during it is a [`RunError`] in the report.
#[derive(Debug, thiserror::Error)]
pub enum RunnerError {
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
    #[error("no protocol file {spec}, and no embedded protocol of that name ({})", crate::protocol::kinds::NAMED_PROTOCOLS.join(", "))]
    NoProtocol { spec: String },
    #[error(transparent)]
    Scene(#[from] SceneError),
    #[error(transparent)]
    RigConfig(#[from] RigConfigError),
    #[error("--rig and --scene exclude each other: a run drives the lab rig or a simulated one")]
    RigAndScene,
    #[error("pace must be a positive number of simulated seconds per second, got {0}")]
    Pace(f64),
    #[error("cannot connect the rig {rig}: {source}")]
    Connect { rig: String, source: DriverError },
    #[error(transparent)]
    Recorder(#[from] RecorderError),
    #[error("cannot write {}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("cannot serialize the results: {0}")]
    Json(#[from] serde_json::Error),
}
