//! OpenCV `FileStorage` YAML (the dialect of `cv::FileStorage`, not standard
//! YAML): SCARED's `endoscope_calibration.yaml` and SCARED-C's
//! `intrinsics.yaml`.
//!
//! The dialect starts with a `%YAML:1.0` directive (which standard YAML 1.1/1.2
//! parsers reject), and stores matrices as `!!opencv-matrix` maps with `rows`,
//! `cols`, `dt` (element type: `d` double, `f` float, `i` int, ...) and a
//! row-major `data` list. We read the subset that calibration files use:
//! top-level scalars (int, real, string) and matrices; any other top-level
//! entry (nested maps, sequences) is kept verbatim so that it survives a
//! read-write cycle. Reals are written like OpenCV writes them (`%.16e`, 17
//! significant digits) so every `f64` round-trips exactly; NaN and infinity
//! use OpenCV's `.Nan` / `.Inf` spelling.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Matrix4};

use crate::domain::core::geometry::{Distortion, PinholeIntrinsics, Rigid3, StereoCalibration};
use crate::domain::formats::error::{FormatError, FormatErrorKind, write_atomically};

/// How far from orthonormal a stored rotation may be: SCARED stores its
/// calibration rotations as 32-bit floats (|R^T R - I| ~ 1e-7).
pub const ROTATION_TOLERANCE: f64 = 1e-4;

/// One top-level value of a [`FileStorage`].
#[derive(Clone, Debug, PartialEq)]
pub enum FsValue {
    Int(i64),
    Real(f64),
    Str(String),
    Matrix(FsMatrix),
    /// An entry we do not interpret (nested map, sequence, other tag): its
    /// value text exactly as in the file, re-emitted unchanged on write.
    Verbatim(String),
}

/// An `!!opencv-matrix`, single channel, data row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct FsMatrix {
    pub rows: usize,
    pub cols: usize,
    /// OpenCV's element type letter (`d`, `f`, `i`, `u`, `s`, `w`, `c`).
    pub dt: char,
    pub data: Vec<f64>,
}

/// An OpenCV FileStorage document: top-level entries in file order.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct FileStorage {
    /// Where it was read from; names the file in errors (empty when built in memory).
    path: PathBuf,
    entries: Vec<(String, FsValue)>,
    /// `# ...` lines written after the header (reading skips comments).
    comments: Vec<String>,
}

impl FileStorage {
    pub fn new() -> FileStorage {
        FileStorage::default()
    }

    pub fn read(path: &Path) -> Result<FileStorage, FormatError> {
        let text = std::fs::read_to_string(path).map_err(|e| FormatError::io(path, e))?;
        FileStorage::parse(&text, path)
    }

    /// Parses `text`; `path` only names the file in errors.
    pub fn parse(text: &str, path: &Path) -> Result<FileStorage, FormatError> {
        Parser {
            path,
            lines: text.lines().map(|l| l.trim_end_matches('\r')).collect(),
        }
        .parse()
    }

    /// Top-level keys in file order.
    pub fn keys(&self) -> impl Iterator<Item = &str> {
        self.entries.iter().map(|(k, _)| k.as_str())
    }

    pub fn get(&self, key: &str) -> Option<&FsValue> {
        self.entries.iter().find(|(k, _)| k == key).map(|(_, v)| v)
    }

    fn require(&self, key: &str) -> Result<&FsValue, FormatError> {
        self.get(key)
            .ok_or_else(|| self.error(FormatErrorKind::MissingKey(key.to_string())))
    }

    fn error(&self, kind: FormatErrorKind) -> FormatError {
        FormatError::new(&self.path, kind)
    }

    fn wrong_type(&self, key: &str, expected: &str, found: &FsValue) -> FormatError {
        self.error(FormatErrorKind::WrongValueType {
            key: key.to_string(),
            expected: expected.to_string(),
            found: found.kind_name().to_string(),
        })
    }

    fn matrix_entry(&self, key: &str) -> Result<&FsMatrix, FormatError> {
        match self.require(key)? {
            FsValue::Matrix(m) => Ok(m),
            other => Err(self.wrong_type(key, "a matrix", other)),
        }
    }

    /// The `rows` x `cols` matrix `key`, row-major.
    pub fn matrix(&self, key: &str, rows: usize, cols: usize) -> Result<Vec<f64>, FormatError> {
        let m = self.matrix_entry(key)?;
        check_shape(&self.path, key, (m.rows, m.cols), &[(rows, cols)])?;
        Ok(m.data.clone())
    }

    /// A vector of `n` elements stored as a 1xn or nx1 matrix (OpenCV writes
    /// both for distortion and translation vectors).
    pub fn vector(&self, key: &str, n: usize) -> Result<Vec<f64>, FormatError> {
        let m = self.matrix_entry(key)?;
        check_shape(&self.path, key, (m.rows, m.cols), &[(1, n), (n, 1)])?;
        Ok(m.data.clone())
    }

