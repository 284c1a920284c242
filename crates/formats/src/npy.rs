//! NumPy `.npy` arrays (format versions 1 to 3), for the ray-query interface: a 2-D
//! little-endian array in C order. Only what `coray trace` needs: reading `float32` arrays and
//! writing `float32`, `uint32` and `uint8` ones.

use crate::{Error, Result};
use std::path::{Path, PathBuf};

const MAGIC: &[u8; 6] = b"\x93NUMPY";
/// The largest array the reader accepts, in bytes.
pub const MAX_NPY_BYTES: u64 = 1 << 36;

/// A 2-D float32 array, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct NpyF32 {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<f32>,
}

fn dict_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let k1 = format!("'{key}'");
    let k2 = format!("\"{key}\"");
    let at = header.find(&k1).map(|i| i + k1.len()).or_else(|| header.find(&k2).map(|i| i + k2.len()))?;
    let rest = header[at..].trim_start();
    let rest = rest.strip_prefix(':')?.trim_start();
    Some(rest)
}

/// Where a float32 array's data starts in its `.npy` file, and its shape.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct NpyHeader {
    pub rows: usize,
    pub cols: usize,
    /// Byte offset of the first value.
    pub data_offset: u64,
    /// Bytes of data the shape needs.
    pub data_bytes: u64,
}

/// The largest `.npy` header the reader accepts, in bytes.
pub const MAX_HEADER_BYTES: usize = 1 << 16;

/// Parses the header of a `.npy` file holding float32 data of shape `(N, cols)`, or `(N,)`
/// when `cols` is 1, from the file's first bytes (at least the whole header; `b` may go on
/// into the data).
pub fn parse_npy_header_f32(path: &Path, b: &[u8], cols: usize) -> Result<NpyHeader> {
    if b.len() < 10 || &b[0..6] != MAGIC {
        return Err(Error::at_byte(path, 0, "not a NumPy .npy file (expected the magic bytes \\x93NUMPY)"));
    }
    let major = b[6];
    let (hlen, hstart) = match major {
        1 => (u16::from_le_bytes([b[8], b[9]]) as usize, 10usize),
        2 | 3 => {
            if b.len() < 12 {
                return Err(Error::at_byte(path, b.len() as u64, "file ends inside the .npy header"));
            }
            (u32::from_le_bytes([b[8], b[9], b[10], b[11]]) as usize, 12)
        }
        v => return Err(Error::at_byte(path, 6, format!(".npy format version {v}: expected 1, 2 or 3"))),
    };
    let hend = hstart.checked_add(hlen).filter(|&e| e <= b.len()).ok_or_else(|| {
        Error::at_byte(path, b.len() as u64, format!("file ends inside the {hlen}-byte .npy header"))
    })?;
    let header = std::str::from_utf8(&b[hstart..hend])
        .map_err(|_| Error::at_byte(path, hstart as u64, "the .npy header is not text"))?;
    let descr = dict_value(header, "descr")
        .ok_or_else(|| Error::at_byte(path, hstart as u64, "the .npy header has no 'descr'"))?;
    if !(descr.starts_with("'<f4'") || descr.starts_with("\"<f4\"")) {
        let shown: String = descr.chars().take(8).collect();
        return Err(Error::at_byte(
            path,
            hstart as u64,
            format!("array dtype {shown}: expected little-endian float32 '<f4'"),
        ));
    }
    let fortran = dict_value(header, "fortran_order")
        .ok_or_else(|| Error::at_byte(path, hstart as u64, "the .npy header has no 'fortran_order'"))?;
    if !fortran.starts_with("False") {
        return Err(Error::at_byte(path, hstart as u64, "array is in Fortran order; expected C order"));
    }
    let shape = dict_value(header, "shape")
        .ok_or_else(|| Error::at_byte(path, hstart as u64, "the .npy header has no 'shape'"))?;
    let inner = shape
        .strip_prefix('(')
        .and_then(|s| s.split(')').next())
        .ok_or_else(|| Error::at_byte(path, hstart as u64, "the .npy 'shape' is not a tuple"))?;
    let dims: Vec<&str> = inner.split(',').map(str::trim).filter(|s| !s.is_empty()).collect();
    let parse = |s: &str| {
        s.parse::<u64>()
            .map_err(|_| Error::at_byte(path, hstart as u64, format!("bad .npy shape entry \"{s}\"")))
    };
    let (rows, c) = match dims.as_slice() {
        [n] if cols == 1 => (parse(n)?, 1),
        [n, c] => (parse(n)?, parse(c)?),
        _ => {
            return Err(Error::at_byte(
                path,
                hstart as u64,
                format!("array shape ({inner}): expected (N, {cols})"),
            ));
        }
    };
    if c != cols as u64 {
        return Err(Error::at_byte(
            path,
            hstart as u64,
            format!("array shape ({inner}): expected (N, {cols})"),
        ));
    }
    let need =
        rows.checked_mul(c).and_then(|n| n.checked_mul(4)).filter(|&n| n <= MAX_NPY_BYTES).ok_or_else(
            || Error::at_byte(path, hstart as u64, format!("array shape ({inner}) is too large")),
        )?;
    Ok(NpyHeader { rows: rows as usize, cols, data_offset: hend as u64, data_bytes: need })
}

