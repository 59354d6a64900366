//! The paper's stereo tables from the sequences' `metrics.json`
//! (`domain::eval::SequenceMetrics`): Table 1 (headline, one row per
//! variant over every sequence) and Table 4 (per keyframe, one row per
//! sequence and variant, plus mean rows), as rows and as CSV and Markdown.
//!
//! Rows pooled from several sequences are rebuilt exactly from the
//! sequences' own pooled metrics: linear metrics weighted by their pixel
//! counts, RMSEs through their mean squares ([`RowSums`]). Fractions (Bad-3,
//! delta) are in [0, 1] in rows and CSV, percent in Markdown.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;

use serde::{Deserialize, Serialize};

use crate::domain::core::types::SequenceId;
use crate::domain::eval::metrics::{DepthMetrics, DisparityMetrics};
use crate::domain::eval::{ModelParam, SequenceMetrics, Variant, VariantMetrics, pooled_pixels};

/// One row of the headline and per-keyframe tables (`null` metrics where
/// nothing was evaluated).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TableRow {
    /// `dataset_N/keyframe_M` (per-keyframe rows only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sequence: Option<String>,
    pub variant: Variant,
    /// Disparity (px).
    pub epe: Option<f64>,
    pub rmse: Option<f64>,
    /// Fraction with |error| > 3 px.
    pub bad3: Option<f64>,
    /// Depth from the predicted disparity.
    pub abs_rel: Option<f64>,
    pub rmse_mm: Option<f64>,
    pub mae_mm: Option<f64>,
    /// Fraction with max(p/g, g/p) < 1.25.
    pub delta1: Option<f64>,
    /// Evaluated pixels (disparity).
    pub pixels: u64,
    /// Frames that contributed.
    pub frames: usize,
}

/// `headline.json` and `per_keyframe.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Table {
    pub rows: Vec<TableRow>,
}

/// How parts are combined into one row.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Combine {
    /// Parts' pooled metrics weighted by pixel counts, RMSEs through their
    /// squares: the same numbers as pooling every pixel at once.
    Pooled,
    /// Parts' mean-of-frames metrics weighted by frame counts: the mean over
    /// every frame of every part.
    MeanOfFrames,
    /// Each part's pooled metrics weighing one: the mean of the rows.
    MeanOfRows,
}

/// Weighted sums a row is rebuilt from.
#[derive(Clone, Debug)]
pub struct RowSums {
    combine: Combine,
    disparity_weight: f64,
    depth_weight: f64,
    epe: f64,
    rmse: f64,
    bad3: f64,
    abs_rel: f64,
    rmse_mm: f64,
    mae_mm: f64,
    delta1: f64,
    pixels: u64,
    frames: usize,
}

impl RowSums {
    pub fn new(combine: Combine) -> Self {
        RowSums {
            combine,
            disparity_weight: 0.0,
            depth_weight: 0.0,
            epe: 0.0,
            rmse: 0.0,
            bad3: 0.0,
            abs_rel: 0.0,
            rmse_mm: 0.0,
            mae_mm: 0.0,
            delta1: 0.0,
            pixels: 0,
            frames: 0,
        }
    }

    fn rmse_term(&self, rmse: f64) -> f64 {
        match self.combine {
            Combine::Pooled => rmse * rmse,
            Combine::MeanOfFrames | Combine::MeanOfRows => rmse,
        }
    }

    fn rmse_back(&self, term: f64) -> f64 {
        match self.combine {
            Combine::Pooled => term.sqrt(),
            Combine::MeanOfFrames | Combine::MeanOfRows => term,
        }
    }

    /// Adds one sequence's result for a variant.
    pub fn add(&mut self, v: &VariantMetrics) {
        let (disparity, depth, dw, zw) = match self.combine {
            Combine::Pooled => (
                v.disparity.pooled.as_ref(),
                v.depth.pooled.as_ref(),
                pooled_pixels(&v.disparity) as f64,
                pooled_pixels(&v.depth) as f64,
            ),
            Combine::MeanOfFrames => (
                v.disparity.mean_of_frames.as_ref(),
                v.depth.mean_of_frames.as_ref(),
                v.disparity.frames_used as f64,
                v.depth.frames_used as f64,
            ),
            Combine::MeanOfRows => (
                v.disparity.pooled.as_ref(),
                v.depth.pooled.as_ref(),
                1.0,
                1.0,
            ),
        };
        if let Some(m) = disparity {
            self.add_disparity(dw, m);
        }
        if let Some(m) = depth {
            self.add_depth(zw, m);
        }
        self.pixels += v.pixels;
        self.frames += v.disparity.frames_used;
    }

