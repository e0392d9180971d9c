//! Steady layers for realizations that start from one, branched from long steady trajectories
//! instead of each driven up from rest.
//!
//! A recording (step 3, step 5, every family curve) starts by preparing a steady state at
//! Gamma_0 from a layer nearly at rest: on the MD scene that is most of a realization's cost
//! (0.4 to 2.8 s of layer time at Gamma_0 = 12.5, longer at low Gamma, against 0.6 to 1.5 s
//! recorded). The bank instead drives one *chain* per `chain` realizations: a layer driven at
//! Gamma_0 for a pilot of `pilot_cycles`, then followed on, a copy taken every
//! ceil(`spacing_factor` tau) cycles (tau: the integrated autocorrelation time of the per-cycle
//! T after the pilot's transient, [`crate::md::branch::BranchChain`]). Each copy's velocities
//! are perturbed by its realization's seed, so that copies of one instant part ways, and its
//! clock restarts at 0 with the plates' phase carried on. The rig is handed over with its
//! shaker running at Gamma_0; the protocol still confirms the level and detects the steady
//! state with its own windows before it records, as it does on a layer driven up from rest.
//!
//! Realization `index` of a family gets branch `index % chain` of chain `index / chain`: the
//! same layer whatever order realizations ask in, on any number of jobs and in any slice of a
//! scaled-out run. What branching does to the errors is measured in docs/MD.md ("Branched
//! realizations").

use crate::md::branch::BranchChain;
use crate::md::{MdError, MdParams, MdSystem};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};

/// The scene's `[branching]` table (MD scenes only).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Branching {
    /// Realizations branched from one trajectory; 0 prepares every realization from rest.
    /// 0 to 4096.
    pub chain: u32,
    /// Branches ceil(spacing_factor tau) cycles apart along the trajectory; 0 takes them all
    /// at one instant, set apart by the perturbation and the protocol's own detection windows
    /// alone. 0 to 64.
    pub spacing_factor: f64,
    /// Drive cycles of each trajectory before its first branch, over which tau is measured.
    /// 64 to 1000000.
    pub pilot_cycles: u32,
    /// Relative perturbation of each copy's velocities, 1e-12 to 1e-3.
    pub perturbation: f64,
}

impl Default for Branching {
    fn default() -> Self {
        Branching {
            chain: 0,
            spacing_factor: 1.0,
            pilot_cycles: 1000,
            perturbation: 1e-9,
        }
    }
}

impl Branching {
    /// The first field out of its range, and why.
    pub fn invalid(&self) -> Option<(&'static str, String)> {
        if self.chain > 4096 {
            return Some(("chain", format!("must be 0 to 4096, got {}", self.chain)));
        }
        if !(self.spacing_factor.is_finite() && (0.0..=64.0).contains(&self.spacing_factor)) {
            return Some((
                "spacing_factor",
                format!("must be 0 to 64, got {}", self.spacing_factor),
            ));
        }
        if !(64..=1_000_000).contains(&self.pilot_cycles) {
            return Some((
                "pilot_cycles",
                format!("must be 64 to 1000000, got {}", self.pilot_cycles),
            ));
        }
        if !(self.perturbation.is_finite() && (1e-12..=1e-3).contains(&self.perturbation)) {
            return Some((
                "perturbation",
                format!("must be 1e-12 to 1e-3, got {}", self.perturbation),
            ));
        }
        None
    }
}

/// Which trajectory a branch comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
struct ChainKey {
    gamma: u64,
    frequency: u64,
    family: u64,
    chain: u64,
}

/// One trajectory and the branches made but not yet handed out.
#[derive(Default)]
struct Slot {
    chain: Option<BranchChain>,
    /// The trajectory did not settle within its pilots: its realizations prepare from rest.
    unsteady: bool,
    made: u64,
    waiting: BTreeMap<u64, MdSystem>,
    handed: u64,
}

/// The trajectories of one pool, made as realizations ask for their layers.
pub(crate) struct SteadyBank {
    params: MdParams,
    cfg: Branching,
    slots: Mutex<HashMap<ChainKey, Arc<Mutex<Slot>>>>,
    /// Per (level, frequency, family): whether its first trajectory settled. The others of
    /// the family follow that verdict rather than each spend the pilots of a layer that
    /// does not settle; decided by trajectory 0 alone, so the same whatever asks first.
    verdicts: Mutex<HashMap<(u64, u64, u64), bool>>,
}

