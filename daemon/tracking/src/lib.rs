//! Particle tracking: sphere positions from top-view frames (the Crocker–Grier method, as
//! trackpy implements it, with sub-pixel and dense-packing refinements), frame-to-frame
//! linking, and per-frame temperature and kurtosis from the linked displacements.
//!
//! Coordinates are pixels, the centre of the top-left pixel at (0, 0), x along columns and
//! y down the rows. See `docs/TRACKING.md` for the method, parameters and accuracy.

pub mod bandpass;
mod cells;
pub mod csv;
pub mod frames;
pub mod image;
mod lanes;
pub mod link;
pub mod locate;
mod refine;
pub mod temperature;
pub mod velocity;

pub use bandpass::Peak;
pub use frames::{FrameError, FrameSource, read_image, write_image};
pub use image::{Image, ImageError};
pub use link::{LinkError, LinkParams, LinkStats, Linker, Links, Step, link_frames};
pub use locate::{
    ClipLocator, Feature, LocateError, LocateParams, Locator, MAX_REDETECT, StageTimes,
};
pub use temperature::{
    ClipTemperature, FrameTemperature, NoiseCorrection, NoiseFloor, TemperatureParams,
    clip_temperature,
};
pub use velocity::{Calibration, displacements, frame_moments};