    /// A real scalar (an integer is accepted too).
    pub fn real(&self, key: &str) -> Result<f64, FormatError> {
        match self.require(key)? {
            FsValue::Real(v) => Ok(*v),
            FsValue::Int(v) => Ok(*v as f64),
            other => Err(self.wrong_type(key, "a real", other)),
        }
    }

    pub fn int(&self, key: &str) -> Result<i64, FormatError> {
        match self.require(key)? {
            FsValue::Int(v) => Ok(*v),
            other => Err(self.wrong_type(key, "an integer", other)),
        }
    }

    pub fn string(&self, key: &str) -> Result<&str, FormatError> {
        match self.require(key)? {
            FsValue::Str(s) => Ok(s),
            other => Err(self.wrong_type(key, "a string", other)),
        }
    }

    /// Sets `key` (replacing it in place if present, else appending).
    ///
    /// # Panics
    /// If `key` is not a valid FileStorage name (letters, digits, `_`, `-`,
    /// not starting with a digit or `-`): keys are constants in our code.
    pub fn set(&mut self, key: &str, value: FsValue) {
        assert!(is_valid_key(key), "invalid FileStorage key {key:?}");
        match self.entries.iter_mut().find(|(k, _)| k == key) {
            Some(entry) => entry.1 = value,
            None => self.entries.push((key.to_string(), value)),
        }
    }

    /// Sets a `rows` x `cols` double matrix from row-major `data`.
    ///
    /// # Panics
    /// If `data.len() != rows * cols`.
    pub fn set_matrix(&mut self, key: &str, rows: usize, cols: usize, data: &[f64]) {
        assert_eq!(data.len(), rows * cols, "matrix {key} data length");
        self.set(
            key,
            FsValue::Matrix(FsMatrix {
                rows,
                cols,
                dt: 'd',
                data: data.to_vec(),
            }),
        );
    }

    pub fn set_real(&mut self, key: &str, v: f64) {
        self.set(key, FsValue::Real(v));
    }

    pub fn set_int(&mut self, key: &str, v: i64) {
        self.set(key, FsValue::Int(v));
    }

    /// Adds a `# text` line, written after the header, before the entries
    /// (OpenCV's reader skips comments, as ours does).
    ///
    /// # Panics
    /// If `text` holds a line break.
    pub fn add_comment(&mut self, text: &str) {
        assert!(!text.contains('\n'), "a comment is one line");
        self.comments.push(text.to_string());
    }

    pub fn set_string(&mut self, key: &str, v: &str) {
        self.set(key, FsValue::Str(v.to_string()));
    }

    /// The document as OpenCV would write it.
    pub fn to_text(&self) -> String {
        let mut out = String::from("%YAML:1.0\n---\n");
        for c in &self.comments {
            writeln!(out, "# {c}").unwrap();
        }
        for (key, value) in &self.entries {
            match value {
                FsValue::Int(v) => writeln!(out, "{key}: {v}"),
                FsValue::Real(v) => writeln!(out, "{key}: {}", format_real(*v)),
                FsValue::Str(s) => writeln!(out, "{key}: {}", quote(s)),
                FsValue::Verbatim(raw) => writeln!(out, "{key}:{raw}"),
                FsValue::Matrix(m) => {
                    write!(
                        out,
                        "{key}: !!opencv-matrix\n   rows: {}\n   cols: {}\n   dt: {}\n   data: [",
                        m.rows, m.cols, m.dt
                    )
                    .unwrap();
                    for (i, v) in m.data.iter().enumerate() {
                        // OpenCV wraps long lists too; its reader has no line
                        // limit we would hit, but the files stay readable.
                        let sep = if i == 0 {
                            " "
                        } else if i % 4 == 0 {
                            ",\n       "
                        } else {
                            ", "
                        };
                        let v = if m.dt == 'd' || m.dt == 'f' {
                            format_real(*v)
                        } else {
                            format!("{v}")
                        };
                        write!(out, "{sep}{v}").unwrap();
                    }
                    writeln!(out, " ]")
                }
            }
            .unwrap();
        }
        out
    }

    /// Writes atomically (temp file + rename).
    pub fn write(&self, path: &Path) -> Result<(), FormatError> {
        let text = self.to_text();
        write_atomically(path, |w| {
            w.write_all(text.as_bytes())
                .map_err(|e| FormatError::io(path, e))
        })
    }
}

impl FsValue {
    fn kind_name(&self) -> &'static str {
        match self {
            FsValue::Int(_) => "an integer",
            FsValue::Real(_) => "a real",
            FsValue::Str(_) => "a string",
            FsValue::Matrix(_) => "a matrix",
            FsValue::Verbatim(_) => "an uninterpreted structure",
        }
    }
}