fn check_data_length(path: &Path, h: &NpyHeader, have: u64) -> Result<()> {
    if have != h.data_bytes {
        let need = h.data_bytes;
        return Err(Error::at_byte(
            path,
            h.data_offset + have.min(need),
            format!("array shape ({}, {}) needs {need} data bytes, the file has {have}", h.rows, h.cols),
        ));
    }
    Ok(())
}

/// Parses a `.npy` file holding float32 data of shape `(N, cols)`, or `(N,)` when `cols` is 1.
pub fn parse_npy_f32(path: &Path, b: &[u8], cols: usize) -> Result<NpyF32> {
    let h = parse_npy_header_f32(path, b, cols)?;
    let start = h.data_offset as usize;
    check_data_length(path, &h, (b.len() - start) as u64)?;
    let data = b[start..].chunks_exact(4).map(|w| f32::from_le_bytes([w[0], w[1], w[2], w[3]])).collect();
    Ok(NpyF32 { rows: h.rows, cols, data })
}

/// Reads a whole float32 `.npy` file of shape `(N, cols)`.
pub fn read_npy_f32(path: &Path, cols: usize) -> Result<NpyF32> {
    let b = crate::error::read_limited(path, MAX_NPY_BYTES + 65536)?;
    parse_npy_f32(path, &b, cols)
}

/// Reads a float32 `.npy` array of shape `(N, cols)` a block of rows at a time, so that an
/// array larger than memory can be streamed. The header and the file's length are checked on
/// opening.
pub struct NpyF32Reader {
    path: PathBuf,
    file: std::io::BufReader<std::fs::File>,
    header: NpyHeader,
    rows_left: usize,
}

impl NpyF32Reader {
    pub fn open(path: &Path, cols: usize) -> Result<NpyF32Reader> {
        use std::io::{Read, Seek, SeekFrom};
        let mut file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let len = file.metadata().map_err(|e| Error::io(path, e))?.len();
        let mut head = Vec::new();
        (&mut file)
            .take(MAX_HEADER_BYTES as u64 + 12)
            .read_to_end(&mut head)
            .map_err(|e| Error::io(path, e))?;
        let header = parse_npy_header_f32(path, &head, cols).map_err(|e| {
            if head.len() > MAX_HEADER_BYTES && e.to_string().contains("ends inside") {
                Error::at_byte(path, 8, format!("the .npy header is longer than {MAX_HEADER_BYTES} bytes"))
            } else {
                e
            }
        })?;
        check_data_length(path, &header, len - header.data_offset)?;
        file.seek(SeekFrom::Start(header.data_offset)).map_err(|e| Error::io(path, e))?;
        Ok(NpyF32Reader {
            path: path.to_path_buf(),
            file: std::io::BufReader::with_capacity(1 << 20, file),
            header,
            rows_left: header.rows,
        })
    }

