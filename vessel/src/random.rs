//! Seeded, stateless random numbers: a draw is a function of the words that name it (a seed,
//! a step, a quantity, a fault), never of the order of the calls, so a run repeats in-process,
//! in memory and across processes. The fault layer and the plant's sensors and environment
//! draw from here.

/// splitmix64's finaliser.
pub fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A uniform number in [0, 1) from the identity of a decision (splitmix64 over the words).
pub fn unit(words: &[u64]) -> f64 {
    let mut h: u64 = 0x9E37_79B9_7F4A_7C15;
    for &w in words {
        h = mix(h ^ w);
    }
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// A standard normal draw for (seed, step, quantity): Box–Muller on two uniforms of the hash.
pub fn gaussian(seed: u64, step: u64, quantity: u64) -> f64 {
    let h = mix(mix(mix(seed) ^ step) ^ quantity);
    let u1 = ((mix(h) >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
    let u2 = ((mix(h ^ 0x5851_F42D_4C95_7F2D) >> 11) as f64) / (1u64 << 53) as f64;
    (-2.0 * u1.ln()).sqrt() * (2.0 * std::f64::consts::PI * u2).cos()
}
