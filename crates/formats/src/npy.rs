//! NumPy `.npy` arrays (format versions 1 to 3), for the ray-query interface: a 2-D
//! little-endian array in C order. Only what `coray trace` needs: reading `float32` arrays and
//! writing `float32`, `uint32` and `uint8` ones.

use crate::{Error, Result};
use std::path::Path;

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

/// Parses a `.npy` file holding float32 data of shape `(N, cols)`, or `(N,)` when `cols` is 1.
pub fn parse_npy_f32(path: &Path, b: &[u8], cols: usize) -> Result<NpyF32> {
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
    let have = (b.len() - hend) as u64;
    if have != need {
        return Err(Error::at_byte(
            path,
            hend as u64 + have.min(need),
            format!("array shape ({inner}) needs {need} data bytes, the file has {have}"),
        ));
    }
    let data = b[hend..].chunks_exact(4).map(|w| f32::from_le_bytes([w[0], w[1], w[2], w[3]])).collect();
    Ok(NpyF32 { rows: rows as usize, cols, data })
}

pub fn read_npy_f32(path: &Path, cols: usize) -> Result<NpyF32> {
    let b = crate::error::read_limited(path, MAX_NPY_BYTES + 65536)?;
    parse_npy_f32(path, &b, cols)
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
    let raw: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
    crate::atomic::write_bytes_atomic(path, &npy_bytes("<f4", shape, &raw))
}

pub fn write_npy_u32(path: &Path, shape: &[usize], data: &[u32]) -> Result<()> {
    let raw: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
    crate::atomic::write_bytes_atomic(path, &npy_bytes("<u4", shape, &raw))
}

pub fn write_npy_u8(path: &Path, shape: &[usize], data: &[u8]) -> Result<()> {
    crate::atomic::write_bytes_atomic(path, &npy_bytes("|u1", shape, data))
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
}
