//! The stored instance BVH (`.ibvh`): `Scene::store_instance_bvh` writes the tree a load would
//! build, a load maps it and traces exactly as one that builds it; a stale or damaged file is
//! refused with the byte or invariant at fault (never a panic), and the scene builds the tree
//! with a warning.

use coray_accel::bvh::instances_file::{ibvh_path, IBVH_HEADER_BYTES};
use coray_accel::bvh::InstanceBvh;
use coray_accel::meshconv::ConvertOptions;
use coray_accel::{Accel, Scene, TraceCtx};
use coray_formats::import::{ImportedMesh, ImportedModel};
use coray_formats::scene::{write_scene, SceneDef};
use coray_formats::{TransformChain, TransformOp};
use coray_geom::{Ray, Vec3};
use coray_testkit::{objects, Rng};
use std::path::{Path, PathBuf};

/// A scene of 300 instances of one small mesh, scattered, rotated and scaled, in `dir`.
fn scene_file(dir: &Path, seed: u64) -> PathBuf {
    let mut rng = Rng::lcg(seed);
    let (positions, triangles) = rng.triangle_soup(60, -1.0, 1.0, 0.3);
    let m = ImportedMesh {
        name: "m".into(),
        positions,
        normals: None,
        triangles,
        texcoords: None,
        material: None,
    };
    let model = ImportedModel { meshes: vec![m], ..Default::default() };
    let opts = ConvertOptions { target: 4.0, grid: None, bvh: true, form: Default::default() };
    let res = objects::convert(&model, &dir.join("o.object"), opts, "o");
    let instances = (0..300)
        .map(|_| {
            let ops = vec![
                TransformOp::Scale(Vec3::splat(rng.range(0.3, 1.5))),
                TransformOp::Rotate { axis: rng.vec(-1.0, 1.0), degrees: rng.range(0.0, 360.0) },
                TransformOp::Translate(rng.vec(-20.0, 20.0)),
            ];
            objects::instance("o", TransformChain::new(ops))
        })
        .collect();
    let def = SceneDef { resources: vec![res], instances, instance_tables: Vec::new(), ..Default::default() };
    let path = dir.join("s.scene");
    write_scene(&path, &def).unwrap();
    path
}

fn hits(s: &Scene) -> Vec<Option<(u32, u32, u32, u32)>> {
    let mut rng = Rng::lcg(5);
    let mut ctx = TraceCtx::new(s);
    (0..3000)
        .map(|_| {
            let o = rng.vec(-30.0, 30.0);
            let r = Ray::new(o, rng.vec(-15.0, 15.0) - o);
            s.intersect(&r, &mut ctx).map(|h| (h.t.to_bits(), h.instance, h.prim, h.u.to_bits()))
        })
        .collect()
}

