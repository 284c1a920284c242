//! The stored BVH (`.bvh`): a saved tree maps back equal to the built one and traces the same;
//! every kind of damage is refused with the byte or invariant at fault (never a panic), and a
//! scene whose stored tree is refused rebuilds it from the blob with a warning.

use coray_accel::bvh::file::BVH_HEADER_BYTES;
use coray_accel::bvh::{MeshBvh, Width};
use coray_accel::meshconv::{convert_model, ConvertOptions};
use coray_accel::{Accel, Scene, TraceCtx};
use coray_formats::blob::MeshBlob;
use coray_formats::import::{ImportedMesh, ImportedModel};
use coray_formats::object::read_object;
use coray_formats::scene::SceneDef;
use coray_formats::TransformChain;
use coray_geom::Ray;
use coray_testkit::{objects, Rng};
use std::path::{Path, PathBuf};

fn mesh(rng: &mut Rng, n: usize, name: &str) -> ImportedMesh {
    let mut positions = Vec::new();
    let mut triangles = Vec::new();
    for _ in 0..n {
        let c = rng.vec(-5.0, 5.0);
        let base = positions.len() as u32;
        for _ in 0..3 {
            positions.push(c + rng.vec(-0.7, 0.7));
        }
        triangles.push([base, base + 1, base + 2]);
    }
    ImportedMesh { name: name.into(), positions, normals: None, triangles, texcoords: None, material: None }
}

/// Converts a model of two meshes into `dir/o.object`; returns the object path.
fn convert(dir: &Path, seed: u64, bvh: bool) -> PathBuf {
    let mut rng = Rng::lcg(seed);
    let model = ImportedModel {
        meshes: vec![mesh(&mut rng, 400, "a"), mesh(&mut rng, 3, "b")],
        ..Default::default()
    };
    let path = dir.join("o.object");
    convert_model(&model, &path, ConvertOptions { target: 4.0, grid: None, bvh }, &mut |_, _| None).unwrap();
    path
}

fn scene(object: &Path) -> Scene {
    let def = SceneDef {
        resources: vec![objects::resource("o", object)],
        instances: vec![objects::instance("o", TransformChain::default())],
        instance_tables: Vec::new(),
        ..Default::default()
    };
    let mut s = Scene::from_def(&object.with_extension("scene"), &def).unwrap();
    s.set_accel(Accel::BVHS);
    s
}

/// The first mesh's blob, opened, and the path of its stored BVH.
fn first_mesh(object: &Path) -> (MeshBlob, PathBuf) {
    let o = read_object(object).unwrap();
    let m = &o.meshes[0];
    (MeshBlob::open(&m.blob_path, None).unwrap(), m.bvh_path.clone().expect("meshconv stores a BVH"))
}

fn rays(n: usize) -> Vec<Ray> {
    let mut rng = Rng::lcg(99);
    (0..n)
        .map(|_| {
            let o = rng.vec(-12.0, 12.0);
            Ray::new(o, rng.vec(-3.0, 3.0) - o)
        })
        .collect()
}

fn hits(s: &Scene) -> Vec<Option<(u32, u32, u32)>> {
    let mut ctx = TraceCtx::new(s);
    rays(2000)
        .iter()
        .map(|r| s.intersect(r, &mut ctx).map(|h| (h.t.to_bits(), h.instance, h.stored)))
        .collect()
}

