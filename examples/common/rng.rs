//! Per-pixel random streams and stable hashes for the example renderers.
//!
//! The generator is `rand_xoshiro`'s SplitMix64, used through `rand`'s [`Rng`](rand::Rng)
//! trait (`rng.random::<f64>()`, `rng.random::<[f64; 2]>()`): `rand_xoshiro` promises
//! value-stable streams, so reference renders are bit-for-bit reproducible across platforms
//! and crate versions. The seed of pixel `k` is `hash_seed(base, k)` ([`pixel_rng`]), so a
//! pixel's stream does not depend on the thread that renders it.

use rand::SeedableRng;

/// The example renderers' random generator (value-stable SplitMix64 from `rand_xoshiro`).
pub type PixelRng = rand_xoshiro::SplitMix64;

/// The generator of stream `index` (e.g. a pixel) under a base seed.
pub fn pixel_rng(base: u64, index: u64) -> PixelRng {
    PixelRng::seed_from_u64(hash_seed(base, index))
}

/// The SplitMix64 output finaliser (a bijective 64-bit bit mixer).
fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Seed for stream `index` derived from a base seed (e.g. one per pixel).
pub fn hash_seed(base: u64, index: u64) -> u64 {
    mix64(base ^ mix64(index.wrapping_add(0x632B_E59B_D9B4_E019)))
}

/// 64-bit FNV-1a hash of a byte string (used for cache keys).
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xCBF2_9CE4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01B3);
    }
    h
}
