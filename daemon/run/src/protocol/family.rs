//! The protocol file of a family of relaxations: for each of several Gamma_0, N_r realizations
//! of a quench from a freshly prepared steady state at Gamma_0 to one Gamma_s; and the steady
//! state at Gamma_s they relax to. What the family measured ([`FamilyData`]) is analysed by
//! [`super::stepdown`] (the time-shift collapse of Fig. 4a) or [`super::manifold`] (Tz against
//! T, Fig. 4b); `crate::experiment::family` runs it.

use super::config::ProtocolError;
use super::kinds::ProtocolKind;
use super::sections::{Acquisition, Fields, RelaxationRecord};
use crate::analysis::AveragedCurve;
use crate::analysis::steady::SteadyCriteria;
use crate::series::SteadyValue;
use kovacs_drivers::{Gamma, Hertz};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// What the step-down collapse fits (see [`super::stepdown::collapse`]).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct CollapseCriteria {
    /// Seconds after the quench left out of every curve: the kinetic transient, which no time
    /// shift can collapse.
    pub skip: f64,
    /// Smallest T/T_s - 1 fitted: below it the logarithm is dominated by the uncertainty of
    /// T_s itself.
    pub floor: f64,
    /// ...and a point is fitted only while T/T_s - 1 exceeds this many standard errors (of the
    /// curve and of T_s together).
    pub noise_z: f64,
}

impl Default for CollapseCriteria {
    fn default() -> Self {
        CollapseCriteria {
            skip: 0.0,
            floor: 1e-3,
            noise_z: 3.0,
        }
    }
}

/// How the manifold's spread is measured (see [`super::manifold::manifold`]).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TransientCriteria {
    /// Seconds after the quench that count as the transient: the fast (kinetic) mode's
    /// lifetime, after which Tz should be a function of T alone.
    pub skip: f64,
    /// Bins in ln(T/T_s) over which the curves are compared.
    pub bins: u32,
}

