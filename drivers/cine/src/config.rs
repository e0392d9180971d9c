//! The Phantom's recording settings, as they appear in a rig file:
//!
//! ```toml
//! [camera]
//! pre_trigger_frames = 50      # 50 ms of the steady state before the switch
//! post_trigger_frames = 4000   # 4 s of the relaxation after it
//! fps = 1000.0
//! ```

use kovacs_rig::Hertz;
use serde::{Deserialize, Serialize};

/// What the camera keeps around a trigger. A Phantom records into a ring buffer continuously;
/// the trigger freezes it after `post_trigger_frames` more frames, so the clip holds the
/// `pre_trigger_frames` before the edge as well: the protocol needs both, the steady state
/// before an acceleration switch and the relaxation after it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PhantomConfig {
    /// Frames exposed before the trigger (image numbers -pre..-1). Default 50: the 0.05 s
    /// the experimental protocol records before the quench.
    pub pre_trigger_frames: u32,
    /// Frames from the trigger on (image numbers 0..post-1; frame 0 is the first exposed at or
    /// after the edge). Default 4000: the 4 s relaxation record at 1000 fps.
    pub post_trigger_frames: u32,
    /// Frame rate. Default 1000 fps, the paper's (Appendix A); the camera stores it as a whole
    /// number of frames per second.
    pub fps: Hertz,
}

impl Default for PhantomConfig {
    fn default() -> Self {
        PhantomConfig {
            pre_trigger_frames: 50,
            post_trigger_frames: 4000,
            fps: Hertz::new(1000.0).expect("1000 Hz is a frequency"),
        }
    }
}

/// A recording the camera cannot make, naming the field.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("camera config: `{field}` {message}")]
pub struct PhantomConfigError {
    pub field: &'static str,
    pub message: &'static str,
}

impl PhantomConfig {
    /// Refuses settings no recording can have.
    pub fn validate(&self) -> Result<(), PhantomConfigError> {
        if self.post_trigger_frames == 0 {
            return Err(PhantomConfigError {
                field: "post_trigger_frames",
                message: "must be at least 1 (the trigger frame)",
            });
        }
        if i32::try_from(self.pre_trigger_frames).is_err() {
            return Err(PhantomConfigError {
                field: "pre_trigger_frames",
                message: "must fit the signed 32-bit first image number",
            });
        }
        if self
            .pre_trigger_frames
            .checked_add(self.post_trigger_frames)
            .is_none()
        {
            return Err(PhantomConfigError {
                field: "post_trigger_frames",
                message: "pre + post must fit in 32 bits",
            });
        }
        let fps = self.fps.value();
        if fps.round() < 1.0 || fps.round() > f64::from(u32::MAX) {
            return Err(PhantomConfigError {
                field: "fps",
                message: "must round to a whole number of frames per second",
            });
        }
        Ok(())
    }

    /// Frames in the clip.
    pub fn total_frames(&self) -> u64 {
        u64::from(self.pre_trigger_frames) + u64::from(self.post_trigger_frames)
    }

    /// Image number of the first frame: `-pre_trigger_frames`.
    pub fn first_image_no(&self) -> i64 {
        -i64::from(self.pre_trigger_frames)
    }

    /// Seconds recorded after the trigger.
    pub fn post_trigger_secs(&self) -> f64 {
        f64::from(self.post_trigger_frames) / self.fps.value()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_defaults_names_and_refusals() {
        let c: PhantomConfig = toml::from_str("post_trigger_frames = 3000\nfps = 2000").unwrap();
        assert_eq!(c.pre_trigger_frames, 50);
        assert_eq!(c.post_trigger_frames, 3000);
        assert_eq!(c.fps.value(), 2000.0);
        assert_eq!(c.post_trigger_secs(), 1.5);
        assert!(toml::from_str::<PhantomConfig>("frame_rate = 1000.0").is_err());
        assert!(toml::from_str::<PhantomConfig>("fps = 0.0").is_err());
        let d = PhantomConfig::default();
        assert_eq!(
            toml::from_str::<PhantomConfig>(&toml::to_string(&d).unwrap()).unwrap(),
            d
        );
        assert_eq!((d.total_frames(), d.first_image_no()), (4050, -50));
    }

    #[test]
    fn validation_names_the_field() {
        assert_eq!(PhantomConfig::default().validate(), Ok(()));
        let none_after = PhantomConfig {
            post_trigger_frames: 0,
            ..Default::default()
        };
        assert_eq!(
            none_after.validate().unwrap_err().field,
            "post_trigger_frames"
        );
        let too_slow = PhantomConfig {
            fps: Hertz::new(0.3).unwrap(),
            ..Default::default()
        };
        assert_eq!(too_slow.validate().unwrap_err().field, "fps");
    }
}
