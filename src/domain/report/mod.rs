//! The SCARED-C release's reports, rendered from the results of the other
//! stages: the paper's stereo tables ([`tables`]) and the release summary
//! ([`summary`]), as JSON rows, CSV and Markdown.

pub mod summary;
pub mod tables;

pub use summary::{
    Cause, DepthAccuracy, Incomplete, ReleaseSummary, ScaleSummary, SequenceSummary, summary_md,
};
pub use tables::{
    Combine, Excluded, RowSums, Table, TableRow, excluded_frames, headline_md, headline_rows,
    model_names, per_keyframe_md, per_keyframe_rows, rows_csv, with_mean_rows,
};
