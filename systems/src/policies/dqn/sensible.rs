//! Which moves from a region are sensible at a congestion factor ([`sensible_at`]), and
//! when a region's sensible moves found at one factor hold at another ([`MaskEdges`]).
//!
//! The factor is interpolated between hour midpoints, so it changes at every tick, while
//! a region's mask rarely does: the exact DQN keeps each region's moves and checks two
//! products per tick rather than finding them anew (225 comparisons and a new list of
//! moves per region and tick were most of a region's work).

use movi_models::qnet::ACTIONS;

/// [`RegionLayout::sensible`](super::features::RegionLayout::sensible) from a region's
/// [`RegionLayout::move_times`](super::features::RegionLayout::move_times): a move is
/// sensible where its time at `factor` is finite and at most `max_move_s` (an infinite
/// time never is, whatever the factor); staying always is.
pub fn sensible_at(times: &[f32; ACTIONS], factor: f32, max_move_s: f32) -> [bool; ACTIONS] {
    let mut out = [false; ACTIONS];
    for (ok, t) in out.iter_mut().zip(times) {
        let s = t * factor;
        *ok = s.is_finite() && s <= max_move_s;
    }
    out[ACTIONS / 2] = true;
    out
}

/// What decides whether the sensible moves [`sensible_at`] found at one congestion factor
/// are the same at another: the longest time of a sensible move and the shortest finite
/// time of a move left out (staying excepted: it always is sensible).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MaskEdges {
    longest_in: Option<f32>,
    shortest_out: Option<f32>,
    /// Whether every finite time is at least zero (the argument below needs it).
    nonnegative: bool,
}

impl MaskEdges {
    /// The edges of `sensible` (as [`sensible_at`] gave it) over the move times `times`.
    pub fn new(times: &[f32; ACTIONS], sensible: &[bool; ACTIONS]) -> Self {
        let mut edges = MaskEdges {
            longest_in: None,
            shortest_out: None,
            nonnegative: true,
        };
        for (a, (&t, &ok)) in times.iter().zip(sensible).enumerate() {
            if !t.is_finite() || a == ACTIONS / 2 {
                continue;
            }
            edges.nonnegative &= t >= 0.0;
            let edge = if ok {
                &mut edges.longest_in
            } else {
                &mut edges.shortest_out
            };
            *edge = Some(match (*edge, ok) {
                (Some(e), true) => e.max(t),
                (Some(e), false) => e.min(t),
                (None, _) => t,
            });
        }
        edges
    }

    /// Whether [`sensible_at`]`(times, factor, max_move_s)` is the mask these edges were
    /// found from. It is when this says so: for a factor `f ≥ 0`, rounding is monotone,
    /// so a time `0 ≤ t ≤ longest_in` gives `t·f ≤ longest_in·f ≤ max_move_s`, and a
    /// finite time `t ≥ shortest_out` gives `t·f ≥ shortest_out·f`, over the longest or
    /// infinite; infinite and NaN times are left out at every factor. `false` means only
    /// that it is not known (a negative time or factor, a non-finite factor).
    pub fn hold_at(&self, factor: f32, max_move_s: f32) -> bool {
        let sensible = |t: f32| {
            let s = t * factor;
            s.is_finite() && s <= max_move_s
        };
        self.nonnegative
            && factor.is_finite()
            && factor >= 0.0
            && self.longest_in.is_none_or(sensible)
            && !self.shortest_out.is_some_and(sensible)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// Wherever the edges say a mask holds at another factor, it is the mask found there;
    /// and they say so often (here most factors within 2 % of the first, though 225 random
    /// times put some move near the limit at every factor).
    #[test]
    fn the_edges_hold_only_where_the_mask_is_the_same() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let (mut held, mut checked) = (0, 0);
        for case in 0..4000 {
            let times: [f32; ACTIONS] = std::array::from_fn(|_| match rng.random_range(0..20) {
                0 => f32::INFINITY,
                1 => f32::NAN,
                2 => 0.0,
                // Now and then a negative time: the edges must then never claim to hold.
                3 if case % 7 == 0 => -rng.random_range(0.0..100.0f32),
                _ => rng.random_range(0.0..1200.0f32),
            });
            let max_s = rng.random_range(100.0..900.0f32);
            let factor = rng.random_range(0.0..3.0f32);
            let mask = sensible_at(&times, factor, max_s);
            let edges = MaskEdges::new(&times, &mask);
            for _ in 0..20 {
                let other = match rng.random_range(0..10) {
                    0 => 0.0,
                    1 => f32::INFINITY,
                    2 => -0.5,
                    3 => f32::from_bits(factor.to_bits() + 1),
                    _ => factor * rng.random_range(0.98..1.02f32),
                };
                checked += 1;
                if edges.hold_at(other, max_s) {
                    held += 1;
                    assert_eq!(
                        sensible_at(&times, other, max_s),
                        mask,
                        "case {case}: factor {factor} -> {other}"
                    );
                }
            }
            assert!(
                edges.hold_at(factor, max_s) || times.iter().any(|&t| t < 0.0),
                "case {case}: the edges hold at their own factor"
            );
        }
        assert!(
            held * 3 > checked,
            "the edges held {held} times of {checked}"
        );
    }

    /// A factor that crosses one move's limit: the edges no longer hold.
    #[test]
    fn the_edges_fail_once_a_move_crosses_the_limit() {
        let mut times = [f32::INFINITY; ACTIONS];
        times[0] = 300.0;
        times[1] = 500.0;
        let mask = sensible_at(&times, 1.0, 400.0);
        assert!(mask[0] && !mask[1] && mask[ACTIONS / 2]);
        let edges = MaskEdges::new(&times, &mask);
        assert!(edges.hold_at(1.2, 400.0));
        assert!(
            !edges.hold_at(1.34, 400.0),
            "the 300 s move is now too long"
        );
        assert!(
            !edges.hold_at(0.8, 400.0),
            "the 500 s move is now short enough"
        );
        assert!(!edges.hold_at(f32::NAN, 400.0));
        // A negative time is sensible until its product overflows to minus infinity: the
        // edges never claim to hold where a time is negative.
        times[1] = f32::INFINITY;
        times[2] = -f32::MAX;
        let mask = sensible_at(&times, 0.9, 400.0);
        assert!(mask[0] && mask[2] && !sensible_at(&times, 1.2, 400.0)[2]);
        assert!(!MaskEdges::new(&times, &mask).hold_at(1.2, 400.0));
    }
}
