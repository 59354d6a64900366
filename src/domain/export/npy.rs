//! NumPy's `.npy` (format version 1.0, NEP 1: magic, a Python-dict header
//! padded to 64 bytes, then the raw little-endian data in C order) and a
//! streamed `.npz` writer (a ZIP archive of `.npy` members, as
//! `numpy.savez_compressed` writes it: one Deflate member, ZIP64 fields so
//! that a member over 4 GiB opens too; PKWARE APPNOTE 6.3, sections 4.3 and
//! 4.5.3). The `.npz` data is streamed frame by frame, so a validation set of
//! thousands of 1280x1024 depth maps is never held in memory.

use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use flate2::Crc;
use flate2::write::DeflateEncoder;

use crate::domain::formats::error::FormatError;

/// The `.npy` header (magic, version 1.0, header length, dict padded with
/// spaces to a multiple of 64 bytes and ended by `\n`) for a C-order array
/// of `descr` (`<f4`, `|u1`) and `shape`.
pub fn npy_header(descr: &str, shape: &[usize]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let mut dict = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape}, }}");
    let unpadded = 10 + dict.len() + 1;
    dict.push_str(&" ".repeat((64 - unpadded % 64) % 64));
    dict.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend((dict.len() as u16).to_le_bytes());
    out.extend(dict.as_bytes());
    out
}

/// A whole `.npy` file of float32 values, C order.
pub fn npy_f32(shape: &[usize], data: &[f32]) -> Vec<u8> {
    let mut out = npy_header("<f4", shape);
    out.reserve(data.len() * 4);
    for v in data {
        out.extend(v.to_le_bytes());
    }
    out
}

/// A `.npz` with one member, `NAME.npy`, written as it is streamed: create,
/// [`NpzWriter::write`] the data (after the header [`NpzWriter::create`]
/// wrote), [`NpzWriter::finish`]. The member is Deflate-compressed; its
/// local header is patched with the CRC and sizes at the end (so the file
/// needs no data descriptor) and always carries a ZIP64 extra field.
pub struct NpzWriter {
    path: PathBuf,
    file: DeflateEncoder<CountingWriter>,
    crc: Crc,
    /// Uncompressed bytes (`Crc::amount` is 32-bit: it wraps past 4 GiB).
    size: u64,
    name: Vec<u8>,
}

/// Counts the compressed bytes that go to the file.
struct CountingWriter {
    inner: BufWriter<File>,
    written: u64,
}

impl Write for CountingWriter {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        let n = self.inner.write(buf)?;
        self.written += n as u64;
        Ok(n)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.inner.flush()
    }
}

/// Local file header (30 bytes + name + the 20-byte ZIP64 extra field).
const LOCAL_HEADER: u32 = 0x0403_4b50;
const CENTRAL_HEADER: u32 = 0x0201_4b50;
const ZIP64_END: u32 = 0x0606_4b50;
const ZIP64_LOCATOR: u32 = 0x0706_4b50;
const END: u32 = 0x0605_4b50;
/// Version needed to extract: 4.5 (ZIP64).
const VERSION: u16 = 45;
/// DOS date 1980-01-01 00:00: no clock enters the file.
const DOS_DATE: u16 = (1 << 5) | 1;

impl NpzWriter {
    /// Creates `path` with member `name` (e.g. `data.npy`) and writes the
    /// `.npy` header of `descr`/`shape` into it.
    pub fn create(
        path: &Path,
        name: &str,
        descr: &str,
        shape: &[usize],
    ) -> Result<Self, FormatError> {
        let io = |e| FormatError::io(path, e);
        let file = File::create(path).map_err(io)?;
        let mut inner = BufWriter::new(file);
        let name = name.as_bytes().to_vec();
        // Placeholder header; `finish` rewrites it with the CRC and sizes.
        inner.write_all(&local_header(&name, 0, 0, 0)).map_err(io)?;
        let counting = CountingWriter { inner, written: 0 };
        let level = flate2::Compression::fast();
        let mut w = NpzWriter {
            path: path.to_path_buf(),
            file: DeflateEncoder::new(counting, level),
            crc: Crc::new(),
            size: 0,
            name,
        };
        w.write(&npy_header(descr, shape))?;
        Ok(w)
    }

