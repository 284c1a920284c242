//! The stored mesh BVH (`.bvh`, version 3): a [`MeshBvh`]'s wide nodes and triangle blocks as
//! they lie in memory, and the mesh's shading table ([`Surface`]), so that loading is a memory
//! map and a check, not a build, and shading reads no blob. meshconv writes one next to each
//! blob; a scene whose object names one uses it, and rebuilds from the blob (with a warning)
//! when it does not match. Files of versions 1 and 2 (blocks of 352 bytes that named stored
//! copies in the blob, and a table with face normals) are refused the same way: `coray bvh`
//! writes them again. All little-endian; byte by byte in `docs/formats.md`:
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 8 | magic `CORAYBVH` |
//! | 8 | 4 | version, `3` |
//! | 12 | 4 | node width `W`, 4 or 8 |
//! | 16 | 4 | bytes per node: 224 for `W = 8` (96 quantised, flag bit 2), 128 for `W = 4` |
//! | 20 | 4 | bytes per triangle block: 320; indexed (flag bit 0), 64 with two-byte places and ids (bits 1 and 3), 80 with two-byte places alone (bit 1 without bit 3), else 128 |
//! | 24 | 4 | node count `N` |
//! | 28 | 4 | root reference when `N = 0` (a leaf, or `0xFFFFFFFF` for an empty tree) |
//! | 32 | 4 | block count `B` |
//! | 36 | 4 | triangles in the tree |
//! | 40 | 4 | the blob's vertex count |
//! | 44 | 4 | the blob's source triangle count |
//! | 48 | 4 | the blob's payload CRC-32 (blob header bytes 28..32) |
//! | 52 | 4 | flags: bit 0, indexed leaves (slot blocks and positions); bit 1, their places are `u16` (exactly when `P <= 65536`); bit 3, with bit 1, their ids are `u16` (exactly when `P <= 65536` and the blob has at most 65,535 source triangles); bit 2, quantised nodes (`W = 8` only) |
//! | 56 | 8 | byte offset of the nodes, 128 |
//! | 64 | 8 | byte offset of the blocks (the end of the nodes rounded up to 64) |
//! | 72 | 8 | file length |
//! | 80 | 4 | CRC-32 of bytes 128 to the end |
//! | 84 | 4 | CRC-32 of header bytes 0..84 and 88..128 |
//! | 88 | 8 | byte offset `O` of the shading table (the end of the blocks, or with flag bit 0 of the positions, rounded up to 64) |
//! | 96 | 4 | the table's triangles `T` (source triangle ids 0..T) |
//! | 100 | 4 | the table's distinct vertices `V` |
//! | 104 | 4 | table flags: bit 0, vertices carry texture coordinates; bit 1, corner indices are `u16` (exactly when `V < 65535`) |
//! | 108 | 4 | distinct positions `P` of indexed leaves (zero without flag bit 0) |
//! | 112 | 16 | reserved, zero |
//!
//! Quantised nodes ([`QNode8`], flag bit 2) lie as in memory: the grid's origin (3 `f32`), its
//! exponents (3 `i8`), a zero byte, each child's grid lines (six rows of eight `u8`: low and
//! high on x, then y, then z) and the eight child references (`u32`, as a wide node's).
//!
//! Indexed leaves ([`super::leaves`]): each of the `B` blocks is a slot block, three rows of
//! eight corner places (`u16` or `u32`) then eight source ids (`u32`, or `u16` with flag bit 3;
//! unused lanes `0xFFFFFFFF` or `0xFFFF`, their places zero), and the `P` positions (3 `f32`) follow the blocks at their end rounded
//! up to 64.
//!
//! The shading table: `T` corner triples (3 `u32` vertex indices, or with bit 1 3 `u16`,
//! `0xFFFF` for `0xFFFFFFFF`) at `O`, `V` vertex normals (3 `f32`) at `C = O + 12T` (with bit
//! 1, `O + 6T` rounded up to a multiple of 4), and with bit 0 `V` texture coordinates (2 `f32`)
//! at `C + 12V`; the file ends there. Padding between sections is zero. Loading checks the
//! table's values against the blob ([`Surface::check_against`]) and the blocks' triangles (ids,
//! corners and edges, bit for bit) against the blob's first copies ([`MeshBvh::check_against`]).

