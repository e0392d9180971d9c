//! Protocol files: what a Kovacs run does, in TOML. Read into raw numbers first and then
//! validated into typed values, so that every refusal names the field that is wrong, before
//! anything runs.

pub use super::sections::RelaxationRecord;
use super::sections::{Acquisition, Fields};
use crate::analysis::bootstrap::BootstrapSpec;
pub use crate::analysis::steady::SteadyCriteria;
use kovacs_drivers::{Gamma, Hertz};
use serde::Deserialize;
use std::path::Path;

/// The paper's simulation protocol, embedded so that `kovacsd run` needs no files.
pub const PAPER_SIMULATION: &str = include_str!("../../../../protocols/paper-simulation.toml");
/// The paper's experimental protocol.
pub const PAPER_EXPERIMENT: &str = include_str!("../../../../protocols/paper-experiment.toml");

#[derive(Debug, thiserror::Error)]
pub enum ProtocolError {
    #[error("cannot read protocol file {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("protocol {origin}: {message}")]
    Parse { origin: String, message: String },
    #[error("protocol {origin}: `{field}` {message}")]
    Invalid {
        origin: String,
        field: String,
        message: String,
    },
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawProtocol {
    /// Only "kovacs" here; the other kinds have their own files (see [`super::kinds`]).
    #[serde(default)]
    kind: Option<String>,
    name: String,
    #[serde(default)]
    description: String,
    frequency: f64,
    gamma_0: f64,
    gamma_s: f64,
    gamma_w: Vec<f64>,
    realizations: u32,
    camera_fps: f64,
    #[serde(default = "default_seed")]
    seed: u64,
    steady: SteadyCriteria,
    relaxation: RelaxationRecord,
    kovacs: KovacsRecord,
    #[serde(default)]
    kurtosis: KurtosisCriterion,
    #[serde(default)]
    bootstrap: BootstrapSpec,
}

fn default_seed() -> u64 {
    1
}

/// Record length of the Kovacs runs (step 5).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct KovacsRecord {
    /// Seconds recorded after the switch to Gamma_w.
    pub record: f64,
}

/// The criterion for the kurtosis time t_m.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields)]
pub struct KurtosisCriterion {
    /// t_m is the time from which on the averaged kurtosis stays within this relative band of
    /// its steady value at Gamma_w.
    pub band: f64,
}

impl Default for KurtosisCriterion {
    fn default() -> Self {
        KurtosisCriterion { band: 0.02 }
    }
}

/// A validated protocol.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Protocol {
    pub name: String,
    pub description: String,
    pub frequency: Hertz,
    pub gamma_0: Gamma,
    pub gamma_s: Gamma,
    pub gamma_w: Vec<Gamma>,
    pub realizations: u32,
    pub camera_fps: Hertz,
    pub seed: u64,
    pub steady: SteadyCriteria,
    pub relaxation: RelaxationRecord,
    pub kovacs: KovacsRecord,
    pub kurtosis: KurtosisCriterion,
    pub bootstrap: BootstrapSpec,
    /// The file text, recorded with the run.
    #[serde(skip)]
    pub source: String,
}

impl Protocol {
    /// What every realization of this protocol measures with.
    pub fn acquisition(&self) -> Acquisition {
        Acquisition {
            frequency: self.frequency,
            camera_fps: self.camera_fps,
            steady: self.steady,
        }
    }

    pub fn paper_simulation() -> Protocol {
        Protocol::from_toml(PAPER_SIMULATION, "paper-simulation (embedded)")
            .expect("embedded protocol is valid")
    }

    /// A protocol by file path.
    pub fn load(path: &Path) -> Result<Protocol, ProtocolError> {
        Protocol::from_toml(&read_file(path)?, &path.display().to_string())
    }

    /// An embedded protocol by name.
    pub fn named(name: &str) -> Option<Protocol> {
        let text = match name {
            "paper-simulation" => PAPER_SIMULATION,
            "paper-experiment" => PAPER_EXPERIMENT,
            _ => return None,
        };
        Some(Protocol::from_toml(text, name).expect("embedded protocol is valid"))
    }

