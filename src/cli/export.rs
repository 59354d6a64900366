//! `scaredc export --format monodepth|hf DIR`: the release named by
//! `-p`/`--out` into a layout other code reads (`stages::export`; the
//! layouts are `domain::export`'s). Takes no lock, so that two exports
//! of one release can run at once; an export that sees the release change
//! under it fails and leaves nothing (`stages::export`).

use std::io::Write;
use std::process::ExitCode;

use super::args::{ExportArgs, ExportFormatArg, Global, LabelsArg};
use super::load_config;
use super::output::{emit, json_line};
use crate::stages::export::{ExportFormat, ExportRequest, Labels, export as run_export};

pub fn export(g: &Global, a: &ExportArgs) -> anyhow::Result<ExitCode> {
    let config = load_config(g)?;
    let request = ExportRequest {
        format: match a.format {
            ExportFormatArg::Monodepth => ExportFormat::Monodepth,
            ExportFormatArg::Hf => ExportFormat::Hf,
        },
        labels: match a.labels {
            LabelsArg::Corrected => Labels::Corrected,
            LabelsArg::Original => Labels::Original,
        },
        split_name: a.split_name.clone(),
        max_shard_bytes: a.max_shard_bytes,
        max_shard_samples: a.max_shard_samples,
    };
    let outcome = run_export(&config.out, &a.dir, &request)?;
    emit(ExitCode::SUCCESS, |w: &mut dyn Write| {
        if a.json {
            return json_line(w, &outcome);
        }
        let what = if outcome.written {
            "exported"
        } else {
            "up to date (the release and the options are unchanged), nothing written:"
        };
        writeln!(
            w,
            "{what} {} frames of {} into {} in {:.1} s",
            outcome.frames,
            config.out.display(),
            outcome.dir.display(),
            outcome.seconds
        )?;
        writeln!(w, "{}", serde_json::to_string_pretty(&outcome.report)?)?;
        Ok(())
    })
}