#[test]
fn stored_tree_is_the_built_one_and_traces_the_same() {
    let dir = tempfile::tempdir().unwrap();
    let path = scene_file(dir.path(), 1);
    let built = Scene::load_with(&path, Accel::BVHS).unwrap();
    assert!(!built.instance_bvh.as_ref().unwrap().is_stored());
    assert_eq!(Scene::store_instance_bvh(&path, false, false).unwrap(), (300, true));
    // A second call finds it stored and fitting; `rebuild` writes it again, the same bytes.
    let bytes = std::fs::read(ibvh_path(&path)).unwrap();
    assert_eq!(Scene::store_instance_bvh(&path, false, false).unwrap(), (300, false));
    assert_eq!(Scene::store_instance_bvh(&path, true, false).unwrap(), (300, true));
    assert_eq!(bytes, std::fs::read(ibvh_path(&path)).unwrap());
    let stored = Scene::load_with(&path, Accel::BVHS).unwrap();
    assert!(stored.warnings.is_empty(), "{:?}", stored.warnings);
    let sb = stored.instance_bvh.as_ref().unwrap();
    assert!(sb.is_stored());
    assert_eq!(&sb.tree.nodes[..], &built.instance_bvh.as_ref().unwrap().tree.nodes[..]);
    let h = hits(&stored);
    assert!(h.iter().filter(|h| h.is_some()).count() > 200);
    assert_eq!(h, hits(&built));
    // A small tree is walked through its decoded nodes; walked through the quantised ones it
    // answers the same, ray by ray and in packets.
    let mut quantised = Scene::load_with(&path, Accel::BVHS).unwrap();
    assert!(quantised.instance_bvh.as_ref().unwrap().decoded.is_some());
    let packets = |s: &Scene| {
        let mut rng = Rng::lcg(8);
        let mut ctx = TraceCtx::new(s);
        let eye = rng.vec(-30.0, 30.0);
        let rays: Vec<Ray> = (0..4096).map(|_| Ray::new(eye, rng.vec(-15.0, 15.0) - eye)).collect();
        let mut out = vec![None; rays.len()];
        for (r, o) in rays.chunks(16).zip(out.chunks_mut(16)) {
            if !s.intersect_packet(r, o, &mut ctx) {
                for (r, o) in r.iter().zip(o) {
                    *o = s.intersect(r, &mut ctx);
                }
            }
        }
        out.iter().map(|h| h.map(|h| (h.t.to_bits(), h.instance, h.prim))).collect::<Vec<_>>()
    };
    let want = packets(&stored);
    quantised.instance_bvh.as_mut().unwrap().decoded = None;
    assert_eq!(hits(&quantised), h);
    assert_eq!(packets(&quantised), want);
    assert!(want.iter().filter(|h| h.is_some()).count() > 200);
    // The grid tier ignores it.
    let grid = Scene::load_with(&path, Accel::GRIDS).unwrap();
    assert!(grid.instance_bvh.is_none());

    // A compact tree (`coray bvh --compact`): stored in place of the plain one, kept by a
    // later call with or without `compact`, fewer nodes and a leaf order, the same answers ray
    // by ray and in packets, through decoded and quantised nodes.
    assert_eq!(Scene::store_instance_bvh(&path, false, true).unwrap(), (300, true));
    assert_eq!(Scene::store_instance_bvh(&path, false, true).unwrap(), (300, false));
    assert_eq!(Scene::store_instance_bvh(&path, false, false).unwrap(), (300, false));
    let mut compact = Scene::load_with(&path, Accel::BVHS).unwrap();
    assert!(compact.warnings.is_empty(), "{:?}", compact.warnings);
    let cb = compact.instance_bvh.as_ref().unwrap();
    assert!(cb.is_stored() && cb.leaves.as_ref().is_some_and(|l| l.len() == 300));
    assert!(
        cb.tree.nodes.len() * 2 < sb.tree.nodes.len(),
        "{} against {}",
        cb.tree.nodes.len(),
        sb.tree.nodes.len()
    );
    assert_eq!(hits(&compact), h);
    assert_eq!(packets(&compact), want);
    compact.instance_bvh.as_mut().unwrap().decoded = None;
    assert_eq!(hits(&compact), h);
    assert_eq!(packets(&compact), want);
    // `rebuild` without `compact` stores the plain tree again, the same bytes as before.
    assert_eq!(Scene::store_instance_bvh(&path, true, false).unwrap(), (300, true));
    assert_eq!(bytes, std::fs::read(ibvh_path(&path)).unwrap());
}

/// Rewrites both checksums so that a change gets past them to the checks behind.
fn reseal(b: &mut [u8]) {
    let p = crc32fast::hash(&b[IBVH_HEADER_BYTES..]);
    b[48..52].copy_from_slice(&p.to_le_bytes());
    let mut h = crc32fast::Hasher::new();
    h.update(&b[0..52]);
    h.update(&b[56..IBVH_HEADER_BYTES]);
    let h = h.finalize();
    b[52..56].copy_from_slice(&h.to_le_bytes());
}

