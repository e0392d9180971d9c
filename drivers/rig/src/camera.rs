//! The high-speed camera and the trigger box that fires it.

use crate::error::Result;
use crate::units::{Hertz, RigTime};
use serde::{Deserialize, Serialize};
use std::future::Future;

/// Moments of the horizontal (and, where known, vertical) velocity distribution in one frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Moments {
    /// Horizontal granular temperature T = (m/2) <vx^2 + vy^2>, in J.
    pub temperature: f64,
    /// Vertical temperature Tz = m <vz^2>, in J, when the source knows it (simulations).
    pub tz: Option<f64>,
    /// Kurtosis K = <(vx^2 + vy^2)^2> / <vx^2 + vy^2>^2, when the source measures it.
    pub kurtosis: Option<f64>,
}

/// What a frame carries. The lab camera yields images; a simulated camera yields whatever its
/// scene models, down to the moments themselves for the kinetic model, which has no particles.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[non_exhaustive]
pub enum FrameData {
    Moments(Moments),
    /// Sphere positions, as a tracker finds them in the lab's images: velocities, and so T,
    /// come from the displacements between frames, as in the lab.
    Particles(Particles),
    /// A top-view image, as the lab's camera takes it: positions, and so T, come from tracking.
    Image(CameraImage),
    /// Sphere centres a tracker found in one image, without identities: the lab camera
    /// locates each frame as it reads the clip (an image is dropped once located, so a clip
    /// of thousands of megapixel frames never sits in memory), and linking, which needs
    /// consecutive frames, is the analysis's.
    Located(Located),
}

/// The centres of the spheres found in one top-view frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Located {
    /// Centres, px: x along the columns, y down the rows, the top-left pixel's centre at
    /// (0, 0) (the tracker's convention).
    pub x_px: Vec<f32>,
    pub y_px: Vec<f32>,
    /// Width and height of the frame, px.
    pub width: usize,
    pub height: usize,
    /// Metres per pixel in the plane of the spheres.
    pub pixel_size_m: f64,
    /// A sphere's apparent diameter, px.
    pub sphere_diameter_px: f64,
    /// Farthest a sphere may move between two frames and still be linked, px.
    pub search_range_px: f64,
    /// Mass of one sphere, kg.
    pub mass: f64,
    /// Moments of the exact velocities, where the source knows them (simulations).
    pub exact: Option<Moments>,
}

/// A gray frame with what tracking needs to turn it into temperatures.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CameraImage {
    pub width: usize,
    pub height: usize,
    /// Significant bits per sample (8, 12 or 16).
    pub bit_depth: u8,
    /// `width * height` samples, rows from the top.
    pub pixels: Vec<u16>,
    /// Metres per pixel in the plane of the spheres.
    pub pixel_size_m: f64,
    /// A sphere's apparent diameter, px: sets the tracker's feature size.
    pub sphere_diameter_px: f64,
    /// Mass of one sphere, kg.
    pub mass: f64,
    /// Moments of the exact velocities, where the source knows them (simulations).
    pub exact: Option<Moments>,
}

/// The spheres seen from above in one frame, with identities kept from frame to frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Particles {
    /// Horizontal positions, m; `x[i]`, `y[i]` is the same sphere in every frame of a clip.
    pub x: Vec<f32>,
    pub y: Vec<f32>,
    /// Side of the periodic box the positions wrap in, m; 0 where the view does not wrap.
    pub box_size: f64,
    /// Mass of one sphere, kg: T = (m/2) <vx^2 + vy^2>.
    pub mass: f64,
    /// Diameter of a sphere, m: what a view of the layer draws them at.
    pub sphere_diameter: f64,
    /// Moments of the exact velocities at the frame's instant, where the source knows them
    /// (simulations): the reference the frame-difference temperature's bias is measured against.
    pub exact: Option<Moments>,
}

/// One frame, stamped by the camera's own clock.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Frame {
    /// Frame number from the trigger: 0 is the first frame exposed at or after it.
    pub index: u64,
    /// Seconds from the trigger to the middle of this frame's exposure, camera clock.
    pub t: f64,
    pub data: FrameData,
}

impl Frame {
    /// The moments this frame yields without further processing.
    pub fn moments(&self) -> Option<&Moments> {
        match &self.data {
            FrameData::Moments(m) => Some(m),
            FrameData::Particles(_) | FrameData::Image(_) | FrameData::Located(_) => None,
        }
    }
}

/// The frames of one recording.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Clip {
    /// Frames per second the clip was recorded at.
    pub fps: f64,
    pub frames: Vec<Frame>,
    /// The file the camera saved the clip to, where it saved one (the lab's Phantom): the
    /// recording references it rather than copying gigabytes of pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<ClipSource>,
}

/// Where a clip's pixels are kept, and how to know the file is the same one later.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ClipSource {
    /// Path as the daemon opened it.
    pub path: String,
    /// Size in bytes.
    pub size: u64,
    /// SHA-256 of the whole file, lowercase hex.
    pub sha256: String,
    /// Frames in the file, pre-trigger ones included.
    pub frames_in_file: u64,
    /// The camera's trigger time from the file's header, seconds since 1970 UTC.
    pub trigger_unix_s: f64,
}

/// The TTL trigger box wired to the camera and to the oscilloscope.
pub trait CameraTrigger: Send {
    /// Fires one TTL edge now. Returns the fire instant as the box reports it; the edge also
    /// appears on the scope's [`crate::ScopeSignal::Trigger`] channel, which is the reference
    /// the protocol times against.
    fn fire(&mut self) -> impl Future<Output = Result<RigTime>> + Send;
}

/// The high-speed camera.
pub trait Camera: Send {
    /// Arms a recording at `fps`: frames are exposed from the next trigger on, stamped from it.
    /// Returns once the camera is ready for the trigger.
    fn start(&mut self, fps: Hertz) -> impl Future<Output = Result<()>> + Send;

    /// Ends the recording and returns its frames, up to the current rig time. Fails with
    /// `State` when no recording was started.
    fn stop(&mut self) -> impl Future<Output = Result<Clip>> + Send;

    /// The frames of the recording in progress from the `from`-th on, as far as the camera
    /// has them now, for a live view: a camera that cannot stream (the lab's Phantom, which
    /// hands its clip over only when saved) has none. Never waits for the camera, never moves
    /// a simulated world: what a watcher sees must not change what is measured. The clip
    /// [`Camera::stop`] returns stays the record.
    fn peek(&mut self, from: usize) -> impl Future<Output = Result<Vec<Frame>>> + Send {
        let _ = from;
        async { Ok(Vec::new()) }
    }
}
