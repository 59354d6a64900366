//! External stereo models: the domain side of the external-command protocol.
//!
//! A stereo network (FoundationStereo, RAFT-Stereo, ...) runs as a separate
//! command; scaredc only exchanges files with it:
//!
//! 1. [`write_job`] writes, into a job directory, each rectified pair as
//!    8-bit RGB PNGs `<id>_left.png` / `<id>_right.png` and a manifest
//!    `manifest.jsonl`: one JSON object per line, sorted by `id`,
//!
//!    ```json
//!    {"id":"000042","left":"/abs/job/000042_left.png","right":"/abs/job/000042_right.png","output":"/abs/job/000042_disp.pfm","width":1280,"height":1024}
//!    ```
//!
//!    Paths are absolute. Ids are unique and made of `[A-Za-z0-9_.-]`.
//! 2. The command (wired by the pipeline stage, which passes it the manifest
//!    path) writes, for every line, the disparity of the *left* image to
//!    `output`: `width` x `height` float32, in pixels, `x_left - x_right`
//!    (positive), 0 or non-finite where it has no estimate. The format
//!    follows the extension: PFM (`Pf`, either byte order), single-channel
//!    float32 TIFF, or EXR (channel `Y`; `Z` is accepted). Never an 8/16-bit PNG with a scale
//!    factor. It should write each file under a temporary name and
//!    rename it, so that a crash never leaves a truncated output.
//! 3. [`read_outputs`] reads every output back in manifest order and fails,
//!    naming the file, if one is missing, unreadable or of the wrong size.
//!
//! All files scaredc writes here are written to temporary names and renamed
//! into place.

use crate::domain::core::template::expand;
use crate::domain::core::types::{Grid, RgbImage};
use crate::domain::formats::disparity_files::read_disparity;
use crate::util::shell_quote;
use anyhow::{Context, bail, ensure};
use serde::{Deserialize, Serialize};
use std::io::Write as _;
use std::path::{Path, PathBuf};

/// File name of the manifest inside a job directory.
pub const MANIFEST: &str = "manifest.jsonl";

/// One rectified pair to hand to the external command.
#[derive(Clone, Copy, Debug)]
pub struct ExternalPair<'a> {
    /// Unique, file-name-safe id (e.g. the padded frame index).
    pub id: &'a str,
    pub left: &'a RgbImage,
    pub right: &'a RgbImage,
}

/// One manifest line.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ManifestEntry {
    pub id: String,
    pub left: PathBuf,
    pub right: PathBuf,
    pub output: PathBuf,
    pub width: u32,
    pub height: u32,
}

fn check_id(id: &str) -> anyhow::Result<()> {
    ensure!(
        !id.is_empty()
            && !id.starts_with('.')
            && id
                .bytes()
                .all(|b| b.is_ascii_alphanumeric() || b"_.-".contains(&b)),
        "pair id {id:?} is not made of [A-Za-z0-9_.-] (or starts with a dot)"
    );
    Ok(())
}

/// Placeholders of an external model's command.
pub const PLACEHOLDERS: [&str; 3] = ["manifest", "weights", "threads"];

/// Checks a model command's placeholders: only [`PLACEHOLDERS`], with
/// `{manifest}` required and `{weights}` only if a weights file is set.
pub fn check_command(command: &str, has_weights: bool) -> anyhow::Result<()> {
    let mut used = std::collections::BTreeSet::new();
    expand(command, |name| {
        ensure!(
            PLACEHOLDERS.contains(&name),
            "model.command: unknown placeholder {{{name}}} (known: {})",
            PLACEHOLDERS.map(|p| format!("{{{p}}}")).join(", ")
        );
        used.insert(name.to_string());
        Ok(String::new())
    })?;
    ensure!(
        used.contains("manifest"),
        "model.command must pass the pairs' manifest as {{manifest}}"
    );
    ensure!(
        !used.contains("weights") || has_weights,
        "model.command uses {{weights}} but model.weights is not set"
    );
    Ok(())
}