use super::leaves::{each_form, Indexed, Leaves, Place, SlotBlock, SlotForm, Slots};
use super::mesh::{MeshBvh, TriBlock, Width};
use super::quant::{QNode8, QuantBvh, QNODE_BYTES};
use super::store::Store;
use super::wide::{WideBvh, WideNode};
use crate::surface::{Corners, Surface};
use coray_formats::atomic::AtomicFile;
use coray_formats::binary::{self, Header};
use coray_formats::blob::MeshBlob;
use coray_formats::{Error, Result};
use coray_geom::Vec3;
use std::path::Path;
use std::sync::Arc;

pub const BVH_MAGIC: &[u8; 8] = b"CORAYBVH";
pub const BVH_VERSION: u32 = 3;
pub const BVH_HEADER_BYTES: usize = 128;
const BLOCK_BYTES: usize = 320;

/// Flag: the leaves are indexed.
const INDEXED: u32 = 1;
/// Flag: indexed leaves' places are `u16`.
const NARROW_PLACES: u32 = 2;
/// Flag: the nodes are quantised ([`QNode8`], 8-wide only).
const QUANTISED: u32 = 4;
/// Flag: indexed leaves' ids are `u16` too (with [`NARROW_PLACES`]).
const NARROW_IDS: u32 = 8;

/// The slot blocks' form for the flags at 52 (indexed ones).
fn slot_form(flags: u32) -> SlotForm {
    match (flags & NARROW_PLACES != 0, flags & NARROW_IDS != 0) {
        (true, true) => SlotForm::Narrow,
        (true, false) => SlotForm::Mixed,
        _ => SlotForm::Wide,
    }
}

/// The flags at 52 for a slot form.
fn form_flags(form: SlotForm) -> u32 {
    match form {
        SlotForm::Narrow => INDEXED | NARROW_PLACES | NARROW_IDS,
        SlotForm::Mixed => INDEXED | NARROW_PLACES,
        SlotForm::Wide => INDEXED,
    }
}

/// Bytes per block for the flags at 52.
fn block_bytes(flags: u32) -> usize {
    if flags & INDEXED != 0 {
        slot_form(flags).block_bytes()
    } else {
        BLOCK_BYTES
    }
}

/// The end of the leaves (blocks, and positions after them) that begin at `blocks_off`, and
/// where the positions begin.
fn leaves_end(blocks_off: u64, b: u64, p: u64, flags: u32) -> (u64, u64) {
    let blocks_end = blocks_off + b * block_bytes(flags) as u64;
    if flags & INDEXED == 0 {
        return (blocks_end, blocks_end);
    }
    let pos = blocks_end.next_multiple_of(64);
    (pos + 12 * p, pos)
}

const _: () = assert!(size_of::<WideNode<8>>() == 224 && align_of::<WideNode<8>>() <= 64);
const _: () = assert!(size_of::<WideNode<4>>() == 128 && align_of::<WideNode<4>>() <= 64);
const _: () = assert!(size_of::<TriBlock>() == BLOCK_BYTES && align_of::<TriBlock>() <= 64);

/// Bytes per node for width `w` and the flags at 52.
fn node_bytes(w: Width, flags: u32) -> usize {
    match w {
        _ if flags & QUANTISED != 0 => QNODE_BYTES,
        Width::W8 => size_of::<WideNode<8>>(),
        Width::W4 => size_of::<WideNode<4>>(),
    }
}

fn blocks_offset(w: Width, flags: u32, nodes: usize) -> u64 {
    (BVH_HEADER_BYTES as u64 + (nodes * node_bytes(w, flags)) as u64).next_multiple_of(64)
}

/// Table flag: vertices carry texture coordinates.
const TABLE_TEXCOORDS: u32 = 1;
/// Table flag: corner indices are `u16`.
const TABLE_NARROW: u32 = 2;

