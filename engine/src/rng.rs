//! Random-number streams derived per `(seed, run, entity, purpose)`.
//!
//! Every consumer of randomness gets its own [`ChaCha8Rng`] whose key is a stable hash of
//! those four coordinates. Consequences the studies rely on:
//! - turning a sensor on does not shift another sensor's noise (different `purpose`);
//! - two policies compared in one experiment see the same odometry noise when they use the
//!   same `entity` id (common random numbers);
//! - Monte Carlo run `r` is the same whichever thread or shard computes it.

use rand::SeedableRng;
pub use rand_chacha::ChaCha8Rng;

/// The coordinates of one random stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct StreamId<'a> {
    /// The experiment seed.
    pub seed: u64,
    /// The Monte Carlo run index.
    pub run: u64,
    /// The entity (robot, anchor, ...) id.
    pub entity: u64,
    /// What the stream is for, e.g. `"odometry"`.
    pub purpose: &'a str,
}

/// SplitMix64 finaliser: a stable, well-mixed 64-bit permutation (Steele et al. 2014).
const fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// FNV-1a of a string: stable across platforms and Rust versions (unlike `DefaultHasher`).
fn fnv1a(s: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in s.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// Derives the 256-bit ChaCha key of a stream.
pub fn stream_key(id: StreamId<'_>) -> [u8; 32] {
    let mut state = mix64(id.seed ^ 0x6c6f_6375_735f_7631); // "locus_v1"
    for word in [id.run, id.entity, fnv1a(id.purpose)] {
        state = mix64(state ^ mix64(word.wrapping_add(0x9e37_79b9_7f4a_7c15)));
    }
    let mut key = [0u8; 32];
    for (i, chunk) in key.chunks_exact_mut(8).enumerate() {
        state = mix64(state.wrapping_add(0x9e37_79b9_7f4a_7c15).wrapping_add(i as u64));
        chunk.copy_from_slice(&state.to_le_bytes());
    }
    key
}

/// The generator of one stream.
pub fn stream(id: StreamId<'_>) -> ChaCha8Rng {
    ChaCha8Rng::from_seed(stream_key(id))
}

/// Shorthand for [`stream`].
pub fn stream_for(seed: u64, run: u64, entity: u64, purpose: &str) -> ChaCha8Rng {
    stream(StreamId { seed, run, entity, purpose })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn streams_are_distinct_and_reproducible() {
        let mut a = stream_for(1, 0, 0, "odometry");
        let mut b = stream_for(1, 0, 0, "odometry");
        assert_eq!(a.next_u64(), b.next_u64());
        let x = stream_for(1, 0, 0, "odometry").next_u64();
        for other in [
            stream_for(2, 0, 0, "odometry").next_u64(),
            stream_for(1, 1, 0, "odometry").next_u64(),
            stream_for(1, 0, 1, "odometry").next_u64(),
            stream_for(1, 0, 0, "camera").next_u64(),
        ] {
            assert_ne!(x, other);
        }
    }

    /// The derivation is part of the reproducibility contract: pin one value so an
    /// accidental change (and with it every published result) is caught.
    #[test]
    fn key_derivation_is_pinned() {
        let key = stream_key(StreamId { seed: 0, run: 0, entity: 0, purpose: "" });
        assert_eq!(&key[..8], &PINNED_KEY_PREFIX);
    }

    const PINNED_KEY_PREFIX: [u8; 8] = [221, 92, 45, 223, 108, 120, 132, 26];
}