/// The shell script of a model command: its placeholders replaced by the
/// shell-quoted manifest and weights paths and the thread count.
pub fn command_script(
    command: &str,
    manifest: &Path,
    weights: Option<&Path>,
    threads: usize,
) -> anyhow::Result<String> {
    expand(command, |name| {
        let path = match name {
            "manifest" => manifest,
            "weights" => weights.context("model.weights is not set")?,
            "threads" => return Ok(threads.to_string()),
            other => bail!("unknown placeholder {{{other}}} in model.command"),
        };
        Ok(shell_quote(&path.to_string_lossy()))
    })
}

/// A scratch job directory (removed when dropped).
pub fn job_dir() -> anyhow::Result<tempfile::TempDir> {
    tempfile::Builder::new()
        .prefix("scaredc-eval-")
        .tempdir()
        .context("creating a scratch directory for the stereo model")
}

/// Creates `path` through [`crate::util::write_atomic_with`] (the one atomic
/// write: a hidden temp name beside it, renamed into place once `write` has
/// filled it, removed on error).
fn write_atomic(
    path: &Path,
    write: impl FnOnce(&mut std::io::BufWriter<std::fs::File>) -> anyhow::Result<()>,
) -> anyhow::Result<()> {
    crate::util::write_atomic_with(
        path,
        |w| write(w).with_context(|| format!("cannot write {}", path.display())),
        |e| anyhow::Error::new(e).context(format!("cannot write {}", path.display())),
    )
}

fn write_png(path: &Path, img: &RgbImage) -> anyhow::Result<()> {
    let buf = image::RgbImage::from_raw(
        img.width,
        img.height,
        img.data.iter().flatten().copied().collect(),
    )
    .expect("grid size matches its data");
    write_atomic(path, |w| {
        buf.write_to(w, image::ImageFormat::Png)?;
        Ok(())
    })
}

/// Writes the pairs and the manifest into `dir` (created if needed);
/// returns the manifest path.
pub fn write_job(dir: &Path, pairs: &[ExternalPair]) -> anyhow::Result<PathBuf> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let dir =
        std::fs::canonicalize(dir).with_context(|| format!("cannot resolve {}", dir.display()))?;
    let mut sorted: Vec<&ExternalPair> = pairs.iter().collect();
    sorted.sort_by_key(|p| p.id);
    let mut entries = Vec::with_capacity(sorted.len());
    for (i, p) in sorted.iter().enumerate() {
        check_id(p.id)?;
        if i > 0 && sorted[i - 1].id == p.id {
            bail!("pair id {:?} appears twice", p.id);
        }
        ensure!(
            (p.left.width, p.left.height) == (p.right.width, p.right.height),
            "pair {}: left is {}x{} but right is {}x{}",
            p.id,
            p.left.width,
            p.left.height,
            p.right.width,
            p.right.height
        );
        let entry = ManifestEntry {
            id: p.id.to_string(),
            left: dir.join(format!("{}_left.png", p.id)),
            right: dir.join(format!("{}_right.png", p.id)),
            output: dir.join(format!("{}_disp.pfm", p.id)),
            width: p.left.width,
            height: p.left.height,
        };
        write_png(&entry.left, p.left)?;
        write_png(&entry.right, p.right)?;
        entries.push(entry);
    }
    let manifest = dir.join(MANIFEST);
    write_atomic(&manifest, |f| {
        for e in &entries {
            serde_json::to_writer(&mut *f, e)?;
            f.write_all(b"\n")?;
        }
        Ok(())
    })?;
    Ok(manifest)
}

/// Parses a manifest.
pub(super) fn read_manifest(path: &Path) -> anyhow::Result<Vec<ManifestEntry>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read manifest {}", path.display()))?;
    text.lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            serde_json::from_str(l)
                .with_context(|| format!("{}: line {}: bad manifest entry", path.display(), i + 1))
        })
        .collect()
}

