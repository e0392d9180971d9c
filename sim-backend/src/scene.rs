//! Scenes: what the simulated rig models. A scene file (TOML) names the physics and the
//! fidelity of each instrument; a test picks the cheapest scene that exercises what it checks.
//!
//! Every table but the model's has defaults, and unknown keys are refused, so that a typo in a
//! scene is an error naming the key rather than a silently ignored setting.

use crate::kinetic::{KineticParams, SolverConfig};
use crate::md::MdParams;
use crate::prepared::Branching;
use crate::render::RenderConfig;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The default scene, embedded so that `kovacsd run` needs no files.
pub const DEFAULT_KINETIC: &str = include_str!("../scenes/kinetic.toml");

/// A scene that could not be loaded, naming the file and what is wrong in it.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    #[error("cannot read scene file {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("scene {origin}: {message}")]
    Parse { origin: String, message: String },
    #[error("scene {origin}: `{field}` {message}")]
    Invalid {
        origin: String,
        field: String,
        message: String,
    },
}

/// Which physics engine stands in for the layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ModelKind {
    /// The two-temperature kinetic model: moments only, no particles.
    Kinetic,
    /// Molecular dynamics of the spheres (Appendix B): the camera sees their positions.
    Md,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub model: ModelKind,
    #[serde(default)]
    pub kinetic: KineticParams,
    #[serde(default)]
    pub solver: SolverConfig,
    /// The MD model's parameters, for `model = "md"`.
    #[serde(default)]
    pub md: MdParams,
    #[serde(default)]
    pub initial: Initial,
    /// Recordings' steady starts branched from long trajectories (MD scenes).
    #[serde(default)]
    pub branching: Branching,
    #[serde(default)]
    pub shaker: ShakerFidelity,
    #[serde(default)]
    pub accelerometer: AccelerometerFidelity,
    #[serde(default)]
    pub scope: ScopeFidelity,
    #[serde(default)]
    pub camera: CameraFidelity,
    /// The file text the scene was read from, recorded with every run.
    #[serde(skip)]
    pub source: String,
}

/// The layer's state when a rig is built, J.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Initial {
    pub temperature: f64,
    pub tz: f64,
}

impl Default for Initial {
    fn default() -> Self {
        Initial {
            temperature: 1e-10,
            tz: 1e-10,
        }
    }
}

/// How the simulated controller follows a new setpoint.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ShakerFidelity {
    /// Gamma per second; 0 means the level jumps.
    pub ramp_rate: f64,
    /// Seconds from an accepted command to the start of the change.
    pub latency: f64,
    /// Drive cycles between the controller's amplitude refreshes: a change starts at the
    /// first refresh instant (a whole number of these periods from t = 0, where the drive's
    /// phase starts) after the latency, as a lab controller changes the amplitude only at its
    /// refresh time. 0: at once. At most 1000.
    pub refresh_cycles: u32,
    pub max_gamma: f64,
    pub min_frequency: f64,
    pub max_frequency: f64,
}

