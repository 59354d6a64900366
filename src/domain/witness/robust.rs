//! Robust location and scale for the witness's summaries: the median and
//! the normalised median absolute deviation (F. R. Hampel, "The influence
//! curve and its role in robust estimation", JASA 1974; 1.4826 MAD estimates
//! the standard deviation of normal data), and the large-sample standard
//! error of a median, sqrt(pi / 2) sigma / sqrt(n) (the median's asymptotic
//! variance pi sigma^2 / (2 n) for normal data; e.g. A. Stuart and J. K.
//! Ord, *Kendall's Advanced Theory of Statistics*, vol. 1, §10.10).
//!
//! A few mismatched corners or label outliers must not move these
//! figures; a mean would.

/// 1 / Phi^-1(3/4): MAD to standard deviation for normal data.
pub const MAD_TO_SIGMA: f64 = 1.4826;

/// Median of `v` (sorted in place); `None` when empty.
pub fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

/// 1.4826 x the median absolute deviation from `centre`; `None` when empty.
pub fn sigma_mad(v: &[f64], centre: f64) -> Option<f64> {
    let mut dev: Vec<f64> = v.iter().map(|x| (x - centre).abs()).collect();
    median(&mut dev).map(|m| MAD_TO_SIGMA * m)
}

/// Standard error of the median of `n` values of spread `sigma`.
pub fn median_standard_error(sigma: f64, n: usize) -> f64 {
    (std::f64::consts::PI / 2.0).sqrt() * sigma / (n as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_and_mad_ignore_outliers() {
        let mut v = vec![3.0, 1.0, 2.0, 1000.0, 2.5];
        assert_eq!(median(&mut v), Some(2.5));
        assert_eq!(median(&mut [4.0, 1.0]), Some(2.5));
        assert_eq!(median(&mut []), None);
        // |dev| from 2.5: 0.5 1.5 0.5 997.5 0 -> median 0.5.
        let s = sigma_mad(&[3.0, 1.0, 2.0, 1000.0, 2.5], 2.5).unwrap();
        assert!((s - 0.5 * MAD_TO_SIGMA).abs() < 1e-12);
    }

    /// The standard error formula against the spread of medians of
    /// deterministic pseudo-normal samples (sum of 12 uniforms, a classic
    /// approximation): within 15 % over 400 samples of 101.
    #[test]
    fn median_standard_error_matches_simulation() {
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut uniform = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let n = 101;
        let mut medians: Vec<f64> = (0..400)
            .map(|_| {
                let mut s: Vec<f64> = (0..n)
                    .map(|_| (0..12).map(|_| uniform()).sum::<f64>() - 6.0)
                    .collect();
                median(&mut s).unwrap()
            })
            .collect();
        let mean = medians.iter().sum::<f64>() / medians.len() as f64;
        let sd = (medians.iter().map(|m| (m - mean).powi(2)).sum::<f64>()
            / (medians.len() - 1) as f64)
            .sqrt();
        let want = median_standard_error(1.0, n);
        assert!(
            (sd / want - 1.0).abs() < 0.15,
            "simulated {sd}, formula {want}"
        );
        assert!(median(&mut medians).unwrap().abs() < 0.05);
    }
}