/// An error naming `path`, `key`, the allowed and the found shape unless
/// `found` is one of `allowed` (rows, cols).
pub fn check_shape(
    path: &Path,
    key: &str,
    found: (usize, usize),
    allowed: &[(usize, usize)],
) -> Result<(), FormatError> {
    if allowed.contains(&found) {
        return Ok(());
    }
    let expected: Vec<String> = allowed.iter().map(|(r, c)| format!("{r}x{c}")).collect();
    Err(FormatError::new(
        path,
        FormatErrorKind::WrongMatrixSize {
            key: key.to_string(),
            expected: expected.join(" or "),
            found_rows: found.0,
            found_cols: found.1,
        },
    ))
}

fn is_valid_key(key: &str) -> bool {
    let mut chars = key.chars();
    matches!(chars.next(), Some(c) if c.is_ascii_alphabetic() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
}

/// OpenCV's `%.16e` with a signed two-digit exponent (`1.0000000000000000e+00`).
fn format_real(v: f64) -> String {
    if v.is_nan() {
        return ".Nan".to_string();
    }
    if v.is_infinite() {
        return if v > 0.0 { ".Inf" } else { "-.Inf" }.to_string();
    }
    let s = format!("{v:.16e}");
    let (mantissa, exp) = s.split_once('e').expect("{:e} has an exponent");
    let exp: i32 = exp.parse().expect("{:e} exponent is an integer");
    format!(
        "{mantissa}e{}{:02}",
        if exp < 0 { '-' } else { '+' },
        exp.abs()
    )
}

fn parse_real(s: &str) -> Option<f64> {
    match s.to_ascii_lowercase().as_str() {
        ".nan" => Some(f64::NAN),
        ".inf" | "+.inf" => Some(f64::INFINITY),
        "-.inf" => Some(f64::NEG_INFINITY),
        // Rust also accepts "inf"/"nan"; OpenCV never writes those, so only
        // numbers that start like numbers count.
        t if t.starts_with(|c: char| c.is_ascii_digit() || matches!(c, '-' | '+' | '.')) => {
            t.parse().ok()
        }
        _ => None,
    }
}

fn quote(s: &str) -> String {
    let mut out = String::with_capacity(s.len() + 2);
    out.push('"');
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            '\n' => out.push_str("\\n"),
            '\t' => out.push_str("\\t"),
            c => out.push(c),
        }
    }
    out.push('"');
    out
}

struct Parser<'a> {
    path: &'a Path,
    lines: Vec<&'a str>,
}