impl Default for ShakerFidelity {
    fn default() -> Self {
        ShakerFidelity {
            ramp_rate: 0.0,
            latency: 0.0,
            refresh_cycles: 0,
            max_gamma: 25.0,
            min_frequency: 5.0,
            max_frequency: 5000.0,
        }
    }
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AccelerometerFidelity {
    /// Relative rms noise of the amplitude measured over one drive cycle; a reading over n
    /// cycles has 1/sqrt(n) of it.
    pub noise: f64,
    /// Horizontal amplitudes of a plate that is not quite level, in g.
    pub horizontal: [f64; 2],
}

impl Default for AccelerometerFidelity {
    fn default() -> Self {
        AccelerometerFidelity {
            noise: 0.0,
            horizontal: [0.0, 0.0],
        }
    }
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScopeFidelity {
    /// Samples per second on each channel.
    pub sample_rate: f64,
    /// Volts of the drive-amplitude signal per unit Gamma.
    pub volts_per_gamma: f64,
    /// Volts rms on the drive channel.
    pub noise: f64,
    /// High level of the trigger line, V.
    pub trigger_volts: f64,
    /// Length of the trigger pulse, s.
    pub trigger_width: f64,
}

impl Default for ScopeFidelity {
    fn default() -> Self {
        ScopeFidelity {
            sample_rate: 10_000.0,
            volts_per_gamma: 0.2,
            noise: 0.0,
            trigger_volts: 5.0,
            trigger_width: 1e-3,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraFidelity {
    /// Seconds from the trigger edge to the middle of frame 0.
    pub trigger_latency: f64,
    /// Relative rms noise on each frame's temperature, as tracking a finite number of spheres
    /// gives (about 1/sqrt(N) for N spheres); 0 gives the exact moments.
    pub temperature_noise: f64,
    /// What an MD scene's camera delivers: sphere positions, or rendered images that the
    /// daemon tracks as it tracks the lab's.
    pub output: CameraOutput,
    /// How images are rendered (`output = "images"`). The image shows the whole periodic box,
    /// at the profile's sphere diameter in pixels: width, height and pixel size follow from
    /// the box and are not read from here.
    pub render: RenderConfig,
}

/// See [`CameraFidelity::output`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraOutput {
    #[default]
    Positions,
    Images,
}

impl Default for CameraFidelity {
    fn default() -> Self {
        CameraFidelity {
            trigger_latency: 0.0,
            temperature_noise: 0.0,
            output: CameraOutput::Positions,
            render: RenderConfig {
                wrap: true,
                ..RenderConfig::default()
            },
        }
    }
}

impl Scene {
    /// The sphere's diameter in the MD camera's image, px.
    pub fn image_diameter_px(&self) -> f64 {
        match self.camera.render.profile {
            crate::render::Profile::Disc { diameter_px } => diameter_px,
            // A Gaussian spot of standard deviation s looks about 4 s across.
            crate::render::Profile::Gaussian { sigma_px } => 4.0 * sigma_px,
        }
    }

    /// Pixels on a side of the MD camera's image: the whole periodic box at the profile's
    /// sphere diameter.
    pub fn image_side(&self) -> usize {
        let pixel = self.md.sigma / self.image_diameter_px();
        (self.md.box_size() / pixel).round().max(1.0) as usize
    }

    /// Bytes one frame of this scene's camera holds in memory: what a run's memory is
    /// estimated from before it starts.
    pub fn frame_bytes(&self) -> usize {
        let frame = std::mem::size_of::<kovacs_rig::Frame>();
        match (self.model, self.camera.output) {
            (ModelKind::Kinetic, _) => frame,
            (ModelKind::Md, CameraOutput::Positions) => frame + 8 * self.md.n,
            (ModelKind::Md, CameraOutput::Images) => frame + 2 * self.image_side().pow(2),
        }
    }

    /// Sphere-steps per second of rig time, where the scene is MD: its compute cost.
    pub fn md_work_per_second(&self) -> Option<f64> {
        (self.model == ModelKind::Md).then(|| self.md.n as f64 / self.md.dt())
    }

    /// The embedded default scene.
    pub fn default_kinetic() -> Scene {
        Scene::from_toml(DEFAULT_KINETIC, "kinetic (embedded)").expect("embedded scene is valid")
    }

    pub fn load(path: &Path) -> Result<Scene, SceneError> {
        let text = std::fs::read_to_string(path).map_err(|source| SceneError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Scene::from_toml(&text, &path.display().to_string())
    }

    /// Parses and validates a scene; `origin` names it in errors.
    pub fn from_toml(text: &str, origin: &str) -> Result<Scene, SceneError> {
        let mut scene: Scene = toml::from_str(text).map_err(|e| SceneError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        scene.source = text.to_string();
        scene.validate(origin)?;
        Ok(scene)
    }

    fn validate(&self, origin: &str) -> Result<(), SceneError> {
        let bad = |field: &str, message: &str| SceneError::Invalid {
            origin: origin.to_string(),
            field: field.to_string(),
            message: message.to_string(),
        };
        self.kinetic.validate().map_err(|e| SceneError::Invalid {
            origin: origin.to_string(),
            field: "kinetic".into(),
            message: e.to_string(),
        })?;
        if self.camera.output == CameraOutput::Images {
            if self.model != ModelKind::Md {
                return Err(bad(
                    "camera.output",
                    "images need particles: set model = \"md\"",
                ));
            }
            self.camera
                .render
                .validate()
                .map_err(|e| SceneError::Invalid {
                    origin: origin.to_string(),
                    field: "camera.render".into(),
                    message: e.to_string(),
                })?;
        }
        if let Some((field, message)) = self.branching.invalid() {
            return Err(bad(&format!("branching.{field}"), &message));
        }
        if self.branching.chain > 0 && self.model != ModelKind::Md {
            return Err(bad(
                "branching.chain",
                "branches a layer of spheres: set model = \"md\" or chain = 0",
            ));
        }
        if self.model == ModelKind::Md {
            self.md.validate().map_err(|e| SceneError::Invalid {
                origin: origin.to_string(),
                field: "md".into(),
                message: e.to_string(),
            })?;
        }
        let non_negative = [
            ("initial.temperature", self.initial.temperature),
            ("initial.tz", self.initial.tz),
            ("shaker.ramp_rate", self.shaker.ramp_rate),
            ("shaker.latency", self.shaker.latency),
            ("accelerometer.noise", self.accelerometer.noise),
            ("scope.noise", self.scope.noise),
            ("camera.trigger_latency", self.camera.trigger_latency),
            ("camera.temperature_noise", self.camera.temperature_noise),
        ];
        if self.shaker.refresh_cycles > 1000 {
            return Err(bad(
                "shaker.refresh_cycles",
                &format!(
                    "must be at most 1000 drive cycles, got {}",
                    self.shaker.refresh_cycles
                ),
            ));
        }
        for (field, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(field, &format!("must be finite and >= 0, got {v}")));
            }
        }
        let positive = [
            ("initial.temperature", self.initial.temperature),
            ("initial.tz", self.initial.tz),
            ("shaker.max_gamma", self.shaker.max_gamma),
            ("shaker.min_frequency", self.shaker.min_frequency),
            ("shaker.max_frequency", self.shaker.max_frequency),
            ("scope.sample_rate", self.scope.sample_rate),
            ("scope.volts_per_gamma", self.scope.volts_per_gamma),
            ("scope.trigger_volts", self.scope.trigger_volts),
            ("scope.trigger_width", self.scope.trigger_width),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(field, &format!("must be finite and > 0, got {v}")));
            }
        }
        if self.shaker.min_frequency > self.shaker.max_frequency {
            return Err(bad("shaker.min_frequency", "is above shaker.max_frequency"));
        }
        for (field, v) in [
            (
                "accelerometer.horizontal[0]",
                self.accelerometer.horizontal[0],
            ),
            (
                "accelerometer.horizontal[1]",
                self.accelerometer.horizontal[1],
            ),
        ] {
            if !v.is_finite() {
                return Err(bad(field, "must be finite"));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_scenes_parse() {
        let s = Scene::default_kinetic();
        assert_eq!(s.model, ModelKind::Kinetic);
        assert_eq!(s.kinetic.alpha, 0.95);
        let noisy = Scene::from_toml(
            include_str!("../scenes/kinetic-ramp-noisy.toml"),
            "kinetic-ramp-noisy",
        )
        .unwrap();
        assert!(noisy.shaker.ramp_rate > 0.0);
    }

    #[test]
    fn unknown_key_is_named() {
        let text = DEFAULT_KINETIC.replace("ramp_rate = 0.0", "ramp_rat = 0.0");
        let e = Scene::from_toml(&text, "t").unwrap_err().to_string();
        assert!(e.contains("ramp_rat"), "{e}");
    }

    #[test]
    fn negative_noise_is_named() {
        let text = DEFAULT_KINETIC.replace("noise = 0.01 ", "noise = -1 ");
        let e = Scene::from_toml(&text, "t").unwrap_err().to_string();
        assert!(e.contains("accelerometer.noise"), "{e}");
    }

    #[test]
    fn branching_is_checked_and_only_for_spheres() {
        let md = include_str!("../scenes/md-small.toml");
        let with = |table: &str| format!("{md}\n[branching]\n{table}\n");
        let s = Scene::from_toml(&with("chain = 8\nspacing_factor = 2"), "t").unwrap();
        assert_eq!((s.branching.chain, s.branching.spacing_factor), (8, 2.0));
        for (table, field) in [
            ("chain = 9999", "branching.chain"),
            ("pilot_cycles = 3", "branching.pilot_cycles"),
            ("spacing_factor = 100", "branching.spacing_factor"),
            ("chains = 8", "chains"),
        ] {
            let e = Scene::from_toml(&with(table), "t").unwrap_err().to_string();
            assert!(e.contains(field), "{table}: {e}");
        }
        let kinetic = format!("{DEFAULT_KINETIC}\n[branching]\nchain = 4\n");
        let e = Scene::from_toml(&kinetic, "t").unwrap_err().to_string();
        assert!(e.contains("branching.chain") && e.contains("model"), "{e}");
    }
}