    pub fn header(&self) -> &NpyHeader {
        &self.header
    }

    /// Reads the next (up to) `max_rows` rows into `out` (replacing what it held); returns the
    /// number of rows read, 0 at the end.
    pub fn read_rows(&mut self, max_rows: usize, out: &mut Vec<f32>) -> Result<usize> {
        use std::io::Read;
        let n = max_rows.min(self.rows_left);
        // Every value is overwritten below: only a longer buffer's new tail is zeroed.
        out.truncate(n * self.header.cols);
        out.resize(n * self.header.cols, 0.0);
        self.file.read_exact(bytemuck::cast_slice_mut(out)).map_err(|e| Error::io(&self.path, e))?;
        if cfg!(target_endian = "big") {
            out.iter_mut().for_each(|v| *v = f32::from_bits(u32::from_le(v.to_bits())));
        }
        self.rows_left -= n;
        Ok(n)
    }
}

/// Writes a `.npy` array of a shape known in advance, a block of values at a time, atomically
/// (see [`crate::atomic::AtomicFile`]): [`NpyWriter::finish`] checks that every value came and
/// puts the file in place; dropping the writer before that leaves no file behind.
pub struct NpyWriter {
    file: crate::atomic::AtomicFile,
    bytes_left: u64,
    elem: usize,
}

impl NpyWriter {
    /// `descr` is `<f4`, `<u4` or `|u1`.
    pub fn create(path: &Path, descr: &str, shape: &[usize]) -> Result<NpyWriter> {
        let elem = match descr {
            "<f4" | "<u4" => 4,
            "|u1" => 1,
            _ => return Err(Error::in_file(path, format!("cannot write .npy dtype {descr}"))),
        };
        let mut file = crate::atomic::AtomicFile::create(path)?;
        file.write_all(&npy_bytes(descr, shape, &[]))?;
        let bytes_left = shape.iter().product::<usize>() as u64 * elem as u64;
        Ok(NpyWriter { file, bytes_left, elem })
    }

    fn put(&mut self, raw: &[u8]) -> Result<()> {
        if raw.len() as u64 > self.bytes_left {
            return Err(Error::in_file(self.file.path(), "more values than the array's shape holds"));
        }
        self.bytes_left -= raw.len() as u64;
        self.file.write_all(raw)
    }

    /// 32-bit values, little-endian (as they are in memory on a little-endian host).
    fn put_words(&mut self, words: &[u32]) -> Result<()> {
        debug_assert_eq!(self.elem, 4);
        if cfg!(target_endian = "little") {
            return self.put(bytemuck::cast_slice(words));
        }
        for c in words.chunks(1 << 16) {
            self.put(&c.iter().flat_map(|w| w.to_le_bytes()).collect::<Vec<u8>>())?;
        }
        Ok(())
    }

    pub fn write_f32(&mut self, v: &[f32]) -> Result<()> {
        self.put_words(bytemuck::cast_slice(v))
    }

    pub fn write_u32(&mut self, v: &[u32]) -> Result<()> {
        self.put_words(v)
    }

    pub fn write_u8(&mut self, v: &[u8]) -> Result<()> {
        debug_assert_eq!(self.elem, 1);
        self.put(v)
    }

    /// Flushes the file and renames it into place.
    pub fn finish(self) -> Result<()> {
        if self.bytes_left != 0 {
            return Err(Error::in_file(
                self.file.path(),
                format!("{} bytes of the array were never written", self.bytes_left),
            ));
        }
        self.file.commit()
    }
}

/// The bytes of a `.npy` file (format 1.0) with the given dtype, shape and raw little-endian data.
pub fn npy_bytes(descr: &str, shape: &[usize], data: &[u8]) -> Vec<u8> {
    let shape_s = match shape {
        [n] => format!("({n},)"),
        s => format!("({})", s.iter().map(|d| d.to_string()).collect::<Vec<_>>().join(", ")),
    };
    let mut header = format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_s}, }}");
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let mut out = Vec::with_capacity(10 + header.len() + data.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&[1, 0]);
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(data);
    out
}

