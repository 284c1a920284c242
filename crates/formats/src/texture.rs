//! Material textures: an image file decoded once when a scene loads, sampled at a hit's
//! texture coordinates.
//!
//! Texture coordinates follow glTF's convention: (0, 0) is the image's top-left corner, `u`
//! grows to the right and `v` downwards; outside [0, 1] the image repeats. Sampling is bilinear
//! between the four nearest texel centres. 8-bit images (PNG, JPEG, TGA) are taken as sRGB and
//! turned into linear values, as glTF's base colour textures are; float images (OpenEXR) are
//! taken as linear.

use crate::{Error, Result};
use coray_geom::Vec3;
use std::path::Path;

/// The largest side of a texture the reader accepts.
pub const MAX_TEXTURE_SIDE: u32 = 16384;
/// The most bytes decoding one texture may allocate.
pub const MAX_TEXTURE_BYTES: u64 = 1 << 30;

enum Texels {
    /// sRGB-encoded bytes, three per texel, rows top to bottom.
    Srgb8(Vec<u8>),
    /// Linear values, three per texel.
    Linear(Vec<f32>),
}

/// A decoded texture.
pub struct Texture {
    width: u32,
    height: u32,
    texels: Texels,
}

impl std::fmt::Debug for Texture {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Texture").field("width", &self.width).field("height", &self.height).finish()
    }
}

/// sRGB's transfer function, decoded: the linear value of each 8-bit code.
fn srgb_table() -> &'static [f32; 256] {
    static TABLE: std::sync::OnceLock<[f32; 256]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        std::array::from_fn(|i| {
            let c = i as f32 / 255.0;
            if c <= 0.04045 {
                c / 12.92
            } else {
                ((c + 0.055) / 1.055).powf(2.4)
            }
        })
    })
}

/// Whether an image file's header reads and describes a texture [`Texture::read`] accepts: at
/// most [`MAX_TEXTURE_SIDE`] a side and [`MAX_TEXTURE_BYTES`] decoded.
pub fn within_limits(bytes: &[u8]) -> bool {
    image::ImageReader::new(std::io::Cursor::new(bytes))
        .with_guessed_format()
        .is_ok_and(decodes_within_limits)
}

/// [`within_limits`] of an image file, reading only its header.
pub fn file_within_limits(path: &Path) -> bool {
    image::ImageReader::open(path).and_then(|r| r.with_guessed_format()).is_ok_and(decodes_within_limits)
}

fn decodes_within_limits<R: std::io::BufRead + std::io::Seek>(reader: image::ImageReader<R>) -> bool {
    use image::ImageDecoder;
    let Ok(decoder) = reader.into_decoder() else { return false };
    let (w, h) = decoder.dimensions();
    w > 0
        && h > 0
        && w <= MAX_TEXTURE_SIDE
        && h <= MAX_TEXTURE_SIDE
        && decoder.total_bytes() <= MAX_TEXTURE_BYTES
}

impl Texture {
    /// Reads and decodes an image file (by its content: PNG, JPEG, TGA or OpenEXR), refusing
    /// sides above [`MAX_TEXTURE_SIDE`] and decodes above [`MAX_TEXTURE_BYTES`].
    pub fn read(path: &Path) -> Result<Texture> {
        let err = |what: String| Error::in_file(path, what);
        let mut reader = image::ImageReader::open(path)
            .map_err(|e| Error::io(path, e))?
            .with_guessed_format()
            .map_err(|e| Error::io(path, e))?;
        let mut limits = image::Limits::default();
        limits.max_alloc = Some(MAX_TEXTURE_BYTES);
        limits.max_image_width = Some(MAX_TEXTURE_SIDE);
        limits.max_image_height = Some(MAX_TEXTURE_SIDE);
        reader.limits(limits);
        let img = reader.decode().map_err(|e| err(format!("the texture does not decode: {e}")))?;
        let (width, height) = (img.width(), img.height());
        if width == 0 || height == 0 {
            return Err(err("the texture has no pixels".into()));
        }
        // The decoded buffer is kept as it is where it is already RGB (no copy), else converted
        // once (the decoded image is dropped as soon as the conversion is made).
        let texels = match img {
            image::DynamicImage::ImageRgb8(b) => Texels::Srgb8(b.into_raw()),
            image::DynamicImage::ImageRgb32F(b) => Texels::Linear(b.into_raw()),
            img if matches!(img.color(), image::ColorType::Rgba32F) => {
                Texels::Linear(img.into_rgb32f().into_raw())
            }
            img => Texels::Srgb8(img.into_rgb8().into_raw()),
        };
        let texels = match texels {
            Texels::Linear(mut v) => {
                v.iter_mut().filter(|c| !c.is_finite()).for_each(|c| *c = 0.0);
                Texels::Linear(v)
            }
            t => t,
        };
        Ok(Texture { width, height, texels })
    }

