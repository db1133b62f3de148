//! Seeded random streams: one portable generator so every seed reproduces bit for bit.

use rand::SeedableRng;
use rand_pcg::Pcg64Mcg;

/// The simulator's random generator (PCG, portable across platforms and releases of `rand`).
pub type SimRng = Pcg64Mcg;

/// A generator for one purpose (`stream`) of one seed, independent of every other stream.
///
/// Streams are derived by mixing with SplitMix64 so that nearby seeds and stream ids give
/// unrelated sequences.
pub fn stream(seed: u64, stream: u64) -> SimRng {
    let mixed = splitmix64(splitmix64(seed) ^ stream.wrapping_mul(0xA076_1D64_78BD_642F));
    SimRng::seed_from_u64(mixed)
}

/// One round of SplitMix64 (Steele, Lea, Flood 2014): a cheap, well-mixed 64-bit hash.
pub fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn streams_are_reproducible_and_distinct() {
        let a: Vec<u64> = (0..4)
            .map(|_| 0)
            .scan(stream(7, 1), |r, _| Some(r.random()))
            .collect();
        let b: Vec<u64> = (0..4)
            .map(|_| 0)
            .scan(stream(7, 1), |r, _| Some(r.random()))
            .collect();
        let c: Vec<u64> = (0..4)
            .map(|_| 0)
            .scan(stream(7, 2), |r, _| Some(r.random()))
            .collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
    }
}
