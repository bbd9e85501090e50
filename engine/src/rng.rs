//! Seeded randomness, forked into named streams.
//!
//! One root seed (the config's `seed`, or `--seed`) determines every random draw in a run.
//! Each consumer asks for its own stream by name — `"synthetic.demand"`, `"fleet.initial"`,
//! `"dispatch"` — so adding draws to one stage never shifts the numbers another stage sees
//! (A/B Street's `fork_rng`). A stream's seed is a hash of the root seed and the name.
//! Nothing in movi uses an unseeded generator.

use bevy_ecs::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The root of all random streams of a run, a resource.
#[derive(Resource, Debug, Clone, Copy, PartialEq, Eq)]
pub struct SimRng {
    /// The root seed.
    pub seed: u64,
}

impl SimRng {
    /// A root from a seed.
    pub fn new(seed: u64) -> Self {
        SimRng { seed }
    }

    /// The stream called `name`: the same seed and name always give the same sequence.
    pub fn stream(&self, name: &str) -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(stream_seed(self.seed, name))
    }
}

/// Seed of a named stream: FNV-1a over the name, mixed with the root by SplitMix64.
pub fn stream_seed(root: u64, name: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in name.bytes() {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    splitmix64(root ^ splitmix64(h))
}

fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The dispatch stage's stream, a resource handed to the policy.
#[derive(Resource, Debug, Clone)]
pub struct DispatchRng(pub ChaCha8Rng);

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a = SimRng::new(7);
        let x: u64 = a.stream("matching").random();
        let y: u64 = SimRng::new(7).stream("matching").random();
        let z: u64 = a.stream("dispatch").random();
        let w: u64 = SimRng::new(8).stream("matching").random();
        assert_eq!(x, y);
        assert_ne!(x, z);
        assert_ne!(x, w);
    }
}
