//! The stored instance BVH (`.ibvh`, version 4): a scene's [`InstanceBvh`] nodes (quantised,
//! [`QNode8`]) and its leaf order as they lie in memory, beside the scene file
//! (`island.scene` -> `island.ibvh`), so that loading a scene of millions of instances maps the
//! tree instead of building it (the island's 11 M: a load of 19 to 22 s became 4.5 to 6.6 s,
//! see docs/benchmarks.md). `coray bvh SCENE` and `coray gen island` write it; a scene uses it
//! when it matches its instances' boxes and rebuilds (with a warning) when it does not. All
//! little-endian; byte by byte in `docs/formats.md`:
//!
//! | offset | size | field |
//! |---|---|---|
//! | 0 | 8 | magic `CORAYIBV` |
//! | 8 | 4 | version, `4` (3 had the same layout over instance boxes that did not hold their triangles' grown boxes; 2 had one instance per leaf and no leaf order; 1 held 224-byte nodes of `f32` boxes) |
//! | 12 | 4 | bytes per node, 96 (8-wide, quantised) |
//! | 16 | 4 | node count `N` |
//! | 20 | 4 | root reference when `N = 0` (a leaf, or `0xFFFFFFFF` for an empty tree) |
//! | 24 | 8 | the scene's instance count |
//! | 32 | 4 | CRC-32 of the instances' world boxes (min x, y, z, max x, y, z as `f32`, in order) |
//! | 36 | 4 | flags: bit 0, the tree has a leaf order (a compact tree's) |
//! | 40 | 8 | file length, `128 + 96 N + 4 K` |
//! | 48 | 4 | CRC-32 of bytes 128 to the end |
//! | 52 | 4 | CRC-32 of header bytes 0..52 and 56..128 |
//! | 56 | 8 | `K`, the leaf order's length: the instances with usable boxes, or 0 without bit 0 |
//! | 64 | 64 | reserved, zero |
//! | 128 | 96 N | the nodes |
//! | 128 + 96 N | 4 K | the leaf order: instance indices (`u32`) |
//!
//! A leaf reference is `0x80000000 | first << 2 | (count - 1)`: the `count` instances at
//! places `first..first + count` of the leaf order, or without one the instances
//! `first..first + count` themselves.

use super::build::usable;
use super::instances::InstanceBvh;
use super::quant::{QNode8, QuantBvh, QNODE_BYTES};
use super::store::Store;
use super::wide::{WideNode, EMPTY, LEAF_BIT};
use coray_formats::atomic::AtomicFile;
use coray_formats::binary::{self, Header};
use coray_formats::{Error, Result};
use coray_geom::Aabb;
use std::path::{Path, PathBuf};
use std::sync::Arc;

pub const IBVH_MAGIC: &[u8; 8] = b"CORAYIBV";
pub const IBVH_VERSION: u32 = 4;
/// Flag: the tree has a leaf order.
const LEAF_ORDER: u32 = 1;
pub const IBVH_HEADER_BYTES: usize = 128;
const NODE_BYTES: usize = QNODE_BYTES;

/// Where a scene's stored instance BVH lies: beside it, its extension `.ibvh`.
pub fn ibvh_path(scene: &Path) -> PathBuf {
    scene.with_extension("ibvh")
}

/// The CRC-32 of `n` world boxes, the key that ties a stored tree to its scene's instances.
pub fn boxes_crc(n: usize, world_bounds: impl Fn(usize) -> Aabb) -> u32 {
    let mut crc = crc32fast::Hasher::new();
    let mut buf = Vec::with_capacity(24 << 12);
    for i in 0..n {
        let b = world_bounds(i);
        for v in [b.min, b.max] {
            v.to_array().iter().for_each(|f| buf.extend_from_slice(&f.to_le_bytes()));
        }
        if buf.len() >= 24 << 12 {
            crc.update(&buf);
            buf.clear();
        }
    }
    crc.update(&buf);
    crc.finalize()
}

fn le32(b: &[u8], off: usize) -> u32 {
    u32::from_le_bytes(b[off..off + 4].try_into().expect("4 bytes"))
}

