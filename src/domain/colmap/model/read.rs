//! Readers of COLMAP's sparse model files, binary and text (their layouts
//! are in [`super`]'s doc): bounds-checked, strict about counts and ids, and
//! every error names the file (for text, also the line and the field).

use std::collections::BTreeMap;
use std::path::Path;

use super::{Camera, CameraModel, Image, ModelError, Point2D, Point3D, TrackElement};

fn read_file(path: &Path) -> Result<Vec<u8>, ModelError> {
    std::fs::read(path).map_err(|source| ModelError::Read {
        path: path.to_path_buf(),
        source,
    })
}

/// A bounds-checked little-endian cursor that names the file in its errors.
struct Cursor<'a> {
    buf: &'a [u8],
    pos: usize,
    path: &'a Path,
}

impl<'a> Cursor<'a> {
    fn new(buf: &'a [u8], path: &'a Path) -> Self {
        Cursor { buf, pos: 0, path }
    }

    fn take<const N: usize>(&mut self, what: &'static str) -> Result<[u8; N], ModelError> {
        let end = self.pos.checked_add(N).filter(|&e| e <= self.buf.len());
        let Some(end) = end else {
            return Err(ModelError::Truncated {
                path: self.path.to_path_buf(),
                offset: self.buf.len(),
                what,
            });
        };
        let bytes: [u8; N] = self.buf[self.pos..end]
            .try_into()
            .expect("slice has length N");
        self.pos = end;
        Ok(bytes)
    }

    fn u8(&mut self, what: &'static str) -> Result<u8, ModelError> {
        Ok(self.take::<1>(what)?[0])
    }

    fn u32(&mut self, what: &'static str) -> Result<u32, ModelError> {
        Ok(u32::from_le_bytes(self.take(what)?))
    }

    fn i32(&mut self, what: &'static str) -> Result<i32, ModelError> {
        Ok(i32::from_le_bytes(self.take(what)?))
    }

    fn u64(&mut self, what: &'static str) -> Result<u64, ModelError> {
        Ok(u64::from_le_bytes(self.take(what)?))
    }

    fn f64(&mut self, what: &'static str) -> Result<f64, ModelError> {
        Ok(f64::from_le_bytes(self.take(what)?))
    }

    fn f64s<const N: usize>(&mut self, what: &'static str) -> Result<[f64; N], ModelError> {
        let mut out = [0.0; N];
        for v in &mut out {
            *v = self.f64(what)?;
        }
        Ok(out)
    }

    fn cstr(&mut self, what: &'static str) -> Result<String, ModelError> {
        let rest = &self.buf[self.pos..];
        let Some(len) = rest.iter().position(|&b| b == 0) else {
            return Err(ModelError::Truncated {
                path: self.path.to_path_buf(),
                offset: self.buf.len(),
                what,
            });
        };
        let s = std::str::from_utf8(&rest[..len])
            .map_err(|_| self.invalid(format!("{what} is not utf-8")))?;
        self.pos += len + 1;
        Ok(s.to_string())
    }

    /// A record count, checked against the bytes left so that a corrupt
    /// count fails cleanly instead of attempting a huge allocation.
    fn count(&mut self, what: &'static str, min_record_bytes: usize) -> Result<usize, ModelError> {
        let n = self.u64(what)?;
        let left = (self.buf.len() - self.pos) as u64;
        if n.saturating_mul(min_record_bytes as u64) > left {
            return Err(ModelError::Truncated {
                path: self.path.to_path_buf(),
                offset: self.buf.len(),
                what,
            });
        }
        Ok(n as usize)
    }

    fn invalid(&self, message: String) -> ModelError {
        ModelError::Invalid {
            path: self.path.to_path_buf(),
            message,
        }
    }

    fn finish(&self) -> Result<(), ModelError> {
        let extra = self.buf.len() - self.pos;
        if extra != 0 {
            return Err(ModelError::TrailingBytes {
                path: self.path.to_path_buf(),
                extra,
            });
        }
        Ok(())
    }
}

fn insert_unique<K: Ord + Copy + std::fmt::Display, V>(
    map: &mut BTreeMap<K, V>,
    key: K,
    value: V,
    what: &str,
    err: impl FnOnce(String) -> ModelError,
) -> Result<(), ModelError> {
    if map.insert(key, value).is_some() {
        return Err(err(format!("duplicate {what} id {key}")));
    }
    Ok(())
}

