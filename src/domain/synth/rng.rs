//! Deterministic pseudo-random numbers for the synthetic dataset.
//!
//! SplitMix64 (Steele, Lea & Flood, "Fast splittable pseudorandom number
//! generators", OOPSLA 2014): tiny, statistically sound for our purposes and
//! fully specified here, so the same seed gives the same bytes on every
//! machine and every version of every dependency. Sub-streams are derived by
//! hashing tags into the seed ([`derive`]) so that adding a frame or a dataset
//! never shifts the random numbers of another one, and per-pixel noise is a
//! stateless hash ([`hash_gaussian`]) so rayon's scheduling cannot change it.

use nalgebra::Vector3;

/// The SplitMix64 output function (a strong 64-bit finaliser).
#[inline]
pub(super) fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// A seed for the sub-stream named by `tags` (e.g. `[dataset, keyframe, PURPOSE]`).
pub fn derive(seed: u64, tags: &[u64]) -> u64 {
    tags.iter().fold(mix64(seed), |h, &t| {
        mix64(h ^ mix64(t.wrapping_add(0x9e37_79b9_7f4a_7c15)))
    })
}

/// SplitMix64 generator.
#[derive(Clone, Debug)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        mix64(self.0)
    }

    /// Uniform in [0, 1) with 53 random bits.
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }

    /// -1 or +1 with equal probability.
    pub fn sign(&mut self) -> f64 {
        if self.next_u64() >> 63 == 0 {
            -1.0
        } else {
            1.0
        }
    }

    /// Standard normal (Box-Muller; one of the pair is discarded to keep the
    /// generator stateless beyond its counter).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform(); // (0, 1]: ln is finite
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// Uniform direction on the unit sphere.
    pub fn unit_vector(&mut self) -> Vector3<f64> {
        let z = self.range(-1.0, 1.0);
        let phi = self.range(0.0, std::f64::consts::TAU);
        let r = (1.0 - z * z).sqrt();
        Vector3::new(r * phi.cos(), r * phi.sin(), z)
    }
}

/// An approximately standard-normal number that depends only on `(key, index)`
/// (Irwin-Hall sum of four 16-bit uniforms, variance-normalised; tails are
/// bounded at about 3.5 sigma, which is what sensor noise looks like after
/// clipping anyway).
#[inline]
pub fn hash_gaussian(key: u64, index: u64) -> f64 {
    let h = mix64(key ^ mix64(index));
    let sum: u64 = (0..4).map(|i| (h >> (16 * i)) & 0xffff).sum();
    // Each term is uniform on [0, 65535]: mean 32767.5, variance 65536^2 / 12.
    (sum as f64 - 4.0 * 32767.5) / (65536.0 * (4.0f64 / 12.0).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_stream_different_seed_different_stream() {
        let a: Vec<u64> = (0..8)
            .scan(SplitMix64::new(7), |r, _| Some(r.next_u64()))
            .collect();
        let b: Vec<u64> = (0..8)
            .scan(SplitMix64::new(7), |r, _| Some(r.next_u64()))
            .collect();
        let c: Vec<u64> = (0..8)
            .scan(SplitMix64::new(8), |r, _| Some(r.next_u64()))
            .collect();
        assert_eq!(a, b);
        assert_ne!(a, c);
        // Reference value of SplitMix64 seeded with 0 (first output, as in the
        // authors' published C code).
        assert_eq!(SplitMix64::new(0).next_u64(), 0xe220_a839_7b1d_cdaf);
    }

    #[test]
    fn derived_streams_are_independent_of_tag_order() {
        assert_ne!(derive(1, &[2, 3]), derive(1, &[3, 2]));
        assert_ne!(derive(1, &[2]), derive(2, &[2]));
        assert_eq!(derive(5, &[1, 2]), derive(5, &[1, 2]));
    }

    #[test]
    fn distributions_have_the_right_moments() {
        let mut r = SplitMix64::new(42);
        let n = 20000;
        let xs: Vec<f64> = (0..n).map(|_| r.normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "normal: {mean} {var}"
        );
        let hs: Vec<f64> = (0..n as u64).map(|i| hash_gaussian(9, i)).collect();
        let mean = hs.iter().sum::<f64>() / n as f64;
        let var = hs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(
            mean.abs() < 0.03 && (var - 1.0).abs() < 0.05,
            "hash: {mean} {var}"
        );
        let u: Vec<f64> = (0..n).map(|_| r.uniform()).collect();
        assert!(u.iter().all(|&x| (0.0..1.0).contains(&x)));
        assert!((r.unit_vector().norm() - 1.0).abs() < 1e-12);
    }
}
