//! The binary instance table (`.instances`, version 1): many placements of a scene's resources
//! in one file that a `<instances source>` element of the scene names, read through a memory
//! map. Ten million instances do not fit the XML reader's limits, and would take minutes to
//! parse; a table of them is read at memory speed.
//!
//! Layout (all little-endian; docs/formats.md has the table):
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 8 | magic `CORAYINS` |
//! | 8 | 4 | version (1) |
//! | 12 | 4 | flags (0) |
//! | 16 | 8 | record count |
//! | 24 | 4 | record size in bytes (52) |
//! | 28 | 4 | CRC-32 of the records |
//! | 32 | 4 | CRC-32 of bytes 0..32 |
//! | 36 | 4 | zero |
//! | 40 | 52 x count | records |
//!
//! A record: the resource's index among the scene file's `<resource>` elements in document
//! order (u32), then the top three rows of its world-from-object matrix, row by row (12 f32).

use crate::atomic::AtomicFile;
use crate::binary::{self, Header};
use crate::{Error, Result};
use std::path::{Path, PathBuf};

pub const INSTANCES_MAGIC: &[u8; 8] = b"CORAYINS";
pub const INSTANCES_VERSION: u32 = 1;
pub const HEADER_BYTES: usize = 40;
pub const RECORD_BYTES: usize = 52;

/// One placement: a resource (by index) and its world-from-object rows.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct InstanceRecord {
    pub resource: u32,
    pub rows: [[f32; 4]; 3],
}

/// An open table: its records read in place from the map.
pub struct InstanceTable {
    path: PathBuf,
    map: memmap2::Mmap,
    count: usize,
}

fn le32(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes(b[at..at + 4].try_into().expect("4 bytes"))
}

fn header_bytes(count: u64, crc: u32) -> [u8; HEADER_BYTES] {
    let mut h = [0u8; HEADER_BYTES];
    h[0..8].copy_from_slice(INSTANCES_MAGIC);
    h[8..12].copy_from_slice(&INSTANCES_VERSION.to_le_bytes());
    h[16..24].copy_from_slice(&count.to_le_bytes());
    h[24..28].copy_from_slice(&(RECORD_BYTES as u32).to_le_bytes());
    h[28..32].copy_from_slice(&crc.to_le_bytes());
    let hcrc = crc32fast::hash(&h[0..32]);
    h[32..36].copy_from_slice(&hcrc.to_le_bytes());
    h
}

fn record_bytes(r: &InstanceRecord) -> [u8; RECORD_BYTES] {
    let mut b = [0u8; RECORD_BYTES];
    b[0..4].copy_from_slice(&r.resource.to_le_bytes());
    for (k, v) in r.rows.iter().flatten().enumerate() {
        b[4 + 4 * k..8 + 4 * k].copy_from_slice(&v.to_le_bytes());
    }
    b
}

impl InstanceTable {
    /// Maps the table and checks its header, its size against the record count and the
    /// records' checksum; each mismatch is an error naming the file and the byte.
    pub fn open(path: &Path) -> Result<InstanceTable> {
        let map = binary::map(
            path,
            &Header::new(
                HEADER_BYTES,
                INSTANCES_MAGIC,
                INSTANCES_VERSION,
                "instance table",
                "instance table",
            ),
        )?;
        let b: &[u8] = &map;
        if crc32fast::hash(&b[0..32]) != le32(b, 32) {
            return Err(Error::at_byte(
                path,
                32,
                "instance table header checksum does not match: the header is damaged",
            ));
        }
        let flags = le32(b, 12);
        if flags != 0 {
            return Err(Error::at_byte(
                path,
                12,
                format!("instance table flags {flags:#x}; version 1 has none (0)"),
            ));
        }
        if le32(b, 36) != 0 {
            return Err(Error::at_byte(path, 36, "bytes 36 to 39 must be zero in version 1"));
        }
        let size = le32(b, 24);
        if size as usize != RECORD_BYTES {
            return Err(Error::at_byte(
                path,
                24,
                format!("record size {size}; version 1 records are {RECORD_BYTES} bytes"),
            ));
        }
        let count = u64::from_le_bytes(b[16..24].try_into().expect("8 bytes"));
        let want = count.checked_mul(RECORD_BYTES as u64).and_then(|n| n.checked_add(HEADER_BYTES as u64));
        if want != Some(b.len() as u64) {
            return Err(Error::at_byte(
                path,
                16,
                format!(
                    "the header counts {count} records ({} bytes with the header), but the file has {} bytes",
                    want.map_or("more than 2^64".to_string(), |w| w.to_string()),
                    b.len()
                ),
            ));
        }
        if crc32fast::hash(&b[HEADER_BYTES..]) != le32(b, 28) {
            return Err(Error::at_byte(
                path,
                HEADER_BYTES as u64,
                "the records' checksum does not match the header's (byte 28): the records are damaged",
            ));
        }
        Ok(InstanceTable { path: path.to_path_buf(), map, count: count as usize })
    }

