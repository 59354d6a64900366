//! The accumulators of one sequence's evaluation: per variant, the stereo
//! prediction's disparity and depth against that ground truth; with true
//! depth, the reprojected depth maps against it. Frames whose ground truth
//! covers less than `min_coverage` of the image are listed and excluded
//! (`domain::eval::metrics`).

use std::collections::BTreeMap;

use anyhow::Context;

use super::pair::PairOutcome;
use super::{DepthVsTrue, Variant, VariantMetrics, pooled_pixels};
use crate::domain::eval::metrics::{DepthAccumulator, DisparityAccumulator};

/// The accumulators of one sequence, one pair per expected variant.
pub struct SequenceAccumulators {
    min_coverage: f64,
    variants: BTreeMap<Variant, (DisparityAccumulator, DepthAccumulator)>,
    vs_true: BTreeMap<Variant, DepthAccumulator>,
}

impl SequenceAccumulators {
    /// Every variant the sequence can have is present, even without frames,
    /// so a missing result shows as zero frames rather than a missing key.
    pub fn new(min_coverage: f64, frames: bool, truth: bool) -> Self {
        let mut variants = BTreeMap::new();
        let mut vs_true = BTreeMap::new();
        let pair = || {
            (
                DisparityAccumulator::new(min_coverage),
                DepthAccumulator::new(min_coverage),
            )
        };
        variants.insert(Variant::Keyframes, pair());
        if frames {
            variants.insert(Variant::Original, pair());
            variants.insert(Variant::Corrected, pair());
            if truth {
                variants.insert(Variant::True, pair());
                vs_true.insert(Variant::Original, DepthAccumulator::new(min_coverage));
                vs_true.insert(Variant::Corrected, DepthAccumulator::new(min_coverage));
            }
        }
        SequenceAccumulators {
            min_coverage,
            variants,
            vs_true,
        }
    }

    pub fn add(&mut self, o: &PairOutcome) -> anyhow::Result<()> {
        let min = self.min_coverage;
        for (v, gt) in &o.truths {
            let (d, z) = self
                .variants
                .entry(*v)
                .or_insert_with(|| (DisparityAccumulator::new(min), DepthAccumulator::new(min)));
            d.add_frame(&o.label, &o.disparity, &gt.disparity)?;
            z.add_frame(&o.label, &o.depth, &gt.depth)?;
        }
        for (v, reprojected, truth) in &o.vs_true {
            self.vs_true
                .entry(*v)
                .or_insert_with(|| DepthAccumulator::new(min))
                .add_frame(&o.label, reprojected, truth)
                .with_context(|| format!("frame {}: {} depth vs true depth", o.label, v.name()))?;
        }
        Ok(())
    }

    /// The summaries: stereo against each variant, reprojected depth against
    /// the true depth.
    pub fn finish(
        self,
    ) -> (
        BTreeMap<Variant, VariantMetrics>,
        BTreeMap<Variant, DepthVsTrue>,
    ) {
        let variants = self
            .variants
            .into_iter()
            .map(|(v, (d, z))| {
                let disparity = d.summary();
                (
                    v,
                    VariantMetrics {
                        pixels: pooled_pixels(&disparity),
                        disparity,
                        depth: z.summary(),
                    },
                )
            })
            .collect();
        let vs_true = self
            .vs_true
            .into_iter()
            .map(|(v, z)| {
                let depth = z.summary();
                (
                    v,
                    DepthVsTrue {
                        pixels: pooled_pixels(&depth),
                        depth,
                    },
                )
            })
            .collect();
        (variants, vs_true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_expected_variant_is_present_even_without_frames() {
        let (variants, vs_true) = SequenceAccumulators::new(0.5, true, true).finish();
        assert_eq!(
            variants.keys().copied().collect::<Vec<_>>(),
            Variant::ALL.to_vec()
        );
        assert!(
            variants
                .values()
                .all(|v| v.pixels == 0 && v.disparity.frames_used == 0)
        );
        assert_eq!(
            vs_true.keys().copied().collect::<Vec<_>>(),
            [Variant::Original, Variant::Corrected]
        );
        // No registered frames: only the keyframe pair is expected.
        let (variants, vs_true) = SequenceAccumulators::new(0.5, false, true).finish();
        assert_eq!(
            variants.keys().copied().collect::<Vec<_>>(),
            [Variant::Keyframes]
        );
        assert!(vs_true.is_empty());
    }
}
