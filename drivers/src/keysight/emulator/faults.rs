//! Faults the emulator can be told to commit, so that tests see the driver meet each way a
//! real link fails.

use crate::keysight::error::QueueEntry;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

/// The queries a fault can be aimed at.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Query {
    /// `*IDN?`
    Idn,
    /// `*OPC?`
    Opc,
    /// `:OPERegister:CONDition?`
    OperCondition,
    /// `:AER?`
    Aer,
    /// `:SYSTem:ERRor?`
    SystemError,
    /// `:WAVeform:PREamble?`
    Preamble,
    /// `:WAVeform:DATA?`
    Data,
}

/// One misbehaviour.
#[derive(Debug, Clone, PartialEq)]
pub enum Fault {
    /// The next reply to this query is never sent; the connection stays open.
    NoReply(Query),
    /// The connection is closed instead of replying to this query.
    Hangup(Query),
    /// The next block reply stops half way and the connection closes.
    DropMidBlock,
    /// The next block reply has a header that is not `#` + digit + length.
    MalformedBlockHeader,
    /// The next block reply is complete and well framed but holds half the samples its
    /// preamble announced.
    TruncatedBlock,
    /// The next configuration command (any command that is not a query and not a common
    /// `*` command) queues these errors besides its own effect.
    QueueErrors(Vec<QueueEntry>),
}

impl Fault {
    fn aims_at(&self, target: Target) -> bool {
        match (self, target) {
            (Fault::NoReply(q) | Fault::Hangup(q), Target::Reply(r)) => *q == r,
            (
                Fault::DropMidBlock | Fault::MalformedBlockHeader | Fault::TruncatedBlock,
                Target::Block,
            ) => true,
            (Fault::QueueErrors(_), Target::Configuration) => true,
            _ => false,
        }
    }
}

/// Where in the emulator a fault may strike.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Target {
    Reply(Query),
    Block,
    Configuration,
}

#[derive(Debug)]
struct Planned {
    fault: Fault,
    /// `None`: every time.
    remaining: Option<u32>,
}

/// The faults planned for one emulator; cheap to clone, shared with its connections.
#[derive(Debug, Clone, Default)]
pub struct Faults {
    planned: Arc<Mutex<Vec<Planned>>>,
    fired: Arc<AtomicU64>,
}

impl Faults {
    /// Commits `fault` the next time it can, once.
    pub fn once(&self, fault: Fault) {
        self.times(fault, 1);
    }

    /// Commits `fault` the next `n` times it can.
    pub fn times(&self, fault: Fault, n: u32) {
        self.plan(fault, Some(n));
    }

    /// Commits `fault` every time it can, until [`Faults::clear`].
    pub fn always(&self, fault: Fault) {
        self.plan(fault, None);
    }

    /// Forgets every planned fault.
    pub fn clear(&self) {
        self.lock().clear();
    }

    /// How many faults were committed so far, so that a test can tell a fault was met.
    pub fn fired(&self) -> u64 {
        self.fired.load(Ordering::Relaxed)
    }

    /// Planned faults not yet used up.
    pub fn pending(&self) -> usize {
        self.lock().len()
    }

    fn plan(&self, fault: Fault, remaining: Option<u32>) {
        if remaining != Some(0) {
            self.lock().push(Planned { fault, remaining });
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Vec<Planned>> {
        self.planned.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The first planned fault for `target`, counted as committed.
    pub(super) fn take(&self, target: Target) -> Option<Fault> {
        let mut planned = self.lock();
        let i = planned.iter().position(|p| p.fault.aims_at(target))?;
        let fault = planned[i].fault.clone();
        match &mut planned[i].remaining {
            Some(n) if *n <= 1 => {
                planned.remove(i);
            }
            Some(n) => *n -= 1,
            None => {}
        }
        self.fired.fetch_add(1, Ordering::Relaxed);
        Some(fault)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn faults_strike_their_target_the_planned_number_of_times() {
        let f = Faults::default();
        f.times(Fault::NoReply(Query::Idn), 2);
        f.always(Fault::DropMidBlock);
        assert_eq!(f.take(Target::Reply(Query::Opc)), None);
        assert_eq!(
            f.take(Target::Reply(Query::Idn)),
            Some(Fault::NoReply(Query::Idn))
        );
        assert!(f.take(Target::Reply(Query::Idn)).is_some());
        assert_eq!(f.take(Target::Reply(Query::Idn)), None);
        for _ in 0..3 {
            assert_eq!(f.take(Target::Block), Some(Fault::DropMidBlock));
        }
        assert_eq!(f.fired(), 5);
        assert_eq!(f.pending(), 1);
        f.clear();
        assert_eq!(f.take(Target::Block), None);
    }
}