impl Parser<'_> {
    fn syntax(&self, line: usize, message: impl Into<String>) -> FormatError {
        FormatError::new(
            self.path,
            FormatErrorKind::Syntax {
                line: line + 1,
                message: message.into(),
            },
        )
    }

    fn parse(&self) -> Result<FileStorage, FormatError> {
        let mut fs = FileStorage {
            path: self.path.to_path_buf(),
            entries: Vec::new(),
            comments: Vec::new(),
        };
        let mut i = 0;
        while i < self.lines.len() {
            let line = self.lines[i];
            let t = line.trim();
            if t.is_empty() || t.starts_with('#') || t.starts_with('%') || t == "---" || t == "..."
            {
                i += 1;
                continue;
            }
            if line.starts_with(char::is_whitespace) {
                return Err(self.syntax(i, "indented line outside of any top-level entry"));
            }
            let (key, rest) = line
                .split_once(':')
                .ok_or_else(|| self.syntax(i, format!("expected `key: value`, found {t:?}")))?;
            let key = key.trim();
            if !is_valid_key(key) {
                return Err(self.syntax(i, format!("invalid key {key:?}")));
            }
            // The entry continues over indented (or blank/comment) lines.
            let start = i;
            i += 1;
            while i < self.lines.len() {
                let l = self.lines[i];
                let lt = l.trim();
                if !(l.starts_with(char::is_whitespace) || lt.is_empty() || lt.starts_with('#')) {
                    break;
                }
                i += 1;
            }
            let mut body = rest.to_string();
            for l in &self.lines[start + 1..i] {
                body.push('\n');
                body.push_str(l);
            }
            if fs.get(key).is_some() {
                return Err(self.syntax(start, format!("duplicate key `{key}`")));
            }
            let value = self.value(start, key, &body)?;
            fs.entries.push((key.to_string(), value));
        }
        Ok(fs)
    }

    fn value(&self, line: usize, key: &str, body: &str) -> Result<FsValue, FormatError> {
        let t = body.trim_start_matches([' ', '\t']);
        let first_line = strip_comment(t.lines().next().unwrap_or("")).trim();
        let is_multi_line = body.trim().contains('\n');
        const TAG: &str = "!!opencv-matrix";
        if first_line.starts_with(TAG) {
            // `t` starts with the tag too: it is `first_line` before trimming.
            return self.matrix(line, key, &t[TAG.len()..]).map(FsValue::Matrix);
        }
        if first_line.is_empty()
            || first_line.starts_with(['[', '{', '!', '&', '*', '|', '>'])
            || is_multi_line
        {
            return Ok(FsValue::Verbatim(body.to_string()));
        }
        if first_line.starts_with(['"', '\'']) {
            // Unstripped: a quoted string may contain " #".
            let raw = t.lines().next().expect("non-empty").trim_end();
            return self.quoted(line, raw).map(FsValue::Str);
        }
        if let Ok(v) = first_line.parse::<i64>() {
            return Ok(FsValue::Int(v));
        }
        if let Some(v) = parse_real(first_line) {
            return Ok(FsValue::Real(v));
        }
        Ok(FsValue::Str(first_line.to_string()))
    }

    fn quoted(&self, line: usize, s: &str) -> Result<String, FormatError> {
        let q = s.chars().next().expect("non-empty");
        let mut out = String::new();
        let mut chars = s[1..].chars();
        loop {
            match chars.next() {
                None => return Err(self.syntax(line, "unterminated string")),
                Some(c) if c == q => break,
                Some('\\') if q == '"' => match chars.next() {
                    Some('n') => out.push('\n'),
                    Some('t') => out.push('\t'),
                    Some(c @ ('"' | '\\' | '\'')) => out.push(c),
                    other => return Err(self.syntax(line, format!("unknown escape {other:?}"))),
                },
                Some(c) => out.push(c),
            }
        }
        if !strip_comment(chars.as_str()).trim().is_empty() {
            return Err(self.syntax(line, "text after closing quote"));
        }
        Ok(out)
    }

    /// The map after `!!opencv-matrix`, in block style (one `key: value` per
    /// line) or flow style (`{ rows: 3, cols: 3, dt: d, data: [...] }`).
    fn matrix(&self, line: usize, key: &str, body: &str) -> Result<FsMatrix, FormatError> {
        let text: String = body
            .lines()
            .map(strip_comment)
            .collect::<Vec<_>>()
            .join("\n");
        let mut s = text.trim();
        if let Some(inner) = s.strip_prefix('{') {
            s = inner
                .strip_suffix('}')
                .ok_or_else(|| self.syntax(line, format!("matrix `{key}`: unclosed `{{`")))?;
        }
        let (mut rows, mut cols, mut dt, mut data) = (None, None, None, None);
        let mut rest = s;
        loop {
            rest = rest.trim_start_matches(|c: char| c.is_whitespace() || c == ',');
            if rest.is_empty() {
                break;
            }
            let (field, after) = rest.split_once(':').ok_or_else(|| {
                self.syntax(
                    line,
                    format!("matrix `{key}`: expected `field: value` at {rest:?}"),
                )
            })?;
            let after = after.trim_start();
            let (value, next) = if let Some(list) = after.strip_prefix('[') {
                let end = list
                    .find(']')
                    .ok_or_else(|| self.syntax(line, format!("matrix `{key}`: unclosed `[`")))?;
                (&list[..end], &list[end + 1..])
            } else {
                let end = after.find([',', '\n']).unwrap_or(after.len());
                (after[..end].trim(), &after[end..])
            };
            match field.trim() {
                "rows" => rows = Some(self.count(line, key, "rows", value)?),
                "cols" => cols = Some(self.count(line, key, "cols", value)?),
                "dt" => dt = Some(value.to_string()),
                "data" => {
                    let parsed: Result<Vec<f64>, _> = value
                        .split(',')
                        .map(str::trim)
                        .filter(|v| !v.is_empty())
                        .map(|v| parse_real(v).ok_or(v))
                        .collect();
                    data = Some(parsed.map_err(|v| {
                        self.syntax(line, format!("matrix `{key}`: bad number {v:?}"))
                    })?);
                }
                other => {
                    return Err(
                        self.syntax(line, format!("matrix `{key}`: unknown field `{other}`"))
                    );
                }
            }
            rest = next;
        }
        let missing = |f: &str| self.syntax(line, format!("matrix `{key}` has no `{f}`"));
        let (rows, cols) = (
            rows.ok_or_else(|| missing("rows"))?,
            cols.ok_or_else(|| missing("cols"))?,
        );
        let dt = dt.ok_or_else(|| missing("dt"))?;
        let data = data.ok_or_else(|| missing("data"))?;
        let dt = match dt.as_str() {
            "d" | "f" | "i" | "u" | "s" | "w" | "c" => dt.chars().next().expect("one letter"),
            other => {
                return Err(FormatError::new(
                    self.path,
                    FormatErrorKind::WrongSampleType {
                        expected: format!(
                            "single-channel matrix `{key}` (dt d, f, i, u, s, w or c)"
                        ),
                        found: format!("dt {other}"),
                    },
                ));
            }
        };
        if data.len() != rows * cols {
            return Err(self.syntax(
                line,
                format!(
                    "matrix `{key}` is {rows}x{cols} but has {} data values",
                    data.len()
                ),
            ));
        }
        // OpenCV holds a `dt: f` matrix as float32 and prints 9 significant
        // digits; rounding to f32 gives exactly the value OpenCV has.
        let data = if dt == 'f' {
            data.into_iter().map(|v| v as f32 as f64).collect()
        } else {
            data
        };
        Ok(FsMatrix {
            rows,
            cols,
            dt,
            data,
        })
    }

    fn count(&self, line: usize, key: &str, field: &str, v: &str) -> Result<usize, FormatError> {
        v.trim().parse().map_err(|_| {
            self.syntax(
                line,
                format!("matrix `{key}`: `{field}` is {v:?}, not a count"),
            )
        })
    }
}

