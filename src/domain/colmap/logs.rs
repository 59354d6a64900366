//! What scaredc reads from COLMAP's logs, which say more than its exit
//! status: the features per image of the extractor (a frame without any is
//! told apart from one the mapper could not register), the global bundle
//! adjustments of the mapper (why its cost grows on long sequences), and
//! the tail of a failed step's log.

use std::collections::BTreeMap;

/// The last `n` lines of a log.
pub fn log_tail(text: &str, n: usize) -> String {
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(n)..].join("\n")
}

/// Features per image from a `feature_extractor` log (`Name: ...` followed
/// by `Features: N`; glog prefixes are ignored). COLMAP does not fail on an
/// image without features (black or textureless frames), so this is how
/// such frames are told apart from frames the mapper could not register.
pub fn feature_counts_from_log(log: &str) -> BTreeMap<String, usize> {
    let mut counts = BTreeMap::new();
    let mut name: Option<String> = None;
    for line in log.lines() {
        if let Some(i) = line.find("Name:") {
            name = Some(line[i + 5..].trim().to_string());
        } else if let Some(i) = line.find("Features:")
            && let (Some(n), Ok(count)) = (name.take(), line[i + 9..].trim().parse::<usize>())
        {
            counts.insert(n, count);
        }
    }
    counts
}

/// One global bundle adjustment of a `mapper` log: how many images were
/// registered when it ran, and what its solves cost.
#[derive(Clone, Debug, PartialEq)]
pub struct GlobalAdjustment {
    /// Images registered when it ran (the count of the last
    /// `Registering image #ID (N)` before it; 2 after the initial pair).
    pub images: usize,
    /// Solves at that size (COLMAP refines a global adjustment up to
    /// `ba_global_max_refinements` times, re-filtering in between).
    pub solves: usize,
    /// LM iterations over those solves.
    pub iterations: usize,
    /// Solver seconds over those solves (Ceres' own `Time`).
    pub seconds: f64,
}

/// The global bundle adjustments of a `mapper` log, in order, solves at
/// the same image count merged: each `Global bundle adjustment` heading,
/// then its `Bundle adjustment report`'s `Iterations` and `Time` lines
/// (glog prefixes are ignored). Why the mapper's cost grows faster than the
/// frame count on long sequences is read off these (docs/GUIDE.md §10).
pub fn global_adjustments_from_log(log: &str) -> Vec<GlobalAdjustment> {
    let mut out: Vec<GlobalAdjustment> = Vec::new();
    let mut images = 0;
    // Inside a global adjustment, before its report's `Time` line.
    let mut open: Option<usize> = None;
    let field = |line: &str, name: &str| -> Option<f64> {
        let (_, rest) = line.split_once(name)?;
        rest.trim_start()
            .strip_prefix(':')?
            .split_whitespace()
            .next()?
            .parse()
            .ok()
    };
    for line in log.lines() {
        if let Some((_, rest)) = line.split_once("Registering image #")
            && let Some(n) = rest
                .split_once('(')
                .and_then(|(_, r)| r.split_once(')'))
                .and_then(|(n, _)| n.trim().parse().ok())
        {
            images = n;
        } else if line.contains("Initializing with image pair") {
            images = 2;
        } else if line.contains("Global bundle adjustment") {
            open = Some(0);
        } else if let Some(iterations) = open.as_mut() {
            if let Some(i) = field(line, "Iterations") {
                *iterations = i as usize;
            } else if let Some(t) = field(line, "Time") {
                let iterations = open.take().unwrap_or(0);
                match out.last_mut() {
                    Some(last) if last.images == images => {
                        last.solves += 1;
                        last.iterations += iterations;
                        last.seconds += t;
                    }
                    _ => out.push(GlobalAdjustment {
                        images,
                        solves: 1,
                        iterations,
                        seconds: t,
                    }),
                }
            }
        }
    }
    out
}