/// What a trajectory is seeded with: its key, mixed.
fn chain_seed(key: &ChainKey) -> u64 {
    let mut z = key.family
        ^ key.chain.wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ key.gamma.rotate_left(17)
        ^ key.frequency.rotate_left(39);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl SteadyBank {
    /// A bank for `params`, or `None` where the scene does not branch.
    pub fn new(params: &MdParams, cfg: Branching) -> Option<SteadyBank> {
        (cfg.chain > 0).then(|| SteadyBank {
            params: *params,
            cfg,
            slots: Mutex::new(HashMap::new()),
            verdicts: Mutex::new(HashMap::new()),
        })
    }

    /// Starts the trajectory of `key` in `slot`, or marks it unsteady.
    fn start(
        &self,
        key: &ChainKey,
        slot: &mut Slot,
        keep_going: &dyn Fn() -> bool,
    ) -> Result<(), MdError> {
        let (gamma, frequency) = (f64::from_bits(key.gamma), f64::from_bits(key.frequency));
        let sys = MdSystem::new(&self.params, chain_seed(key))?;
        let started = BranchChain::start_watched(
            sys,
            gamma,
            frequency,
            self.cfg.pilot_cycles as usize,
            self.cfg.spacing_factor,
            keep_going,
        );
        let settled = match started {
            Ok(chain) => {
                slot.chain = Some(chain);
                true
            }
            Err(MdError::NotSteady { cycles }) => {
                slot.unsteady = true;
                if key.chain == 0 {
                    tracing::warn!(
                        "no branched layers at Gamma = {gamma}: a trajectory is not steady after \
                         {cycles} cycles; the realizations there prepare from rest"
                    );
                }
                false
            }
            Err(e) => return Err(e),
        };
        if key.chain == 0 {
            self.verdicts
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .insert((key.gamma, key.frequency, key.family), settled);
        }
        Ok(())
    }

    /// Whether the first trajectory of `key`'s family settles, starting it if nobody has.
    fn settles(&self, key: &ChainKey, keep_going: &dyn Fn() -> bool) -> Result<bool, MdError> {
        let family = (key.gamma, key.frequency, key.family);
        let known = |bank: &Self| {
            bank.verdicts
                .lock()
                .unwrap_or_else(|p| p.into_inner())
                .get(&family)
                .copied()
        };
        if let Some(v) = known(self) {
            return Ok(v);
        }
        let first = ChainKey { chain: 0, ..*key };
        let slot = {
            let mut slots = self.slots.lock().unwrap_or_else(|p| p.into_inner());
            slots.entry(first).or_default().clone()
        };
        let mut s = slot.lock().unwrap_or_else(|p| p.into_inner());
        // Another caller may have decided it while this one waited for the lock.
        if let Some(v) = known(self) {
            return Ok(v);
        }
        self.start(&first, &mut s, keep_going)?;
        Ok(!s.unsteady)
    }

    /// The layer of realization `index` of `family`, steady at `gamma`: its clock at 0, its
    /// velocities perturbed by `seed`; `None` where its trajectory does not settle within the
    /// pilots (the realization then prepares its layer from rest, as without branching).
    /// Blocks while its trajectory is driven as far as it.
    ///
    /// `keep_going` is asked between pilots and branches: once it says no (the realization
    /// was cancelled), the call gives up with [`MdError::Abandoned`], leaving the trajectory
    /// as far as it got (a pilot cut short starts again from its seed when next asked for).
    pub fn layer(
        &self,
        gamma: f64,
        frequency: f64,
        family: u64,
        index: u64,
        seed: u64,
        keep_going: &dyn Fn() -> bool,
    ) -> Result<Option<MdSystem>, MdError> {
        let per_chain = u64::from(self.cfg.chain);
        let key = ChainKey {
            gamma: gamma.to_bits(),
            frequency: frequency.to_bits(),
            family,
            chain: index / per_chain,
        };
        let branch = index % per_chain;
        if key.chain > 0 && !self.settles(&key, keep_going)? {
            return Ok(None);
        }
        let slot = {
            let mut slots = self.slots.lock().unwrap_or_else(|p| p.into_inner());
            slots.entry(key).or_default().clone()
        };
        let mut sys = {
            let mut s = slot.lock().unwrap_or_else(|p| p.into_inner());
            if s.unsteady {
                return Ok(None);
            }
            if s.chain.is_none() {
                self.start(&key, &mut s, keep_going)?;
                if s.unsteady {
                    return Ok(None);
                }
            }
            while s.made <= branch {
                if !keep_going() {
                    return Err(MdError::Abandoned);
                }
                let made = s.made;
                let state = s.chain.as_mut().expect("started above").next_state()?;
                s.waiting.insert(made, state);
                s.made += 1;
            }
            let sys = s.waiting.remove(&branch).ok_or(MdError::Measurement(
                "a branch was asked for twice: realization indices must be distinct",
            ))?;
            s.handed += 1;
            if s.handed == per_chain {
                // Every branch handed out: the trajectory is done with.
                s.chain = None;
                drop(s);
                self.slots
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .remove(&key);
            }
            sys
        };
        sys.restart_clock();
        sys.perturb_velocities(seed, self.cfg.perturbation);
        Ok(Some(sys))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bank(chain: u32, spacing_factor: f64) -> SteadyBank {
        let params = MdParams {
            n: 32,
            ..MdParams::default()
        };
        let cfg = Branching {
            chain,
            spacing_factor,
            pilot_cycles: 64,
            perturbation: 1e-9,
        };
        SteadyBank::new(&params, cfg).unwrap()
    }

    const F: f64 = 643.217;

    #[test]
    fn a_realization_gets_the_same_layer_whatever_order_they_ask_in() {
        let (a, b) = (bank(3, 1.0), bank(3, 1.0));
        let seed = |i: u64| 1000 + i;
        let in_order: Vec<u64> = (0..6)
            .map(|i| {
                a.layer(12.5, F, 7, i, seed(i), &|| true)
                    .unwrap()
                    .unwrap()
                    .digest()
            })
            .collect();
        let mut shuffled = vec![0; 6];
        for i in [4, 1, 5, 0, 3, 2] {
            shuffled[i as usize] = b
                .layer(12.5, F, 7, i, seed(i), &|| true)
                .unwrap()
                .unwrap()
                .digest();
        }
        assert_eq!(in_order, shuffled);
        // Six different layers, from two trajectories; both handed out in full and let go.
        let mut distinct = in_order.clone();
        distinct.sort();
        distinct.dedup();
        assert_eq!(distinct.len(), 6);
        assert!(a.slots.lock().unwrap().is_empty());
        // Another family, or another level, is another trajectory.
        assert_ne!(
            a.layer(12.5, F, 8, 0, seed(0), &|| true)
                .unwrap()
                .unwrap()
                .digest(),
            in_order[0]
        );
        assert_ne!(
            a.layer(11.5, F, 7, 0, seed(0), &|| true)
                .unwrap()
                .unwrap()
                .digest(),
            in_order[0]
        );
        // A second request for a branch already handed out is refused, not a copy.
        let c = bank(3, 1.0);
        c.layer(12.5, F, 7, 0, 1, &|| true).unwrap();
        assert!(c.layer(12.5, F, 7, 0, 1, &|| true).is_err());
    }

    /// A layer that never settles within the pilots gives no branches: its first trajectory
    /// says so once for its whole family, and every realization of it prepares from rest.
    #[test]
    fn a_layer_that_does_not_settle_gives_no_branches() {
        // At Gamma = 2.5 the layer cools for thousands of cycles after its start, more than
        // 16 pilots of 64.
        let params = MdParams {
            n: 32,
            ..MdParams::default()
        };
        let cfg = Branching {
            chain: 2,
            spacing_factor: 1.0,
            pilot_cycles: 64,
            perturbation: 1e-9,
        };
        let bank = SteadyBank::new(&params, cfg).unwrap();
        assert!(bank.layer(2.5, F, 3, 5, 1, &|| true).unwrap().is_none());
        let verdicts = bank.verdicts.lock().unwrap().clone();
        assert_eq!(verdicts.values().copied().collect::<Vec<_>>(), vec![false]);
        assert!(bank.layer(2.5, F, 3, 0, 2, &|| true).unwrap().is_none());
        assert!(bank.layer(2.5, F, 3, 3, 3, &|| true).unwrap().is_none());
        // Only the first trajectory was driven.
        let started = bank.slots.lock().unwrap().len();
        assert_eq!(started, 1);
    }

    /// A realization given up on stops its trajectory's pilot, and the next to ask gets the
    /// layer it would have had.
    #[test]
    fn an_abandoned_request_gives_up_and_leaves_the_layer_as_it_would_be() {
        let (a, b) = (bank(2, 1.0), bank(2, 1.0));
        let want = a
            .layer(12.5, F, 4, 1, 9, &|| true)
            .unwrap()
            .unwrap()
            .digest();
        assert!(matches!(
            b.layer(12.5, F, 4, 1, 9, &|| false),
            Err(MdError::Abandoned)
        ));
        let got = b
            .layer(12.5, F, 4, 1, 9, &|| true)
            .unwrap()
            .unwrap()
            .digest();
        assert_eq!(got, want);
    }

    #[test]
    fn copies_of_one_instant_part_ways_and_start_at_time_zero() {
        let bank = bank(2, 0.0);
        let mut a = bank.layer(12.5, F, 1, 0, 11, &|| true).unwrap().unwrap();
        let mut b = bank.layer(12.5, F, 1, 1, 12, &|| true).unwrap().unwrap();
        assert_eq!((a.step_count(), a.time()), (0, 0.0));
        assert_eq!(a.drive(), (12.5, F));
        // The same positions, velocities a relative 1e-9 apart.
        assert_eq!(a.positions(), b.positions());
        let (ta, tb) = (a.observables().t, b.observables().t);
        assert!(ta != tb && (ta / tb - 1.0).abs() < 1e-7, "{ta} {tb}");
        // A few hundred cycles later the two layers are different states.
        let steps = (300.0 / (F * a.dt())) as u64;
        a.run_steps(steps).unwrap();
        b.run_steps(steps).unwrap();
        let (xa, xb) = (a.positions().0.to_vec(), b.positions().0.to_vec());
        let apart = xa
            .iter()
            .zip(&xb)
            .filter(|(p, q)| (*p - *q).abs() > 1e-4)
            .count();
        assert!(
            apart > xa.len() / 2,
            "{apart} of {} spheres moved apart",
            xa.len()
        );
    }

    #[test]
    fn the_clock_restarts_with_the_plates_where_they_were() {
        let mut s = MdSystem::new(
            &MdParams {
                n: 16,
                ..MdParams::default()
            },
            3,
        )
        .unwrap();
        s.set_drive(12.5, F).unwrap();
        s.run_steps(1234).unwrap();
        let mut kept = s.clone();
        let before = s.plate();
        s.restart_clock();
        let after = s.plate();
        assert_eq!(s.step_count(), 0);
        assert!((before.0 - after.0).abs() < 1e-15 && (before.1 / after.1 - 1.0).abs() < 1e-12);
        // And it carries on at the same phase velocity: one more step from either matches.
        let mut t = s.clone();
        t.run_steps(1).unwrap();
        kept.run_steps(1).unwrap();
        assert!(t.plate().0 != after.0);
        assert!(
            (t.plate().0 - kept.plate().0).abs() < 1e-15,
            "{:?} {:?}",
            t.plate(),
            kept.plate()
        );
    }

    #[test]
    fn out_of_range_settings_are_named() {
        let ok = Branching::default();
        assert_eq!(ok.invalid(), None);
        for (cfg, field) in [
            (Branching { chain: 5000, ..ok }, "chain"),
            (
                Branching {
                    spacing_factor: -1.0,
                    ..ok
                },
                "spacing_factor",
            ),
            (
                Branching {
                    spacing_factor: f64::NAN,
                    ..ok
                },
                "spacing_factor",
            ),
            (
                Branching {
                    pilot_cycles: 10,
                    ..ok
                },
                "pilot_cycles",
            ),
            (
                Branching {
                    perturbation: 0.0,
                    ..ok
                },
                "perturbation",
            ),
        ] {
            assert_eq!(cfg.invalid().map(|e| e.0), Some(field));
        }
    }
}