/// Where a shading table of `t` triangles and `v` vertices lies after `blocks_end`: its offset,
/// where its vertices begin, and the file's length.
fn surface_span(blocks_end: u64, t: u64, v: u64, flags: u32) -> (u64, u64, u64) {
    let s = blocks_end.next_multiple_of(64);
    let corners = if flags & TABLE_NARROW != 0 { (6 * t).next_multiple_of(4) } else { 12 * t };
    let texcoords = flags & TABLE_TEXCOORDS != 0;
    (s, s + corners, s + corners + (12 + 8 * texcoords as u64) * v)
}

/// The header bytes its checksum at 84 covers.
fn header_crc(h: &[u8]) -> u32 {
    let mut c = crc32fast::Hasher::new();
    c.update(&h[0..84]);
    c.update(&h[88..BVH_HEADER_BYTES]);
    c.finalize()
}

fn le32(b: &[u8], off: usize) -> u32 {
    u32::from_le_bytes(b[off..off + 4].try_into().expect("4 bytes"))
}

fn le64(b: &[u8], off: usize) -> u64 {
    u64::from_le_bytes(b[off..off + 8].try_into().expect("8 bytes"))
}

/// Appends a node in the file's layout: six rows of `W` bounds, `W` child references, zero
/// padding to the node size.
fn put_node<const W: usize>(out: &mut Vec<u8>, n: &WideNode<W>) {
    let start = out.len();
    for row in &n.b {
        row.iter().for_each(|f| out.extend_from_slice(&f.to_le_bytes()));
    }
    n.child.iter().for_each(|c| out.extend_from_slice(&c.to_le_bytes()));
    out.resize(start + size_of::<WideNode<W>>(), 0);
}

fn put_block(out: &mut Vec<u8>, b: &TriBlock) {
    for rows in [&b.a, &b.e1, &b.e2] {
        rows.iter().flatten().for_each(|f| out.extend_from_slice(&f.to_le_bytes()));
    }
    b.prim.iter().for_each(|w| out.extend_from_slice(&w.to_le_bytes()));
}

fn put_slots<I: Place, P: Place>(out: &mut Vec<u8>, b: &SlotBlock<I, P>) {
    fn put<T: Place>(out: &mut Vec<u8>, x: T) {
        match size_of::<T>() {
            2 => out.extend_from_slice(&(x.at() as u16).to_le_bytes()),
            _ => out.extend_from_slice(&(x.at() as u32).to_le_bytes()),
        }
    }
    b.v.iter().flatten().for_each(|&i| put(out, i));
    b.prim.iter().for_each(|&p| put(out, p));
}

/// The flags at 52 and the position count at 108 for a tree.
fn tree_flags(t: &MeshBvh) -> (u32, u64) {
    let q = if t.is_quantised() { QUANTISED } else { 0 };
    match &t.leaves {
        Leaves::Blocks(_) => (q, 0),
        Leaves::Indexed(x) => (q | form_flags(x.slots.form()), x.positions.len() as u64),
    }
}

/// Appends a quantised node in the file's layout (its memory layout: 96 bytes).
fn put_qnode(out: &mut Vec<u8>, n: &QNode8) {
    n.origin.iter().for_each(|x| out.extend_from_slice(&x.to_le_bytes()));
    out.extend(n.exp.map(|e| e as u8));
    out.push(n.pad);
    n.q.iter().for_each(|r| out.extend_from_slice(r));
    n.child.iter().for_each(|c| out.extend_from_slice(&c.to_le_bytes()));
}