    fn add_disparity(&mut self, w: f64, m: &DisparityMetrics) {
        self.disparity_weight += w;
        self.epe += w * m.epe;
        self.rmse += w * self.rmse_term(m.rmse);
        self.bad3 += w * m.bad3;
    }

    fn add_depth(&mut self, w: f64, m: &DepthMetrics) {
        self.depth_weight += w;
        self.abs_rel += w * m.abs_rel;
        self.rmse_mm += w * self.rmse_term(m.rmse_mm);
        self.mae_mm += w * m.mae_mm;
        self.delta1 += w * m.delta_1_25;
    }

    pub fn row(&self, variant: Variant, sequence: Option<String>) -> TableRow {
        let d = |s: f64| (self.disparity_weight > 0.0).then(|| s / self.disparity_weight);
        let z = |s: f64| (self.depth_weight > 0.0).then(|| s / self.depth_weight);
        TableRow {
            sequence,
            variant,
            epe: d(self.epe),
            rmse: d(self.rmse).map(|t| self.rmse_back(t)),
            bad3: d(self.bad3),
            abs_rel: z(self.abs_rel),
            rmse_mm: z(self.rmse_mm).map(|t| self.rmse_back(t)),
            mae_mm: z(self.mae_mm),
            delta1: z(self.delta1),
            pixels: self.pixels,
            frames: self.frames,
        }
    }
}

/// The headline variants: the paper's three, plus `true` when any sequence has it.
fn headline_variants(metrics: &[&SequenceMetrics]) -> Vec<Variant> {
    let with_truth = metrics
        .iter()
        .any(|m| m.variants.contains_key(&Variant::True));
    Variant::ALL
        .into_iter()
        .filter(|v| *v != Variant::True || with_truth)
        .collect()
}

/// One row per headline variant over every sequence.
pub fn headline_rows(metrics: &[&SequenceMetrics], combine: Combine) -> Vec<TableRow> {
    headline_variants(metrics)
        .into_iter()
        .map(|v| {
            let mut sums = RowSums::new(combine);
            for m in metrics {
                if let Some(vm) = m.variants.get(&v) {
                    sums.add(vm);
                }
            }
            sums.row(v, None)
        })
        .collect()
}

/// One row per sequence and variant it has, pooled within the sequence.
pub fn per_keyframe_rows(metrics: &[&SequenceMetrics]) -> Vec<TableRow> {
    let mut sorted: Vec<&&SequenceMetrics> = metrics.iter().collect();
    sorted.sort_by_key(|m| sequence_order(&m.sequence));
    let mut rows = Vec::new();
    for m in sorted {
        for v in Variant::ALL {
            if let Some(vm) = m.variants.get(&v) {
                let mut sums = RowSums::new(Combine::Pooled);
                sums.add(vm);
                rows.push(sums.row(v, Some(m.sequence.clone())));
            }
        }
    }
    rows
}

/// Numeric order of `dataset_N/keyframe_M` (dataset_10 after dataset_9).
fn sequence_order(s: &str) -> (Option<SequenceId>, String) {
    (SequenceId::parse(s), s.to_string())
}

/// Label of a mean row in CSV and Markdown.
const MEAN: &str = "mean";

/// Per-keyframe rows with, after each variant's sequences, their mean row
/// (sequence `mean`), grouped by variant.
pub fn with_mean_rows(rows: &[TableRow]) -> Vec<TableRow> {
    let mut out = Vec::new();
    for v in Variant::ALL {
        let of_variant: Vec<&TableRow> = rows.iter().filter(|r| r.variant == v).collect();
        if of_variant.is_empty() {
            continue;
        }
        out.extend(of_variant.iter().map(|r| (*r).clone()));
        out.push(mean_of_rows(&of_variant, v));
    }
    out
}