/// Reads the command's disparities back, in manifest order, as (id, disparity).
pub fn read_outputs(manifest: &Path) -> anyhow::Result<Vec<(String, Grid<f32>)>> {
    read_manifest(manifest)?
        .into_iter()
        .map(|e| {
            let d = read_disparity(&e.output)
                .with_context(|| format!("external stereo output for pair {}", e.id))?;
            ensure!(
                (d.width, d.height) == (e.width, e.height),
                "{}: disparity is {}x{}, expected {}x{}",
                e.output.display(),
                d.width,
                d.height,
                e.width,
                e.height
            );
            Ok((e.id, d))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::formats::disparity_files::write_pfm;

    fn img(w: u32, h: u32, v: u8) -> RgbImage {
        Grid::filled(w, h, [v, v / 2, 255 - v])
    }

    #[test]
    fn job_round_trip_with_a_fake_command() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (img(8, 4, 10), img(8, 4, 200));
        let pairs = [
            ExternalPair {
                id: "000002",
                left: &b,
                right: &a,
            },
            ExternalPair {
                id: "000001",
                left: &a,
                right: &b,
            },
        ];
        let manifest = write_job(&dir.path().join("job"), &pairs).unwrap();
        let entries = read_manifest(&manifest).unwrap();
        // Sorted by id, absolute paths, images as written.
        assert_eq!(
            entries.iter().map(|e| e.id.as_str()).collect::<Vec<_>>(),
            ["000001", "000002"]
        );
        assert!(
            entries
                .iter()
                .all(|e| e.left.is_absolute() && e.output.extension().unwrap() == "pfm")
        );
        let back = crate::domain::matcher::read_png_rgb(&entries[1].left).unwrap();
        assert_eq!(back, b);
        let first_line = std::fs::read_to_string(&manifest)
            .unwrap()
            .lines()
            .next()
            .unwrap()
            .to_string();
        assert!(
            first_line.starts_with("{\"id\":\"000001\",\"left\":"),
            "{first_line}"
        );

        // Missing output: the error names the pair and the file.
        let err = format!("{:#}", read_outputs(&manifest).unwrap_err());
        assert!(
            err.contains("000001") && err.contains("000001_disp.pfm"),
            "{err}"
        );

        // The "command" writes disparities; one of the wrong size.
        write_pfm(&entries[0].output, &Grid::filled(8, 4, 3.5)).unwrap();
        write_pfm(&entries[1].output, &Grid::filled(4, 4, 1.0)).unwrap();
        let err = format!("{:#}", read_outputs(&manifest).unwrap_err());
        assert!(err.contains("4x4, expected 8x4"), "{err}");
        write_pfm(&entries[1].output, &Grid::filled(8, 4, 1.0)).unwrap();
        let out = read_outputs(&manifest).unwrap();
        assert_eq!(out[0].0, "000001");
        assert_eq!(out[0].1.data[0], 3.5);
    }

    #[test]
    fn rejects_bad_or_duplicate_ids_and_mismatched_pairs() {
        let dir = tempfile::tempdir().unwrap();
        let (a, b) = (img(8, 4, 1), img(6, 4, 1));
        let job =
            |pairs: &[ExternalPair]| format!("{:#}", write_job(dir.path(), pairs).unwrap_err());
        assert!(
            job(&[ExternalPair {
                id: "../x",
                left: &a,
                right: &a
            }])
            .contains("not made of")
        );
        assert!(
            job(&[
                ExternalPair {
                    id: "a",
                    left: &a,
                    right: &a
                },
                ExternalPair {
                    id: "a",
                    left: &a,
                    right: &a
                }
            ])
            .contains("twice")
        );
        assert!(
            job(&[ExternalPair {
                id: "a",
                left: &a,
                right: &b
            }])
            .contains("8x4 but right is 6x4")
        );
    }
}