impl MeshBvh {
    /// Everything after the header, in chunks of about a megabyte.
    fn payload_chunks(&self, surface: &Surface, mut f: impl FnMut(&[u8]) -> Result<()>) -> Result<()> {
        const CHUNK: usize = 1 << 20;
        let mut buf = Vec::with_capacity(CHUNK + 512);
        let mut flush = |buf: &mut Vec<u8>, force: bool| -> Result<()> {
            if force || buf.len() >= CHUNK {
                f(buf)?;
                buf.clear();
            }
            Ok(())
        };
        let nodes = self.node_count();
        let (flags, p) = tree_flags(self);
        match (self.width, &self.quant8) {
            (_, Some(q)) => {
                for n in q.nodes.iter() {
                    put_qnode(&mut buf, n);
                    flush(&mut buf, false)?;
                }
            }
            (Width::W8, None) => {
                for n in self.nodes8.nodes.iter() {
                    put_node(&mut buf, n);
                    flush(&mut buf, false)?;
                }
            }
            (Width::W4, None) => {
                for n in self.nodes4.nodes.iter() {
                    put_node(&mut buf, n);
                    flush(&mut buf, false)?;
                }
            }
        }
        let pad = blocks_offset(self.width, flags, nodes) as usize
            - BVH_HEADER_BYTES
            - nodes * node_bytes(self.width, flags);
        buf.resize(buf.len() + pad, 0);
        let blocks_off = blocks_offset(self.width, flags, nodes);
        let (end, pos_off) = leaves_end(blocks_off, self.leaves.len() as u64, p, flags);
        match &self.leaves {
            Leaves::Blocks(blocks) => {
                for b in blocks.iter() {
                    put_block(&mut buf, b);
                    flush(&mut buf, false)?;
                }
            }
            Leaves::Indexed(x) => {
                each_form!(&x.slots, s => s.iter().for_each(|b| put_slots(&mut buf, b)));
                let blocks_end = blocks_off + (self.leaves.len() * block_bytes(flags)) as u64;
                buf.resize(buf.len() + (pos_off - blocks_end) as usize, 0);
                for x in x.positions.iter().flatten() {
                    buf.extend_from_slice(&x.to_le_bytes());
                    flush(&mut buf, false)?;
                }
            }
        }
        buf.resize(buf.len() + (end.next_multiple_of(64) - end) as usize, 0);
        match &surface.corners {
            Corners::Wide(c) => {
                for w in c.iter().flatten() {
                    buf.extend_from_slice(&w.to_le_bytes());
                    flush(&mut buf, false)?;
                }
            }
            Corners::Narrow(c) => {
                for w in c.iter().flatten() {
                    buf.extend_from_slice(&w.to_le_bytes());
                    flush(&mut buf, false)?;
                }
                if c.len() % 2 == 1 {
                    buf.extend_from_slice(&[0; 2]);
                }
            }
        }
        for x in
            surface.normals.iter().flatten().chain(surface.texcoords.iter().flat_map(|t| t.iter().flatten()))
        {
            buf.extend_from_slice(&x.to_le_bytes());
            flush(&mut buf, false)?;
        }
        flush(&mut buf, true)
    }

    fn root_leaf(&self) -> u32 {
        match (self.width, &self.quant8) {
            (_, Some(q)) => q.root_leaf,
            (Width::W8, None) => self.nodes8.root_leaf,
            (Width::W4, None) => self.nodes4.root_leaf,
        }
    }

    fn node_count(&self) -> usize {
        match (self.width, &self.quant8) {
            (_, Some(q)) => q.nodes.len(),
            (Width::W8, None) => self.nodes8.nodes.len(),
            (Width::W4, None) => self.nodes4.nodes.len(),
        }
    }