/// A line without its `# comment` (OpenCV only writes comments on their own
/// lines, and never inside strings we care about, so a `#` after whitespace
/// starts one).
fn strip_comment(l: &str) -> &str {
    match l.find(" #") {
        Some(i) => &l[..i],
        None if l.trim_start().starts_with('#') => "",
        None => l,
    }
}

/// Pinhole intrinsics from a row-major 3x3 camera matrix `k` stored under
/// `key` in `path`. Rejects anything but [fx 0 cx; 0 fy cy; 0 0 1] with
/// positive focal lengths: OpenCV calibration never produces skew, and
/// dropping one would silently change the camera.
pub fn pinhole_from_row_major(
    path: &Path,
    key: &str,
    k: &[f64],
    width: u32,
    height: u32,
) -> Result<PinholeIntrinsics, FormatError> {
    if let Some(v) = k.iter().find(|v| !v.is_finite()) {
        return Err(FormatError::invalid(
            path,
            format!("`{key}` holds a non-finite value ({v}): {k:?}"),
        ));
    }
    let ok = k.len() == 9
        && k[1] == 0.0
        && k[3] == 0.0
        && k[6] == 0.0
        && k[7] == 0.0
        && k[8] == 1.0
        && k[0] > 0.0
        && k[4] > 0.0;
    if !ok {
        return Err(FormatError::invalid(
            path,
            format!("`{key}` is not a pinhole camera matrix [fx 0 cx; 0 fy cy; 0 0 1]: {k:?}"),
        ));
    }
    Ok(PinholeIntrinsics::from_matrix(
        &Matrix3::from_row_slice(k),
        width,
        height,
    ))
}

/// A 1x5 or 5x1 distortion vector (k1 k2 p1 p2 k3).
pub fn distortion_from(d: &[f64]) -> Distortion {
    Distortion::from_slice(&[d[0], d[1], d[2], d[3], d[4]])
}

fn camera(
    fs: &FileStorage,
    m_key: &str,
    k_key: &str,
    width: u32,
    height: u32,
) -> Result<PinholeIntrinsics, FormatError> {
    let key = if fs.get(m_key).is_none() && fs.get(k_key).is_some() {
        k_key
    } else {
        m_key
    };
    if fs.get(key).is_none() {
        return Err(fs.error(FormatErrorKind::MissingKey(format!("{m_key} (or {k_key})"))));
    }
    pinhole_from_row_major(&fs.path, key, &fs.matrix(key, 3, 3)?, width, height)
}

fn distortion(fs: &FileStorage, key: &str) -> Result<Distortion, FormatError> {
    let d = fs.vector(key, 5)?;
    if let Some(v) = d.iter().find(|v| !v.is_finite()) {
        return Err(FormatError::invalid(
            &fs.path,
            format!("`{key}` holds a non-finite value ({v}): {d:?}"),
        ));
    }
    Ok(distortion_from(&d))
}

/// The rigid transform with row-major rotation `r` and translation `t`
/// (`key` names it in errors).
pub fn rigid_from_parts(
    path: &Path,
    key: &str,
    r: &[f64],
    t: &[f64],
) -> Result<Rigid3, FormatError> {
    let mut m = Matrix4::identity();
    for row in 0..3 {
        for col in 0..3 {
            m[(row, col)] = r[row * 3 + col];
        }
        m[(row, 3)] = t[row];
    }
    Rigid3::from_matrix4(&m, ROTATION_TOLERANCE).map_err(|e| {
        FormatError::new(
            path,
            FormatErrorKind::NotRigid {
                key: key.to_string(),
                reason: e.to_string(),
            },
        )
    })
}

/// Reads SCARED's `endoscope_calibration.yaml` (`M1 D1 M2 D2 R T`; `K1`/`K2`
/// accepted for `M1`/`M2`; D 1x5; T 3x1 or 1x3 in mm). The file does not
/// store the image size, so the caller passes it.
pub fn read_calibration(
    path: &Path,
    width: u32,
    height: u32,
) -> Result<StereoCalibration, FormatError> {
    let fs = FileStorage::read(path)?;
    let left = camera(&fs, "M1", "K1", width, height)?;
    let right = camera(&fs, "M2", "K2", width, height)?;
    let right_from_left = rigid_from_parts(path, "R", &fs.matrix("R", 3, 3)?, &fs.vector("T", 3)?)?;
    Ok(StereoCalibration {
        left,
        left_distortion: distortion(&fs, "D1")?,
        right,
        right_distortion: distortion(&fs, "D2")?,
        right_from_left,
    })
}

/// A row-major copy of a 3x3 matrix.
pub fn row_major3(m: &Matrix3<f64>) -> [f64; 9] {
    let mut out = [0.0; 9];
    for r in 0..3 {
        for c in 0..3 {
            out[r * 3 + c] = m[(r, c)];
        }
    }
    out
}

