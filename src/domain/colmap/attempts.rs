//! The ladder's attempts as COLMAP params ([`attempts`]): the configured
//! params first, then each step of the registration ladder
//! ([`super::ladder`]) applied to them, dropping a step that changes
//! nothing, at most `max_attempts` in all. The driver ([`super::driver`])
//! runs them in order.

use super::ladder::MatcherChoice;
use super::params::{Auto, ColmapParams, Matcher};

/// The configurations to try, in order: the configured params, then the
/// ladder ([`super::ladder`]), at most `max_attempts` in all. `frames` is the sequence's frame
/// count (for `wide`). Each returned param set has an empty ladder.
pub fn attempts(base: &ColmapParams, frames: usize) -> Vec<(String, ColmapParams)> {
    let mut plain = base.clone();
    plain.ladder.clear();
    let mut out = vec![("as configured".to_string(), plain.clone())];
    for a in &base.ladder {
        let mut p = plain.clone();
        match a.matcher {
            Some(MatcherChoice::Sequential) => p.matcher = Matcher::Sequential,
            Some(MatcherChoice::Exhaustive) => p.matcher = Matcher::Exhaustive,
            Some(MatcherChoice::Wide) if frames <= base.exhaustive_max_frames => {
                p.matcher = Matcher::Exhaustive
            }
            Some(MatcherChoice::Wide) => {
                p.matcher = Matcher::Sequential;
                p.overlap = match base.overlap {
                    Auto::Value(v) => Auto::Value(v * 3),
                    Auto::Auto => Auto::Auto,
                };
                p.quadratic_overlap = true;
            }
            None => {}
        }
        if let Some(v) = a.overlap {
            p.overlap = Auto::Value(v);
        }
        if let Some(v) = a.quadratic_overlap {
            p.quadratic_overlap = v;
        }
        if let Some(v) = a.refine_focal {
            p.refine_focal = v;
        }
        if let Some(v) = a.refine_principal_point {
            p.refine_principal_point = v;
        }
        if a.init_min_tri_angle.is_some() {
            p.init_min_tri_angle = a.init_min_tri_angle;
        }
        if a.init_min_num_inliers.is_some() {
            p.init_min_num_inliers = a.init_min_num_inliers;
        }
        // A step that changes nothing would only repeat a failure.
        if out.iter().any(|(_, q)| *q == p) {
            continue;
        }
        let name = if a.name.is_empty() {
            format!("attempt {}", out.len() + 1)
        } else {
            a.name.clone()
        };
        out.push((name, p));
    }
    out.truncate(base.max_attempts);
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ladder_steps_change_only_what_they_name_and_wide_depends_on_length() {
        let base = ColmapParams {
            refine_focal: false,
            refine_principal_point: false,
            ..ColmapParams::default().with_auto_resolved(320, 256)
        };
        let short = attempts(&base, 30);
        assert_eq!(short.len(), 5);
        assert_eq!(short[0].1.matcher, Matcher::Sequential);
        assert_eq!(short[1].1.matcher, Matcher::Exhaustive);
        assert!(!short[1].1.refine_focal);
        assert!(short[2].1.refine_focal && short[2].1.refine_principal_point);
        assert_eq!(short[3].1.init_min_tri_angle, Some(4.0));
        assert!(!short[3].1.refine_focal);
        assert!(short.iter().all(|(_, p)| p.ladder.is_empty()));
        let long = attempts(&base, 1000);
        assert_eq!(long[1].1.matcher, Matcher::Sequential);
        assert_eq!(long[1].1.overlap, Auto::Value(30));
        assert!(long[1].1.quadratic_overlap);
        let capped = attempts(
            &ColmapParams {
                max_attempts: 2,
                ..base.clone()
            },
            30,
        );
        assert_eq!(capped.len(), 2);
        // With refinement already configured, the refine step repeats the
        // wide one and is dropped.
        let refined = attempts(&ColmapParams::default(), 30);
        assert_eq!(
            refined.len(),
            3,
            "{:?}",
            refined.iter().map(|a| &a.0).collect::<Vec<_>>()
        );
    }
}