    /// Writes this tree, built from `blob`, to `path` (atomically), with its shading table
    /// (made from `blob` if the tree has none).
    pub fn save(&self, path: &Path, blob: &MeshBlob) -> Result<()> {
        let (n, b) = (self.node_count(), self.leaves.len());
        let (leaf_flags, p) = tree_flags(self);
        if let Leaves::Indexed(x) = &self.leaves {
            // The form a load requires of these counts, which `MeshBvh::indexed` makes from the
            // blob's source triangle count: a tree indexed for another count would not load.
            let want = Slots::form_for(p as usize, blob.source_triangles() as usize);
            if x.slots.form() != want {
                return Err(Error::in_file(
                    path,
                    format!(
                        "indexed leaves in the form {:?}, where this blob's counts make {want:?}",
                        x.slots.form()
                    ),
                ));
            }
        }
        let too_big = || Error::in_file(path, "the BVH has more than 2^32 - 1 nodes or blocks");
        let n32 = u32::try_from(n).map_err(|_| too_big())?;
        let b32 = u32::try_from(b).map_err(|_| too_big())?;
        let p32 = u32::try_from(p).map_err(|_| too_big())?;
        let blocks_off = blocks_offset(self.width, leaf_flags, n);
        let made;
        let surface = match &self.surface {
            Some(s) => s,
            None => {
                made = Surface::from_blob(blob);
                &made
            }
        };
        let t32 = u32::try_from(surface.corners.len()).map_err(|_| too_big())?;
        let v32 = u32::try_from(surface.normals.len()).map_err(|_| too_big())?;
        let flags = if surface.texcoords.is_some() { TABLE_TEXCOORDS } else { 0 }
            | if surface.corners.is_narrow() { TABLE_NARROW } else { 0 };
        let (surface_off, _, len) =
            surface_span(leaves_end(blocks_off, b as u64, p, leaf_flags).0, t32 as u64, v32 as u64, flags);
        let mut crc = crc32fast::Hasher::new();
        self.payload_chunks(surface, |c| {
            crc.update(c);
            Ok(())
        })?;
        let mut h = Vec::with_capacity(BVH_HEADER_BYTES);
        h.extend_from_slice(BVH_MAGIC);
        let width = match self.width {
            Width::W8 => 8u32,
            Width::W4 => 4,
        };
        for w in [
            BVH_VERSION,
            width,
            node_bytes(self.width, leaf_flags) as u32,
            block_bytes(leaf_flags) as u32,
            n32,
            self.root_leaf(),
            b32,
            self.triangles,
            blob.vertex_count() as u32,
            blob.source_triangles(),
            blob.payload_crc(),
            leaf_flags,
        ] {
            h.extend_from_slice(&w.to_le_bytes());
        }
        for w in [BVH_HEADER_BYTES as u64, blocks_off, len] {
            h.extend_from_slice(&w.to_le_bytes());
        }
        h.extend_from_slice(&crc.finalize().to_le_bytes());
        h.extend_from_slice(&[0; 4]);
        h.extend_from_slice(&surface_off.to_le_bytes());
        for w in [t32, v32, flags, p32] {
            h.extend_from_slice(&w.to_le_bytes());
        }
        h.resize(BVH_HEADER_BYTES, 0);
        let hcrc = header_crc(&h);
        h[84..88].copy_from_slice(&hcrc.to_le_bytes());
        let mut f = AtomicFile::create(path)?;
        f.write_all(&h)?;
        self.payload_chunks(surface, |c| f.write_all(c))?;
        f.commit()
    }