#[test]
fn saved_tree_maps_back_equal_and_traces_the_same() {
    let dir = tempfile::tempdir().unwrap();
    let obj = convert(dir.path(), 1, true);
    let (blob, bvh_path) = first_mesh(&obj);
    for width in [Width::W8, Width::W4] {
        let built = MeshBvh::build_from_blob(&blob, width);
        built.save(&bvh_path, &blob).unwrap();
        let loaded = MeshBvh::load(&bvh_path, &blob, width).unwrap();
        assert!(loaded.blocks.is_mapped());
        assert_eq!(&built.nodes8.nodes[..], &loaded.nodes8.nodes[..]);
        assert_eq!(&built.nodes4.nodes[..], &loaded.nodes4.nodes[..]);
        assert_eq!(built.nodes8.root_leaf, loaded.nodes8.root_leaf);
        assert_eq!(&built.blocks[..], &loaded.blocks[..]);
        assert_eq!(built.triangles, loaded.triangles);
        // Saved from the map, the file is byte for byte the same.
        let bytes = std::fs::read(&bvh_path).unwrap();
        loaded.save(&dir.path().join("again.bvh"), &blob).unwrap();
        assert_eq!(bytes, std::fs::read(dir.path().join("again.bvh")).unwrap());
        // The other width is refused, naming the width field.
        let other = if width == Width::W8 { Width::W4 } else { Width::W8 };
        let e = MeshBvh::load(&bvh_path, &blob, other).unwrap_err().to_string();
        assert!(e.contains("byte 12") && e.contains("wide"), "{e}");
    }
    MeshBvh::build_from_blob(&blob, Width::best()).save(&bvh_path, &blob).unwrap();
    // A mesh of three triangles: the whole tree is one leaf (no nodes).
    let o = read_object(&obj).unwrap();
    let small = MeshBlob::open(&o.meshes[1].blob_path, None).unwrap();
    let b = MeshBvh::load(o.meshes[1].bvh_path.as_ref().unwrap(), &small, Width::best()).unwrap();
    assert!(b.nodes8.nodes.is_empty() && b.nodes4.nodes.is_empty());

    // A scene with stored trees hits exactly what one that builds them hits.
    let stored = scene(&obj);
    assert!(stored.meshes.iter().all(|m| m.bvh_is_stored()) && stored.warnings.is_empty());
    let d2 = tempfile::tempdir().unwrap();
    let built = scene(&convert(d2.path(), 1, false));
    assert!(built.meshes.iter().all(|m| !m.bvh_is_stored() && m.bvh_path.is_none()));
    assert_eq!(hits(&stored), hits(&built));
    assert!(hits(&stored).iter().filter(|h| h.is_some()).count() > 100);
}

/// Rewrites both checksums so that a change gets past them to the checks behind.
fn reseal(b: &mut [u8]) {
    let pcrc = crc32fast::hash(&b[BVH_HEADER_BYTES..]);
    b[80..84].copy_from_slice(&pcrc.to_le_bytes());
    let hcrc = crc32fast::hash(&b[0..84]);
    b[84..88].copy_from_slice(&hcrc.to_le_bytes());
}

#[test]
fn damage_is_refused_with_the_place_at_fault() {
    let dir = tempfile::tempdir().unwrap();
    let obj = convert(dir.path(), 2, true);
    let (blob, bvh_path) = first_mesh(&obj);
    let w = Width::best();
    let good = std::fs::read(&bvh_path).unwrap();
    let try_load = |bytes: &[u8]| {
        let p = dir.path().join("t.bvh");
        std::fs::write(&p, bytes).unwrap();
        MeshBvh::load(&p, &blob, w).map(|_| ()).map_err(|e| e.to_string())
    };
    assert_eq!(try_load(&good), Ok(()));
    let le = |b: &[u8], o: usize| u32::from_le_bytes(b[o..o + 4].try_into().unwrap());
    let nodes = le(&good, 24) as usize;
    assert!(nodes > 1);
    let node_bytes = le(&good, 16) as usize;
    let blocks_off = u64::from_le_bytes(good[64..72].try_into().unwrap()) as usize;

    // `good` with one change, its checksums left as they were or made right again.
    let edited = |f: &dyn Fn(&mut Vec<u8>)| {
        let mut b = good.clone();
        f(&mut b);
        b
    };
    let resealed = |f: &dyn Fn(&mut Vec<u8>)| {
        let mut b = edited(f);
        reseal(&mut b);
        b
    };
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("empty", vec![], "byte 0"),
        ("short header", good[..100].to_vec(), "inside the 128-byte BVH header"),
        ("foreign", vec![b'x'; 300], "magic"),
        ("truncated", good[..good.len() - 8].to_vec(), "truncated"),
        ("longer", [&good[..], &[0u8; 64]].concat(), "truncated or foreign"),
        ("payload bit", edited(&|b| b[200] ^= 4), "payload checksum"),
        ("header bit", edited(&|b| b[25] ^= 1), "header checksum"),
        ("version", resealed(&|b| b[8] = 2), "version 2"),
        ("width", resealed(&|b| b[12] = 6), "node width 6"),
        ("node size", resealed(&|b| b[16] ^= 8), "node and block sizes"),
        ("stale", resealed(&|b| b[48] ^= 1), "stale"),
        ("flags", resealed(&|b| b[52] = 1), "flags"),
        ("counts", resealed(&|b| b[24] ^= 1), "section offsets"),
        ("huge count", resealed(&|b| b[32..36].copy_from_slice(&u32::MAX.to_le_bytes())), "section offsets"),
        (
            // The root's first child refers back to the root: a cycle.
            "cycle",
            resealed(&|b| {
                let at = BVH_HEADER_BYTES + node_bytes - 4 * (node_bytes / 56);
                let first_child =
                    (0..node_bytes / 56).map(|k| at + 4 * k).find(|&o| le(b, o) < (1 << 31)).unwrap();
                b[first_child..first_child + 4].copy_from_slice(&0u32.to_le_bytes());
            }),
            "out of order or twice",
        ),
        (
            // A node's box made NaN.
            "nan box",
            resealed(&|b| {
                let o = BVH_HEADER_BYTES;
                b[o..o + 4].copy_from_slice(&f32::NAN.to_le_bytes());
            }),
            "non-finite box",
        ),
        (
            // The first block's first lane names a stored triangle beyond the blob.
            "stored index",
            resealed(&|b| {
                let o = blocks_off + 320;
                b[o..o + 4].copy_from_slice(&(1u32 << 30).to_le_bytes());
            }),
            "is not a copy of source triangle",
        ),
    ];
    for (name, bytes, want) in cases {
        let e = try_load(&bytes).expect_err(name);
        assert!(e.contains("t.bvh") && e.contains(want), "{name}: {e}");
    }
}

