//! The sphere positions of one camera frame, as the analysis hands them to the recorder.

/// The positions of one frame as the recording keeps them: metres, in the frame's own
/// coordinates (the periodic box for the MD scenes, the image from its top-left corner for
/// tracked frames).
#[derive(Debug, Clone, PartialEq)]
pub struct PositionFrame {
    pub index: u64,
    /// Seconds from the trigger, as the frame's.
    pub t: f64,
    pub x: Vec<f32>,
    pub y: Vec<f32>,
}