fn le64(b: &[u8], off: usize) -> u64 {
    u64::from_le_bytes(b[off..off + 8].try_into().expect("8 bytes"))
}

fn header_crc(h: &[u8]) -> u32 {
    let mut c = crc32fast::Hasher::new();
    c.update(&h[0..52]);
    c.update(&h[56..IBVH_HEADER_BYTES]);
    c.finalize()
}

impl InstanceBvh {
    /// Writes the tree over the `n` boxes `world_bounds(0..n)` to `path` (atomically).
    pub fn save(&self, path: &Path, n: usize, world_bounds: impl Fn(usize) -> Aabb) -> Result<()> {
        let nodes = &self.tree.nodes;
        let count = u32::try_from(nodes.len())
            .map_err(|_| Error::in_file(path, "the instance BVH has more than 2^32 - 1 nodes"))?;
        let mut payload = crc32fast::Hasher::new();
        let mut chunk = Vec::with_capacity(NODE_BYTES << 12);
        let mut chunks = |f: &mut dyn FnMut(&[u8]) -> Result<()>| -> Result<()> {
            for part in nodes.chunks(1 << 12) {
                chunk.clear();
                for n in part {
                    n.origin.iter().for_each(|x| chunk.extend_from_slice(&x.to_le_bytes()));
                    chunk.extend(n.exp.map(|e| e as u8));
                    chunk.push(n.pad);
                    n.q.iter().for_each(|r| chunk.extend_from_slice(r));
                    n.child.iter().for_each(|c| chunk.extend_from_slice(&c.to_le_bytes()));
                }
                f(&chunk)?;
            }
            Ok(())
        };
        let leaves: &[u32] = self.leaves.as_deref().unwrap_or(&[]);
        let mut order_bytes = Vec::with_capacity(4 << 14);
        let mut order = |f: &mut dyn FnMut(&[u8]) -> Result<()>| -> Result<()> {
            for part in leaves.chunks(1 << 14) {
                order_bytes.clear();
                part.iter().for_each(|i| order_bytes.extend_from_slice(&i.to_le_bytes()));
                f(&order_bytes)?;
            }
            Ok(())
        };
        let mut eat = |c: &[u8]| {
            payload.update(c);
            Ok(())
        };
        chunks(&mut eat)?;
        order(&mut eat)?;
        let mut h = Vec::with_capacity(IBVH_HEADER_BYTES);
        h.extend_from_slice(IBVH_MAGIC);
        for w in [IBVH_VERSION, NODE_BYTES as u32, count, self.tree.root_leaf] {
            h.extend_from_slice(&w.to_le_bytes());
        }
        h.extend_from_slice(&(n as u64).to_le_bytes());
        let flags = if self.leaves.is_some() { LEAF_ORDER } else { 0 };
        for w in [boxes_crc(n, world_bounds), flags] {
            h.extend_from_slice(&w.to_le_bytes());
        }
        let len = IBVH_HEADER_BYTES + NODE_BYTES * nodes.len() + 4 * leaves.len();
        h.extend_from_slice(&(len as u64).to_le_bytes());
        h.extend_from_slice(&payload.finalize().to_le_bytes());
        h.extend_from_slice(&[0; 4]);
        h.extend_from_slice(&(leaves.len() as u64).to_le_bytes());
        h.resize(IBVH_HEADER_BYTES, 0);
        let hcrc = header_crc(&h);
        h[52..56].copy_from_slice(&hcrc.to_le_bytes());
        let mut f = AtomicFile::create(path)?;
        f.write_all(&h)?;
        chunks(&mut |c| f.write_all(c))?;
        order(&mut |c| f.write_all(c))?;
        f.commit()
    }

