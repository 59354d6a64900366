//! Dataset-relative path names: how a file the planner found becomes the
//! `/`-separated name a task input (and so a task key) holds. Pure path
//! arithmetic, no file system access.

use std::path::{Component, Path, PathBuf};

/// A `/`-separated path relative to `root`.
pub fn rel(root: &Path, path: &Path) -> String {
    let r = path.strip_prefix(root).unwrap_or(path);
    r.components()
        .map(|c| c.as_os_str().to_string_lossy())
        .collect::<Vec<_>>()
        .join("/")
}

/// Lexically normalised absolute path (`.` dropped, `..` folded).
pub(super) fn normalise(p: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in p.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                out.pop();
            }
            c => out.push(c),
        }
    }
    out
}

/// `path` relative to `base` (both absolute), `/`-separated, with `..` where
/// it lies outside: how a file beside the dataset (an external model's
/// weights) becomes a task input whose name moves with the project. For a
/// file inside the dataset it is [`rel`]'s name; [`rel`] (every other input)
/// keeps a path outside the root absolute instead, so the two stay apart to
/// keep the keys they have always made.
pub fn rel_or_up(base: &Path, path: &Path) -> String {
    let (base, path) = (normalise(base), normalise(path));
    let common = base
        .components()
        .zip(path.components())
        .take_while(|(a, b)| a == b)
        .count();
    let ups = base.components().count() - common;
    std::iter::repeat_n("..".to_string(), ups)
        .chain(
            path.components()
                .skip(common)
                .map(|c| c.as_os_str().to_string_lossy().into_owned()),
        )
        .collect::<Vec<_>>()
        .join("/")
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::Path;

    #[test]
    fn rel_or_up_walks_out_of_the_base() {
        let base = Path::new("/tmp/x/dataset");
        assert_eq!(
            rel_or_up(base, Path::new("/tmp/x/dataset/a/b.exr")),
            "a/b.exr"
        );
        assert_eq!(
            rel_or_up(base, Path::new("/tmp/x/ground_truth/d.exr")),
            "../ground_truth/d.exr"
        );
        assert_eq!(
            rel_or_up(base, Path::new("/tmp/x/dataset/../w/./m.pth")),
            "../w/m.pth"
        );
        // Joined onto the base it names the same file.
        assert_eq!(
            normalise(&base.join(rel_or_up(base, Path::new("/opt/w.pth")))),
            Path::new("/opt/w.pth")
        );
    }

    #[test]
    fn rel_is_slash_separated_below_the_root() {
        let root = Path::new("/d");
        assert_eq!(
            rel(root, Path::new("/d/dataset_1/keyframe_2/a.png")),
            "dataset_1/keyframe_2/a.png"
        );
        // Outside the root the path stays absolute (not `..`, see rel_or_up).
        let outside = rel(root, Path::new("/elsewhere/w.pth"));
        assert!(
            outside.starts_with('/') && outside.ends_with("/elsewhere/w.pth"),
            "{outside}"
        );
    }
}