/// One line per global adjustment (`images=<n> solves=<s> iterations=<i>
/// seconds=<t>`), then `adjustments=<k> total_seconds=<t>`: how the bench
/// and `examples/global_ba` print them.
pub fn global_adjustment_lines(all: &[GlobalAdjustment]) -> Vec<String> {
    let mut lines: Vec<String> = all
        .iter()
        .map(|g| {
            format!(
                "images={} solves={} iterations={} seconds={:.1}",
                g.images, g.solves, g.iterations, g.seconds
            )
        })
        .collect();
    lines.push(format!(
        "adjustments={} total_seconds={:.1}",
        all.len(),
        all.iter().fold(0.0, |s, g| s + g.seconds)
    ));
    lines
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn feature_counts_parse_both_log_styles() {
        let log = "Processed file [1/2]\n  Name:            frame000000.png\n  Dimensions:      320 x 256\n  Features:        207\n\
                   I2026 feature_extraction.cc:1] Name:            keyframe.png\nI2026 feature_extraction.cc:2] Features:        0\n";
        let counts = feature_counts_from_log(log);
        assert_eq!(counts.get("frame000000.png"), Some(&207));
        assert_eq!(counts.get("keyframe.png"), Some(&0));
        assert_eq!(counts.len(), 2);
    }

    #[test]
    fn global_adjustments_are_read_by_image_count_with_refinements_merged() {
        let log = "\
Initializing with image pair #1001 and #596
Global bundle adjustment
   Iterations : 6
         Time : 0.01 [s]
==============================================================================
Registering image #3 (3)
==============================================================================
  => Image sees 120 / 900 points
I1219 incremental_mapper.cc:1] Registering image #4 (4)
==============================================================================
Global bundle adjustment
==============================================================================
iter      cost      cost_change  |gradient|   |step|    tr_ratio  tr_radius  ls_iter  iter_time  total_time
   0  1.2e+03    0.00e+00    1.0e+04   0.00e+00   0.00e+00  1.00e+04        0    1.0e-01    1.2e-01

Bundle adjustment report
------------------------
    Residuals : 4000
   Parameters : 2100
   Iterations : 3
         Time : 1.5 [s]
 Initial cost : 0.41 [px]
   Final cost : 0.40 [px]
  Termination : Convergence

==============================================================================
Global bundle adjustment
==============================================================================
Bundle adjustment report
------------------------
   Iterations : 2
         Time : 0.5 [s]
==============================================================================
Local bundle adjustment
==============================================================================
Registering image #9 (5)
Global bundle adjustment
I1219 bundle_adjustment.cc:1]    Iterations : 8
I1219 bundle_adjustment.cc:2]          Time : 12.25 [s]
";
        let got = global_adjustments_from_log(log);
        assert_eq!(
            got,
            [
                GlobalAdjustment {
                    images: 2,
                    solves: 1,
                    iterations: 6,
                    seconds: 0.01
                },
                GlobalAdjustment {
                    images: 4,
                    solves: 2,
                    iterations: 5,
                    seconds: 2.0
                },
                GlobalAdjustment {
                    images: 5,
                    solves: 1,
                    iterations: 8,
                    seconds: 12.25
                },
            ]
        );
        assert_eq!(
            global_adjustment_lines(&got[1..]),
            [
                "images=4 solves=2 iterations=5 seconds=2.0",
                "images=5 solves=1 iterations=8 seconds=12.2",
                "adjustments=2 total_seconds=14.2",
            ]
        );
        assert_eq!(
            global_adjustment_lines(&[]),
            ["adjustments=0 total_seconds=0.0"]
        );
        // A log without a global adjustment (it failed early) has none.
        assert!(global_adjustments_from_log("Registering image #1 (1)\n").is_empty());
    }

    #[test]
    fn log_tail_keeps_last_lines() {
        assert_eq!(log_tail("a\nb\nc\n", 2), "b\nc");
        assert_eq!(log_tail("a", 5), "a");
    }
}
