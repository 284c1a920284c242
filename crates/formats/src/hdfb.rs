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
//!
//! Version 2 is a fragment: a rectangle of a larger image (`coray render --region`, `--tile`,
//! `--checkpoint`), which `coray merge` assembles. A whole image is still written as version 1.
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 4 | magic `HDFB` |
//! | 4 | 4 | version `2`, u32 LE |
//! | 8 | 4 | the fragment's width, u32 LE |
//! | 12 | 4 | the fragment's height, u32 LE |
//! | 16 | 4 | channels, u32 LE |
//! | 20 | 4 | the whole image's width, u32 LE |
//! | 24 | 4 | the whole image's height, u32 LE |
//! | 28 | 4 | the fragment's left column x0, u32 LE |
//! | 32 | 4 | the fragment's top row y0, u32 LE |
//! | 36 | 8 | fingerprint of the render (scene, view, options), u64 LE |
//! | 44 | 20 | reserved, zero |
//! | 64 | 4·w·h·c | pixels, as in version 1 |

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
    push_pixels(&mut out, &img.data);
    out
}

fn push_pixels(out: &mut Vec<u8>, data: &[f32]) {
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
}

/// The pixels after a `header`-byte header, for an image of `width` x `height` x `channels`
/// (the channel count at byte 16): the file must hold exactly them.
fn parse_pixels(
    path: &Path,
    b: &[u8],
    header: usize,
    width: u32,
    height: u32,
    channels: u32,
) -> Result<Vec<f32>> {
    if !(1..=4).contains(&channels) {
        return Err(Error::at_byte(path, 16, format!("{channels} channels: expected 1 to 4")));
    }
    let want = header as u64 + 4 * width as u64 * height as u64 * channels as u64;
    if b.len() as u64 != want {
        return Err(Error::at_byte(
            path,
            (b.len() as u64).min(want),
            format!("{width}x{height}x{channels} needs {want} bytes, the file has {}", b.len()),
        ));
    }
    Ok(b[header..].chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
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
    let data = parse_pixels(path, b, HDFB_HEADER_BYTES, width, height, channels)?;
    Ok(FloatImage { width, height, channels, data })
}

pub fn read_hdfb(path: &Path) -> Result<FloatImage> {
    let b = crate::error::read_limited(path, HDFB_HEADER_BYTES as u64 + 16 * MAX_HDFB_PIXELS)?;
    if b.len() >= 8 && &b[0..4] == HDFB_MAGIC && b[4..8] == 2u32.to_le_bytes() {
        return Err(Error::at_byte(
            path,
            4,
            "an .hdfb fragment (version 2, a part of an image): assemble the parts with `coray merge`",
        ));
    }
    parse_hdfb(path, &b)
}

/// The fragment version of `.hdfb`.
pub const FRAGMENT_VERSION: u32 = 2;
pub const FRAGMENT_HEADER_BYTES: usize = 64;

/// A rectangle of a larger image: its pixels, where it lies in the whole image, and the
/// fingerprint of the render it belongs to.
#[derive(Clone, Debug, PartialEq)]
pub struct Fragment {
    pub image: FloatImage,
    /// The whole image's width and height.
    pub full: [u32; 2],
    /// The fragment's top-left pixel in the whole image.
    pub origin: [u32; 2],
    pub fingerprint: u64,
}

impl Fragment {
    /// The pixels it covers: `[x0, y0, x1, y1)`.
    pub fn rect(&self) -> [u32; 4] {
        let [x0, y0] = self.origin;
        [x0, y0, x0 + self.image.width, y0 + self.image.height]
    }
}

pub fn fragment_to_bytes(f: &Fragment) -> Vec<u8> {
    let img = &f.image;
    let mut out = Vec::with_capacity(FRAGMENT_HEADER_BYTES + 4 * img.data.len());
    out.extend_from_slice(HDFB_MAGIC);
    for w in [
        FRAGMENT_VERSION,
        img.width,
        img.height,
        img.channels,
        f.full[0],
        f.full[1],
        f.origin[0],
        f.origin[1],
    ] {
        out.extend_from_slice(&w.to_le_bytes());
    }
    out.extend_from_slice(&f.fingerprint.to_le_bytes());
    out.resize(FRAGMENT_HEADER_BYTES, 0);
    push_pixels(&mut out, &img.data);
    out
}

/// Writes a fragment atomically (a temporary file renamed into place).
pub fn write_fragment(path: &Path, f: &Fragment) -> Result<()> {
    crate::atomic::write_bytes_atomic(path, &fragment_to_bytes(f))
}

pub fn parse_fragment(path: &Path, b: &[u8]) -> Result<Fragment> {
    if b.len() < 8 || &b[0..4] != HDFB_MAGIC {
        return Err(Error::at_byte(path, 0, "not an .hdfb framebuffer (expected the magic bytes HDFB)"));
    }
    let w = |o: usize| u32::from_le_bytes([b[o], b[o + 1], b[o + 2], b[o + 3]]);
    if w(4) != FRAGMENT_VERSION {
        return Err(Error::at_byte(
            path,
            4,
            format!(".hdfb version {}: expected a fragment (version 2, written by --region, --tile or --checkpoint)", w(4)),
        ));
    }
    if b.len() < FRAGMENT_HEADER_BYTES {
        return Err(Error::at_byte(path, b.len() as u64, "file ends inside the 64-byte fragment header"));
    }
    let (width, height, channels, fw, fh, x0, y0) = (w(8), w(12), w(16), w(20), w(24), w(28), w(32));
    if fw == 0 || fh == 0 || (fw as u64 * fh as u64) > MAX_HDFB_PIXELS {
        return Err(Error::at_byte(path, 20, format!("whole image size {fw}x{fh} is empty or too large")));
    }
    if width == 0
        || height == 0
        || x0 as u64 + width as u64 > fw as u64
        || y0 as u64 + height as u64 > fh as u64
    {
        return Err(Error::at_byte(
            path,
            8,
            format!("fragment {width}x{height} at ({x0}, {y0}) does not lie inside the {fw}x{fh} image"),
        ));
    }
    if b[44..FRAGMENT_HEADER_BYTES].iter().any(|&x| x != 0) {
        return Err(Error::at_byte(path, 44, "reserved header bytes 44..64 are not zero"));
    }
    let data = parse_pixels(path, b, FRAGMENT_HEADER_BYTES, width, height, channels)?;
    let fingerprint = u64::from_le_bytes(b[36..44].try_into().expect("8 bytes"));
    Ok(Fragment {
        image: FloatImage { width, height, channels, data },
        full: [fw, fh],
        origin: [x0, y0],
        fingerprint,
    })
}

pub fn read_fragment(path: &Path) -> Result<Fragment> {
    let b = crate::error::read_limited(path, FRAGMENT_HEADER_BYTES as u64 + 16 * MAX_HDFB_PIXELS)?;
    parse_fragment(path, &b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fragments_round_trip_and_are_checked() {
        let p = Path::new("f.hdfb");
        let f = Fragment {
            image: FloatImage { width: 2, height: 1, channels: 3, data: vec![1.0, 2.0, 3.0, 4.0, 5.0, 6.0] },
            full: [4, 3],
            origin: [2, 2],
            fingerprint: 0x0123_4567_89ab_cdef,
        };
        let b = fragment_to_bytes(&f);
        assert_eq!(parse_fragment(p, &b).unwrap(), f);
        assert_eq!(f.rect(), [2, 2, 4, 3]);
        // A whole image is not a fragment, and a fragment is not a whole image.
        let whole = hdfb_to_bytes(&f.image);
        assert!(parse_fragment(p, &whole).unwrap_err().to_string().contains("expected a fragment"));
        let mut out = b.clone();
        out[28] = 3; // x0 = 3: 3 + 2 > 4
        assert!(parse_fragment(p, &out).unwrap_err().to_string().contains("does not lie inside"));
        assert!(parse_fragment(p, &b[..b.len() - 1]).unwrap_err().to_string().contains("needs"));
        assert!(parse_fragment(p, &b[..40]).unwrap_err().to_string().contains("64-byte"));
    }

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
