//! A rig is its six instruments; a [`RigKind`] names their types once, and protocols are
//! generic over it, so `main` picks the lab or the simulation in one place.

use crate::accelerometer::Accelerometer;
use crate::camera::{Camera, CameraTrigger};
use crate::clock::Clock;
use crate::error::Result;
use crate::oscilloscope::Oscilloscope;
use crate::shaker::Shaker;
use crate::units::{Gamma, Hertz};
use std::future::Future;

/// The instrument types of one kind of rig.
pub trait RigKind: Send + Sync + 'static {
    type Shaker: Shaker + 'static;
    type Accelerometer: Accelerometer + 'static;
    type Oscilloscope: Oscilloscope + 'static;
    type Trigger: CameraTrigger + 'static;
    type Camera: Camera + 'static;
    type Clock: Clock + 'static;
}

/// One rig: the instruments a protocol drives, owned by one task at a time.
#[derive(Debug)]
pub struct Rig<K: RigKind> {
    pub shaker: K::Shaker,
    pub accelerometer: K::Accelerometer,
    pub scope: K::Oscilloscope,
    pub trigger: K::Trigger,
    pub camera: K::Camera,
    pub clock: K::Clock,
}

/// Where protocols get rigs from, one per realization.
///
/// The lab has one rig, lent to one realization at a time; a simulation builds a fresh,
/// independent rig for each realization, so realizations run in parallel.
pub trait RigPool<K: RigKind>: Send + Sync {
    /// How many rigs may be held at once.
    fn capacity(&self) -> usize;

    /// A rig for the realization with this seed. A simulated rig is new, its randomness
    /// seeded from `seed`; the lab rig is the same one, handed over in its safe state.
    fn acquire(&self, seed: u64) -> impl Future<Output = Result<Rig<K>>> + Send;

    /// A rig for a realization that starts by preparing the steady state `start` names, and
    /// whether it is already there. A simulation may hand over a layer steady at that level by
    /// construction, its shaker running there (a twin branches such layers from long steady
    /// trajectories instead of preparing each from rest), and says so: the protocol then
    /// records from it at once. The lab, and any pool without such layers, hands over what
    /// [`RigPool::acquire`] does, not prepared.
    fn acquire_prepared(
        &self,
        seed: u64,
        start: &SteadyStart,
    ) -> impl Future<Output = Result<(Rig<K>, bool)>> + Send {
        let _ = start;
        async move { Ok((self.acquire(seed).await?, false)) }
    }

    /// Hands a rig back. The caller has stopped its shaker first.
    fn release(&self, rig: Rig<K>) -> impl Future<Output = ()> + Send;
}

/// The steady state a realization starts from, and what fixes which prepared layer it gets:
/// realizations of one `family` (a step of one run) numbered by `index`, so that a pool that
/// branches layers hands each realization the same one whatever order they ask in.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SteadyStart {
    pub gamma: Gamma,
    pub frequency: Hertz,
    pub family: u64,
    pub index: u64,
}
