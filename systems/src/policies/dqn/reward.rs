//! The reward accounting of DQN training: what each vehicle earned between two of its
//! decisions.
//!
//! A transition runs from a vehicle's decision to its next one (a semi-Markov step of
//! Δ minutes, discounted `γ^Δ`). In between the vehicle earns λ per pickup — a match: an
//! idle or dispatched vehicle observed en route or occupied at the next tick — and pays
//! its dispatch time in minutes, counted in exact seconds rather than whole ticks:
//!
//! - a move issued at `t` that arrives at `A` costs `A − t`: an idle vehicle's `free_at_s`
//!   is the instant it became idle, so the partial last minute of the drive is counted;
//! - a move interrupted by a match costs the time until the start of the tick of the
//!   match, where its dispatch trajectory last moved it (matching runs before movement,
//!   and a matched vehicle leaves for the pickup from there);
//! - an order the environment dropped (the vehicle's `last_dispatch_s` is not the
//!   decision instant) costs nothing.
//!
//! The ledger is generic over the recorded state so the accounting is tested on scripted
//! days without a network.

use movi_engine::config::VehicleStateKind;
use movi_engine::policy::VehicleView;

/// A decision awaiting its outcome.
#[derive(Debug, Clone, PartialEq)]
pub struct Open<S> {
    /// The state decided in.
    pub state: S,
    /// The action taken.
    pub action: usize,
    /// When, seconds.
    pub at_s: f64,
    /// Matches since.
    pub pickups: u32,
    /// Dispatch seconds since (closed dispatches).
    pub dispatch_s: f64,
    /// Start of the dispatch under way, if the decision moved the vehicle.
    pub dispatch_from: Option<f64>,
}

/// A finished transition's bookkeeping.
#[derive(Debug, Clone, PartialEq)]
pub struct Closed<S> {
    /// The state decided in.
    pub state: S,
    /// The action taken.
    pub action: usize,
    /// Matches until the next decision.
    pub pickups: u32,
    /// Dispatch seconds until the next decision.
    pub dispatch_s: f64,
    /// Minutes from the decision to the next one.
    pub minutes: f64,
}

impl<S> Closed<S> {
    /// `λ·pickups − dispatch minutes`.
    pub fn reward(&self, lambda: f32) -> f32 {
        (lambda as f64 * self.pickups as f64 - self.dispatch_s / 60.0) as f32
    }

    /// `γ^Δ` for the Δ minutes to the next decision.
    pub fn discount(&self, gamma_per_min: f64) -> f32 {
        gamma_per_min.powf(self.minutes) as f32
    }
}

/// Open decisions per vehicle, and each vehicle's state at the last observation.
#[derive(Debug, Clone, PartialEq)]
pub struct Ledger<S> {
    /// The open decision of each vehicle.
    pub open: Vec<Option<Open<S>>>,
    /// Each vehicle's state at the last observation.
    pub previous: Vec<VehicleStateKind>,
    /// When the last observation was, seconds.
    pub last_obs_s: f64,
}

impl<S> Default for Ledger<S> {
    fn default() -> Self {
        Ledger {
            open: Vec::new(),
            previous: Vec::new(),
            last_obs_s: f64::NEG_INFINITY,
        }
    }
}