    /// Maps a stored tree and checks it against the scene's `n` instance boxes: header, sizes,
    /// checksums, that it was built over these very boxes, the tree's invariants, that its
    /// leaves name every instance with a usable box once, and that every node is the one its
    /// children's exact boxes give ([`InstanceBvh::check`]; so a tree `coray bvh` wrote is the
    /// tree a build here makes, and answers every ray as it would). Any mismatch is an error
    /// naming the file and the byte or invariant at fault; the caller then builds the tree.
    pub fn load(path: &Path, n: usize, world_bounds: impl Fn(usize) -> Aabb + Sync) -> Result<InstanceBvh> {
        if cfg!(target_endian = "big") {
            return Err(Error::in_file(path, "stored BVHs are little-endian; this machine is big-endian"));
        }
        let header = Header::new(IBVH_HEADER_BYTES, IBVH_MAGIC, IBVH_VERSION, "instance BVH", "instance BVH");
        let map = Arc::new(binary::map(path, &header)?);
        let h = &map[..IBVH_HEADER_BYTES];
        if header_crc(h) != le32(h, 52) {
            return Err(Error::at_byte(
                path,
                52,
                "instance BVH header checksum does not match: the header is damaged",
            ));
        }
        if le32(h, 12) as usize != NODE_BYTES {
            return Err(Error::at_byte(
                path,
                12,
                format!("{} bytes per node: expected {NODE_BYTES}", le32(h, 12)),
            ));
        }
        if le64(h, 24) != n as u64 {
            return Err(Error::at_byte(
                path,
                24,
                format!("built over {} instances; the scene has {n}: it is stale", le64(h, 24)),
            ));
        }
        let flags = le32(h, 36);
        if flags & !LEAF_ORDER != 0 {
            return Err(Error::at_byte(path, 36, format!("flags {flags:#x}: only bit 0 is defined")));
        }
        let k = le64(h, 56);
        if k > n as u64 || (flags & LEAF_ORDER == 0 && k != 0) {
            return Err(Error::at_byte(
                path,
                56,
                format!(
                    "a leaf order of {k} entries for {n} instances (flags {flags:#x}): expected at most {n}, and none without flag bit 0"
                ),
            ));
        }
        let k = k as usize;
        if let Some(b) = (64..IBVH_HEADER_BYTES).find(|&b| h[b] != 0) {
            return Err(Error::at_byte(path, b as u64, "reserved header bytes 64..128 are not zero"));
        }
        let (count, root) = (le32(h, 16) as usize, le32(h, 20));
        let want = (IBVH_HEADER_BYTES + NODE_BYTES * count + 4 * k) as u64;
        if le64(h, 40) != want || map.len() as u64 != want {
            return Err(Error::at_byte(
                path,
                40,
                format!(
                    "file is {} bytes, its header says {}; {count} nodes and a leaf order of {k} need {want}: truncated or foreign",
                    map.len(),
                    le64(h, 40)
                ),
            ));
        }
        if crc32fast::hash(&map[IBVH_HEADER_BYTES..]) != le32(h, 48) {
            return Err(Error::at_byte(
                path,
                48,
                "instance BVH payload checksum does not match: the data is damaged",
            ));
        }
        let key = boxes_crc(n, &world_bounds);
        if le32(h, 32) != key {
            return Err(Error::at_byte(
                path,
                32,
                format!(
                    "built over other instance boxes (checksum {:08x}; the scene's are {key:08x}): it is stale",
                    le32(h, 32)
                ),
            ));
        }
        let unaligned = || Error::in_file(path, "the mapped file is not aligned for its nodes");
        let nodes = Store::mapped(map.clone(), IBVH_HEADER_BYTES, count).ok_or_else(unaligned)?;
        let leaves = match flags & LEAF_ORDER {
            0 => None,
            _ => Some(
                Store::mapped(map.clone(), IBVH_HEADER_BYTES + NODE_BYTES * count, k)
                    .ok_or_else(unaligned)?,
            ),
        };
        let bvh = InstanceBvh::from_tree(QuantBvh { nodes, root_leaf: root }, leaves);
        bvh.check(n, &world_bounds)
            .map_err(|e| Error::in_file(path, format!("the stored tree does not fit the scene: {e}")))?;
        // The checks read every page: out of this process's resident set again (they stay in
        // the page cache), so that it holds what the rays touch.
        #[cfg(unix)]
        // SAFETY: a read-only shared mapping of a file nobody writes in place (files are
        // replaced by renaming): MADV_DONTNEED discards no data.
        let _ = unsafe { map.unchecked_advise(memmap2::UncheckedAdvice::DontNeed) };
        Ok(bvh)
    }

