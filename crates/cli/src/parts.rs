//! Renders in parts, for render farms and for surviving a kill: `coray render --region` and
//! `--tile I/N` write one part of the image as an `.hdfb` fragment (version 2: where it lies in
//! the whole image, and the render's fingerprint), `coray merge` assembles fragments, and
//! `--checkpoint DIR` keeps each finished tile as a fragment so that the same command, run
//! again after a crash, renders only what is missing. Every part is the single render's
//! pixels bit for bit (`coray_render::direct::render_region`).

use anyhow::{bail, Context, Result};
use coray_formats::hdfb::{read_fragment, write_fragment, FloatImage, Fragment};
use coray_render::direct::Rect;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// The side of a checkpoint's tiles: 64 pixels (about 130 files for 800x600; each a few
/// hundredths of a second of a 2-core render, so a kill loses little).
pub const CHECKPOINT_TILE: u32 = 64;

/// `X0,Y0,X1,Y1` (pixels `[x0, x1) x [y0, y1)`).
pub fn parse_region(s: &str) -> std::result::Result<Rect, String> {
    let v: Vec<u32> = s
        .split(',')
        .map(|p| p.trim().parse::<u32>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|_| format!("\"{s}\": expected X0,Y0,X1,Y1, four whole numbers"))?;
    match v[..] {
        [x0, y0, x1, y1] if x0 < x1 && y0 < y1 => Ok([x0, y0, x1, y1]),
        [_, _, _, _] => Err(format!("\"{s}\": expected X0 < X1 and Y0 < Y1")),
        _ => Err(format!("\"{s}\": expected X0,Y0,X1,Y1, four whole numbers")),
    }
}

/// `I/N`: part I (from 0) of N.
pub fn parse_tile(s: &str) -> std::result::Result<(u32, u32), String> {
    let (i, n) = s.split_once('/').ok_or_else(|| format!("\"{s}\": expected I/N, such as 0/4"))?;
    let (i, n) = (i.trim().parse::<u32>(), n.trim().parse::<u32>());
    match (i, n) {
        (Ok(i), Ok(n)) if n > 0 && i < n => Ok((i, n)),
        (Ok(_), Ok(_)) => Err(format!("\"{s}\": expected 0 <= I < N")),
        _ => Err(format!("\"{s}\": expected I/N, two whole numbers")),
    }
}

/// Part `i` of `n` of a `width` x `height` image: a band of whole rows of `tile`-pixel tiles
/// (the bands differ by at most one row of tiles).
pub fn tile_region(i: u32, n: u32, width: u32, height: u32, tile: u32) -> Result<Rect> {
    let rows = height.div_ceil(tile);
    if n > rows {
        bail!("--tile {i}/{n}: the image has {rows} rows of {tile}-pixel tiles, fewer than {n} parts");
    }
    let (a, b) = (i as u64 * rows as u64 / n as u64, (i as u64 + 1) * rows as u64 / n as u64);
    Ok([0, (a as u32 * tile).min(height), width, (b as u32 * tile).min(height)])
}

/// Checks that `region` lies in the image.
pub fn check_region(region: Rect, width: u32, height: u32) -> Result<()> {
    let [_, _, x1, y1] = region;
    if x1 > width || y1 > height {
        bail!("--region {region:?}: the image is {width}x{height}; the region must lie inside it");
    }
    Ok(())
}

/// A checkpoint folder: the fragments of the tiles already rendered, checked against the
/// render at hand.
pub struct Checkpoint {
    dir: PathBuf,
    pub done: std::collections::HashMap<Rect, Fragment>,
    fingerprint: u64,
    full: [u32; 2],
    /// The first error writing a tile (reported after the render).
    error: Mutex<Option<anyhow::Error>>,
}

fn tile_file(dir: &Path, r: Rect) -> PathBuf {
    dir.join(format!("tile-{}-{}.hdfb", r[0], r[1]))
}

