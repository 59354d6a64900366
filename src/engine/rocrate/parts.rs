//! How the crate groups release files into the entities it describes: a
//! file whose name holds a number (a frame index) belongs to the group of
//! its directory and name pattern (every run of digits read as `*`:
//! `depth/depth000123.exr` is in `depth/depth*.exr`); a group of at least
//! [`SERIES_MIN`] files is a *series*, described as a whole (pattern, count,
//! total size), never file by file. Every other file is a single.
//!
//! The same grouping applies to the dataset inputs the tasks read.
//! Groups are decided over the whole release, so one file maps to the same
//! part in every task that made or read it.

use std::collections::BTreeMap;

/// Fewest files of one directory and name pattern described as a series.
/// Fewer stay per-file: a handful of numbered figures (the report's
/// overlays and error maps, 3 per sequence by default) keep their own entry,
/// while per-frame files (a sequence has tens to thousands of frames) are
/// always a series.
pub(super) const SERIES_MIN: usize = 8;

/// `name` with every maximal run of ASCII digits replaced by `*`; `None`
/// if it holds no digit.
pub(super) fn pattern(name: &str) -> Option<String> {
    if !name.bytes().any(|b| b.is_ascii_digit()) {
        return None;
    }
    let mut p = String::with_capacity(name.len());
    let mut in_run = false;
    for c in name.chars() {
        if c.is_ascii_digit() {
            if !in_run {
                p.push('*');
            }
            in_run = true;
        } else {
            p.push(c);
            in_run = false;
        }
    }
    Some(p)
}

/// (directory, file name) of a `/`-separated relative path; the directory
/// of a top-level file is empty.
pub(super) fn split(rel: &str) -> (&str, &str) {
    rel.rsplit_once('/').unwrap_or(("", rel))
}

fn join(dir: &str, name: &str) -> String {
    if dir.is_empty() {
        name.to_string()
    } else {
        format!("{dir}/{name}")
    }
}

/// The group a path belongs to, as a path with the pattern for its name
/// (the path itself when its name holds no digit): what the preview
/// anchors, so any member's anchor is known from its path alone.
pub(super) fn group_label(rel: &str) -> String {
    let (dir, name) = split(rel);
    match pattern(name) {
        Some(p) => join(dir, &p),
        None => rel.to_string(),
    }
}

/// A release file or dataset input as the crate describes it: on its own,
/// or as a member of its series.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub(super) enum Part {
    File(String),
    Series { dir: String, pattern: String },
}

impl Part {
    /// The path, or the series' directory and pattern.
    pub(super) fn label(&self) -> String {
        match self {
            Part::File(rel) => rel.clone(),
            Part::Series { dir, pattern } => join(dir, pattern),
        }
    }

    /// The `@id` of the crate entity of a release file: its path, or its
    /// series' directory as a `Dataset` (`dir/`; a top-level series, whose
    /// directory is the crate's root, gets a local id).
    pub(super) fn output_id(&self) -> String {
        match self {
            Part::File(rel) => rel.clone(),
            Part::Series { dir, pattern } if dir.is_empty() => format!("#series/{pattern}"),
            Part::Series { dir, .. } => format!("{dir}/"),
        }
    }

    /// The `@id` of the crate entity of a dataset input (not in the
    /// release, so a local identifier).
    pub(super) fn input_id(&self) -> String {
        format!("#input/{}", self.label())
    }
}

/// Paths grouped by directory and name pattern; the groups of at least
/// [`SERIES_MIN`] paths, each with its paths sorted.
#[derive(Default)]
pub(super) struct Grouping<'a> {
    series: BTreeMap<(&'a str, String), Vec<&'a str>>,
}

impl<'a> Grouping<'a> {
    pub(super) fn new(paths: impl IntoIterator<Item = &'a str>) -> Self {
        let mut groups: BTreeMap<(&'a str, String), Vec<&'a str>> = BTreeMap::new();
        for rel in paths {
            let (dir, name) = split(rel);
            if let Some(p) = pattern(name) {
                groups.entry((dir, p)).or_default().push(rel);
            }
        }
        groups.retain(|_, v| {
            v.sort_unstable();
            v.dedup();
            v.len() >= SERIES_MIN
        });
        Grouping { series: groups }
    }

    /// The part `rel` is described as.
    pub(super) fn part(&self, rel: &str) -> Part {
        let (dir, name) = split(rel);
        if let Some(p) = pattern(name) {
            let key = (dir, p);
            if self.series.contains_key(&key) {
                return Part::Series {
                    dir: dir.to_string(),
                    pattern: key.1,
                };
            }
        }
        Part::File(rel.to_string())
    }

    /// Every series: (directory, pattern) -> its paths, sorted.
    pub(super) fn series(&self) -> &BTreeMap<(&'a str, String), Vec<&'a str>> {
        &self.series
    }

    /// The paths of one series (empty if it is none).
    pub(super) fn members<'s>(&'s self, dir: &'s str, pattern: &str) -> &'s [&'s str] {
        self.series
            .get(&(dir, pattern.to_string()))
            .map_or(&[][..], |v| v.as_slice())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn digit_runs_become_one_wildcard_each() {
        assert_eq!(pattern("depth000123.exr").as_deref(), Some("depth*.exr"));
        assert_eq!(pattern("000123.png").as_deref(), Some("*.png"));
        assert_eq!(
            pattern("error_map_12_3.png").as_deref(),
            Some("error_map_*_*.png")
        );
        assert_eq!(pattern("metrics.json"), None);
        assert_eq!(group_label("a/b/frame01.png"), "a/b/frame*.png");
        assert_eq!(group_label("a/b/metrics.json"), "a/b/metrics.json");
        assert_eq!(group_label("top7.txt"), "top*.txt");
    }

    #[test]
    fn a_series_needs_series_min_files_of_one_directory_and_pattern() {
        let many: Vec<String> = (0..SERIES_MIN)
            .map(|i| format!("s/d/f{i:03}.png"))
            .collect();
        let few: Vec<String> = (0..SERIES_MIN - 1)
            .map(|i| format!("s/o/o{i}.png"))
            .collect();
        let other = ["s/d/meta.json".to_string(), "s/e/f001.png".to_string()];
        let g = Grouping::new(many.iter().chain(&few).chain(&other).map(String::as_str));
        assert_eq!(g.series().len(), 1);
        let series = Part::Series {
            dir: "s/d".into(),
            pattern: "f*.png".into(),
        };
        assert_eq!(g.part("s/d/f003.png"), series);
        assert_eq!(series.output_id(), "s/d/");
        assert_eq!(series.input_id(), "#input/s/d/f*.png");
        assert_eq!(g.members("s/d", "f*.png").len(), SERIES_MIN);
        for single in ["s/o/o1.png", "s/d/meta.json", "s/e/f001.png"] {
            assert_eq!(g.part(single), Part::File(single.into()));
        }
        let top = Grouping::new(
            (0..SERIES_MIN).map(|i| ["a1", "a2", "a3", "a4", "a5", "a6", "a7", "a8"][i]),
        );
        assert_eq!(top.part("a1").output_id(), "#series/a*");
    }
}