pub(super) fn read_cameras_bin(path: &Path) -> Result<BTreeMap<u32, Camera>, ModelError> {
    let buf = read_file(path)?;
    let mut c = Cursor::new(&buf, path);
    let n = c.count("the camera count", 24)?;
    let mut cameras = BTreeMap::new();
    for _ in 0..n {
        let camera_id = c.u32("a camera id")?;
        let model_id = c.i32("a camera model id")?;
        let model = CameraModel::from_id(model_id)
            .ok_or_else(|| c.invalid(format!("unknown camera model id {model_id}")))?;
        let width = c.u64("a camera width")?;
        let height = c.u64("a camera height")?;
        let params = (0..model.num_params())
            .map(|_| c.f64("camera params"))
            .collect::<Result<Vec<_>, _>>()?;
        let camera = Camera {
            camera_id,
            model,
            width,
            height,
            params,
        };
        insert_unique(&mut cameras, camera_id, camera, "camera", |m| c.invalid(m))?;
    }
    c.finish()?;
    Ok(cameras)
}

pub(super) fn read_images_bin(path: &Path) -> Result<BTreeMap<u32, Image>, ModelError> {
    let buf = read_file(path)?;
    let mut c = Cursor::new(&buf, path);
    let n = c.count("the image count", 69)?;
    let mut images = BTreeMap::new();
    for _ in 0..n {
        let image_id = c.u32("an image id")?;
        let qvec = c.f64s::<4>("an image rotation")?;
        let tvec = c.f64s::<3>("an image translation")?;
        let camera_id = c.u32("an image camera id")?;
        let name = c.cstr("an image name")?;
        let n2d = c.count("a keypoint count", 24)?;
        let mut points2d = Vec::with_capacity(n2d);
        for _ in 0..n2d {
            let xy = c.f64s::<2>("a keypoint")?;
            let id = c.u64("a keypoint's point id")?;
            points2d.push(Point2D {
                xy,
                point3d_id: (id != u64::MAX).then_some(id),
            });
        }
        let image = Image {
            image_id,
            qvec,
            tvec,
            camera_id,
            name,
            points2d,
        };
        insert_unique(&mut images, image_id, image, "image", |m| c.invalid(m))?;
    }
    c.finish()?;
    Ok(images)
}

pub(super) fn read_points_bin(path: &Path) -> Result<BTreeMap<u64, Point3D>, ModelError> {
    let buf = read_file(path)?;
    let mut c = Cursor::new(&buf, path);
    let n = c.count("the point count", 51)?;
    let mut points = BTreeMap::new();
    for _ in 0..n {
        let point3d_id = c.u64("a point id")?;
        let xyz = c.f64s::<3>("a point position")?;
        let rgb = [
            c.u8("a point colour")?,
            c.u8("a point colour")?,
            c.u8("a point colour")?,
        ];
        let error = c.f64("a point error")?;
        let len = c.count("a track length", 8)?;
        let mut track = Vec::with_capacity(len);
        for _ in 0..len {
            let image_id = c.u32("a track element")?;
            let point2d_idx = c.u32("a track element")?;
            track.push(TrackElement {
                image_id,
                point2d_idx,
            });
        }
        let point = Point3D {
            point3d_id,
            xyz,
            rgb,
            error,
            track,
        };
        insert_unique(&mut points, point3d_id, point, "point", |m| c.invalid(m))?;
    }
    c.finish()?;
    Ok(points)
}

/// Lines of a text model with their 1-based numbers.
fn text_lines(path: &Path) -> Result<Vec<(usize, String)>, ModelError> {
    let bytes = read_file(path)?;
    let text = String::from_utf8(bytes).map_err(|_| ModelError::Invalid {
        path: path.to_path_buf(),
        message: "not utf-8 text".into(),
    })?;
    Ok(text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim().to_string()))
        .collect())
}

fn is_data(line: &str) -> bool {
    !line.is_empty() && !line.starts_with('#')
}

/// Whitespace-separated fields of one line, parsed on demand with errors
/// that name the file, line and field.
struct Fields<'a> {
    it: std::str::SplitWhitespace<'a>,
    path: &'a Path,
    line: usize,
}

impl<'a> Fields<'a> {
    fn new(text: &'a str, path: &'a Path, line: usize) -> Self {
        Fields {
            it: text.split_whitespace(),
            path,
            line,
        }
    }

    fn err(&self, message: String) -> ModelError {
        ModelError::Parse {
            path: self.path.to_path_buf(),
            line: self.line,
            message,
        }
    }

    fn next<T: std::str::FromStr>(&mut self, what: &str) -> Result<T, ModelError> {
        let tok = self
            .it
            .next()
            .ok_or_else(|| self.err(format!("missing {what}")))?;
        tok.parse()
            .map_err(|_| self.err(format!("bad {what} {tok:?}")))
    }

    fn rest(&mut self) -> Vec<&'a str> {
        self.it.by_ref().collect()
    }

    fn end(&mut self) -> Result<(), ModelError> {
        match self.it.next() {
            Some(tok) => Err(self.err(format!("unexpected field {tok:?}"))),
            None => Ok(()),
        }
    }
}

