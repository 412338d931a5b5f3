//! Seeded randomness: every random stream is a ChaCha8 generator keyed by the dataset seed and
//! a path of integers (scene, view, level, purpose, …), so output never depends on the order
//! or the thread in which streams are drawn.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Purposes of random streams (one integer each, part of the stream key).
pub mod purpose {
    pub const LAYOUT: u64 = 1;
    pub const GAUSSIANS: u64 = 2;
    pub const CAMERAS: u64 = 3;
    pub const NOISE: u64 = 4;
    pub const FEATURE: u64 = 5;
    pub const TEXT: u64 = 6;
    pub const QUERIES: u64 = 7;
    pub const IMAGE_SHARED: u64 = 8;
    pub const TRAINED_GEOMETRY: u64 = 9;
}

/// SplitMix64 finalizer: a bijective 64-bit mixer.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// The stream keyed by `seed` and `path`.
pub fn stream(seed: u64, path: &[u64]) -> ChaCha8Rng {
    let key = path
        .iter()
        .fold(mix(seed), |state, &part| mix(state ^ mix(part)));
    ChaCha8Rng::seed_from_u64(key)
}

/// A 64-bit key of a string (FNV-1a), to key streams by names.
pub fn name_key(name: &str) -> u64 {
    name.bytes().fold(0xcbf2_9ce4_8422_2325u64, |hash, byte| {
        (hash ^ u64::from(byte)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// A standard normal draw (Box-Muller).
pub fn normal(rng: &mut impl Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A uniformly random unit vector of `dim` values.
pub fn unit_vector(rng: &mut impl Rng, dim: usize) -> Vec<f64> {
    loop {
        let v: Vec<f64> = (0..dim).map(|_| normal(rng)).collect();
        let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        if norm > 1e-9 {
            return v.into_iter().map(|x| x / norm).collect();
        }
    }
}

/// `v / ‖v‖` (unchanged when zero).
pub fn normalized(v: &[f64]) -> Vec<f64> {
    let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    if norm > 0.0 {
        v.iter().map(|x| x / norm).collect()
    } else {
        v.to_vec()
    }
}

/// normalize(a + weight · b).
pub fn blend(a: &[f64], weight: f64, b: &[f64]) -> Vec<f64> {
    let sum: Vec<f64> = a.iter().zip(b).map(|(x, y)| x + weight * y).collect();
    normalized(&sum)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_depend_on_every_part_of_the_key() {
        let draw = |seed, path: &[u64]| stream(seed, path).random::<u64>();
        assert_eq!(draw(1, &[2, 3]), draw(1, &[2, 3]));
        assert_ne!(draw(1, &[2, 3]), draw(1, &[3, 2]));
        assert_ne!(draw(1, &[2, 3]), draw(2, &[2, 3]));
        assert_ne!(draw(1, &[2]), draw(1, &[2, 0]));
    }

    #[test]
    fn unit_vectors_have_unit_norm() {
        let mut rng = stream(0, &[]);
        let v = unit_vector(&mut rng, 512);
        let norm: f64 = v.iter().map(|x| x * x).sum();
        assert!((norm - 1.0).abs() < 1e-12);
    }
}