    /// Appends raw member bytes (after the header: the array's data).
    pub fn write(&mut self, bytes: &[u8]) -> Result<(), FormatError> {
        self.crc.update(bytes);
        self.size += bytes.len() as u64;
        self.file
            .write_all(bytes)
            .map_err(|e| FormatError::io(&self.path, e))
    }

    /// Appends float32 values (little-endian).
    pub fn write_f32(&mut self, values: &[f32]) -> Result<(), FormatError> {
        let mut buf = Vec::with_capacity(values.len() * 4);
        for v in values {
            buf.extend(v.to_le_bytes());
        }
        self.write(&buf)
    }

    /// Ends the member, writes the central directory and patches the local header.
    pub fn finish(self) -> Result<(), FormatError> {
        let path = self.path;
        let io = |e| FormatError::io(&path, e);
        let (crc, size) = (self.crc.sum(), self.size);
        let counting = self.file.finish().map_err(io)?;
        let compressed = counting.written;
        let mut inner = counting.inner;
        let central_offset = local_header(&self.name, 0, 0, 0).len() as u64 + compressed;
        let central = central_header(&self.name, crc, compressed, size);
        inner.write_all(&central).map_err(io)?;
        let zip64_end_offset = central_offset + central.len() as u64;
        inner
            .write_all(&end_records(
                central.len() as u64,
                central_offset,
                zip64_end_offset,
            ))
            .map_err(io)?;
        let mut file = inner.into_inner().map_err(|e| io(e.into_error()))?;
        file.seek(SeekFrom::Start(0)).map_err(io)?;
        file.write_all(&local_header(&self.name, crc, compressed, size))
            .map_err(io)?;
        Ok(())
    }
}

fn local_header(name: &[u8], crc: u32, compressed: u64, size: u64) -> Vec<u8> {
    let mut h = Vec::with_capacity(50 + name.len());
    h.extend(LOCAL_HEADER.to_le_bytes());
    h.extend(VERSION.to_le_bytes());
    h.extend(0u16.to_le_bytes()); // flags
    h.extend(8u16.to_le_bytes()); // Deflate
    h.extend(0u16.to_le_bytes()); // time
    h.extend(DOS_DATE.to_le_bytes());
    h.extend(crc.to_le_bytes());
    h.extend(u32::MAX.to_le_bytes()); // sizes in the ZIP64 field
    h.extend(u32::MAX.to_le_bytes());
    h.extend((name.len() as u16).to_le_bytes());
    h.extend(20u16.to_le_bytes());
    h.extend(name);
    h.extend(1u16.to_le_bytes()); // ZIP64 extra field: size, compressed size
    h.extend(16u16.to_le_bytes());
    h.extend(size.to_le_bytes());
    h.extend(compressed.to_le_bytes());
    h
}

fn central_header(name: &[u8], crc: u32, compressed: u64, size: u64) -> Vec<u8> {
    let mut h = Vec::with_capacity(74 + name.len());
    h.extend(CENTRAL_HEADER.to_le_bytes());
    h.extend(VERSION.to_le_bytes()); // made by
    h.extend(VERSION.to_le_bytes()); // needed
    h.extend(0u16.to_le_bytes());
    h.extend(8u16.to_le_bytes());
    h.extend(0u16.to_le_bytes());
    h.extend(DOS_DATE.to_le_bytes());
    h.extend(crc.to_le_bytes());
    h.extend(u32::MAX.to_le_bytes());
    h.extend(u32::MAX.to_le_bytes());
    h.extend((name.len() as u16).to_le_bytes());
    h.extend(28u16.to_le_bytes()); // extra
    h.extend(0u16.to_le_bytes()); // comment
    h.extend(0u16.to_le_bytes()); // disk
    h.extend(0u16.to_le_bytes()); // internal attributes
    h.extend((0o100644u32 << 16).to_le_bytes()); // external: a regular file, rw-r--r--
    h.extend(u32::MAX.to_le_bytes()); // offset in the ZIP64 field
    h.extend(name);
    h.extend(1u16.to_le_bytes());
    h.extend(24u16.to_le_bytes());
    h.extend(size.to_le_bytes());
    h.extend(compressed.to_le_bytes());
    h.extend(0u64.to_le_bytes()); // the local header's offset
    h
}