    pub fn from_toml(text: &str, origin: &str) -> Result<Protocol, ProtocolError> {
        let raw: RawProtocol = toml::from_str(text).map_err(|e| ProtocolError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        let mut p = validate(raw, origin)?;
        p.source = text.to_string();
        Ok(p)
    }
}

/// A protocol file's text, whatever its kind.
pub(crate) fn read_file(path: &Path) -> Result<String, ProtocolError> {
    std::fs::read_to_string(path).map_err(|source| ProtocolError::Io {
        path: path.display().to_string(),
        source,
    })
}

fn validate(raw: RawProtocol, origin: &str) -> Result<Protocol, ProtocolError> {
    let f = Fields { origin };
    if let Some(kind) = raw.kind.as_deref()
        && kind != "kovacs"
    {
        return Err(f.bad(
            "kind",
            format!(
                "= \"{kind}\" is not a Kovacs protocol; run it with `kovacsd run`, which reads every kind"
            ),
        ));
    }
    f.name(&raw.name)?;
    f.description(&raw.description)?;
    let acquisition = f.acquisition(raw.frequency, raw.camera_fps, raw.steady)?;
    let gamma_0 = f.gamma("gamma_0", raw.gamma_0)?;
    let gamma_s = f.gamma("gamma_s", raw.gamma_s)?;
    if gamma_s >= gamma_0 {
        return Err(f.bad(
            "gamma_s",
            format!(
                "({}) must be below gamma_0 ({}): the Kovacs protocol quenches downwards",
                raw.gamma_s, raw.gamma_0
            ),
        ));
    }
    if raw.gamma_w.is_empty() {
        return Err(f.bad("gamma_w", "must list at least one Gamma_w".into()));
    }
    f.levels("gamma_w", raw.gamma_w.len())?;
    let mut gamma_w = Vec::with_capacity(raw.gamma_w.len());
    for (i, &g) in raw.gamma_w.iter().enumerate() {
        let field = format!("gamma_w[{i}]");
        let g = f.gamma(&field, g)?;
        if !(g > gamma_s && g < gamma_0) {
            return Err(f.bad(
                &field,
                format!(
                    "= {} is outside (gamma_s, gamma_0) = ({}, {})",
                    g.value(),
                    raw.gamma_s,
                    raw.gamma_0
                ),
            ));
        }
        if gamma_w.contains(&g) {
            return Err(f.bad(&field, format!("= {} is listed twice", g.value())));
        }
        gamma_w.push(g);
    }
    f.count("realizations", raw.realizations)?;
    let relaxation = f.relaxation(raw.relaxation)?;
    f.within("kovacs.record", raw.kovacs.record)?;
    f.within("kurtosis.band", raw.kurtosis.band)?;
    f.count("bootstrap.resamples", raw.bootstrap.resamples)?;
    Ok(Protocol {
        name: raw.name,
        description: raw.description,
        frequency: acquisition.frequency,
        gamma_0,
        gamma_s,
        gamma_w,
        realizations: raw.realizations,
        camera_fps: acquisition.camera_fps,
        seed: raw.seed,
        steady: acquisition.steady,
        relaxation,
        kovacs: raw.kovacs,
        kurtosis: raw.kurtosis,
        bootstrap: raw.bootstrap,
        source: String::new(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(text: &str) -> String {
        Protocol::from_toml(text, "test").unwrap_err().to_string()
    }

    #[test]
    fn embedded_protocols_are_valid() {
        let p = Protocol::paper_simulation();
        assert_eq!(p.gamma_w.len(), 7);
        assert_eq!(p.frequency.value(), 643.217);
        let e = Protocol::named("paper-experiment").unwrap();
        assert_eq!(e.realizations, 5);
        assert_eq!(e.gamma_s.value(), 3.15);
        assert!(Protocol::named("nope").is_none());
    }

    #[test]
    fn unknown_key_is_named() {
        let e = err(&PAPER_SIMULATION.replace("seed = 1", "sed = 1"));
        assert!(e.contains("sed"), "{e}");
        let e = err(&PAPER_SIMULATION.replace("z = 3.0", "zz = 3.0"));
        assert!(e.contains("zz"), "{e}");
    }

    #[test]
    fn negative_and_non_finite_gamma_are_named() {
        let e = err(&PAPER_SIMULATION.replace("gamma_s = 5.0", "gamma_s = -5.0"));
        assert!(e.contains("`gamma_s`") && e.contains("-5"), "{e}");
        let e = err(&PAPER_SIMULATION.replace("gamma_0 = 12.5", "gamma_0 = inf"));
        assert!(e.contains("`gamma_0`"), "{e}");
        let e = err(&PAPER_SIMULATION.replace("11.5, 10.5", "nan, 10.5"));
        assert!(e.contains("`gamma_w[0]`"), "{e}");
    }

    #[test]
    fn empty_and_out_of_range_gamma_w_are_named() {
        let e = err(&PAPER_SIMULATION.replace(
            "gamma_w = [11.5, 10.5, 9.5, 8.5, 7.5, 6.5, 5.5]",
            "gamma_w = []",
        ));
        assert!(e.contains("`gamma_w`"), "{e}");
        let e = err(&PAPER_SIMULATION.replace("6.5, 5.5]", "6.5, 4.5]"));
        assert!(e.contains("`gamma_w[6]`") && e.contains("outside"), "{e}");
        let e = err(&PAPER_SIMULATION.replace("[11.5,", "[13.0,"));
        assert!(e.contains("`gamma_w[0]`"), "{e}");
    }

    #[test]
    fn quench_must_go_down() {
        let e = err(&PAPER_SIMULATION.replace("gamma_s = 5.0", "gamma_s = 13.0"));
        assert!(e.contains("`gamma_s`"), "{e}");
    }
}
