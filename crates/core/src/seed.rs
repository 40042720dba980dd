//! Per-sample seeds: everything random is driven by a `u64` seed per sample ([`derive_seed`] from a
//! global seed, a stream and an index; [`rng`] turns it into a ChaCha8 generator), so that any one
//! sample can be regenerated alone.

use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// splitmix64's finalizer: a bijective 64-bit mix.
fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The seed of sample `index` of stream `stream` under a global seed: a splitmix64 chain, so that
/// nearby indices give unrelated seeds and the seed depends on nothing else (thread count, order).
pub fn derive_seed(global: u64, stream: u64, index: u64) -> u64 {
    let a = mix64(global.wrapping_add(0x9e37_79b9_7f4a_7c15));
    let b = mix64(a ^ stream.wrapping_mul(0xd1b5_4a32_d192_ed03));
    mix64(b.wrapping_add(index.wrapping_mul(0x9e37_79b9_7f4a_7c15)))
}

/// The generator of one sample.
pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// A draw uniform in [lo, hi) (`lo` when the range is empty).
pub fn uniform<R: Rng + ?Sized>(rng: &mut R, lo: f64, hi: f64) -> f64 {
    if hi > lo {
        rng.random_range(lo..hi)
    } else {
        lo
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngExt;

    #[test]
    fn seeds_are_reproducible_and_distinct() {
        let s = derive_seed(1, 0, 42);
        assert_eq!(s, derive_seed(1, 0, 42));
        assert_ne!(s, derive_seed(1, 0, 43));
        assert_ne!(s, derive_seed(1, 1, 42));
        assert_ne!(s, derive_seed(2, 0, 42));
        // The same seed, the same draws.
        let a: Vec<u64> = (0..4)
            .map(|_| 0)
            .scan(rng(s), |r, _: u64| Some(r.random()))
            .collect();
        let b: Vec<u64> = (0..4)
            .map(|_| 0)
            .scan(rng(s), |r, _: u64| Some(r.random()))
            .collect();
        assert_eq!(a, b);
        assert_ne!(
            a,
            (0..4)
                .map(|_| 0)
                .scan(rng(s + 1), |r, _: u64| Some(r.random()))
                .collect::<Vec<u64>>()
        );
    }
}
