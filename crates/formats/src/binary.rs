//! Opening coray's own binary files (mesh blobs, stored BVHs): a header that starts with eight
//! magic bytes and a u32 LE version at offset 8, read through a read-only memory map.

use crate::{Error, Result};
use std::path::Path;

/// What a binary file's header must hold.
pub struct Header<'a> {
    /// The header's size in bytes; a shorter file is an error.
    pub bytes: usize,
    /// The magic bytes at offset 0.
    pub magic: &'a [u8; 8],
    /// The oldest and newest versions (u32 LE at offset 8) this build reads.
    pub versions: std::ops::RangeInclusive<u32>,
    /// The file kind in the magic error: "not a coray {what} (...)".
    pub what: &'a str,
    /// The file kind in the size and version errors: "{short} header", "{short} version".
    pub short: &'a str,
}

impl<'a> Header<'a> {
    /// A header of one version.
    pub const fn new(bytes: usize, magic: &'a [u8; 8], version: u32, what: &'a str, short: &'a str) -> Self {
        Header { bytes, magic, versions: version..=version, what, short }
    }
}

/// Maps the file at `path` read-only and checks its size against the header's, its magic
/// bytes and its version; every mismatch is an error naming the file and the byte.
pub fn map(path: &Path, header: &Header) -> Result<memmap2::Mmap> {
    let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let len = file.metadata().map_err(|e| Error::io(path, e))?.len();
    if len < header.bytes as u64 {
        return Err(Error::at_byte(
            path,
            len,
            format!("file ends after {len} bytes, inside the {}-byte {} header", header.bytes, header.short),
        ));
    }
    // SAFETY: the map is read-only; coray never writes these files in place (it writes a
    // temporary file and renames it), so the mapped file does not change under us unless another
    // program truncates it, which the OS reports as a bus error rather than undefined data.
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(|e| Error::io(path, e))?;
    if map.len() < header.bytes || &map[0..8] != header.magic {
        let magic = String::from_utf8_lossy(header.magic);
        return Err(Error::at_byte(
            path,
            0,
            format!("not a coray {} (expected the magic bytes {magic})", header.what),
        ));
    }
    let version = u32::from_le_bytes([map[8], map[9], map[10], map[11]]);
    if !header.versions.contains(&version) {
        let (lo, hi) = (header.versions.start(), header.versions.end());
        let reads = if lo == hi { format!("version {hi}") } else { format!("versions {lo} to {hi}") };
        return Err(Error::at_byte(
            path,
            8,
            format!("{} version {version}; this build reads {reads}", header.short),
        ));
    }
    Ok(map)
}