impl<S> Ledger<S> {
    /// Reads one observation (call every tick, before the tick's decisions).
    pub fn observe(&mut self, now_s: f64, vehicles: &[VehicleView]) {
        if self.open.len() < vehicles.len() {
            self.open.resize_with(vehicles.len(), || None);
            self.previous.resize(vehicles.len(), VehicleStateKind::Idle);
        }
        let tick_start = self.last_obs_s;
        for v in vehicles {
            let i = v.id as usize;
            let prev = self.previous[i];
            if let Some(p) = self.open[i].as_mut() {
                let was_free =
                    matches!(prev, VehicleStateKind::Idle | VehicleStateKind::Dispatched);
                let busy = matches!(
                    v.state,
                    VehicleStateKind::EnRoute | VehicleStateKind::Occupied
                );
                if was_free && busy {
                    p.pickups += 1;
                }
                if let Some(t0) = p.dispatch_from {
                    // The environment carried the order out iff it stamped this instant.
                    let went = v.last_dispatch_s == t0;
                    match v.state {
                        VehicleStateKind::Dispatched => {}
                        VehicleStateKind::Idle => {
                            if went {
                                p.dispatch_s += (v.free_at_s - t0).max(0.0);
                            }
                            p.dispatch_from = None;
                        }
                        VehicleStateKind::EnRoute | VehicleStateKind::Occupied => {
                            if went && prev == VehicleStateKind::Dispatched {
                                p.dispatch_s += (tick_start - t0).max(0.0);
                            }
                            p.dispatch_from = None;
                        }
                    }
                }
            }
            self.previous[i] = v.state;
        }
        self.last_obs_s = now_s;
    }

    /// Records a decision of `vehicle` at `now_s`; returns the transition it closes.
    pub fn decide(
        &mut self,
        vehicle: usize,
        now_s: f64,
        state: S,
        action: usize,
    ) -> Option<Closed<S>> {
        if self.open.len() <= vehicle {
            self.open.resize_with(vehicle + 1, || None);
            self.previous.resize(vehicle + 1, VehicleStateKind::Idle);
        }
        let closed = self.open[vehicle].take().map(|p| Closed {
            state: p.state,
            action: p.action,
            pickups: p.pickups,
            dispatch_s: p.dispatch_s,
            minutes: (now_s - p.at_s) / 60.0,
        });
        self.open[vehicle] = Some(Open {
            state,
            action,
            at_s: now_s,
            pickups: 0,
            dispatch_s: 0.0,
            dispatch_from: None,
        });
        closed
    }

