//! Prints the global bundle adjustments of COLMAP `mapper` logs, one line
//! each (`images=<n> solves=<s> iterations=<i> seconds=<t>`, COLMAP's own
//! solver time), through the same reader as the `full_sequence` bench
//! (`domain::colmap::global_adjustments_from_log`): for a log of a run
//! that ran before the bench printed them, or one still running.
//!
//! `cargo run --release --example global_ba -- out/logs/colmap/SEQ/attempt_0/mapper.log`

use anyhow::Context;
use scaredc::domain::colmap::{global_adjustment_lines, global_adjustments_from_log};

fn main() -> anyhow::Result<()> {
    for path in std::env::args().skip(1) {
        let text = std::fs::read_to_string(&path).with_context(|| format!("reading {path}"))?;
        for line in global_adjustment_lines(&global_adjustments_from_log(&text)) {
            println!("global_ba log={path} {line}");
        }
    }
    Ok(())
}