    /// Maps a stored tree and checks it against `blob` and against itself: header, sizes,
    /// checksums, that it was built from this very blob, that its width is the one this
    /// processor traverses (`width`), and every structural invariant (so no file can make
    /// traversal read out of bounds or loop). Any mismatch is an error naming the file and the
    /// byte or the invariant at fault; the caller then rebuilds from the blob.
    pub fn load(path: &Path, blob: &MeshBlob, width: Width) -> Result<MeshBvh> {
        if cfg!(target_endian = "big") {
            return Err(Error::in_file(path, "stored BVHs are little-endian; this machine is big-endian"));
        }
        let map = Arc::new(binary::map(
            path,
            &Header::new(BVH_HEADER_BYTES, BVH_MAGIC, BVH_VERSION, "BVH", "BVH"),
        )?);
        let flen = map.len() as u64;
        let h = &map[..BVH_HEADER_BYTES];
        if header_crc(h) != le32(h, 84) {
            return Err(Error::at_byte(
                path,
                84,
                "BVH header checksum does not match: the header is damaged",
            ));
        }
        let w = match le32(h, 12) {
            8 => Width::W8,
            4 => Width::W4,
            x => return Err(Error::at_byte(path, 12, format!("node width {x}: expected 4 or 8"))),
        };
        if w != width {
            return Err(Error::at_byte(
                path,
                12,
                format!(
                    "the stored tree is {}-wide; this processor traverses {}-wide trees",
                    le32(h, 12),
                    if width == Width::W8 { 8 } else { 4 }
                ),
            ));
        }
        let leaf_flags = le32(h, 52);
        let leaf_bits = leaf_flags & !QUANTISED;
        if leaf_flags > INDEXED | NARROW_PLACES | QUANTISED | NARROW_IDS
            || (leaf_bits != 0 && leaf_bits & INDEXED == 0)
            || (leaf_bits & NARROW_IDS != 0 && leaf_bits & NARROW_PLACES == 0)
            || (leaf_flags & QUANTISED != 0 && w != Width::W8)
        {
            return Err(Error::at_byte(
                path,
                52,
                format!(
                    "flags {leaf_flags:#x}: expected bit 0 (indexed leaves), bit 1 with it (two-byte places), bit 3 with both (two-byte ids) and bit 2 (quantised nodes, 8-wide trees only), no others"
                ),
            ));
        }
        if le32(h, 16) as usize != node_bytes(w, leaf_flags)
            || le32(h, 20) as usize != block_bytes(leaf_flags)
        {
            return Err(Error::at_byte(
                path,
                16,
                format!(
                    "node and block sizes {} and {}: this build's are {} and {} (flags {leaf_flags:#x})",
                    le32(h, 16),
                    le32(h, 20),
                    node_bytes(w, leaf_flags),
                    block_bytes(leaf_flags)
                ),
            ));
        }
        let key = [blob.vertex_count() as u32, blob.source_triangles(), blob.payload_crc()];
        if [le32(h, 40), le32(h, 44), le32(h, 48)] != key {
            return Err(Error::at_byte(
                path,
                40,
                format!(
                    "built from another blob (vertices {}, source triangles {}, checksum {:08x}; {} has {}, {}, {:08x}): it is stale",
                    le32(h, 40),
                    le32(h, 44),
                    le32(h, 48),
                    blob.path().display(),
                    key[0],
                    key[1],
                    key[2]
                ),
            ));
        }
        let positions = le32(h, 108) as u64;
        if leaf_flags & INDEXED == 0 && positions != 0 {
            return Err(Error::at_byte(
                path,
                108,
                format!("{positions} positions, but the leaves are not indexed"),
            ));
        }
        let form = Slots::form_for(positions as usize, blob.source_triangles() as usize);
        if leaf_flags & INDEXED != 0 && slot_form(leaf_flags) != form {
            let (p, i) = form.widths();
            return Err(Error::at_byte(
                path,
                52,
                format!(
                    "flags {leaf_flags:#x}: {positions} positions and {} source triangles take {p}-byte places and {i}-byte ids",
                    blob.source_triangles()
                ),
            ));
        }
        let (n, root, b, triangles) = (le32(h, 24) as usize, le32(h, 28), le32(h, 32) as usize, le32(h, 36));
        let blocks_off = blocks_offset(w, leaf_flags, n);
        let blocks_end = blocks_off + (b * block_bytes(leaf_flags)) as u64;
        let (leaves_end, positions_off) = leaves_end(blocks_off, b as u64, positions, leaf_flags);
        let (surface_t, surface_v, uv) = (le32(h, 96) as u64, le32(h, 100) as u64, le32(h, 104));
        if uv > TABLE_TEXCOORDS | TABLE_NARROW {
            return Err(Error::at_byte(path, 104, format!("shading table flags {uv:#x}: expected 0 to 3")));
        }
        if (uv & TABLE_NARROW != 0) != Corners::narrow_for(surface_v as usize) {
            return Err(Error::at_byte(
                path,
                104,
                format!(
                    "shading table flags {uv:#x}: {} vertices take {}-byte corner indices",
                    surface_v,
                    if Corners::narrow_for(surface_v as usize) { 2 } else { 4 }
                ),
            ));
        }
        if let Some(k) = (112..BVH_HEADER_BYTES).find(|&k| h[k] != 0) {
            return Err(Error::at_byte(path, k as u64, "reserved header bytes 112..128 are not zero"));
        }
        let (surface_off, vertices_off, want) = surface_span(leaves_end, surface_t, surface_v, uv);
        if le64(h, 56) != BVH_HEADER_BYTES as u64
            || le64(h, 64) != blocks_off
            || le64(h, 72) != want
            || le64(h, 88) != surface_off
        {
            return Err(Error::at_byte(
                path,
                56,
                format!(
                    "section offsets {}, {}, {} and length {}: {n} nodes, {b} blocks and a shading table of {surface_t} triangles and {surface_v} vertices need {BVH_HEADER_BYTES}, {blocks_off}, {surface_off} and {want}",
                    le64(h, 56),
                    le64(h, 64),
                    le64(h, 88),
                    le64(h, 72)
                ),
            ));
        }
        if flen != want {
            return Err(Error::at_byte(
                path,
                flen.min(want),
                format!("file is {flen} bytes but its header says {want}: truncated or foreign"),
            ));
        }
        if crc32fast::hash(&map[BVH_HEADER_BYTES..]) != le32(h, 80) {
            return Err(Error::at_byte(path, 80, "BVH payload checksum does not match: the data is damaged"));
        }
        // The padding between sections is zero (the file has one form).
        let corners_end = surface_off + if uv & TABLE_NARROW != 0 { 6 } else { 12 } * surface_t;
        for (from, to) in [
            (BVH_HEADER_BYTES as u64 + (n * node_bytes(w, leaf_flags)) as u64, blocks_off),
            (blocks_end, positions_off),
            (leaves_end, surface_off),
            (corners_end, vertices_off),
        ] {
            if let Some(k) = (from..to).find(|&k| map[k as usize] != 0) {
                return Err(Error::at_byte(path, k, "padding between sections is not zero"));
            }
        }
        let bad_map = || Error::in_file(path, "the mapped file is not aligned for its nodes");
        let quantised = leaf_flags & QUANTISED != 0;
        let (nodes8, nodes4) = match w {
            _ if quantised => (WideBvh::default(), WideBvh::default()),
            Width::W8 => (
                WideBvh {
                    nodes: Store::mapped(map.clone(), BVH_HEADER_BYTES, n).ok_or_else(bad_map)?,
                    root_leaf: root,
                },
                WideBvh::default(),
            ),
            Width::W4 => (
                WideBvh::default(),
                WideBvh {
                    nodes: Store::mapped(map.clone(), BVH_HEADER_BYTES, n).ok_or_else(bad_map)?,
                    root_leaf: root,
                },
            ),
        };
        let bo = blocks_off as usize;
        let leaves = match leaf_flags & INDEXED {
            0 => Leaves::Blocks(Store::mapped(map.clone(), bo, b).ok_or_else(bad_map)?),
            _ => Leaves::Indexed(Indexed::new(
                Slots::mapped(form, &map, bo, b).ok_or_else(bad_map)?,
                Store::mapped(map.clone(), positions_off as usize, positions as usize).ok_or_else(bad_map)?,
            )),
        };
        let mut bvh = MeshBvh::assemble(w, nodes8, nodes4, leaves, triangles);
        if quantised {
            let nodes = Store::mapped(map.clone(), BVH_HEADER_BYTES, n).ok_or_else(bad_map)?;
            bvh = bvh.with_quant8(QuantBvh { nodes, root_leaf: root });
        }
        let (so, vo, t, v) =
            (surface_off as usize, vertices_off as usize, surface_t as usize, surface_v as usize);
        let surface = Surface {
            corners: match uv & TABLE_NARROW {
                0 => Corners::Wide(Store::mapped(map.clone(), so, t).ok_or_else(bad_map)?),
                _ => Corners::Narrow(Store::mapped(map.clone(), so, t).ok_or_else(bad_map)?),
            },
            normals: Store::mapped(map.clone(), vo, v).ok_or_else(bad_map)?,
            texcoords: match uv & TABLE_TEXCOORDS {
                0 => None,
                _ => Some(Store::mapped(map.clone(), vo + 12 * v, v).ok_or_else(bad_map)?),
            },
        };
        surface
            .check()
            .map_err(|e| Error::in_file(path, format!("the shading table is inconsistent: {e}")))?;
        surface
            .check_against(blob)
            .map_err(|e| Error::in_file(path, format!("the shading table does not fit its blob: {e}")))?;
        bvh.surface = Some(surface);
        let within = bvh
            .validate_blocks()
            .map_err(|e| Error::in_file(path, format!("the stored tree is inconsistent: {e}")))?;
        bvh.check_within(blob, &within)
            .map_err(|e| Error::in_file(path, format!("the stored tree does not fit its blob: {e}")))?;
        // The checks read every page of both files: out of this process's resident set again
        // (they stay in the page cache), so that it holds what the rays touch, not the scene's
        // files whole (1.5 GB of the island's peak).
        #[cfg(unix)]
        // SAFETY: a read-only shared mapping of a file nobody writes in place (files are
        // replaced by renaming): MADV_DONTNEED discards no data, the next access reads the same
        // bytes back.
        let _ = unsafe { map.unchecked_advise(memmap2::UncheckedAdvice::DontNeed) };
        blob.release_pages();
        Ok(bvh)
    }