impl Default for TransientCriteria {
    fn default() -> Self {
        TransientCriteria {
            skip: 0.0,
            bins: 40,
        }
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawFamily {
    kind: String,
    name: String,
    #[serde(default)]
    description: String,
    frequency: f64,
    gamma_0: Vec<f64>,
    gamma_s: f64,
    realizations: u32,
    camera_fps: f64,
    #[serde(default = "default_seed")]
    seed: u64,
    steady: SteadyCriteria,
    relaxation: RelaxationRecord,
    collapse: Option<CollapseCriteria>,
    transient: Option<TransientCriteria>,
}

fn default_seed() -> u64 {
    1
}

/// A validated step-down or manifold protocol.
#[derive(Debug, Clone, Serialize)]
pub struct FamilyProtocol {
    pub kind: ProtocolKind,
    pub name: String,
    pub description: String,
    pub frequency: Hertz,
    /// The initial levels, in file order.
    pub gamma_0: Vec<Gamma>,
    pub gamma_s: Gamma,
    pub realizations: u32,
    pub camera_fps: Hertz,
    pub seed: u64,
    pub steady: SteadyCriteria,
    pub relaxation: RelaxationRecord,
    pub collapse: CollapseCriteria,
    pub transient: TransientCriteria,
    #[serde(skip)]
    pub source: String,
}

impl FamilyProtocol {
    pub fn load(path: &Path) -> Result<FamilyProtocol, ProtocolError> {
        FamilyProtocol::from_toml(
            &super::config::read_file(path)?,
            &path.display().to_string(),
        )
    }

    pub fn from_toml(text: &str, origin: &str) -> Result<FamilyProtocol, ProtocolError> {
        let raw: RawFamily = toml::from_str(text).map_err(|e| ProtocolError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        let mut p = validate(raw, origin)?;
        p.source = text.to_string();
        Ok(p)
    }

    /// What every realization of this family measures with.
    pub fn acquisition(&self) -> Acquisition {
        Acquisition {
            frequency: self.frequency,
            camera_fps: self.camera_fps,
            steady: self.steady,
        }
    }
}

fn validate(raw: RawFamily, origin: &str) -> Result<FamilyProtocol, ProtocolError> {
    let f = Fields { origin };
    let kind = match raw.kind.as_str() {
        "step-down" => ProtocolKind::StepDown,
        "manifold" => ProtocolKind::Manifold,
        other => {
            return Err(f.bad(
                "kind",
                format!("= \"{other}\": this file format is for step-down and manifold"),
            ));
        }
    };
    f.name(&raw.name)?;
    f.description(&raw.description)?;
    let acquisition = f.acquisition(raw.frequency, raw.camera_fps, raw.steady)?;
    let gamma_s = f.gamma("gamma_s", raw.gamma_s)?;
    f.levels("gamma_0", raw.gamma_0.len())?;
    let min_curves = if kind == ProtocolKind::StepDown { 2 } else { 1 };
    if raw.gamma_0.len() < min_curves {
        return Err(f.bad(
            "gamma_0",
            format!("must list at least {min_curves} levels to compare"),
        ));
    }
    let mut gamma_0 = Vec::with_capacity(raw.gamma_0.len());
    for (i, &g) in raw.gamma_0.iter().enumerate() {
        let field = format!("gamma_0[{i}]");
        let g = f.gamma(&field, g)?;
        if g == gamma_s {
            return Err(f.bad(&field, format!("= {} equals gamma_s", g.value())));
        }
        if kind == ProtocolKind::StepDown && g < gamma_s {
            return Err(f.bad(
                &field,
                format!(
                    "= {} is below gamma_s = {}: a step-down quenches downwards",
                    g.value(),
                    raw.gamma_s
                ),
            ));
        }
        if gamma_0.contains(&g) {
            return Err(f.bad(&field, format!("= {} is listed twice", g.value())));
        }
        gamma_0.push(g);
    }
    f.count("realizations", raw.realizations)?;
    let relaxation = f.relaxation(raw.relaxation)?;
    let collapse = match (kind, raw.collapse) {
        (ProtocolKind::Manifold, Some(_)) => {
            return Err(f.bad(
                "collapse",
                "belongs to step-down protocols; a manifold protocol has [transient]".into(),
            ));
        }
        (_, c) => c.unwrap_or_default(),
    };
    let transient = match (kind, raw.transient) {
        (ProtocolKind::StepDown, Some(_)) => {
            return Err(f.bad(
                "transient",
                "belongs to manifold protocols; a step-down protocol has [collapse]".into(),
            ));
        }
        (_, t) => t.unwrap_or_default(),
    };
    f.within("collapse.skip", collapse.skip)?;
    f.within("collapse.floor", collapse.floor)?;
    f.within("collapse.noise_z", collapse.noise_z)?;
    for (field, skip) in [
        ("collapse.skip", collapse.skip),
        ("transient.skip", transient.skip),
    ] {
        if skip >= relaxation.record {
            return Err(f.bad(
                field,
                format!(
                    "= {} s leaves nothing of relaxation.record = {} s",
                    skip, relaxation.record
                ),
            ));
        }
    }
    f.within("transient.skip", transient.skip)?;
    f.count("transient.bins", transient.bins)?;
    Ok(FamilyProtocol {
        kind,
        name: raw.name,
        description: raw.description,
        frequency: acquisition.frequency,
        gamma_0,
        gamma_s,
        realizations: raw.realizations,
        camera_fps: acquisition.camera_fps,
        seed: raw.seed,
        steady: acquisition.steady,
        relaxation,
        collapse,
        transient,
        source: String::new(),
    })
}

/// The averaged relaxation from one Gamma_0.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct FamilyCurve {
    pub gamma_0: f64,
    /// The mean T over the `pre` seconds before the quench: the steady T at Gamma_0.
    #[serde(rename = "T_0")]
    pub t_0: f64,
    /// The same for Tz, where the frames carry it.
    #[serde(rename = "Tz_0")]
    pub tz_0: Option<f64>,
    pub realizations: u32,
    /// "T" and, where measured, "Tz" and "K", against t from the located quench.
    pub curves: BTreeMap<String, AveragedCurve>,
}

/// What a family run measured.
#[derive(Debug, Clone)]
pub struct FamilyData {
    /// The steady state at Gamma_s.
    pub steady_s: SteadyValue,
    /// In the protocol's order of Gamma_0.
    pub curves: Vec<FamilyCurve>,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::protocol::Protocol;

    pub(crate) const STEP_DOWN: &str = r#"
kind = "step-down"
name = "t"
frequency = 643.217
gamma_0 = [12.5, 11.5]
gamma_s = 5.0
realizations = 2
camera_fps = 1000.0
[steady]
window = 0.05
rel_tol = 0.02
z = 3.0
consecutive = 3
max_wait = 10.0
average = 0.5
level_cycles = 64
level_tolerance = 0.05
[relaxation]
pre = 0.02
record = 1.0
[collapse]
skip = 0.05
floor = 0.02
noise_z = 3.0
"#;

    fn err(text: &str) -> String {
        FamilyProtocol::from_toml(text, "t")
            .unwrap_err()
            .to_string()
    }

    #[test]
    fn the_md_protocol_files_read() {
        let p = FamilyProtocol::from_toml(
            include_str!("../../../../protocols/md-stepdown.toml"),
            "md-stepdown",
        )
        .unwrap();
        assert_eq!(p.kind, ProtocolKind::StepDown);
        assert_eq!(p.gamma_0.len(), 7);
        let p = FamilyProtocol::from_toml(
            include_str!("../../../../protocols/md-manifold.toml"),
            "md-manifold",
        )
        .unwrap();
        assert_eq!(p.kind, ProtocolKind::Manifold);
        assert_eq!(p.gamma_0.len(), 11);
        let k = Protocol::from_toml(
            include_str!("../../../../protocols/paper-md.toml"),
            "paper-md",
        )
        .unwrap();
        assert_eq!(k.gamma_w.len(), 7);
    }

    #[test]
    fn a_valid_file_reads() {
        let p = FamilyProtocol::from_toml(STEP_DOWN, "t").unwrap();
        assert_eq!(p.kind, ProtocolKind::StepDown);
        assert_eq!(p.gamma_0.len(), 2);
        assert_eq!(p.collapse.skip, 0.05);
        assert_eq!(p.acquisition().steady, p.steady);
    }

    #[test]
    fn bad_fields_are_named() {
        let e = err(&STEP_DOWN.replace("gamma_0 = [12.5, 11.5]", "gamma_0 = [12.5, 4.5]"));
        assert!(e.contains("`gamma_0[1]`") && e.contains("below"), "{e}");
        let e = err(&STEP_DOWN.replace("gamma_0 = [12.5, 11.5]", "gamma_0 = [12.5]"));
        assert!(e.contains("`gamma_0`"), "{e}");
        let e = err(&STEP_DOWN.replace("gamma_0 = [12.5, 11.5]", "gamma_0 = [12.5, 12.5]"));
        assert!(e.contains("`gamma_0[1]`") && e.contains("twice"), "{e}");
        let e = err(&STEP_DOWN.replace("skip = 0.05", "skip = 2.0"));
        assert!(e.contains("`collapse.skip`"), "{e}");
        let e = err(&STEP_DOWN.replace("floor = 0.02", "floor = -1"));
        assert!(e.contains("`collapse.floor`"), "{e}");
        let e = err(&STEP_DOWN.replace("noise_z = 3.0", "noise = 3.0"));
        assert!(e.contains("noise"), "{e}");
        let e = err(&STEP_DOWN.replace("[collapse]", "[transient]"));
        assert!(e.contains("skip") || e.contains("`transient`"), "{e}");
        let e = err(&STEP_DOWN.replace("\"step-down\"", "\"kovacs\""));
        assert!(e.contains("`kind`"), "{e}");
        let manifold = STEP_DOWN
            .replace("\"step-down\"", "\"manifold\"")
            .replace("[12.5, 11.5]", "[2.5, 12.5]");
        let e = err(&manifold);
        assert!(e.contains("`collapse`"), "{e}");
        let manifold = manifold.replace(
            "[collapse]\nskip = 0.05\nfloor = 0.02\nnoise_z = 3.0",
            "[transient]\nskip = 0.05\nbins = 1",
        );
        let e = err(&manifold);
        assert!(e.contains("`transient.bins`"), "{e}");
        let ok = manifold.replace("bins = 1", "bins = 30");
        let p = FamilyProtocol::from_toml(&ok, "t").unwrap();
        assert_eq!(p.kind, ProtocolKind::Manifold);
        assert_eq!(p.transient.bins, 30);
        let e = err(&ok.replace("[2.5, 12.5]", "[2.5, 5.0]"));
        assert!(e.contains("`gamma_0[1]`") && e.contains("equals"), "{e}");
    }
}
