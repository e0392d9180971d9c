//! The lab rig: the real drivers behind the rig traits, selected by a rig config file.

pub mod clock;
pub mod frame_link;
pub mod pool;

pub use clock::MonotonicClock;
pub use frame_link::{FrameLinkCamera, FrameLinkConfig};
pub use pool::SingleRig;
