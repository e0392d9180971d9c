//! What every protocol kind has in common: the acquisition (drive frequency, frame rate,
//! steady criteria), the relaxation record, and the checks of their numbers. Each kind's file
//! reads its own table of fields and hands the shared ones to the checks here, so a refusal
//! reads the same whatever the kind.

use super::config::ProtocolError;
use crate::analysis::steady::SteadyCriteria;
use kovacs_drivers::{Gamma, Hertz};
use serde::{Deserialize, Serialize};

/// Record lengths of a relaxation (step 3 of a Kovacs run, every curve of a family).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct RelaxationRecord {
    /// Seconds recorded before the quench.
    pub pre: f64,
    /// Seconds recorded after the quench.
    pub record: f64,
}

/// What a realization measures with: the drive frequency, the camera's frame rate and when a
/// steady state counts as reached. Measurement code takes this, never a whole protocol.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Acquisition {
    pub frequency: Hertz,
    pub camera_fps: Hertz,
    pub steady: SteadyCriteria,
}

/// The checks of one protocol file's numbers, each refusal naming its field and the file.
pub struct Fields<'a> {
    pub origin: &'a str,
}

impl Fields<'_> {
    pub fn bad(&self, field: &str, message: String) -> ProtocolError {
        ProtocolError::Invalid {
            origin: self.origin.to_string(),
            field: field.to_string(),
            message,
        }
    }

    pub fn positive(&self, field: &str, v: f64) -> Result<f64, ProtocolError> {
        if v.is_finite() && v > 0.0 {
            Ok(v)
        } else {
            Err(self.bad(field, format!("must be finite and > 0, got {v}")))
        }
    }

    pub fn non_negative(&self, field: &str, v: f64) -> Result<f64, ProtocolError> {
        if v.is_finite() && v >= 0.0 {
            Ok(v)
        } else {
            Err(self.bad(field, format!("must be finite and >= 0, got {v}")))
        }
    }

    pub fn at_least_one(&self, field: &str, v: u32) -> Result<u32, ProtocolError> {
        if v == 0 {
            Err(self.bad(field, "must be at least 1".into()))
        } else {
            Ok(v)
        }
    }

    pub fn gamma(&self, field: &str, v: f64) -> Result<Gamma, ProtocolError> {
        Gamma::new(v).map_err(|_| self.bad(field, format!("must be a finite Gamma >= 0, got {v}")))
    }

    /// The drive frequency and the frame rate, then the steady criteria (which need the
    /// frame rate: a test window must hold frames enough for a mean and its error).
    pub fn acquisition(
        &self,
        frequency: f64,
        camera_fps: f64,
        steady: SteadyCriteria,
    ) -> Result<Acquisition, ProtocolError> {
        let frequency = Hertz::new(frequency).map_err(|_| {
            self.bad(
                "frequency",
                format!("must be finite and > 0 Hz, got {frequency}"),
            )
        })?;
        let fps = Hertz::new(camera_fps).map_err(|_| {
            self.bad(
                "camera_fps",
                format!("must be finite and > 0, got {camera_fps}"),
            )
        })?;
        let s = steady;
        self.positive("steady.window", s.window)?;
        self.positive("steady.rel_tol", s.rel_tol)?;
        self.positive("steady.z", s.z)?;
        self.positive("steady.max_wait", s.max_wait)?;
        self.positive("steady.average", s.average)?;
        self.positive("steady.level_tolerance", s.level_tolerance)?;
        self.at_least_one("steady.consecutive", s.consecutive)?;
        self.at_least_one("steady.level_cycles", s.level_cycles)?;
        if s.window < 10.0 / camera_fps {
            return Err(self.bad(
                "steady.window",
                format!("= {} s holds fewer than 10 frames at camera_fps", s.window),
            ));
        }
        Ok(Acquisition {
            frequency,
            camera_fps: fps,
            steady,
        })
    }

    pub fn relaxation(&self, r: RelaxationRecord) -> Result<RelaxationRecord, ProtocolError> {
        self.positive("relaxation.pre", r.pre)?;
        self.positive("relaxation.record", r.record)?;
        Ok(r)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn steady() -> SteadyCriteria {
        SteadyCriteria {
            window: 0.05,
            rel_tol: 0.02,
            z: 3.0,
            consecutive: 3,
            max_wait: 10.0,
            average: 0.5,
            level_cycles: 64,
            level_tolerance: 0.05,
        }
    }

    #[test]
    fn every_shared_field_is_named_with_its_file() {
        let f = Fields { origin: "p.toml" };
        assert!(f.acquisition(643.0, 1000.0, steady()).is_ok());
        type Spoil = Box<dyn Fn(&mut SteadyCriteria)>;
        let cases: [(&str, Spoil); 5] = [
            ("steady.window", Box::new(|s| s.window = 0.001)),
            ("steady.rel_tol", Box::new(|s| s.rel_tol = f64::NAN)),
            ("steady.consecutive", Box::new(|s| s.consecutive = 0)),
            ("steady.max_wait", Box::new(|s| s.max_wait = -1.0)),
            ("steady.level_cycles", Box::new(|s| s.level_cycles = 0)),
        ];
        for (field, spoil) in cases {
            let mut s = steady();
            spoil(&mut s);
            let e = f.acquisition(643.0, 1000.0, s).unwrap_err().to_string();
            assert!(
                e.contains(&format!("`{field}`")) && e.contains("p.toml"),
                "{e}"
            );
        }
        let e = f
            .acquisition(0.0, 1000.0, steady())
            .unwrap_err()
            .to_string();
        assert!(e.contains("`frequency`"), "{e}");
        let e = f
            .acquisition(643.0, f64::INFINITY, steady())
            .unwrap_err()
            .to_string();
        assert!(e.contains("`camera_fps`"), "{e}");
        let e = f
            .relaxation(RelaxationRecord {
                pre: 0.1,
                record: 0.0,
            })
            .unwrap_err()
            .to_string();
        assert!(e.contains("`relaxation.record`"), "{e}");
    }
}