pub fn write_npy_f32(path: &Path, shape: &[usize], data: &[f32]) -> Result<()> {
    let mut w = NpyWriter::create(path, "<f4", shape)?;
    w.write_f32(data)?;
    w.finish()
}

pub fn write_npy_u32(path: &Path, shape: &[usize], data: &[u32]) -> Result<()> {
    let mut w = NpyWriter::create(path, "<u4", shape)?;
    w.write_u32(data)?;
    w.finish()
}

pub fn write_npy_u8(path: &Path, shape: &[usize], data: &[u8]) -> Result<()> {
    let mut w = NpyWriter::create(path, "|u1", shape)?;
    w.write_u8(data)?;
    w.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors() {
        let data: Vec<f32> = (0..16).map(|i| i as f32).collect();
        let raw: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
        let b = npy_bytes("<f4", &[2, 8], &raw);
        assert_eq!(b.len() % 64, 0);
        let p = Path::new("r.npy");
        let a = parse_npy_f32(p, &b, 8).unwrap();
        assert_eq!((a.rows, a.cols), (2, 8));
        assert_eq!(a.data, data);
        assert!(parse_npy_f32(p, &b, 3).unwrap_err().to_string().contains("expected (N, 3)"));
        assert!(parse_npy_f32(p, &b[..b.len() - 4], 8)
            .unwrap_err()
            .to_string()
            .contains("needs 64 data bytes"));
        let f8 = npy_bytes("<f8", &[2, 8], &raw);
        assert!(parse_npy_f32(p, &f8, 8).unwrap_err().to_string().contains("float32"));
        let huge = npy_bytes("<f4", &[usize::MAX / 2, 8], &[]);
        assert!(parse_npy_f32(p, &huge, 8).unwrap_err().to_string().contains("too large"));
        assert!(parse_npy_f32(p, b"\x93NUMPY\x01\x00\xff\xff", 8).is_err());
    }

    #[test]
    fn streamed_write_and_read_match_whole_file_ones() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.npy");
        let data: Vec<f32> = (0..7 * 8).map(|i| i as f32 * 0.5 - 3.0).collect();
        let mut w = NpyWriter::create(&p, "<f4", &[7, 8]).unwrap();
        w.write_f32(&data[..24]).unwrap();
        w.write_f32(&data[24..]).unwrap();
        assert!(w.write_f32(&[1.0]).is_err(), "more values than the shape holds");
        w.finish().unwrap();
        assert_eq!(read_npy_f32(&p, 8).unwrap().data, data);
        let mut r = NpyF32Reader::open(&p, 8).unwrap();
        assert_eq!(r.header().rows, 7);
        let (mut got, mut block) = (Vec::new(), Vec::new());
        loop {
            let n = r.read_rows(3, &mut block).unwrap();
            if n == 0 {
                break;
            }
            assert_eq!(block.len(), 8 * n);
            got.extend_from_slice(&block);
        }
        assert_eq!(got, data);

        // A truncated file is refused on opening, at the byte where the data stops.
        let bytes = std::fs::read(&p).unwrap();
        let t = dir.path().join("t.npy");
        std::fs::write(&t, &bytes[..bytes.len() - 5]).unwrap();
        let e = NpyF32Reader::open(&t, 8).err().unwrap().to_string();
        assert!(e.contains("needs 224 data bytes, the file has 219"), "{e}");
        assert!(NpyF32Reader::open(&t, 3).err().unwrap().to_string().contains("expected (N, 3)"));

        // A writer that is dropped or finished short leaves no file.
        let q = dir.path().join("q.npy");
        let mut w = NpyWriter::create(&q, "<u4", &[4, 2]).unwrap();
        w.write_u32(&[1, 2, 3]).unwrap();
        assert!(w.finish().unwrap_err().to_string().contains("20 bytes of the array were never written"));
        drop(NpyWriter::create(&q, "|u1", &[4]).unwrap());
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 2, "{names:?}");
    }
}