/// Writes `endoscope_calibration.yaml` as SCARED does (`M1 D1 M2 D2 R T`, T 3x1).
pub fn write_calibration(path: &Path, calib: &StereoCalibration) -> Result<(), FormatError> {
    let mut fs = FileStorage::new();
    fs.set_matrix("M1", 3, 3, &row_major3(&calib.left.matrix()));
    fs.set_matrix("D1", 1, 5, &calib.left_distortion.to_array());
    fs.set_matrix("M2", 3, 3, &row_major3(&calib.right.matrix()));
    fs.set_matrix("D2", 1, 5, &calib.right_distortion.to_array());
    fs.set_matrix(
        "R",
        3,
        3,
        &row_major3(&calib.right_from_left.rotation_matrix()),
    );
    fs.set_matrix("T", 3, 1, calib.right_from_left.translation().as_slice());
    fs.write(path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::test_support::{dataset8_calibration, run_python_cv2};

    /// Written the way OpenCV 3/4 writes a stereo calibration.
    const OPENCV_STYLE: &str = "%YAML:1.0
---
M1: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1.0353081054687500e+03, 0., 5.9695501708984375e+02, 0.,
       1.0350876464843750e+03, 5.2041003417968750e+02, 0., 0., 1. ]
D1: !!opencv-matrix
   rows: 1
   cols: 5
   dt: d
   data: [ -5.1e-04, 2.5e-03, 0., 0., 1.1e-05 ]
M2: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1035.3, 0., 688.2, 0., 1035.1, 520.4, 0., 0., 1. ]
D2: !!opencv-matrix
   rows: 1
   cols: 5
   dt: f
   data: [ 0., 0., 0., 0., 0. ]
R: !!opencv-matrix
   rows: 3
   cols: 3
   dt: d
   data: [ 1., 0., 0., 0., 1., 0., 0., 0., 1. ]
T: !!opencv-matrix
   rows: 3
   cols: 1
   dt: d
   data: [ -4.1433901786804199e+00, -2.3819999024271965e-02,
       -1.9099999917671084e-03 ]
