//! The `.hdfb` float framebuffer (thesis appendix C.5; the header is ours).
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | magic `HDFB` |
//! | 4 | 4 | version `1`, u32 LE |
//! | 8 | 4 | width, u32 LE |
//! | 12 | 4 | height, u32 LE |
//! | 16 | 4 | channels (3 = RGB), u32 LE |
//! | 20 | 4·w·h·c | pixels, f32 LE, rows top to bottom, channels interleaved |

use crate::{Error, Result};
use std::path::Path;

pub const HDFB_MAGIC: &[u8; 4] = b"HDFB";
pub const HDFB_VERSION: u32 = 1;
pub const HDFB_HEADER_BYTES: usize = 20;
/// The largest image the reader accepts, in pixels.
pub const MAX_HDFB_PIXELS: u64 = 1 << 30;

/// A float image, RGB or with another channel count, rows top to bottom.
#[derive(Clone, Debug, PartialEq)]
pub struct FloatImage {
    pub width: u32,
    pub height: u32,
    pub channels: u32,
    pub data: Vec<f32>,
}

impl FloatImage {
    pub fn new(width: u32, height: u32, channels: u32) -> FloatImage {
        FloatImage { width, height, channels, data: vec![0.0; (width * height * channels) as usize] }
    }

    pub fn pixel(&self, x: u32, y: u32) -> &[f32] {
        let i = ((y * self.width + x) * self.channels) as usize;
        &self.data[i..i + self.channels as usize]
    }
}

pub fn hdfb_to_bytes(img: &FloatImage) -> Vec<u8> {
    let mut out = Vec::with_capacity(HDFB_HEADER_BYTES + 4 * img.data.len());
    out.extend_from_slice(HDFB_MAGIC);
    for w in [HDFB_VERSION, img.width, img.height, img.channels] {
        out.extend_from_slice(&w.to_le_bytes());
    }
    for v in &img.data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

pub fn write_hdfb(path: &Path, img: &FloatImage) -> Result<()> {
    crate::atomic::write_bytes_atomic(path, &hdfb_to_bytes(img))
}

pub fn parse_hdfb(path: &Path, b: &[u8]) -> Result<FloatImage> {
    if b.len() < HDFB_HEADER_BYTES {
        return Err(Error::at_byte(path, b.len() as u64, "file ends inside the 20-byte .hdfb header"));
    }
    if &b[0..4] != HDFB_MAGIC {
        return Err(Error::at_byte(path, 0, "not an .hdfb framebuffer (expected the magic bytes HDFB)"));
    }
    let w = |o: usize| u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]);
    if w(4) != HDFB_VERSION {
        return Err(Error::at_byte(path, 4, format!(".hdfb version {}; this build reads version 1", w(4))));
    }
    let (width, height, channels) = (w(8), w(12), w(16));
    if width == 0 || height == 0 || (width as u64 * height as u64) > MAX_HDFB_PIXELS {
        return Err(Error::at_byte(path, 8, format!("image size {width}x{height} is empty or too large")));
    }
    if !(1..=4).contains(&channels) {
        return Err(Error::at_byte(path, 16, format!("{channels} channels: expected 1 to 4")));
    }
    let n = width as u64 * height as u64 * channels as u64;
    let want = HDFB_HEADER_BYTES as u64 + 4 * n;
    if b.len() as u64 != want {
        return Err(Error::at_byte(
            path,
            (b.len() as u64).min(want),
            format!("{width}x{height}x{channels} needs {want} bytes, the file has {}", b.len()),
        ));
    }
    let data = b[HDFB_HEADER_BYTES..]
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect();
    Ok(FloatImage { width, height, channels, data })
}

pub fn read_hdfb(path: &Path) -> Result<FloatImage> {
    let b = crate::error::read_limited(path, HDFB_HEADER_BYTES as u64 + 16 * MAX_HDFB_PIXELS)?;
    parse_hdfb(path, &b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors() {
        let mut img = FloatImage::new(3, 2, 3);
        img.data[4] = 2.5;
        let b = hdfb_to_bytes(&img);
        let p = Path::new("x.hdfb");
        assert_eq!(parse_hdfb(p, &b).unwrap(), img);
        assert!(parse_hdfb(p, &b[..b.len() - 1]).unwrap_err().to_string().contains("needs 92 bytes"));
        assert!(parse_hdfb(p, b"HDF").is_err());
        let mut big = b.clone();
        big[8..12].copy_from_slice(&u32::MAX.to_le_bytes());
        big[12..16].copy_from_slice(&u32::MAX.to_le_bytes());
        assert!(parse_hdfb(p, &big).unwrap_err().to_string().contains("too large"));
    }
}
