//! Deterministic seeding: every random stream is derived from the user's seed and a path of
//! names (dataset, category, instance, purpose), so results do not depend on scheduling.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// SplitMix64 finalizer: a fixed bijective mix of 64 bits.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A seed derived from `seed` and a path of names (FNV-1a over the names, then mixed).
pub fn derive_seed(seed: u64, path: &[&str]) -> u64 {
    let mut h = mix(seed);
    for name in path {
        let mut f: u64 = 0xcbf2_9ce4_8422_2325;
        for b in name.bytes().chain([0xff]) {
            f = (f ^ b as u64).wrapping_mul(0x0100_0000_01b3);
        }
        h = mix(h ^ f);
    }
    h
}

/// A ChaCha8 generator for `derive_seed(seed, path)`.
pub fn rng_for(seed: u64, path: &[&str]) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(derive_seed(seed, path))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn derived_seeds_differ_by_path_and_repeat() {
        assert_eq!(derive_seed(1, &["a", "b"]), derive_seed(1, &["a", "b"]));
        assert_ne!(derive_seed(1, &["a", "b"]), derive_seed(1, &["ab"]));
        assert_ne!(derive_seed(1, &["a"]), derive_seed(2, &["a"]));
    }
}