imageSize: [ 1280, 1024 ]
note: \"made by \\\"hand\\\"\"
count: 7
";

    #[test]
    // The literals are the digits the file holds, as OpenCV wrote them.
    #[allow(clippy::excessive_precision)]
    fn parses_opencv_written_calibration() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("endoscope_calibration.yaml");
        std::fs::write(&p, OPENCV_STYLE).unwrap();
        let c = read_calibration(&p, 1280, 1024).unwrap();
        assert_eq!(c.left.fx, 1035.30810546875);
        assert_eq!(c.left.cy, 520.41003417968750);
        assert_eq!(c.right.cx, 688.2);
        assert_eq!(c.left_distortion.k1, -5.1e-4);
        assert_eq!(c.left_distortion.k3, 1.1e-5);
        assert_eq!(c.right_from_left.translation().x, -4.1433901786804199);
        assert!((c.baseline_mm() - 4.14346).abs() < 1e-4);
        let fs = FileStorage::parse(OPENCV_STYLE, &p).unwrap();
        assert_eq!(fs.string("note").unwrap(), "made by \"hand\"");
        assert_eq!(fs.int("count").unwrap(), 7);
        assert_eq!(fs.real("count").unwrap(), 7.0);
        assert_eq!(
            fs.get("imageSize"),
            Some(&FsValue::Verbatim(" [ 1280, 1024 ]".to_string()))
        );
        assert_eq!(
            fs.keys().collect::<Vec<_>>(),
            [
                "M1",
                "D1",
                "M2",
                "D2",
                "R",
                "T",
                "imageSize",
                "note",
                "count"
            ]
        );
    }

    /// What OpenCV 5 itself writes (see tests/fixtures/formats/SOURCE.txt).
    #[test]
    fn reads_file_written_by_opencv5() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/formats/opencv5_written_calibration.yaml");
        let c = read_calibration(&p, 1280, 1024).unwrap();
        assert_eq!(c.left.fx, 1035.30811);
        assert_eq!(c.left.cy, 520.410034);
        assert_eq!(c.left_distortion.p1, 0.0);
        assert_eq!(c.left_distortion.k3, 1.1e-5);
        // M2 is float32 in the file: we hold exactly OpenCV's float32 value.
        assert_eq!(c.right.cx, 688.2f32 as f64);
        assert_eq!(c.right_from_left.translation().y, -0.02382);
        assert_eq!(c.right_from_left.rotation_matrix(), Matrix3::identity());
        let fs = FileStorage::read(&p).unwrap();
        assert_eq!(fs.int("width").unwrap(), 1280);
        assert_eq!(fs.real("scale").unwrap(), 0.5);
        assert_eq!(fs.string("name").unwrap(), "dataset 1 \"keyframe\"");
        assert!(fs.real("nan").unwrap().is_nan());
    }

    #[test]
    fn accepts_k1_k2_row_vector_t_and_flow_matrices() {
        let text = OPENCV_STYLE
            .replace("M1:", "K1:")
            .replace("M2:", "K2:")
            .replace("T: !!opencv-matrix\n   rows: 3\n   cols: 1", "T: !!opencv-matrix\n   rows: 1\n   cols: 3")
            .replace(
                "R: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1., 0., 0., 0., 1., 0., 0., 0., 1. ]",
                "R: !!opencv-matrix { rows: 3, cols: 3, dt: d, data: [ 1., 0., 0., 0., 1., 0., 0., 0., 1. ] }",
            );
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("c.yaml");
        std::fs::write(&p, text).unwrap();
        let c = read_calibration(&p, 1280, 1024).unwrap();
        assert_eq!(c.left.fx, 1035.30810546875);
        assert_eq!(c.right_from_left.translation().y, -2.3819999024271965e-02);
    }

    #[test]
    fn wrong_matrix_size_names_file_key_and_sizes() {
        let text = OPENCV_STYLE.replace(
            "D1: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n   data: [ -5.1e-04, 2.5e-03, 0., 0., 1.1e-05 ]",
            "D1: !!opencv-matrix\n   rows: 2\n   cols: 5\n   dt: d\n   data: [ 1, 2, 3, 4, 5, 6, 7, 8, 9, 10 ]",
        );
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.yaml");
        std::fs::write(&p, text).unwrap();
        let e = read_calibration(&p, 1280, 1024).unwrap_err();
        assert!(
            matches!(
                e.kind,
                FormatErrorKind::WrongMatrixSize {
                    found_rows: 2,
                    found_cols: 5,
                    ..
                }
            ),
            "{e}"
        );
        let msg = e.to_string();
        assert!(
            msg.contains("bad.yaml")
                && msg.contains("`D1`")
                && msg.contains("2x5")
                && msg.contains("1x5"),
            "{msg}"
        );
        let fs = FileStorage::read(&p).unwrap();
        let e = fs.matrix("M1", 3, 4).unwrap_err().to_string();
        assert!(
            e.contains("bad.yaml") && e.contains("`M1` is 3x3, expected 3x4"),
            "{e}"
        );
    }

    #[test]
    fn missing_key_and_bad_syntax_are_errors() {
        let p = Path::new("/x/calib.yaml");
        let fs = FileStorage::parse("%YAML:1.0\nM1: 3\n", p).unwrap();
        let e = fs.real("T").unwrap_err().to_string();
        assert_eq!(e, "/x/calib.yaml: missing key `T`");
        let e = fs.matrix("M1", 3, 3).unwrap_err().to_string();
        assert!(e.contains("`M1` is an integer, expected a matrix"), "{e}");
        let e = FileStorage::parse(
            "%YAML:1.0\nM1: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: [ 1, 2 ]\n",
            p,
        )
        .unwrap_err();
        assert!(
            e.to_string().contains("line 2") && e.to_string().contains("2 data values"),
            "{e}"
        );
        let e = FileStorage::parse(
            "%YAML:1.0\nM1: !!opencv-matrix\n   rows: 1\n   cols: 1\n   dt: d\n   data: [ x ]\n",
            p,
        )
        .unwrap_err();
        assert!(e.to_string().contains("bad number \"x\""), "{e}");
        assert!(
            FileStorage::parse("%YAML:1.0\na: 1\na: 2\n", p)
                .unwrap_err()
                .to_string()
                .contains("duplicate key")
        );
        assert!(FileStorage::parse("just text\n", p).is_err());
        let e = read_calibration(Path::new("/nonexistent/c.yaml"), 1, 1).unwrap_err();
        assert!(matches!(e.kind, FormatErrorKind::Missing));
    }

    #[test]
    fn calibration_round_trips_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("endoscope_calibration.yaml");
        let c = dataset8_calibration();
        write_calibration(&p, &c).unwrap();
        let text = std::fs::read_to_string(&p).unwrap();
        assert!(text.starts_with("%YAML:1.0\n"));
        let back = read_calibration(&p, 1280, 1024).unwrap();
        assert_eq!(back.left, c.left);
        assert_eq!(back.right, c.right);
        assert_eq!(back.left_distortion, c.left_distortion);
        assert_eq!(back.right_distortion, c.right_distortion);
        assert_eq!(
            back.right_from_left.translation(),
            c.right_from_left.translation()
        );
        let dr = (back.right_from_left.rotation_matrix() - c.right_from_left.rotation_matrix())
            .abs()
            .max();
        assert!(dr < 1e-15, "rotation changed by {dr}");
    }

    #[test]
    fn reals_round_trip_bit_exactly() {
        let values = [
            0.0,
            -0.0,
            1.0,
            1e-300,
            -2.5e300,
            1035.30810546875,
            0.1 + 0.2,
            f64::MIN_POSITIVE,
            f64::INFINITY,
        ];
        let mut fs = FileStorage::new();
        fs.set_matrix("m", 1, values.len(), &values);
        fs.set_real("nan", f64::NAN);
        fs.set_real("x", 0.1 + 0.2);
        fs.set_int("n", -42);
        fs.set_string("s", "a \"quoted\" \\ path # not a comment");
        fs.set_real("x", 3.5); // replaces in place
        let back = FileStorage::parse(&fs.to_text(), Path::new("mem")).unwrap();
        let m = back.matrix("m", 1, values.len()).unwrap();
        for (a, b) in m.iter().zip(values) {
            assert_eq!(a.to_bits(), b.to_bits(), "{a} vs {b}");
        }
        assert!(back.real("nan").unwrap().is_nan());
        assert_eq!(back.real("x").unwrap(), 3.5);
        assert_eq!(back.int("n").unwrap(), -42);
        assert_eq!(
            back.string("s").unwrap(),
            "a \"quoted\" \\ path # not a comment"
        );
        assert_eq!(back.keys().collect::<Vec<_>>(), ["m", "nan", "x", "n", "s"]);
        assert_eq!(format_real(1.0), "1.0000000000000000e+00");
        assert_eq!(format_real(-4.5e-7), "-4.4999999999999998e-07"); // as printf("%.16e")
    }

    #[test]
    fn verbatim_entries_survive_a_rewrite() {
        let p = Path::new("mem");
        let fs = FileStorage::parse(OPENCV_STYLE, p).unwrap();
        let again = FileStorage::parse(&fs.to_text(), p).unwrap();
        assert_eq!(again.get("imageSize"), fs.get("imageSize"));
        assert_eq!(
            again,
            FileStorage {
                path: p.to_path_buf(),
                ..fs
            }
        );
    }

    /// Regression (found by the fuzz run, `tests/it/fuzz.rs`): an infinite
    /// rotation entry (`1e309`) passed the orthonormality test (NaN
    /// compares false) and hung the rotation's iterative extraction; a NaN
    /// principal point or distortion went through to COLMAP.
    #[test]
    fn a_calibration_with_an_infinite_or_nan_entry_is_an_error_not_a_hang() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("endoscope_calibration.yaml");
        let c = dataset8_calibration();
        write_calibration(&p, &c).unwrap();
        let good = std::fs::read_to_string(&p).unwrap();
        // The first value of matrix `key` replaced by `to`.
        let edit = |key: &str, to: &str| {
            let at = good.find(&format!("{key}: !!opencv-matrix")).unwrap();
            let data = at + good[at..].find("data: [ ").unwrap() + "data: [ ".len();
            let end = data + good[data..].find([',', ' ']).unwrap();
            let mut text = good.clone();
            text.replace_range(data..end, to);
            text
        };
        for (key, bad) in [("R", "1e309"), ("M1", ".nan"), ("D2", ".inf")] {
            std::fs::write(&p, edit(key, bad)).unwrap();
            let e = read_calibration(&p, 1280, 1024).unwrap_err().to_string();
            assert!(
                e.contains("endoscope_calibration.yaml") && e.contains("non-finite"),
                "{key} = {bad}: {e}"
            );
        }
    }

    /// OpenCV itself must be able to read what we write (python3 + cv2; the
    /// test fails if either is missing: CI installs them).
    #[test]
    fn written_yaml_is_readable_by_opencv() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("endoscope_calibration.yaml");
        let c = dataset8_calibration();
        write_calibration(&p, &c).unwrap();
        let mut fs = FileStorage::read(&p).unwrap();
        fs.set_int("width", 1280);
        fs.set_real("scale", 0.1 + 0.2);
        fs.set_string("convention", "opencv \"pixel centres\"");
        fs.write(&p).unwrap();
        let script = r#"
import sys, cv2
fs = cv2.FileStorage(sys.argv[1], cv2.FILE_STORAGE_READ)
assert fs.isOpened()
m1 = fs.getNode("M1").mat(); d1 = fs.getNode("D1").mat(); t = fs.getNode("T").mat()
assert d1.shape == (1, 5) and t.shape == (3, 1), (d1.shape, t.shape)
print(repr(float(m1[0, 0])), repr(float(m1[1, 2])), repr(float(d1[0, 4])), repr(float(t[0, 0])))
print(int(fs.getNode("width").real()), repr(fs.getNode("scale").real()), fs.getNode("convention").string())
"#;
        let stdout = run_python_cv2(script, &p);
        let lines: Vec<&str> = stdout.lines().collect();
        // Python's repr is the shortest round-trip form, so parsing it back
        // gives exactly the double OpenCV read.
        let got: Vec<f64> = lines[0].split(' ').map(|v| v.parse().unwrap()).collect();
        let want = [
            c.left.fx,
            c.left.cy,
            c.left_distortion.k3,
            c.right_from_left.translation().x,
        ];
        assert_eq!(got, want);
        assert_eq!(
            lines[1],
            "1280 0.30000000000000004 opencv \"pixel centres\""
        );
    }
}