#[test]
fn damage_and_staleness_are_refused_with_the_place_at_fault() {
    let dir = tempfile::tempdir().unwrap();
    let path = scene_file(dir.path(), 2);
    Scene::store_instance_bvh(&path, false, false).unwrap();
    let s = Scene::load_with(&path, Accel::BVHS).unwrap();
    let reference = hits(&s);
    let good = std::fs::read(ibvh_path(&path)).unwrap();
    let n = s.instances.len();
    let boxes = |i: usize| s.instance_box(i);
    let try_load = |bytes: &[u8]| {
        let p = dir.path().join("t.ibvh");
        std::fs::write(&p, bytes).unwrap();
        InstanceBvh::load(&p, n, boxes).map(|_| ()).map_err(|e| e.to_string())
    };
    assert_eq!(try_load(&good), Ok(()));
    let le = |b: &[u8], o: usize| u32::from_le_bytes(b[o..o + 4].try_into().unwrap());
    let nodes = le(&good, 16) as usize;
    assert!(nodes > 10);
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
    // The node (after the header) and slot of the first leaf, and of the first inner child.
    let slot = |want_leaf: bool| {
        (0..nodes)
            .flat_map(|i| (0..8).map(move |k| (i, k)))
            .find(|&(i, k)| {
                let c = le(&good, IBVH_HEADER_BYTES + 96 * i + 64 + 4 * k);
                c != u32::MAX && (c >> 31 == 1) == want_leaf
            })
            .unwrap()
    };
    let (leaf_node, leaf_k) = slot(true);
    let (inner_node, inner_k) = slot(false);
    // The grid line of row r (min x, max x, min y, ...) of slot k of node i.
    let at = |i: usize, r: usize, k: usize| IBVH_HEADER_BYTES + 96 * i + 16 + 8 * r + k;
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("empty", vec![], "byte 0"),
        ("foreign", vec![b'x'; 300], "magic"),
        ("truncated", good[..good.len() - 8].to_vec(), "truncated"),
        ("longer", [&good[..], &[0u8; 96]].concat(), "truncated or foreign"),
        ("payload bit", edited(&|b| b[300] ^= 4), "payload checksum"),
        ("header bit", edited(&|b| b[17] ^= 1), "header checksum"),
        ("version", resealed(&|b| b[8] = 1), "version 1"),
        ("node size", resealed(&|b| b[12] = 128), "bytes per node"),
        ("count", resealed(&|b| b[24] ^= 1), "instances"),
        ("stale boxes", resealed(&|b| b[32] ^= 1), "stale"),
        ("flags", resealed(&|b| b[36] = 2), "flags"),
        ("leaf order without its flag", resealed(&|b| b[56] = 3), "leaf order of 3 entries"),
        ("reserved", resealed(&|b| b[100] = 1), "byte 100"),
        ("node count", resealed(&|b| b[16] ^= 1), "truncated or foreign"),
        (
            "leaf box",
            resealed(&|b| {
                let o = at(leaf_node, 1, leaf_k);
                b[o] = b[o].wrapping_sub(1);
            }),
            "is not the node its children's boxes give",
        ),
        (
            "inner box",
            resealed(&|b| {
                let o = at(inner_node, 1, inner_k);
                b[o] = b[o].wrapping_add(1);
            }),
            "is not the node its children's boxes give",
        ),
        (
            "grid",
            resealed(&|b| b[IBVH_HEADER_BYTES + 96 * inner_node + 13] ^= 1),
            "is not the node its children's boxes give",
        ),
        ("exponent", resealed(&|b| b[IBVH_HEADER_BYTES + 96 * inner_node + 12] = 0x80), "exponent"),
        (
            "leaf twice",
            resealed(&|b| {
                let o = IBVH_HEADER_BYTES + 96 * leaf_node + 64 + 4 * leaf_k;
                let other = (0..8)
                    .map(|k| IBVH_HEADER_BYTES + 96 * leaf_node + 64 + 4 * k)
                    .find(|&p| p != o && le(b, p) >> 31 == 1 && le(b, p) != u32::MAX)
                    .unwrap();
                let v = le(b, o);
                b[other..other + 4].copy_from_slice(&v.to_le_bytes());
            }),
            "twice",
        ),
    ];
    for (name, bytes, want) in cases {
        let e = try_load(&bytes).expect_err(name);
        assert!(e.contains("t.ibvh") && e.contains(want), "{name}: {e}");
    }

    // A scene whose stored tree no longer fits (an instance moved) builds it, with a warning,
    // and traces as the rebuilt scene does.
    let mut text = std::fs::read_to_string(&path).unwrap();
    let first = text.find("<transform type=\"translate\"").unwrap();
    text.insert_str(first, "<transform type=\"translate\" x=\"0.5\" y=\"0\" z=\"0\" />\n    ");
    std::fs::write(&path, &text).unwrap();
    let moved = Scene::load_with(&path, Accel::BVHS).unwrap();
    assert_eq!(moved.warnings.len(), 1, "{:?}", moved.warnings);
    assert!(
        moved.warnings[0].contains("stale") && moved.warnings[0].contains("coray bvh"),
        "{}",
        moved.warnings[0]
    );
    assert!(!moved.instance_bvh.as_ref().unwrap().is_stored());
    std::fs::remove_file(ibvh_path(&path)).unwrap();
    let rebuilt = Scene::load_with(&path, Accel::BVHS).unwrap();
    assert!(rebuilt.warnings.is_empty());
    assert_eq!(hits(&moved), hits(&rebuilt));
    assert_ne!(hits(&moved), reference);
}

