//! The lab's rig pool: one rig, lent to one realization at a time.

use crate::error::Result;
use crate::rig::{Rig, RigKind, RigPool};
use std::sync::Mutex;
use tokio::sync::Semaphore;

/// One rig, handed to realizations in turn: the lab's way of running N realizations, each
/// from a steady state prepared anew on the same layer.
pub struct SingleRig<K: RigKind> {
    slot: Mutex<Option<Rig<K>>>,
    turn: Semaphore,
}

impl<K: RigKind> std::fmt::Debug for SingleRig<K> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SingleRig")
    }
}

impl<K: RigKind> SingleRig<K> {
    pub fn new(rig: Rig<K>) -> Self {
        SingleRig {
            slot: Mutex::new(Some(rig)),
            turn: Semaphore::new(1),
        }
    }

    /// The rig back, once no realization holds it.
    pub fn into_inner(self) -> Option<Rig<K>> {
        self.slot.into_inner().unwrap_or_else(|p| p.into_inner())
    }
}

impl<K: RigKind> RigPool<K> for SingleRig<K>
where
    Rig<K>: Send,
{
    fn capacity(&self) -> usize {
        1
    }

    async fn acquire(&self, _seed: u64) -> Result<Rig<K>> {
        let permit = self
            .turn
            .acquire()
            .await
            .expect("the semaphore is never closed");
        permit.forget();
        let rig = self.slot.lock().unwrap_or_else(|p| p.into_inner()).take();
        Ok(rig.expect("the turn guards the rig: whoever holds the turn holds the rig"))
    }

    async fn release(&self, rig: Rig<K>) {
        *self.slot.lock().unwrap_or_else(|p| p.into_inner()) = Some(rig);
        self.turn.add_permits(1);
    }
}
