//! The lab rig: the real drivers behind the rig traits, selected by a rig config file.

pub mod clock;
pub mod config;
pub mod frame_link;
pub mod phantom;
pub mod pool;
pub mod rig;

pub use clock::MonotonicClock;
pub use config::{RigConfig, RigConfigError};
pub use frame_link::{FrameLinkCamera, FrameLinkConfig};
pub use phantom::{PhantomFolderCamera, PhantomFolderConfig};
pub use pool::SingleRig;
pub use rig::{Lab, LabCamera, LabShaker, connect};
