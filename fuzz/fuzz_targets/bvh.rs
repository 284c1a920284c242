#![no_main]
//! Fuzz target: the stored BVH loader, with the input's checksums rewritten so that the fuzzer
//! reaches the checks behind them (offsets, the tree's structure, the triangles of its blocks
//! or indexed leaves and the shading table against the blob). It must return an error or a tree for any input, never
//! panic or hang, and a tree it returns must trace rays and shade every place and id, and cut
//! into treelets, without either.
use coray_accel::bvh::{file::BVH_HEADER_BYTES, MeshBvh, Width};
use coray_formats::blob::{write_blob, BlobData, MeshBlob};
use coray_geom::{Ray, Vec3};
use libfuzzer_sys::fuzz_target;
use std::sync::OnceLock;

fn blob() -> &'static MeshBlob {
    static BLOB: OnceLock<MeshBlob> = OnceLock::new();
    BLOB.get_or_init(|| {
        let path = std::env::temp_dir().join(format!("coray-fuzz-bvh-{}.blob", std::process::id()));
        let mut d = BlobData::default();
        for i in 0..40u32 {
            let f = i as f32;
            d.positions.extend([[f, 0.0, 0.0], [f + 1.0, 0.0, 0.0], [f, 1.0, f * 0.1]]);
            d.normals.extend([[0.0, 0.0, 1.0]; 3]);
            d.prim_ids.push(i);
        }
        d.source_triangles = 40;
        write_blob(&path, &d).expect("temporary blob");
        MeshBlob::open(&path, None).expect("valid blob")
    })
}

fuzz_target!(|data: &[u8]| {
    let mut b = data.to_vec();
    if b.len() >= BVH_HEADER_BYTES {
        let p = crc32fast::hash(&b[BVH_HEADER_BYTES..]);
        b[80..84].copy_from_slice(&p.to_le_bytes());
        let mut h = crc32fast::Hasher::new();
        h.update(&b[0..84]);
        h.update(&b[88..BVH_HEADER_BYTES]);
        b[84..88].copy_from_slice(&h.finalize().to_le_bytes());
    }
    let path = std::env::temp_dir().join(format!("coray-fuzz-{}.bvh", std::process::id()));
    if std::fs::write(&path, &b).is_ok() {
        for w in [Width::W8, Width::W4] {
            if let Ok(t) = MeshBvh::load(&path, blob(), w) {
                let mut tests = 0;
                for k in 0..8 {
                    let o = Vec3::new(k as f32 * 5.0, 0.5, 5.0);
                    let r = Ray::new(o, Vec3::new(0.1, 0.0, -1.0));
                    let _ = t.intersect::<false>(&r, &mut tests);
                    let _ = t.intersect::<true>(&r, &mut tests);
                }
                for p in (0..8 * t.leaves.len() as u32 + 2).chain([u32::MAX, coray_accel::hit::IN_BLOCKS]) {
                    let _ = t.face_normal(p | coray_accel::hit::IN_BLOCKS);
                    let _ = t.face_normal(p);
                }
                if let Some(s) = &t.surface {
                    for id in (0..blob().source_triangles() + 2).chain([u32::MAX]) {
                        let _ = (s.normal(id, 0.3, 0.3), s.texcoord(id, 0.3, 0.3));
                    }
                }
                let _ = coray_accel::bvh::treelets::Treelets::build(&t, blob(), 5);
            }
        }
    }
});