/// Random damage behind valid checksums: every result is a tree or an error, never a panic,
/// and a tree that loads traces without one.
#[test]
fn resealed_random_damage_never_panics() {
    let dir = tempfile::tempdir().unwrap();
    let obj = convert(dir.path(), 3, true);
    let (blob, bvh_path) = first_mesh(&obj);
    let good = std::fs::read(&bvh_path).unwrap();
    let p = dir.path().join("r.bvh");
    let mut rng = Rng::lcg(7);
    let rs = rays(50);
    let mut loaded = 0;
    for i in 0..300 {
        let mut b = good.clone();
        for _ in 0..1 + i % 4 {
            let at = (rng.f() * b.len() as f32) as usize % b.len();
            let at = if i % 3 == 0 { at % BVH_HEADER_BYTES } else { at.max(BVH_HEADER_BYTES) };
            b[at] ^= 1 << (rng.f() * 8.0) as u32;
        }
        reseal(&mut b);
        std::fs::write(&p, &b).unwrap();
        if let Ok(t) = MeshBvh::load(&p, &blob, Width::best()) {
            loaded += 1;
            let mut tests = 0;
            for r in &rs {
                let _ = t.intersect::<false>(r, &mut tests);
                let _ = t.intersect::<true>(r, &mut tests);
            }
        }
    }
    // Flipped bounds or vertex bits still make valid trees: some must load.
    assert!(loaded > 0);
}

#[test]
fn scene_rebuilds_a_refused_tree_with_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let obj = convert(dir.path(), 4, true);
    let reference = hits(&scene(&obj));
    let (_, bvh_path) = first_mesh(&obj);
    let mut b = std::fs::read(&bvh_path).unwrap();
    let n = b.len();
    b[n - 100] ^= 1;
    std::fs::write(&bvh_path, &b).unwrap();
    let s = scene(&obj);
    assert_eq!(s.warnings.len(), 1, "{:?}", s.warnings);
    assert!(
        s.warnings[0].contains("payload checksum") && s.warnings[0].contains("from its blob"),
        "{}",
        s.warnings[0]
    );
    assert!(!s.meshes[0].bvh_is_stored() && s.meshes[1].bvh_is_stored());
    assert_eq!(hits(&s), reference);
    // A missing file: the same.
    std::fs::remove_file(&bvh_path).unwrap();
    let s = scene(&obj);
    assert_eq!(s.warnings.len(), 1);
    assert_eq!(hits(&s), reference);
}