    /// The tree's invariants ([`QuantBvh::validate`]), that its leaves name each instance whose
    /// box is usable exactly once, and that every node is the one a build gives: the node
    /// [`QNode8::quantise`] makes of its children's exact boxes (the union of the boxes of the
    /// instances a leaf names, or of those below a child node), so its grid and every child's
    /// lines to the bit.
    pub fn check(
        &self,
        n: usize,
        world_bounds: impl Fn(usize) -> Aabb + Sync,
    ) -> std::result::Result<(), String> {
        use rayon::prelude::*;
        use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
        let t = &self.tree;
        t.validate_with(|_| {})?;
        let seen: Vec<AtomicBool> = (0..n).map(|_| AtomicBool::new(false)).collect();
        let named = AtomicUsize::new(0);
        let places = self.leaves.as_ref().map_or(n, |l| l.len());
        let name = |leaf: u32| -> std::result::Result<Aabb, String> {
            let (first, count) = super::instances::leaf_run(leaf);
            if first as usize + count as usize > places {
                let of = if self.leaves.is_some() { "places of a leaf order of" } else { "instances of" };
                return Err(format!("a leaf names {first}..{}, {of} {places}", first + count));
            }
            let mut union = Aabb::EMPTY;
            for ii in self.leaf_instances(leaf) {
                let i = ii as usize;
                if i >= n || seen[i].swap(true, Ordering::Relaxed) {
                    return Err(format!("a leaf names instance {ii}: beyond the {n} instances, or twice"));
                }
                let b = world_bounds(i);
                if !usable(&b) {
                    return Err(format!("a leaf names instance {ii}, whose box is empty or not finite"));
                }
                named.fetch_add(1, Ordering::Relaxed);
                union = union.union(&b);
            }
            Ok(union)
        };
        if t.nodes.is_empty() {
            if t.root_leaf != EMPTY {
                name(t.root_leaf)?;
            }
        } else {
            check_node(t, 0, 0, &name)?;
        }
        let named = named.into_inner();
        let want = (0..n).into_par_iter().filter(|&i| usable(&world_bounds(i))).count();
        if named != want {
            return Err(format!("its leaves name {named} instances; {want} have usable boxes"));
        }
        if self.leaves.as_ref().is_some_and(|l| l.len() != want) {
            return Err(format!("its leaf order holds {places} instances; {want} have usable boxes"));
        }
        Ok(())
    }
}

/// Checks node `i` (at depth `depth`) and those below it against the boxes of the instances
/// its leaves name (`name`, which also counts them): the node must be what
/// [`QNode8::quantise`] makes of its children's exact boxes. Returns the union of those boxes.
/// The tree is valid ([`QuantBvh::validate`]: every node reached once, depth bounded); its
/// top levels are checked in parallel.
fn check_node(
    t: &QuantBvh,
    i: usize,
    depth: usize,
    name: &(impl Fn(u32) -> std::result::Result<Aabb, String> + Sync),
) -> std::result::Result<Aabb, String> {
    use rayon::prelude::*;
    let node = &t.nodes[i];
    let slot = |k: usize| -> std::result::Result<Option<Aabb>, String> {
        let c = node.child[k];
        if c == EMPTY {
            Ok(None)
        } else if c & LEAF_BIT != 0 {
            name(c).map(Some)
        } else {
            check_node(t, c as usize, depth + 1, name).map(Some)
        }
    };
    let boxes: Vec<Option<Aabb>> = if depth < 6 {
        (0..8).into_par_iter().map(slot).collect::<std::result::Result<_, _>>()?
    } else {
        (0..8).map(slot).collect::<std::result::Result<_, _>>()?
    };
    let mut exact = WideNode::<8> { child: node.child, ..WideNode::BLANK };
    let mut union = Aabb::EMPTY;
    for (k, b) in boxes.iter().enumerate() {
        if let Some(b) = b {
            for a in 0..3 {
                (exact.b[2 * a][k], exact.b[2 * a + 1][k]) = (b.min[a], b.max[a]);
            }
            union = union.union(b);
        }
    }
    if QNode8::quantise(&exact) != *node {
        return Err(format!("quantised node {i} is not the node its children's boxes give"));
    }
    Ok(union)
}
