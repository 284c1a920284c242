//! `coray export`: a scene as one flat little-endian file for other tracers (the Embree
//! harness in `benches/`). Layout, version 1 (docs/formats.md):
//!
//! ```text
//! 8 bytes  magic "CORAYFLT"
//! u32      version (1)
//! u32      mesh count M
//! u32      instance count I
//! u32      reserved (0)
//! M times: u32 vertex count V, u32 triangle count T, V x 3 f32 positions,
//!          T x 3 u32 vertex indices, T x u32 source triangle ids
//! I times: u32 mesh index, 12 f32 world-from-object (3 x 4, row-major), the inverse of the
//!          f32 object-from-world rows coray traces with (within rounding of the scene's own)
//! ```
//!
//! Each source triangle appears once (the blob may hold copies per voxel); vertices with equal
//! bits are shared.

use coray_accel::Scene;
use std::collections::HashMap;

pub const FLAT_MAGIC: &[u8; 8] = b"CORAYFLT";
pub const FLAT_VERSION: u32 = 1;

/// The flat file's bytes.
pub fn flat_scene(scene: &Scene) -> Vec<u8> {
    let mut out = Vec::new();
    let u = |out: &mut Vec<u8>, v: u32| out.extend_from_slice(&v.to_le_bytes());
    out.extend_from_slice(FLAT_MAGIC);
    u(&mut out, FLAT_VERSION);
    u(&mut out, scene.meshes.len() as u32);
    u(&mut out, scene.instances.len() as u32);
    u(&mut out, 0);
    for m in &scene.meshes {
        let tris = m.distinct_triangles();
        let mut index: HashMap<[u32; 3], u32> = HashMap::new();
        let mut verts: Vec<[f32; 3]> = Vec::new();
        let mut idx: Vec<[u32; 3]> = Vec::with_capacity(tris.len());
        for t in &tris {
            let mut k = [0u32; 3];
            for (c, p) in t.corners.iter().enumerate() {
                let a = p.to_array();
                let key = a.map(f32::to_bits);
                k[c] = *index.entry(key).or_insert_with(|| {
                    verts.push(a);
                    verts.len() as u32 - 1
                });
            }
            idx.push(k);
        }
        u(&mut out, verts.len() as u32);
        u(&mut out, idx.len() as u32);
        for v in &verts {
            v.iter().for_each(|x| out.extend_from_slice(&x.to_le_bytes()));
        }
        for t in &idx {
            t.iter().for_each(|&x| u(&mut out, x));
        }
        for t in &tris {
            u(&mut out, t.prim);
        }
    }
    for i in &scene.instances {
        u(&mut out, i.mesh);
        for row in i.world_from_object().rows_f32() {
            row.iter().for_each(|x| out.extend_from_slice(&x.to_le_bytes()));
        }
    }
    out
}