/// The plain mean of each column over the rows that have it.
fn mean_of_rows(rows: &[&TableRow], variant: Variant) -> TableRow {
    let mean = |f: fn(&TableRow) -> Option<f64>| {
        let vals: Vec<f64> = rows.iter().filter_map(|r| f(r)).collect();
        (!vals.is_empty()).then(|| vals.iter().sum::<f64>() / vals.len() as f64)
    };
    TableRow {
        sequence: Some(MEAN.to_string()),
        variant,
        epe: mean(|r| r.epe),
        rmse: mean(|r| r.rmse),
        bad3: mean(|r| r.bad3),
        abs_rel: mean(|r| r.abs_rel),
        rmse_mm: mean(|r| r.rmse_mm),
        mae_mm: mean(|r| r.mae_mm),
        delta1: mean(|r| r.delta1),
        pixels: rows.iter().map(|r| r.pixels).sum(),
        frames: rows.iter().map(|r| r.frames).sum(),
    }
}

/// The distinct models the sequences were evaluated with, for captions.
pub fn model_names(metrics: &[&SequenceMetrics]) -> Vec<String> {
    let names: BTreeSet<String> = metrics
        .iter()
        .map(|m| match &m.model {
            ModelParam::Builtin(_) => match &m.sgm {
                Some(p) => format!(
                    "built-in SGM (max_disp {}, scale {}, P1 {}, P2 {})",
                    p.max_disp, p.scale, p.p1, p.p2
                ),
                None => "built-in SGM".to_string(),
            },
            ModelParam::External(e) => format!("external `{}`", e.version),
        })
        .collect();
    names.into_iter().collect()
}

fn csv_value(v: Option<f64>) -> String {
    v.map(|x| x.to_string()).unwrap_or_default()
}

/// Rows as CSV (fractions in [0, 1]); `sequence`, `dataset` and `keyframe`
/// columns when the rows are per sequence.
pub fn rows_csv(rows: &[TableRow]) -> String {
    let per_sequence = rows.iter().any(|r| r.sequence.is_some());
    let mut out = String::new();
    if per_sequence {
        out.push_str("sequence,dataset,keyframe,");
    }
    out.push_str("variant,epe,rmse,bad3,abs_rel,rmse_mm,mae_mm,delta1,pixels,frames\n");
    for r in rows {
        if per_sequence {
            let seq = r.sequence.clone().unwrap_or_default();
            let (d, k) = SequenceId::parse(&seq)
                .map(|s| (s.dataset.to_string(), s.keyframe.to_string()))
                .unwrap_or_default();
            let _ = write!(out, "{seq},{d},{k},");
        }
        let _ = writeln!(
            out,
            "{},{},{},{},{},{},{},{},{},{}",
            r.variant.name(),
            csv_value(r.epe),
            csv_value(r.rmse),
            csv_value(r.bad3),
            csv_value(r.abs_rel),
            csv_value(r.rmse_mm),
            csv_value(r.mae_mm),
            csv_value(r.delta1),
            r.pixels,
            r.frames
        );
    }
    out
}

fn num(v: Option<f64>, decimals: usize) -> String {
    v.map(|x| format!("{x:.decimals$}"))
        .unwrap_or_else(|| "n/a".to_string())
}

fn pct(v: Option<f64>, decimals: usize) -> String {
    num(v.map(|x| 100.0 * x), decimals)
}

pub(super) fn capitalised(v: Variant) -> String {
    let name = v.name();
    name[..1].to_uppercase() + &name[1..]
}

pub(super) fn models_line(models: &[String]) -> String {
    if models.is_empty() {
        "Model: none (no sequence was evaluated).".to_string()
    } else {
        format!("Model: {}.", models.join("; "))
    }
}

pub(super) fn headline_table(rows: &[TableRow]) -> String {
    let mut out = String::from(
        "| Dataset | EPE (px) ↓ | Abs. Rel. ↓ | δ<1.25 (%) ↑ | RMSE (px) ↓ | Bad-3 (%) ↓ | RMSE (mm) ↓ | MAE (mm) ↓ | Pixels | Frames |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for r in rows {
        let _ = writeln!(
            out,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {} |",
            capitalised(r.variant),
            num(r.epe, 3),
            num(r.abs_rel, 3),
            pct(r.delta1, 1),
            num(r.rmse, 3),
            pct(r.bad3, 1),
            num(r.rmse_mm, 2),
            num(r.mae_mm, 2),
            r.pixels,
            r.frames
        );
    }
    out
}

/// `headline.md`: the paper's Table 1, pooled, then as the mean of frames.
pub fn headline_md(pooled: &[TableRow], mean_of_frames: &[TableRow], models: &[String]) -> String {
    format!(
        "# Stereo evaluation: original vs corrected vs keyframes\n\n\
         {}\n\n\
         Pooled over every evaluated pixel of every sequence. Disparity in \
         rectified pixels; depth from the predicted disparity with the rectified \
         focal length and baseline.\n\n{}\n\
         ## Mean of frames\n\n\
         Each frame's metrics, averaged over every frame of every sequence.\n\n{}",
        models_line(models),
        headline_table(pooled),
        headline_table(mean_of_frames)
    )
}