pub(super) fn read_cameras_txt(path: &Path) -> Result<BTreeMap<u32, Camera>, ModelError> {
    let mut cameras = BTreeMap::new();
    for (line, text) in text_lines(path)?.iter().filter(|(_, t)| is_data(t)) {
        let mut f = Fields::new(text, path, *line);
        let camera_id: u32 = f.next("camera id")?;
        let name: String = f.next("camera model")?;
        let model = CameraModel::from_name(&name)
            .ok_or_else(|| f.err(format!("unknown camera model {name:?}")))?;
        let width = f.next("width")?;
        let height = f.next("height")?;
        let params = (0..model.num_params())
            .map(|_| f.next("camera param"))
            .collect::<Result<Vec<f64>, _>>()?;
        f.end()?;
        let camera = Camera {
            camera_id,
            model,
            width,
            height,
            params,
        };
        insert_unique(&mut cameras, camera_id, camera, "camera", |m| f.err(m))?;
    }
    Ok(cameras)
}

pub(super) fn read_images_txt(path: &Path) -> Result<BTreeMap<u32, Image>, ModelError> {
    let lines = text_lines(path)?;
    let mut images = BTreeMap::new();
    let mut i = 0;
    while i < lines.len() {
        let (line, text) = &lines[i];
        i += 1;
        if !is_data(text) {
            continue;
        }
        let mut f = Fields::new(text, path, *line);
        let image_id: u32 = f.next("image id")?;
        let qvec = [f.next("qw")?, f.next("qx")?, f.next("qy")?, f.next("qz")?];
        let tvec = [f.next("tx")?, f.next("ty")?, f.next("tz")?];
        let camera_id = f.next("camera id")?;
        let name: String = f.next("image name")?;
        f.end()?;
        // The keypoint line always follows, even when empty (an image with
        // no keypoints), so it is taken verbatim rather than skipped.
        let Some((kp_line, kp_text)) = lines.get(i) else {
            return Err(f.err(format!("image {image_id} has no keypoint line")));
        };
        i += 1;
        let mut k = Fields::new(kp_text, path, *kp_line);
        let toks = k.rest();
        if !toks.len().is_multiple_of(3) {
            return Err(k.err(format!(
                "{} keypoint fields is not a multiple of 3",
                toks.len()
            )));
        }
        let mut points2d = Vec::with_capacity(toks.len() / 3);
        for t in toks.chunks(3) {
            let num = |s: &str| {
                s.parse::<f64>()
                    .map_err(|_| k.err(format!("bad keypoint coordinate {s:?}")))
            };
            let id: i64 = t[2]
                .parse()
                .map_err(|_| k.err(format!("bad point id {:?}", t[2])))?;
            let point3d_id = match id {
                -1 => None,
                id if id >= 0 => Some(id as u64),
                _ => return Err(k.err(format!("bad point id {id}"))),
            };
            points2d.push(Point2D {
                xy: [num(t[0])?, num(t[1])?],
                point3d_id,
            });
        }
        let image = Image {
            image_id,
            qvec,
            tvec,
            camera_id,
            name,
            points2d,
        };
        insert_unique(&mut images, image_id, image, "image", |m| f.err(m))?;
    }
    Ok(images)
}

pub(super) fn read_points_txt(path: &Path) -> Result<BTreeMap<u64, Point3D>, ModelError> {
    let mut points = BTreeMap::new();
    for (line, text) in text_lines(path)?.iter().filter(|(_, t)| is_data(t)) {
        let mut f = Fields::new(text, path, *line);
        let point3d_id: u64 = f.next("point id")?;
        let xyz = [f.next("x")?, f.next("y")?, f.next("z")?];
        let rgb = [f.next("r")?, f.next("g")?, f.next("b")?];
        let error = f.next("error")?;
        let toks = f.rest();
        if !toks.len().is_multiple_of(2) {
            return Err(f.err(format!(
                "{} track fields is not a multiple of 2",
                toks.len()
            )));
        }
        let mut track = Vec::with_capacity(toks.len() / 2);
        for t in toks.chunks(2) {
            let id = |s: &str| {
                s.parse::<u32>()
                    .map_err(|_| f.err(format!("bad track element {s:?}")))
            };
            track.push(TrackElement {
                image_id: id(t[0])?,
                point2d_idx: id(t[1])?,
            });
        }
        let point = Point3D {
            point3d_id,
            xyz,
            rgb,
            error,
            track,
        };
        insert_unique(&mut points, point3d_id, point, "point", |m| f.err(m))?;
    }
    Ok(points)
}
