//! A spinning barrier for the threads of one layer's step.
//!
//! A step of a 10^4-sphere layer is tens of microseconds of work, and it needs two
//! synchronisations (after the per-sphere pass, after the pair pass). A barrier that puts its
//! threads to sleep costs a futex wake per thread and crossing, 20-30 us on this class of
//! machine: as much as the work itself. Threads that spin see the release within a cache-line
//! transfer. They spin only inside a run of steps, and yield after a while so that a thread
//! count above the free cores degrades to slow, never to stuck.
//!
//! A thread that panics while others wait would leave them spinning forever: [`Barrier::abort`]
//! (called by a drop guard while unwinding) releases every waiter, now and later, with `false`.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

/// Spins before each `yield_now`: a few microseconds, more than a balanced phase's skew.
const SPINS_BEFORE_YIELD: u32 = 1 << 12;

/// Keeps a counter on its own cache line, so that arrivals do not slow the spinning readers of
/// the generation.
#[repr(align(128))]
struct Padded<T>(T);

pub(super) struct Barrier {
    threads: usize,
    arrived: Padded<AtomicUsize>,
    generation: Padded<AtomicUsize>,
    aborted: Padded<AtomicBool>,
}

impl Barrier {
    pub(super) fn new(threads: usize) -> Barrier {
        Barrier {
            threads,
            arrived: Padded(AtomicUsize::new(0)),
            generation: Padded(AtomicUsize::new(0)),
            aborted: Padded(AtomicBool::new(false)),
        }
    }

    /// Waits for all threads; everything each wrote before its call is visible to all after.
    /// `false` when the barrier was aborted: the caller must stop.
    pub(super) fn wait(&self) -> bool {
        let generation = self.generation.0.load(Ordering::Acquire);
        if self.arrived.0.fetch_add(1, Ordering::AcqRel) + 1 == self.threads {
            self.arrived.0.store(0, Ordering::Relaxed);
            self.generation.0.fetch_add(1, Ordering::Release);
        } else {
            let mut spins = 0u32;
            while self.generation.0.load(Ordering::Acquire) == generation {
                if self.aborted.0.load(Ordering::Relaxed) {
                    return false;
                }
                if spins < SPINS_BEFORE_YIELD {
                    spins += 1;
                    std::hint::spin_loop();
                } else {
                    std::thread::yield_now();
                }
            }
        }
        !self.aborted.0.load(Ordering::Acquire)
    }

    /// Releases every waiter, and every later `wait`, with `false`.
    pub(super) fn abort(&self) {
        self.aborted.0.store(true, Ordering::Release);
    }
}

/// Aborts the barrier if dropped while its thread unwinds from a panic.
pub(super) struct AbortOnPanic<'a>(pub(super) &'a Barrier);

impl Drop for AbortOnPanic<'_> {
    fn drop(&mut self) {
        if std::thread::panicking() {
            self.0.abort();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::atomic::AtomicU64;

    /// Each round, every thread adds to a shared sum and checks after the barrier that all
    /// additions of the round are in: a missed synchronisation shows as a wrong sum.
    #[test]
    fn every_thread_sees_every_write_of_the_round() {
        let threads = 3;
        let b = Barrier::new(threads);
        let sum = AtomicU64::new(0);
        std::thread::scope(|s| {
            for t in 0..threads as u64 {
                let (b, sum) = (&b, &sum);
                s.spawn(move || {
                    for round in 0..2000u64 {
                        sum.fetch_add(t + 1, Ordering::Relaxed);
                        assert!(b.wait());
                        assert_eq!(sum.load(Ordering::Relaxed), (round + 1) * 6);
                        assert!(b.wait());
                    }
                });
            }
        });
    }

    #[test]
    fn an_abort_releases_the_waiters() {
        let b = Barrier::new(2);
        std::thread::scope(|s| {
            let waiter = s.spawn(|| b.wait());
            std::thread::sleep(std::time::Duration::from_millis(20));
            b.abort();
            assert!(!waiter.join().unwrap());
        });
        assert!(!b.wait());
    }
}