    /// The decision just recorded for `vehicle` sent it on a move starting now.
    pub fn dispatched(&mut self, vehicle: usize, now_s: f64) {
        if let Some(p) = self.open.get_mut(vehicle).and_then(|p| p.as_mut()) {
            p.dispatch_from = Some(now_s);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec2;

    fn view(id: u32, state: VehicleStateKind, free_at_s: f64, last_dispatch_s: f64) -> VehicleView {
        VehicleView {
            id,
            pos: Vec2::ZERO,
            cell: 0,
            state,
            free_at_s,
            free_at: Vec2::ZERO,
            last_dispatch_s,
        }
    }

    /// Observes vehicle 0 as `v0` and vehicle 1 idle since the start, every minute in
    /// `from..=to`.
    fn observe_span(
        l: &mut Ledger<&'static str>,
        from: i64,
        to: i64,
        v0: impl Fn(f64) -> VehicleView,
    ) {
        for t in (from..=to).step_by(60) {
            let t = t as f64;
            l.observe(
                t,
                &[
                    v0(t),
                    view(1, VehicleStateKind::Idle, 0.0, f64::NEG_INFINITY),
                ],
            );
        }
    }

    #[test]
    fn a_scripted_day_credits_each_vehicle_exactly() {
        use VehicleStateKind::*;
        let ninf = f64::NEG_INFINITY;
        let gamma = 0.98f64;
        let lambda = 10.0f32;
        let mut l: Ledger<&'static str> = Ledger::default();
        // 30:00: vehicle 0 moves (a 437 s drive), vehicle 1 stays.
        observe_span(&mut l, 1800, 1800, |_| view(0, Idle, 0.0, ninf));
        assert_eq!(l.decide(0, 1800.0, "s0", 3), None);
        l.dispatched(0, 1800.0);
        assert_eq!(l.decide(1, 1800.0, "s1", 112), None);
        // Driving until 2237 s; idle from then on.
        observe_span(&mut l, 1860, 2220, |_| view(0, Dispatched, 2237.0, 1800.0));
        observe_span(&mut l, 2280, 2400, |_| view(0, Idle, 2237.0, 1800.0));
        // 40:00: both decide again. Vehicle 0 paid its 437 s to the second.
        let c = l.decide(0, 2400.0, "s0b", 112).expect("closes the move");
        assert_eq!(
            c,
            Closed {
                state: "s0",
                action: 3,
                pickups: 0,
                dispatch_s: 437.0,
                minutes: 10.0
            }
        );
        assert_eq!(c.reward(lambda), -437.0 / 60.0);
        assert_eq!(c.discount(gamma), gamma.powi(10) as f32);
        let c1 = l.decide(1, 2400.0, "s1b", 112).expect("closes the stay");
        assert_eq!((c1.state, c1.pickups, c1.dispatch_s), ("s1", 0, 0.0));
        assert_eq!(c1.reward(lambda), 0.0);
        // Vehicle 0 is matched in the next minute, picks up and drops off at 2990 s.
        observe_span(&mut l, 2460, 2460, |_| view(0, EnRoute, 2990.0, 1800.0));
        observe_span(&mut l, 2520, 2940, |_| view(0, Occupied, 2990.0, 1800.0));
        observe_span(&mut l, 3000, 3000, |_| view(0, Idle, 2990.0, 1800.0));
        let c = l.decide(0, 3000.0, "s0c", 7).expect("closes the stay");
        assert_eq!(
            (c.state, c.action, c.pickups, c.dispatch_s),
            ("s0b", 112, 1, 0.0)
        );
        assert_eq!(c.reward(lambda), 10.0);
        assert_eq!(c.discount(gamma), gamma.powi(10) as f32);
        l.dispatched(0, 3000.0);
        // On its way it is matched between 3120 s and 3180 s: 120 s of dispatch, one pickup.
        observe_span(&mut l, 3060, 3120, |_| view(0, Dispatched, 3500.0, 3000.0));
        observe_span(&mut l, 3180, 3180, |_| view(0, EnRoute, 3650.0, 3000.0));
        observe_span(&mut l, 3240, 3600, |_| view(0, Occupied, 3650.0, 3000.0));
        observe_span(&mut l, 3660, 3660, |_| view(0, Idle, 3650.0, 3000.0));
        let c = l
            .decide(0, 3660.0, "s0d", 112)
            .expect("closes the second move");
        assert_eq!(
            (c.state, c.action, c.pickups, c.dispatch_s),
            ("s0c", 7, 1, 120.0)
        );
        assert_eq!(c.reward(lambda), 10.0 - 2.0);
        assert_eq!(c.discount(gamma), gamma.powi(11) as f32);
        // Vehicle 1 earned nothing all along.
        let c1 = l.decide(1, 3660.0, "s1c", 112).unwrap();
        assert_eq!(
            (c1.state, c1.pickups, c1.dispatch_s, c1.minutes),
            ("s1b", 0, 0.0, 21.0)
        );
    }

    #[test]
    fn a_dropped_order_and_a_sub_minute_move_are_counted_as_they_happened() {
        use VehicleStateKind::*;
        let ninf = f64::NEG_INFINITY;
        let mut l: Ledger<u8> = Ledger::default();
        l.observe(600.0, &[view(0, Idle, 0.0, ninf)]);
        l.decide(0, 600.0, 0, 3);
        l.dispatched(0, 600.0);
        // The environment dropped the order: still idle since 0, no dispatch stamp.
        l.observe(660.0, &[view(0, Idle, 0.0, ninf)]);
        let c = l.decide(0, 660.0, 1, 4).unwrap();
        assert_eq!((c.dispatch_s, c.minutes), (0.0, 10.0 / 10.0));
        l.dispatched(0, 660.0);
        // A 41 s drive, over before the next tick: never seen dispatched, still counted.
        l.observe(720.0, &[view(0, Idle, 701.0, 660.0)]);
        let c = l.decide(0, 720.0, 2, 112).unwrap();
        assert_eq!(c.dispatch_s, 41.0);
    }
}