    /// Checks the blocks' triangles against `blob`: each used lane names a source triangle the
    /// blob holds, no two lanes the same one, with its first stored copy's corner and edges
    /// bit for bit (so the face normal shading takes from them is the blob's), unused lanes are
    /// blank and last in their block, so that no hit names a triangle the shading table does
    /// not have, and no triangle the build would file is missing; and each triangle's box (as
    /// the build files it) lies inside the box of its leaf and of every node above it, so that
    /// no ray misses it there (the checksums cannot tell a box shrunk and sealed again).
    pub fn check_against(&self, blob: &MeshBlob) -> std::result::Result<(), String> {
        self.check_within(blob, &self.validate_blocks()?)
    }

    /// [`MeshBvh::check_against`] with the boxes [`MeshBvh::validate_blocks`] gave: each
    /// triangle's box (as the build filed it) inside its block's.
    fn check_within(&self, blob: &MeshBlob, within: &[coray_geom::Aabb]) -> std::result::Result<(), String> {
        // Per source id: its first stored copy (u32::MAX: not in the blob), and whether a
        // block has named it.
        let first = super::mesh::first_copies(blob);
        let mut met = vec![false; first.len()];
        let pos = blob.positions();
        let corners = |k: u32| [0, 1, 2].map(|j| Vec3::from_slice(&pos[3 * k as usize + j]));
        if within.len() != self.leaves.len() {
            return Err(format!("{} leaf boxes for {} blocks", within.len(), self.leaves.len()));
        }
        for (bi, w) in within.iter().enumerate() {
            let b = &self.leaves.block(bi);
            for (l, &prim) in b.prim.iter().enumerate() {
                if prim == u32::MAX {
                    // A blank lane (zero edges) never hits, so no hit names it.
                    if [&b.a, &b.e1, &b.e2].iter().any(|x| x.iter().any(|row| row[l].to_bits() != 0)) {
                        return Err(format!("block {bi} lane {l} is unused but not blank"));
                    }
                    continue;
                }
                if l > 0 && b.prim[l - 1] == u32::MAX {
                    // The packets stop at a block's first unused lane.
                    return Err(format!("block {bi} lane {l} is used after an unused lane"));
                }
                let Some(&k) = first.get(prim as usize).filter(|&&k| k != u32::MAX) else {
                    return Err(format!("block {bi} lane {l}: source triangle {prim} is not in the blob"));
                };
                if std::mem::replace(&mut met[prim as usize], true) {
                    return Err(format!("block {bi} lane {l}: source triangle {prim} appears twice"));
                }
                let [a, p, q] = corners(k);
                // The box the build filed it under, which every hit on it lies in
                // (`wide::own_t`): inside the leaf's box, else rays would miss it there.
                let tb = super::mesh::triangle_box(&[a, p, q]);
                if (0..3).any(|ax| !(tb.min[ax] >= w.min[ax] && tb.max[ax] <= w.max[ax])) {
                    return Err(format!(
                        "block {bi} lane {l}: source triangle {prim}'s box lies outside its leaf's box"
                    ));
                }
                let (e1, e2) = (p - a, q - a);
                let lane = |x: &[[f32; 8]; 3]| [x[0][l], x[1][l], x[2][l]].map(f32::to_bits);
                let bits = |v: Vec3| v.to_array().map(f32::to_bits);
                if lane(&b.a) != bits(a) || lane(&b.e1) != bits(e1) || lane(&b.e2) != bits(e2) {
                    return Err(format!(
                        "block {bi} lane {l}: source triangle {prim}'s corner and edges are not the blob's"
                    ));
                }
            }
        }
        // And every triangle the build files (a usable box) is in a block: none left out.
        for (prim, (&k, &m)) in first.iter().zip(&met).enumerate() {
            if k != u32::MAX && !m && super::build::usable(&super::mesh::triangle_box(&corners(k))) {
                return Err(format!("source triangle {prim} is in no block"));
            }
        }
        Ok(())
    }
}