    pub fn len(&self) -> usize {
        self.count
    }

    pub fn is_empty(&self) -> bool {
        self.count == 0
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The byte at which record `i` starts, for messages.
    pub fn offset(&self, i: usize) -> u64 {
        (HEADER_BYTES + i * RECORD_BYTES) as u64
    }

    /// Record `i` (`i < len()`).
    pub fn record(&self, i: usize) -> InstanceRecord {
        let b = &self.map[HEADER_BYTES + i * RECORD_BYTES..][..RECORD_BYTES];
        let f = |k: usize| f32::from_le_bytes(b[4 + 4 * k..8 + 4 * k].try_into().expect("4 bytes"));
        InstanceRecord {
            resource: le32(b, 0),
            rows: [[f(0), f(1), f(2), f(3)], [f(4), f(5), f(6), f(7)], [f(8), f(9), f(10), f(11)]],
        }
    }
}

/// Writes a table of `count` records, given one by one, atomically: the header goes last,
/// once the records' checksum is known.
pub struct InstanceTableWriter {
    file: AtomicFile,
    count: u64,
    written: u64,
    crc: crc32fast::Hasher,
}

impl InstanceTableWriter {
    pub fn create(path: &Path, count: u64) -> Result<InstanceTableWriter> {
        let mut file = AtomicFile::create(path)?;
        // A placeholder header; `finish` writes the real one over it.
        file.write_all(&[0u8; HEADER_BYTES])?;
        Ok(InstanceTableWriter { file, count, written: 0, crc: crc32fast::Hasher::new() })
    }

    pub fn push(&mut self, r: &InstanceRecord) -> Result<()> {
        if self.written == self.count {
            return Err(Error::in_file(
                self.file.path(),
                format!("more than the {} records announced", self.count),
            ));
        }
        let b = record_bytes(r);
        self.crc.update(&b);
        self.written += 1;
        self.file.write_all(&b)
    }

    /// Writes the header and renames the file into place.
    pub fn finish(mut self) -> Result<()> {
        if self.written != self.count {
            return Err(Error::in_file(
                self.file.path(),
                format!("{} records written of the {} announced", self.written, self.count),
            ));
        }
        let h = header_bytes(self.count, self.crc.clone().finalize());
        self.file.write_at_start(&h)?;
        self.file.commit()
    }
}

/// Writes a whole table.
pub fn write_instance_table(path: &Path, records: &[InstanceRecord]) -> Result<()> {
    let mut w = InstanceTableWriter::create(path, records.len() as u64)?;
    for r in records {
        w.push(r)?;
    }
    w.finish()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(n: u32) -> Vec<InstanceRecord> {
        (0..n)
            .map(|i| InstanceRecord {
                resource: i % 3,
                rows: [[1.0, 0.0, 0.0, i as f32], [0.0, 2.0, 0.0, -0.5], [0.0, 0.0, 1.0, 1e-3 * i as f32]],
            })
            .collect()
    }

    #[test]
    fn round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.instances");
        let recs = sample(1000);
        write_instance_table(&p, &recs).unwrap();
        let t = InstanceTable::open(&p).unwrap();
        assert_eq!(t.len(), 1000);
        assert!((0..1000).all(|i| t.record(i) == recs[i]));
        assert_eq!(std::fs::metadata(&p).unwrap().len(), (HEADER_BYTES + 1000 * RECORD_BYTES) as u64);
    }

    #[test]
    fn damage_is_named_by_byte() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.instances");
        write_instance_table(&p, &sample(10)).unwrap();
        let good = std::fs::read(&p).unwrap();
        type Damage = Box<dyn Fn(&mut Vec<u8>)>;
        let cases: Vec<(Damage, &str)> = vec![
            (Box::new(|b| b[0] = b'X'), "byte 0"),
            (Box::new(|b| b[8] = 2), "byte 8"),
            (Box::new(|b| b[20] ^= 1), "byte 32"),
            (Box::new(|b| b.truncate(b.len() - 1)), "byte 16"),
            (Box::new(|b| b.truncate(20)), "inside the 40-byte"),
            (Box::new(|b| b[HEADER_BYTES + 7] ^= 4), "byte 40"),
        ];
        for (damage, want) in cases {
            let mut b = good.clone();
            damage(&mut b);
            std::fs::write(&p, &b).unwrap();
            let e = InstanceTable::open(&p).err().expect("damaged table refused").to_string();
            assert!(e.contains("t.instances") && e.contains(want), "{want}: {e}");
        }
    }

    #[test]
    fn writer_checks_its_count() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("t.instances");
        let mut w = InstanceTableWriter::create(&p, 2).unwrap();
        w.push(&sample(1)[0]).unwrap();
        assert!(w.finish().is_err());
        assert!(!p.exists(), "an unfinished table is not left behind");
    }
}
