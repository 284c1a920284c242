//! Converting float framebuffers to displayable images: the thesis's `fbconv` mapping (find
//! the maximum, scale to `[0, 1]`), and writing TGA, PNG or OpenEXR chosen by extension.

use crate::hdfb::{write_hdfb, FloatImage};
use crate::{Error, Result};
use std::path::Path;

/// How float values map to 8 bits.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ToneMap {
    /// The thesis's mapping: divide by the largest channel value in the image.
    ScaleToMax,
    /// Clamp to `[0, 1]` after multiplying by `exposure`.
    Clamp { exposure: f32 },
}

/// The image formats an output file can have, by extension.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OutputKind {
    Hdfb,
    Png,
    Tga,
    Exr,
}

impl OutputKind {
    pub fn from_path(path: &Path) -> Option<OutputKind> {
        match path.extension()?.to_str()?.to_ascii_lowercase().as_str() {
            "hdfb" => Some(OutputKind::Hdfb),
            "png" => Some(OutputKind::Png),
            "tga" => Some(OutputKind::Tga),
            "exr" => Some(OutputKind::Exr),
            _ => None,
        }
    }
}

/// 8-bit RGB with the given tone mapping (non-finite values map to 0).
pub fn to_rgb8(img: &FloatImage, tm: ToneMap) -> Vec<u8> {
    let c = img.channels as usize;
    let scale = match tm {
        ToneMap::ScaleToMax => {
            let m = img.data.iter().copied().filter(|v| v.is_finite()).fold(0.0f32, f32::max);
            if m > 0.0 {
                1.0 / m
            } else {
                1.0
            }
        }
        ToneMap::Clamp { exposure } => exposure,
    };
    let mut out = Vec::with_capacity(img.width as usize * img.height as usize * 3);
    for px in img.data.chunks_exact(c) {
        for k in 0..3 {
            let v = px[k.min(c - 1)];
            let v = if v.is_finite() { (v * scale).clamp(0.0, 1.0) } else { 0.0 };
            out.push((v * 255.0 + 0.5) as u8);
        }
    }
    out
}

/// Writes a float image to `path` in the format its extension names, atomically.
pub fn write_image(path: &Path, img: &FloatImage, tm: ToneMap) -> Result<()> {
    let kind = OutputKind::from_path(path).ok_or_else(|| {
        Error::in_file(path, "unknown output extension: expected .hdfb, .png, .tga or .exr")
    })?;
    let encode_err = |e: image::ImageError| Error::io(path, std::io::Error::other(e));
    match kind {
        OutputKind::Hdfb => write_hdfb(path, img),
        OutputKind::Png | OutputKind::Tga => {
            let rgb = to_rgb8(img, tm);
            let buf = image::RgbImage::from_raw(img.width, img.height, rgb).expect("buffer size matches");
            let fmt = if kind == OutputKind::Png { image::ImageFormat::Png } else { image::ImageFormat::Tga };
            let mut bytes = Vec::new();
            buf.write_to(&mut std::io::Cursor::new(&mut bytes), fmt).map_err(encode_err)?;
            crate::atomic::write_bytes_atomic(path, &bytes)
        }
        OutputKind::Exr => {
            let c = img.channels as usize;
            let rgb: Vec<f32> =
                img.data.chunks_exact(c).flat_map(|p| [p[0], p[1.min(c - 1)], p[2.min(c - 1)]]).collect();
            let buf = image::Rgb32FImage::from_raw(img.width, img.height, rgb).expect("buffer size matches");
            let mut bytes = Vec::new();
            image::DynamicImage::ImageRgb32F(buf)
                .write_to(&mut std::io::Cursor::new(&mut bytes), image::ImageFormat::OpenExr)
                .map_err(encode_err)?;
            crate::atomic::write_bytes_atomic(path, &bytes)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scale_to_max_maps_brightest_to_white() {
        let img =
            FloatImage { width: 2, height: 1, channels: 3, data: vec![4.0, 2.0, 0.0, 1.0, f32::NAN, -1.0] };
        assert_eq!(to_rgb8(&img, ToneMap::ScaleToMax), vec![255, 128, 0, 64, 0, 0]);
        assert_eq!(to_rgb8(&img, ToneMap::Clamp { exposure: 1.0 }), vec![255, 255, 0, 255, 0, 0]);
    }

    #[test]
    fn writes_every_kind() {
        let dir = tempfile::tempdir().unwrap();
        let img = FloatImage { width: 2, height: 2, channels: 3, data: (0..12).map(|i| i as f32).collect() };
        for ext in ["hdfb", "png", "tga", "exr"] {
            let p = dir.path().join(format!("o.{ext}"));
            write_image(&p, &img, ToneMap::ScaleToMax).unwrap();
            assert!(std::fs::metadata(&p).unwrap().len() > 20);
        }
        let png = image::open(dir.path().join("o.png")).unwrap().to_rgb8();
        assert_eq!(png.get_pixel(1, 1).0, [209, 232, 255]);
        assert!(write_image(&dir.path().join("o.jpg"), &img, ToneMap::ScaleToMax).is_err());
    }
}