impl Checkpoint {
    /// Opens (or creates) `dir` for the render with this fingerprint and size whose tiles are
    /// `tiles`: every tile file there must belong to this render (refused otherwise, with the
    /// file named), and unreadable ones (a kill while writing leaves only a temporary file, never a
    /// half-written tile) are refused too.
    pub fn open(dir: &Path, fingerprint: u64, full: [u32; 2], tiles: &[Rect]) -> Result<Checkpoint> {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("creating the checkpoint folder {}", dir.display()))?;
        let mut done = std::collections::HashMap::new();
        for &t in tiles {
            let path = tile_file(dir, t);
            if !path.exists() {
                continue;
            }
            let f = read_fragment(&path)?;
            if f.fingerprint != fingerprint {
                bail!(
                    "{}: this checkpoint holds tiles of another render (fingerprint {:016x}, this render's is {fingerprint:016x}: another scene, view or options); remove the folder or name another",
                    path.display(),
                    f.fingerprint
                );
            }
            if f.full != full || f.rect() != t {
                bail!(
                    "{}: holds pixels {:?} of a {}x{} image, not the tile {t:?} of this {}x{} render",
                    path.display(),
                    f.rect(),
                    f.full[0],
                    f.full[1],
                    full[0],
                    full[1]
                );
            }
            done.insert(t, f);
        }
        Ok(Checkpoint { dir: dir.to_path_buf(), done, fingerprint, full, error: Mutex::new(None) })
    }

    /// Keeps a finished tile (written atomically: a temporary file renamed into place).
    pub fn keep(&self, rect: Rect, px: &[coray_geom::Vec3]) {
        let f = Fragment {
            image: FloatImage {
                width: rect[2] - rect[0],
                height: rect[3] - rect[1],
                channels: 3,
                data: px.iter().flat_map(|c| c.to_array()).collect(),
            },
            full: self.full,
            origin: [rect[0], rect[1]],
            fingerprint: self.fingerprint,
        };
        if let Err(e) = write_fragment(&tile_file(&self.dir, rect), &f) {
            let mut slot = self.error.lock().unwrap_or_else(|p| p.into_inner());
            slot.get_or_insert(anyhow::Error::new(e).context("keeping a finished tile in the checkpoint"));
        }
    }

    /// The first error keeping a tile, if any.
    pub fn finish(&self) -> Result<()> {
        match self.error.lock().unwrap_or_else(|p| p.into_inner()).take() {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    /// Copies the tiles the checkpoint held into `image`, the render of `region`.
    pub fn fill(&self, image: &mut FloatImage, region: Rect) {
        for f in self.done.values() {
            paste(image, [region[0], region[1]], f);
        }
    }
}

/// Copies fragment `f` into `image`, whose top-left pixel is `origin` of the whole image.
fn paste(image: &mut FloatImage, origin: [u32; 2], f: &Fragment) {
    let c = f.image.channels as usize;
    let fw = f.image.width as usize;
    for y in 0..f.image.height as usize {
        let (ix, iy) = (f.origin[0] - origin[0], f.origin[1] - origin[1] + y as u32);
        let o = (iy as usize * image.width as usize + ix as usize) * c;
        image.data[o..o + fw * c].copy_from_slice(&f.image.data[y * fw * c..(y + 1) * fw * c]);
    }
}

/// `coray merge`: the whole image from fragments of one render, refusing fragments of
/// different renders, overlapping ones and missing parts.
pub fn merge(files: &[PathBuf]) -> Result<FloatImage> {
    let Some(first_file) = files.first() else { bail!("merge needs at least one fragment") };
    let frags: Vec<Fragment> =
        files.iter().map(|p| read_fragment(p)).collect::<coray_formats::Result<_>>()?;
    let first = &frags[0];
    for (p, f) in files.iter().zip(&frags).skip(1) {
        if f.fingerprint != first.fingerprint {
            bail!(
                "{}: fingerprint {:016x}, but {} has {:016x}: they are parts of different renders (another scene, view or options)",
                p.display(),
                f.fingerprint,
                first_file.display(),
                first.fingerprint
            );
        }
        if f.full != first.full || f.image.channels != first.image.channels {
            bail!(
                "{}: a part of a {}x{} image of {} channels, but {} is of a {}x{} image of {}",
                p.display(),
                f.full[0],
                f.full[1],
                f.image.channels,
                first_file.display(),
                first.full[0],
                first.full[1],
                first.image.channels
            );
        }
    }
    let [w, h] = first.full;
    // Which fragment covers each pixel (u32::MAX: none).
    let mut owner = vec![u32::MAX; w as usize * h as usize];
    for (k, f) in frags.iter().enumerate() {
        let [x0, y0, x1, y1] = f.rect();
        for y in y0..y1 {
            for x in x0..x1 {
                let o = &mut owner[y as usize * w as usize + x as usize];
                if *o != u32::MAX {
                    bail!(
                        "{} and {} overlap (pixel ({x}, {y}) is in both)",
                        files[*o as usize].display(),
                        files[k].display()
                    );
                }
                *o = k as u32;
            }
        }
    }
    let missing = owner.iter().filter(|&&o| o == u32::MAX).count();
    if missing > 0 {
        let i = owner.iter().position(|&o| o == u32::MAX).expect("counted");
        bail!(
            "{missing} pixels of the {w}x{h} image are in no fragment, the first ({}, {}): a part is missing",
            i % w as usize,
            i / w as usize
        );
    }
    let mut image = FloatImage::new(w, h, first.image.channels);
    for f in &frags {
        paste(&mut image, [0, 0], f);
    }
    Ok(image)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn regions_and_tiles_parse_and_split_the_image() {
        assert_eq!(parse_region("0,8,100,50"), Ok([0, 8, 100, 50]));
        assert!(parse_region("5,0,5,10").unwrap_err().contains("X0 < X1"));
        assert!(parse_region("1,2,3").unwrap_err().contains("four"));
        assert_eq!(parse_tile("2/5"), Ok((2, 5)));
        assert!(parse_tile("5/5").unwrap_err().contains("0 <= I < N"));
        assert!(parse_tile("x").is_err());
        // 100 rows are 7 rows of 16-pixel tiles: three bands of 2, 2 and 3 rows of tiles.
        let bands: Vec<Rect> = (0..3).map(|i| tile_region(i, 3, 64, 100, 16).unwrap()).collect();
        assert_eq!(bands, vec![[0, 0, 64, 32], [0, 32, 64, 64], [0, 64, 64, 100]]);
        assert!(tile_region(0, 8, 64, 100, 16).is_err());
        assert!(check_region([0, 0, 65, 10], 64, 100).is_err());
    }
}