/// Per variant, the sequences with frames excluded for low ground-truth
/// coverage, and those frames.
pub type Excluded = BTreeMap<Variant, Vec<(String, Vec<String>)>>;

pub fn excluded_frames(metrics: &[&SequenceMetrics]) -> Excluded {
    let mut out = Excluded::new();
    for m in metrics {
        for (v, vm) in &m.variants {
            if !vm.disparity.excluded.is_empty() {
                out.entry(*v)
                    .or_default()
                    .push((m.sequence.clone(), vm.disparity.excluded.clone()));
            }
        }
    }
    for list in out.values_mut() {
        list.sort_by_key(|(seq, _)| sequence_order(seq));
    }
    out
}

/// `per_keyframe.md`: the paper's Table 4, one table per variant, each
/// followed by the frames it excludes.
pub fn per_keyframe_md(rows: &[TableRow], models: &[String], excluded: &Excluded) -> String {
    let mut out = format!(
        "# Per-keyframe stereo evaluation\n\n{}\n\n\
         Pooled within each sequence; the mean row is the mean of the rows. \
         Disparity in pixels; depth RMSE and MAE in mm.\n",
        models_line(models)
    );
    for v in Variant::ALL {
        let of_variant: Vec<&TableRow> = rows.iter().filter(|r| r.variant == v).collect();
        if of_variant.is_empty() {
            continue;
        }
        let _ = write!(
            out,
            "\n## {}\n\n\
             | Dataset / Keyframe | EPE ↓ | RMSE ↓ | Bad-3 (%) ↓ | Abs. Rel. ↓ | RMSE (mm) ↓ | MAE (mm) ↓ | δ<1.25 (%) ↑ |\n\
             |---|---:|---:|---:|---:|---:|---:|---:|\n",
            capitalised(v)
        );
        for r in of_variant {
            let seq = r.sequence.as_deref().unwrap_or_default();
            let (label, bold) = match SequenceId::parse(seq) {
                Some(s) => (format!("{} / {}", s.dataset, s.keyframe), ""),
                None if seq == MEAN => ("Mean".to_string(), "**"),
                None => (seq.to_string(), ""),
            };
            let cell = |s: String| format!("{bold}{s}{bold}");
            let _ = writeln!(
                out,
                "| {} | {} | {} | {} | {} | {} | {} | {} |",
                cell(label),
                cell(num(r.epe, 2)),
                cell(num(r.rmse, 2)),
                cell(pct(r.bad3, 1)),
                cell(num(r.abs_rel, 3)),
                cell(num(r.rmse_mm, 2)),
                cell(num(r.mae_mm, 2)),
                cell(pct(r.delta1, 2))
            );
        }
        if let Some(list) = excluded.get(&v) {
            out.push_str("\nExcluded for low ground-truth coverage:\n\n");
            for (seq, frames) in list {
                let _ = writeln!(out, "- {seq}: {}", frames.join(", "));
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::eval::metrics::{DepthAccumulator, DisparityAccumulator};
    use crate::domain::test_support::{
        FRAMES_A, MetricsFrame, feed_frames, sequence_metrics, variant_metrics,
    };

    const B: [MetricsFrame; 2] = [
        (&[20.0, 21.0, 22.0, 23.0], &[20.0, 20.0, 20.0, 20.0]),
        // Coverage 1/4 < 0.5: excluded everywhere.
        (&[50.0, 0.0, 0.0, 0.0], &[1.0, 0.0, 0.0, 0.0]),
    ];

    fn close(a: Option<f64>, b: f64) -> bool {
        a.is_some_and(|a| (a - b).abs() < 1e-12)
    }

    #[test]
    fn pooled_rows_equal_pooling_every_pixel_at_once() {
        let seqs = [
            sequence_metrics(
                "dataset_1/keyframe_1",
                vec![(Variant::Corrected, variant_metrics(&FRAMES_A))],
            ),
            sequence_metrics(
                "dataset_1/keyframe_2",
                vec![(Variant::Corrected, variant_metrics(&B))],
            ),
        ];
        let refs: Vec<&SequenceMetrics> = seqs.iter().collect();
        let (mut d, mut z) = (DisparityAccumulator::new(0.5), DepthAccumulator::new(0.5));
        feed_frames(&mut d, &mut z, &FRAMES_A, "a");
        feed_frames(&mut d, &mut z, &B, "b");
        let (all_d, all_z) = (d.summary(), z.summary());

        let pooled = &headline_rows(&refs, Combine::Pooled)[1];
        assert_eq!(pooled.variant, Variant::Corrected);
        let (pd, pz) = (all_d.pooled.unwrap(), all_z.pooled.unwrap());
        assert!(close(pooled.epe, pd.epe) && close(pooled.rmse, pd.rmse));
        assert!(close(pooled.bad3, pd.bad3));
        assert!(close(pooled.abs_rel, pz.abs_rel) && close(pooled.rmse_mm, pz.rmse_mm));
        assert!(close(pooled.mae_mm, pz.mae_mm) && close(pooled.delta1, pz.delta_1_25));
        assert_eq!(pooled.pixels, pooled_pixels(&all_d));
        assert_eq!(pooled.frames, 3);

        let mean = &headline_rows(&refs, Combine::MeanOfFrames)[1];
        let (md, mz) = (all_d.mean_of_frames.unwrap(), all_z.mean_of_frames.unwrap());
        assert!(close(mean.epe, md.epe) && close(mean.rmse, md.rmse));
        assert!(close(mean.rmse_mm, mz.rmse_mm) && close(mean.delta1, mz.delta_1_25));
        // Pooled and mean of frames differ here (frames of 3, 2 and 4 pixels).
        assert!((pooled.epe.unwrap() - mean.epe.unwrap()).abs() > 0.01);
        let excluded = excluded_frames(&refs);
        assert_eq!(
            excluded[&Variant::Corrected],
            [("dataset_1/keyframe_2".to_string(), vec!["f1".to_string()])]
        );
    }

    #[test]
    fn headline_rows_are_the_papers_three_plus_true_with_ground_truth() {
        let only_kf = [sequence_metrics(
            "dataset_1/keyframe_1",
            vec![(Variant::Keyframes, variant_metrics(&FRAMES_A))],
        )];
        let refs: Vec<&SequenceMetrics> = only_kf.iter().collect();
        let rows = headline_rows(&refs, Combine::Pooled);
        let names: Vec<&str> = rows.iter().map(|r| r.variant.name()).collect();
        assert_eq!(names, ["original", "corrected", "keyframes"]);
        // A variant no sequence has: null metrics, zero pixels.
        assert_eq!((rows[0].epe, rows[0].pixels, rows[0].frames), (None, 0, 0));
        let with_truth = [sequence_metrics(
            "dataset_1/keyframe_1",
            vec![(Variant::True, variant_metrics(&FRAMES_A))],
        )];
        let refs: Vec<&SequenceMetrics> = with_truth.iter().collect();
        assert_eq!(headline_rows(&refs, Combine::Pooled).len(), 4);
    }

    /// The lead's end-to-end test reads `headline.json` with exactly these keys.
    #[test]
    fn headline_json_rows_have_the_published_schema() {
        let seqs = [sequence_metrics(
            "dataset_1/keyframe_1",
            vec![(Variant::Corrected, variant_metrics(&FRAMES_A))],
        )];
        let refs: Vec<&SequenceMetrics> = seqs.iter().collect();
        let json = serde_json::to_value(Table {
            rows: headline_rows(&refs, Combine::Pooled),
        })
        .unwrap();
        let row = json["rows"][1].as_object().unwrap();
        let keys: BTreeSet<&str> = row.keys().map(String::as_str).collect();
        let expected: BTreeSet<&str> = [
            "variant", "epe", "rmse", "bad3", "abs_rel", "rmse_mm", "mae_mm", "delta1", "pixels",
            "frames",
        ]
        .into();
        assert_eq!(keys, expected);
        assert_eq!(row["variant"], "corrected");
        assert!(row["epe"].is_f64() && json["rows"][0]["epe"].is_null());
        let per = serde_json::to_value(per_keyframe_rows(&refs)).unwrap();
        assert_eq!(per[0]["sequence"], "dataset_1/keyframe_1");
    }

    fn row(seq: &str, v: Variant, epe: f64, delta1: Option<f64>) -> TableRow {
        TableRow {
            sequence: Some(seq.to_string()),
            variant: v,
            epe: Some(epe),
            rmse: Some(2.0 * epe),
            bad3: Some(0.016),
            abs_rel: Some(0.0142),
            rmse_mm: Some(2.5),
            mae_mm: Some(1.0),
            delta1,
            pixels: 100,
            frames: 2,
        }
    }

    #[test]
    fn per_keyframe_tables_sort_sequences_and_add_mean_rows() {
        let seqs = [
            sequence_metrics(
                "dataset_10/keyframe_1",
                vec![(Variant::Corrected, variant_metrics(&FRAMES_A))],
            ),
            sequence_metrics(
                "dataset_9/keyframe_2",
                vec![(Variant::Corrected, variant_metrics(&B))],
            ),
        ];
        let refs: Vec<&SequenceMetrics> = seqs.iter().collect();
        let order: Vec<String> = per_keyframe_rows(&refs)
            .into_iter()
            .map(|r| r.sequence.unwrap())
            .collect();
        assert_eq!(order, ["dataset_9/keyframe_2", "dataset_10/keyframe_1"]);

        let rows = vec![
            row("dataset_1/keyframe_1", Variant::Corrected, 1.0, Some(0.99)),
            row("dataset_1/keyframe_2", Variant::Corrected, 2.0, None),
            row("dataset_1/keyframe_1", Variant::Original, 6.0, Some(0.9)),
        ];
        let with_means = with_mean_rows(&rows);
        // Grouped by variant, original first, each closed by its mean.
        let labels: Vec<(&str, &str)> = with_means
            .iter()
            .map(|r| (r.variant.name(), r.sequence.as_deref().unwrap()))
            .collect();
        assert_eq!(
            labels,
            [
                ("original", "dataset_1/keyframe_1"),
                ("original", "mean"),
                ("corrected", "dataset_1/keyframe_1"),
                ("corrected", "dataset_1/keyframe_2"),
                ("corrected", "mean")
            ]
        );
        let mean = &with_means[4];
        assert_eq!(
            (mean.epe, mean.delta1, mean.pixels),
            (Some(1.5), Some(0.99), 200)
        );

        let csv = rows_csv(&with_means);
        let lines: Vec<&str> = csv.lines().collect();
        assert_eq!(
            lines[0],
            "sequence,dataset,keyframe,variant,epe,rmse,bad3,abs_rel,rmse_mm,mae_mm,delta1,pixels,frames"
        );
        assert_eq!(
            lines[3],
            "dataset_1/keyframe_1,1,1,corrected,1,2,0.016,0.0142,2.5,1,0.99,100,2"
        );
        assert_eq!(
            lines[4],
            "dataset_1/keyframe_2,1,2,corrected,2,4,0.016,0.0142,2.5,1,,100,2"
        );
        assert!(
            lines[5].starts_with("mean,,,corrected,1.5,"),
            "{}",
            lines[5]
        );

        let excluded = Excluded::from([(
            Variant::Corrected,
            vec![(
                "dataset_1/keyframe_2".to_string(),
                vec!["000007".to_string()],
            )],
        )]);
        let md = per_keyframe_md(&with_means, &["built-in SGM".to_string()], &excluded);
        assert!(
            md.contains("coverage:\n\n- dataset_1/keyframe_2: 000007\n"),
            "{md}"
        );
        assert!(
            md.contains("## Original") && md.contains("## Corrected"),
            "{md}"
        );
        assert!(
            md.contains("| 1 / 2 | 2.00 | 4.00 | 1.6 | 0.014 | 2.50 | 1.00 | n/a |"),
            "{md}"
        );
        assert!(md.contains("| **Mean** | **1.50** |"), "{md}");
        assert!(md.contains("Model: built-in SGM."), "{md}");
    }

    #[test]
    fn headline_table_formats_like_the_paper() {
        let mut r = row("x", Variant::Original, 6.062, Some(0.963));
        r.sequence = None;
        r.abs_rel = Some(0.046);
        let csv = rows_csv(std::slice::from_ref(&r));
        assert!(csv.starts_with("variant,epe,rmse,bad3,"), "{csv}");
        let md = headline_md(std::slice::from_ref(&r), &[], &[]);
        assert!(
            md.contains(
                "| Original | 6.062 | 0.046 | 96.3 | 12.124 | 1.6 | 2.50 | 1.00 | 100 | 2 |"
            ),
            "{md}"
        );
        assert!(
            md.contains("## Mean of frames") && md.contains("Model: none"),
            "{md}"
        );
    }
}