    /// A texture of linear texels, `width` by `height`, rows top to bottom.
    pub fn from_linear(width: u32, height: u32, texels: Vec<[f32; 3]>) -> Texture {
        assert!(width > 0 && height > 0 && texels.len() == width as usize * height as usize);
        Texture { width, height, texels: Texels::Linear(texels.into_iter().flatten().collect()) }
    }

    pub fn width(&self) -> u32 {
        self.width
    }

    /// Bytes of the texels as held.
    pub fn bytes(&self) -> u64 {
        match &self.texels {
            Texels::Srgb8(t) => t.len() as u64,
            Texels::Linear(t) => 4 * t.len() as u64,
        }
    }

    /// The CRC-32 of the texels as held (a render's fingerprint includes it).
    pub fn checksum(&self) -> u32 {
        match &self.texels {
            Texels::Srgb8(t) => crc32fast::hash(t),
            Texels::Linear(t) => crc32fast::hash(bytemuck::cast_slice(t)),
        }
    }

    pub fn height(&self) -> u32 {
        self.height
    }

    /// The linear value of the texel in column `x`, row `y`.
    pub fn texel(&self, x: u32, y: u32) -> Vec3 {
        let i = 3 * (y as usize * self.width as usize + x as usize);
        match &self.texels {
            Texels::Srgb8(t) => {
                let lut = srgb_table();
                Vec3::new(lut[t[i] as usize], lut[t[i + 1] as usize], lut[t[i + 2] as usize])
            }
            Texels::Linear(t) => Vec3::new(t[i], t[i + 1], t[i + 2]),
        }
    }

    /// The texture at `(u, v)`: bilinear between the four nearest texel centres, repeating.
    pub fn sample(&self, u: f32, v: f32) -> Vec3 {
        let (w, h) = (self.width, self.height);
        let x = u * w as f32 - 0.5;
        let y = v * h as f32 - 0.5;
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = (x - x0, y - y0);
        // Saturating casts (NaN becomes 0), then wrapped into the image.
        let wrap = |i: f32, n: u32| (i as i64).rem_euclid(n as i64) as u32;
        let (xa, xb) = (wrap(x0, w), wrap(x0 + 1.0, w));
        let (ya, yb) = (wrap(y0, h), wrap(y0 + 1.0, h));
        let (fx, fy) = if fx.is_finite() && fy.is_finite() { (fx, fy) } else { (0.0, 0.0) };
        let top = self.texel(xa, ya) * (1.0 - fx) + self.texel(xb, ya) * fx;
        let bottom = self.texel(xa, yb) * (1.0 - fx) + self.texel(xb, yb) * fx;
        top * (1.0 - fy) + bottom * fy
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bilinear_between_texel_centres_and_repeating() {
        let t = Texture::from_linear(2, 1, vec![[0.0, 0.0, 0.0], [1.0, 0.5, 0.25]]);
        // At texel centres: the texels.
        assert_eq!(t.sample(0.25, 0.5), Vec3::ZERO);
        assert_eq!(t.sample(0.75, 0.5), Vec3::new(1.0, 0.5, 0.25));
        // Halfway between them, and across the wrap (u = 0 is halfway between texel 1 and 0).
        assert_eq!(t.sample(0.5, 0.5), Vec3::new(0.5, 0.25, 0.125));
        assert_eq!(t.sample(0.0, 0.5), Vec3::new(0.5, 0.25, 0.125));
        assert_eq!(t.sample(1.75, -3.5), t.sample(0.75, 0.5));
        // Nothing makes it read outside the image.
        for (u, v) in [(f32::NAN, 0.0), (f32::INFINITY, 1.0), (-1e30, 1e30), (0.0, f32::NEG_INFINITY)] {
            assert!(t.sample(u, v).is_finite());
        }
    }

    #[test]
    fn png_texels_are_srgb_decoded_and_bad_files_named() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.png");
        image::RgbImage::from_raw(2, 1, vec![0, 128, 255, 255, 255, 255]).unwrap().save(&p).unwrap();
        let t = Texture::read(&p).unwrap();
        assert_eq!((t.width(), t.height()), (2, 1));
        let c = t.texel(0, 0);
        assert_eq!(c.x, 0.0);
        assert!((c.y - 0.2158605).abs() < 1e-6, "{c:?}");
        assert_eq!(c.z, 1.0);
        std::fs::write(&p, b"\x89PNG\r\n\x1a\nnot really").unwrap();
        let e = Texture::read(&p).unwrap_err().to_string();
        assert!(e.contains("t.png") && e.contains("does not decode"), "{e}");
    }
}
