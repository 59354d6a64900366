//! The `report` step: the SCARED-C release's reports, rendered from the
//! results of the other stages: the paper's stereo tables ([`tables`]) and the release summary
//! ([`summary`]), as JSON rows, CSV and Markdown; the files the `report`
//! stage writes ([`outputs`]) from what it resolved of each sequence
//! ([`sources`]), and the HTML page ([`html`]). Entry point: [`run`]
//! ([`outputs`]), the `report` stage's one call.

pub mod html;
pub mod outputs;
pub mod sources;
pub mod summary;
pub mod tables;

pub use outputs::{ReportJob, SUMMARY_JSON, SUMMARY_MD, run};
pub use sources::{
    EvalFiles, ReprojectFiles, SequenceSources, Upstream, UpstreamFile, frame_files,
};

pub use summary::{
    Cause, DepthAccuracy, Incomplete, ReleaseSummary, ScaleSummary, SequenceSummary, Totals,
    summary_md,
};
pub use tables::{
    Combine, Excluded, RowSums, Table, TableRow, excluded_frames, headline_md, headline_rows,
    model_names, per_keyframe_md, per_keyframe_rows, rows_csv, with_mean_rows,
};

/// Out-tree path of the headline table (Table 1) about eval stage `eval`
/// (the `report` stage writes it; the HTML page links to it).
pub fn headline_json(eval: &str) -> String {
    format!("{eval}/headline.json")
}

/// Out-tree path of the per-keyframe-set table (Table 4) about eval stage
/// `eval`.
pub fn per_keyframe_json(eval: &str) -> String {
    format!("{eval}/per_keyframe.json")
}