/// The ZIP64 end of central directory record, its locator and the classic
/// end record (its counts and offsets saying "see ZIP64").
fn end_records(central_size: u64, central_offset: u64, zip64_end_offset: u64) -> Vec<u8> {
    let mut h = Vec::new();
    h.extend(ZIP64_END.to_le_bytes());
    h.extend(44u64.to_le_bytes());
    h.extend(VERSION.to_le_bytes());
    h.extend(VERSION.to_le_bytes());
    h.extend(0u32.to_le_bytes());
    h.extend(0u32.to_le_bytes());
    h.extend(1u64.to_le_bytes());
    h.extend(1u64.to_le_bytes());
    h.extend(central_size.to_le_bytes());
    h.extend(central_offset.to_le_bytes());
    h.extend(ZIP64_LOCATOR.to_le_bytes());
    h.extend(0u32.to_le_bytes());
    h.extend(zip64_end_offset.to_le_bytes());
    h.extend(1u32.to_le_bytes());
    h.extend(END.to_le_bytes());
    h.extend(0u16.to_le_bytes());
    h.extend(0u16.to_le_bytes());
    h.extend(u16::MAX.to_le_bytes());
    h.extend(u16::MAX.to_le_bytes());
    h.extend(u32::MAX.to_le_bytes());
    h.extend(u32::MAX.to_le_bytes());
    h.extend(0u16.to_le_bytes());
    h
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::test_support::run_python_cv2;

    #[test]
    fn npy_headers_are_64_byte_aligned_as_numpy_writes_them() {
        let h = npy_header("<f4", &[2, 3]);
        assert_eq!(h.len() % 64, 0);
        assert!(h.ends_with(b"\n"));
        let text = String::from_utf8_lossy(&h[10..]);
        assert!(text.starts_with("{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }"));
        assert!(String::from_utf8_lossy(&npy_header("|u1", &[5])).contains("'shape': (5,)"));
    }

    #[test]
    fn numpy_reads_the_npy_and_the_streamed_npz_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let npy = dir.path().join("a.npy");
        std::fs::write(&npy, npy_f32(&[2, 2], &[1.5, 0.0, -2.25, 1e-7])).unwrap();
        let npz = dir.path().join("gt.npz");
        let mut w = NpzWriter::create(&npz, "data.npy", "<f4", &[3, 1, 2]).unwrap();
        for i in 0..3 {
            w.write_f32(&[i as f32, 0.5 + i as f32]).unwrap();
        }
        w.finish().unwrap();
        let out = run_python_cv2(
            r#"
import sys, os, zipfile, numpy as np
d = sys.argv[1]
a = np.load(os.path.join(d, "a.npy"))
assert a.dtype == np.float32 and a.tolist() == [[1.5, 0.0], [-2.25, np.float32(1e-7)]], a
z = np.load(os.path.join(d, "gt.npz"), allow_pickle=True)
assert z.files == ["data"], z.files
g = z["data"]
assert g.dtype == np.float32 and g.shape == (3, 1, 2), g.shape
assert g.tolist() == [[[0.0, 0.5]], [[1.0, 1.5]], [[2.0, 2.5]]], g
assert zipfile.ZipFile(os.path.join(d, "gt.npz")).testzip() is None
print("ok")
"#,
            dir.path(),
        );
        assert_eq!(out.trim(), "ok");
    }
}