/// A compact tree's leaf order, damaged behind valid checksums, is refused with what is wrong.
#[test]
fn a_damaged_leaf_order_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = scene_file(dir.path(), 4);
    Scene::store_instance_bvh(&path, false, true).unwrap();
    let s = Scene::load_with(&path, Accel::BVHS).unwrap();
    let good = std::fs::read(ibvh_path(&path)).unwrap();
    let n = s.instances.len();
    let le = |b: &[u8], o: usize| u32::from_le_bytes(b[o..o + 4].try_into().unwrap());
    assert_eq!(le(&good, 36), 1, "flag bit 0: a leaf order");
    let order = IBVH_HEADER_BYTES + 96 * le(&good, 16) as usize;
    assert_eq!(good.len(), order + 4 * n);
    let try_load = |bytes: &[u8]| {
        let p = dir.path().join("t.ibvh");
        std::fs::write(&p, bytes).unwrap();
        InstanceBvh::load(&p, n, |i| s.instance_box(i)).map(|_| ()).map_err(|e| e.to_string())
    };
    assert_eq!(try_load(&good), Ok(()));
    let resealed = |f: &dyn Fn(&mut Vec<u8>)| {
        let mut b = good.clone();
        f(&mut b);
        reseal(&mut b);
        b
    };
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("an entry twice", resealed(&|b| b.copy_within(order..order + 4, order + 4)), "twice"),
        (
            "an entry beyond",
            resealed(&|b| b[order..order + 4].copy_from_slice(&(n as u32 + 5).to_le_bytes())),
            "beyond",
        ),
        ("no flag", resealed(&|b| b[36] = 0), "leaf order of 300 entries"),
        (
            "shorter",
            resealed(&|b| {
                b.truncate(b.len() - 4);
                b[56] = (n - 1) as u8;
                let len = b.len() as u64;
                b[40..48].copy_from_slice(&len.to_le_bytes());
            }),
            "places of a leaf order of 299",
        ),
        (
            "swapped entries",
            resealed(&|b| {
                let (x, y) = (le(b, order), le(b, order + 4 * (n - 1)));
                b[order..order + 4].copy_from_slice(&y.to_le_bytes());
                b[order + 4 * (n - 1)..order + 4 * n].copy_from_slice(&x.to_le_bytes());
            }),
            "is not the node its children's boxes give",
        ),
    ];
    for (name, bytes, want) in cases {
        let e = try_load(&bytes).expect_err(name);
        assert!(e.contains("t.ibvh") && e.contains(want), "{name}: {e}");
    }
}

/// Random damage behind valid checksums: every result is a tree or an error, never a panic,
/// and a tree that loads traces as the built one.
#[test]
fn resealed_random_damage_never_panics() {
    let dir = tempfile::tempdir().unwrap();
    let path = scene_file(dir.path(), 3);
    for compact in [false, true] {
        damage_tree(&path, compact, dir.path());
    }
}

fn damage_tree(path: &Path, compact: bool, dir: &Path) {
    Scene::store_instance_bvh(path, true, compact).unwrap();
    let good = std::fs::read(ibvh_path(path)).unwrap();
    let mut s = Scene::load_with(path, Accel::BVHS).unwrap();
    assert_eq!(s.instance_bvh.as_ref().unwrap().leaves.is_some(), compact);
    let reference = hits(&s);
    let n = s.instances.len();
    let p = dir.join("r.ibvh");
    let mut rng = Rng::lcg(11);
    for i in 0..300 {
        let mut b = good.clone();
        let mut flips = Vec::new();
        for _ in 0..1 + i % 3 {
            let at = (rng.f() * b.len() as f32) as usize % b.len();
            let at = if i % 4 == 0 { at % IBVH_HEADER_BYTES } else { at.max(IBVH_HEADER_BYTES) };
            let bit = (rng.f() * 8.0) as u32;
            b[at] ^= 1 << bit;
            flips.push((
                at,
                bit,
                (at.saturating_sub(IBVH_HEADER_BYTES)) / 96,
                (at.saturating_sub(IBVH_HEADER_BYTES)) % 96,
            ));
        }
        reseal(&mut b);
        std::fs::write(&p, &b).unwrap();
        let held: Vec<_> = (0..n).map(|i| s.instance_box(i)).collect();
        if let Ok(t) = InstanceBvh::load(&p, n, |i| held[i]) {
            // What passes the checks answers as the built tree does.
            s.instance_bvh = Some(t);
            let h = hits(&s);
            let d: Vec<_> = h
                .iter()
                .zip(&reference)
                .enumerate()
                .filter(|(_, (a, b))| a != b)
                .map(|(k, (a, b))| (k, *a, *b))
                .take(3)
                .collect();
            assert!(
                d.is_empty(),
                "damage {i} {flips:?} (compact {compact}) passed the checks but changed hits {d:?}"
            );
        }
    }
}
