//! The stored BVH (`.bvh`): a saved tree maps back equal to the built one and traces the same;
//! its shading table and blocks give what the blob gives, bit for bit, and files of earlier
//! versions are refused and rebuilt; every kind of damage is refused with the byte or invariant at fault (never a
//! panic), and a scene whose stored tree is refused rebuilds it from the blob with a warning.

use coray_accel::bvh::file::BVH_HEADER_BYTES;
use coray_accel::bvh::leaves::{same_bits, Leaves, SlotForm, Slots};
use coray_accel::bvh::{MeshBvh, Width};
use coray_accel::meshconv::{convert_model, ConvertOptions};
use coray_accel::{Accel, Scene, TraceCtx};
use coray_formats::blob::MeshBlob;
use coray_formats::import::{ImportedMesh, ImportedModel, ImportedTexture};
use coray_formats::object::{read_object, Material};
use coray_formats::scene::SceneDef;
use coray_formats::TransformChain;
use coray_geom::{Ray, Vec3};
use coray_testkit::{objects, Rng};
use std::path::{Path, PathBuf};

fn mesh(rng: &mut Rng, n: usize, name: &str) -> ImportedMesh {
    let (positions, triangles) = rng.triangle_soup(n, -5.0, 5.0, 0.7);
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
    convert_model(
        &model,
        &path,
        ConvertOptions { target: 4.0, grid: None, bvh, form: Default::default() },
        &mut |_, _| None,
    )
    .unwrap();
    path
}

fn scene(object: &Path) -> Scene {
    scene_with(object, Accel::BVHS)
}

fn scene_with(object: &Path, accel: Accel) -> Scene {
    let def = SceneDef {
        resources: vec![objects::resource("o", object)],
        instances: vec![objects::instance("o", TransformChain::default())],
        instance_tables: Vec::new(),
        ..Default::default()
    };
    let mut s = Scene::from_def(&object.with_extension("scene"), &def).unwrap();
    s.set_accel(accel);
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
        assert!(loaded.leaves.is_mapped() && !loaded.leaves.is_indexed());
        assert_eq!(&built.nodes8.nodes[..], &loaded.nodes8.nodes[..]);
        assert_eq!(&built.nodes4.nodes[..], &loaded.nodes4.nodes[..]);
        assert_eq!(built.nodes8.root_leaf, loaded.nodes8.root_leaf);
        assert_eq!(blocks(&built), blocks(&loaded));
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

/// Indexed leaves: the same blocks, bit for bit, as the tree they were made from, in fewer
/// bytes; stored and mapped back the same (byte for byte when saved again); a scene of them
/// hits exactly what one with blocks hits, ray by ray and in packets.
#[test]
fn indexed_leaves_make_the_same_blocks_and_hits() {
    let dir = tempfile::tempdir().unwrap();
    let obj = convert(dir.path(), 2, true);
    let reference = hits(&scene(&obj));
    let reference_packets = packet_hits(&scene(&obj));
    let o = read_object(&obj).unwrap();
    for m in &o.meshes {
        let blob = MeshBlob::open(&m.blob_path, None).unwrap();
        let bvh_path = m.bvh_path.as_ref().unwrap();
        for width in [Width::W8, Width::W4] {
            let built = MeshBvh::build_from_blob(&blob, width);
            let indexed = built.clone().indexed_from_blob(&blob).unwrap();
            assert!(indexed.leaves.is_indexed());
            assert_eq!(blocks(&built), blocks(&indexed));
            // Made lane by lane (the portable path) or with AVX2's gathers: the same bits.
            let mut portable = indexed.clone();
            portable.set_simd(false);
            let same = |a: &MeshBvh, b: &MeshBvh| {
                (0..a.leaves.len()).all(|i| same_bits(&a.leaves.block(i), &b.leaves.block(i)))
            };
            assert!(same(&portable, &indexed) && same(&portable, &built));
            indexed.save(bvh_path, &blob).unwrap();
            let loaded = MeshBvh::load(bvh_path, &blob, width).unwrap();
            assert!(loaded.leaves.is_indexed() && loaded.leaves.is_mapped());
            assert_eq!(blocks(&built), blocks(&loaded));
            let bytes = std::fs::read(bvh_path).unwrap();
            loaded.save(&dir.path().join("again.bvh"), &blob).unwrap();
            assert_eq!(bytes, std::fs::read(dir.path().join("again.bvh")).unwrap());
            // A place beyond the positions is refused at load, naming it.
            let mut damaged = bytes.clone();
            let blocks_off = u64::from_le_bytes(damaged[64..72].try_into().unwrap()) as usize;
            damaged[blocks_off..blocks_off + 2].copy_from_slice(&0xFFFFu16.to_le_bytes());
            reseal(&mut damaged);
            let p = dir.path().join("damaged.bvh");
            std::fs::write(&p, &damaged).unwrap();
            let e = MeshBvh::load(&p, &blob, width).unwrap_err().to_string();
            assert!(e.contains("names position 65535"), "{e}");
            // These meshes' leaves take two-byte places and ids (one cache line a block): the
            // first lane's id past the mesh's triangles, or marked unused while its places
            // name positions, is refused.
            let Leaves::Indexed(x) = &loaded.leaves else { panic!("indexed leaves") };
            assert_eq!(x.slots.form(), SlotForm::Narrow);
            assert_eq!(u32::from_le_bytes(bytes[20..24].try_into().unwrap()), 64);
            let source = blob.source_triangles() as u16;
            for (id, want) in [
                (source, format!("source triangle {source} is not in the blob")),
                (u16::MAX, "is unused but names position".into()),
            ] {
                let mut damaged = bytes.clone();
                damaged[blocks_off + 48..blocks_off + 50].copy_from_slice(&id.to_le_bytes());
                reseal(&mut damaged);
                std::fs::write(&p, &damaged).unwrap();
                let e = MeshBvh::load(&p, &blob, width).unwrap_err().to_string();
                assert!(e.contains(&want), "{e}");
            }
            // Made from other corners, the leaves are refused.
            let e = built
                .clone()
                .indexed(blob.source_triangles(), |_| {
                    Some([Vec3::ZERO, Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0)])
                })
                .unwrap_err();
            assert!(e.contains("do not make its corner and edges"), "{e}");
        }
        MeshBvh::build_from_blob(&blob, Width::best())
            .indexed_from_blob(&blob)
            .unwrap()
            .save(bvh_path, &blob)
            .unwrap();
    }
    let s = scene(&obj);
    assert!(s.meshes.iter().all(|m| m.bvh_is_stored() && m.bvh().unwrap().leaves.is_indexed()));
    assert!(s.warnings.is_empty(), "{:?}", s.warnings);
    assert_eq!(hits(&s), reference);
    assert_eq!(packet_hits(&s), reference_packets);
    assert!(reference_packets.iter().filter(|h| h.is_some()).count() > 100);

    // On a mesh of shared vertices, indexed leaves take fewer bytes than the blocks.
    let sheet = convert_textured(dir.path());
    let (blob, _) = first_mesh(&sheet);
    let built = MeshBvh::build_from_blob(&blob, Width::best());
    let indexed = built.clone().indexed_from_blob(&blob).unwrap();
    let ((b0, p0), (b1, p1)) = (built.leaves.bytes(), indexed.leaves.bytes());
    assert_eq!((p0, p1), (0, 12 * 25 * 25));
    assert!(2 * (b1 + p1) < b0, "{b1} + {p1} bytes against {b0}");
}

/// Quantised nodes (8-wide trees, of blocks or indexed leaves): boxes that only grow, so the
/// same closest hits bit for bit and an any-hit exactly where the exact tree finds one, ray by
/// ray and in packets, in fewer bytes; stored and mapped back the same (byte for byte when
/// saved again); the flag on a 4-wide tree is refused, naming it.
#[test]
fn quantised_nodes_give_the_same_hits() {
    let dir = tempfile::tempdir().unwrap();
    let obj = convert(dir.path(), 2, true);
    let reference = hits(&scene(&obj));
    let reference_packets = any_as_bool(packet_hits(&scene(&obj)));
    let o = read_object(&obj).unwrap();
    let rs = rays(3000);
    let tree_hits = |t: &MeshBvh| {
        let mut tests = 0;
        rs.iter()
            .map(|r| {
                let c = t
                    .intersect::<false>(r, &mut tests)
                    .map(|(h, p, id)| ([h.t, h.u, h.v].map(f32::to_bits), p, id));
                (c, t.intersect::<true>(r, &mut tests).is_some())
            })
            .collect::<Vec<_>>()
    };
    for (i, m) in o.meshes.iter().enumerate() {
        let blob = MeshBlob::open(&m.blob_path, None).unwrap();
        let bvh_path = m.bvh_path.as_ref().unwrap();
        let built = MeshBvh::build_from_blob(&blob, Width::W8);
        for indexed in [false, true] {
            let exact = if indexed { built.clone().indexed_from_blob(&blob).unwrap() } else { built.clone() };
            let q = exact.clone().quantised();
            assert!(q.is_quantised() && q.nodes8.nodes.is_empty());
            assert_eq!(q.wide8().nodes.len(), exact.nodes8.nodes.len());
            let want = tree_hits(&exact);
            // The first mesh has 400 triangles, the second 3.
            assert!(i > 0 || want.iter().filter(|h| h.0.is_some()).count() > 50);
            assert_eq!(tree_hits(&q), want);
            let mut portable = q.clone();
            portable.set_simd(false);
            assert_eq!(tree_hits(&portable), want);
            q.save(bvh_path, &blob).unwrap();
            let loaded = MeshBvh::load(bvh_path, &blob, Width::W8).unwrap();
            assert!(loaded.is_quantised() && loaded.leaves.is_indexed() == indexed);
            assert_eq!(tree_hits(&loaded), want);
            let bytes = std::fs::read(bvh_path).unwrap();
            assert_eq!(u32::from_le_bytes(bytes[16..20].try_into().unwrap()), 96);
            loaded.save(&dir.path().join("again.bvh"), &blob).unwrap();
            assert_eq!(bytes, std::fs::read(dir.path().join("again.bvh")).unwrap());
            // A 4-wide tree has no quantised form.
            assert!(!MeshBvh::build_from_blob(&blob, Width::W4).quantised().is_quantised());
            // Damage to a quantised node behind valid checksums is refused, naming it: an
            // exponent out of range, a non-zero pad byte, a child node's box shrunk, lines in an
            // unused slot.
            let at = |b: &[u8], i: usize| u64::from_le_bytes(b[56..64].try_into().unwrap()) as usize + 96 * i;
            let damaged = |i: usize, f: &dyn Fn(&mut [u8])| {
                let mut b = bytes.clone();
                let o = at(&b, i);
                f(&mut b[o..o + 96]);
                reseal(&mut b);
                let p = dir.path().join("damaged.bvh");
                std::fs::write(&p, &b).unwrap();
                MeshBvh::load(&p, &blob, Width::W8).map(|_| ()).unwrap_err().to_string()
            };
            let nodes = u32::from_le_bytes(bytes[24..28].try_into().unwrap()) as usize;
            if nodes > 0 {
                let e = damaged(0, &|n| n[12] = 0x80);
                assert!(e.contains("quantised node 0 axis 0 has exponent -128"), "{e}");
                let e = damaged(nodes - 1, &|n| n[15] = 1);
                assert!(e.contains(&format!("quantised node {} has a non-zero pad", nodes - 1)), "{e}");
            }
            let child = |i: usize, k: usize| {
                let o = at(&bytes, i) + 64 + 4 * k;
                u32::from_le_bytes(bytes[o..o + 4].try_into().unwrap())
            };
            // A child node's box in the root shrunk on x (its high line moved to its low
            // one): the triangles of the leaves below that node, now outside it, would be
            // missed.
            if let Some(k) =
                (0..8).find(|&k| nodes > 0 && child(0, k) != u32::MAX && child(0, k) & (1 << 31) == 0)
            {
                let e = damaged(0, &|n| n[24 + k] = n[16 + k]);
                assert!(e.contains("outside its leaf's box"), "{e}");
            } else {
                assert!(i > 0, "the first mesh's root has a child node");
            }
            // The first mesh (400 triangles) has a node with an unused slot.
            let unused =
                (0..nodes).flat_map(|i| (0..8).map(move |k| (i, k))).find(|&(i, k)| child(i, k) == u32::MAX);
            assert!(i > 0 || unused.is_some());
            if let Some((j, k)) = unused {
                let e = damaged(j, &|n| n[16 + 8 + k] = 3);
                assert!(e.contains(&format!("quantised node {j} slot {k} is unused but has a box")), "{e}");
            }
            exact.save(&dir.path().join("exact.bvh"), &blob).unwrap();
            let exact_len = std::fs::metadata(dir.path().join("exact.bvh")).unwrap().len();
            assert!(bytes.len() as u64 + 100 * exact.nodes8.nodes.len() as u64 <= exact_len);
        }
        // The quantised flag on a 4-wide tree is refused at load, naming the flags.
        let w4 = MeshBvh::build_from_blob(&blob, Width::W4);
        let p = dir.path().join(format!("w4-{i}.bvh"));
        w4.save(&p, &blob).unwrap();
        let mut b = std::fs::read(&p).unwrap();
        b[52] |= 4;
        reseal(&mut b);
        std::fs::write(&p, &b).unwrap();
        let e = MeshBvh::load(&p, &blob, Width::W4).unwrap_err().to_string();
        assert!(e.contains("byte 52") && e.contains("8-wide trees only"), "{e}");
        // The scene below reads quantised indexed trees, where the processor walks 8-wide ones.
        if Width::best() == Width::W8 {
            built.clone().indexed_from_blob(&blob).unwrap().quantised().save(bvh_path, &blob).unwrap();
        }
    }
    let s = scene(&obj);
    assert!(s.warnings.is_empty(), "{:?}", s.warnings);
    if Width::best() == Width::W8 {
        assert!(s.meshes.iter().all(|m| m.bvh_is_stored() && m.bvh().unwrap().is_quantised()));
    }
    assert_eq!(hits(&s), reference);
    assert_eq!(any_as_bool(packet_hits(&s)), reference_packets);
}

/// [`packet_hits`] with each any-hit as whether there is one (a tree of other boxes may meet
/// another occluder first).
fn any_as_bool(h: Vec<Option<(u32, u32, u32)>>) -> Vec<Option<(u32, u32, u32)>> {
    h.chunks(16)
        .enumerate()
        .flat_map(|(k, c)| c.iter().map(move |h| if k % 2 == 1 { h.map(|_| (0, 0, 0)) } else { *h }))
        .collect()
}

/// Closest and any hits of packets of sixteen rays, coherent (from one point, close together)
/// and not.
fn packet_hits(s: &Scene) -> Vec<Option<(u32, u32, u32)>> {
    let mut ctx = TraceCtx::new(s);
    let mut rng = Rng::lcg(5);
    let mut out = Vec::new();
    for k in 0..200 {
        let o = rng.vec(-12.0, 12.0);
        let aim = rng.vec(-3.0, 3.0) - o;
        let spread = if k % 2 == 0 { 0.05 } else { 3.0 };
        let rays: Vec<Ray> = (0..16).map(|_| Ray::new(o, aim + rng.vec(-spread, spread))).collect();
        let mut h = vec![None; 16];
        s.intersect_packet(&rays, &mut h, &mut ctx);
        out.extend(h.iter().map(|h| h.map(|h| (h.t.to_bits(), h.instance, h.stored))));
        s.occluded_packet(&rays, &mut h, &mut ctx);
        out.extend(h.iter().map(|h| h.map(|h| (h.t.to_bits(), h.instance, h.stored))));
    }
    out
}

/// A tree's blocks, as its leaf tests read them.
fn blocks(b: &MeshBvh) -> Vec<coray_accel::bvh::mesh::TriBlock> {
    (0..b.leaves.len()).map(|i| b.leaves.block(i)).collect()
}

/// Rewrites both checksums so that a change gets past them to the checks behind (the header's
/// covers bytes 0..84 and 88..128).
fn reseal(b: &mut [u8]) {
    let pcrc = crc32fast::hash(&b[BVH_HEADER_BYTES..]);
    b[80..84].copy_from_slice(&pcrc.to_le_bytes());
    let mut h = crc32fast::Hasher::new();
    h.update(&b[0..84]);
    h.update(&b[88..BVH_HEADER_BYTES]);
    let hcrc = h.finalize();
    b[84..88].copy_from_slice(&hcrc.to_le_bytes());
}

/// A mesh of shared vertices (a bumpy sheet) with normals and texture coordinates, converted
/// into `dir/t.object`; its object path.
fn convert_textured(dir: &Path) -> PathBuf {
    convert_sheet(dir, 24)
}

/// [`convert_textured`] with `(n + 1)^2` vertices.
fn convert_sheet(dir: &Path, n: u32) -> PathBuf {
    convert_sheet_with(dir, n, 0)
}

/// [`convert_sheet`] with `extra` more triangles, across the first cells' other diagonals.
fn convert_sheet_with(dir: &Path, n: u32, extra: u32) -> PathBuf {
    let mut positions = Vec::new();
    let (mut normals, mut texcoords) = (Vec::new(), Vec::new());
    for j in 0..=n {
        for i in 0..=n {
            let (x, y) = (i as f32 / n as f32 * 8.0 - 4.0, j as f32 / n as f32 * 8.0 - 4.0);
            positions.push(Vec3::new(x, y, (x * 1.3).sin() * (y * 0.7).cos()));
            normals.push(Vec3::new((x * 0.5).sin(), (y * 0.3).cos(), 1.0).normalized());
            texcoords.push([i as f32 / n as f32, j as f32 / n as f32]);
        }
    }
    let mut triangles = Vec::new();
    for j in 0..n {
        for i in 0..n {
            let k = j * (n + 1) + i;
            triangles.push([k, k + 1, k + n + 2]);
            triangles.push([k, k + n + 2, k + n + 1]);
        }
    }
    triangles.extend((0..extra).map(|k| [k, k + 1, k + n + 1]));
    let m = ImportedMesh {
        name: "sheet".into(),
        positions,
        normals: Some(normals),
        triangles,
        texcoords: Some(texcoords),
        material: Some("m".into()),
    };
    // Texture coordinates are kept where the material has a texture.
    let png = dir.join("src.png");
    image::RgbImage::from_raw(2, 1, vec![0, 128, 255, 255, 255, 255]).unwrap().save(&png).unwrap();
    let texture = ImportedTexture { bytes: std::fs::read(&png).unwrap().into(), extension: "png" };
    let material = Material {
        name: "m".into(),
        ambient: Vec3::ZERO,
        diffuse: Vec3::new(0.5, 0.5, 0.5),
        specular: Vec3::ZERO,
        emission: Vec3::ZERO,
        shininess: 1.0,
        texture: None,
    };
    let path = dir.join("t.object");
    let model = ImportedModel {
        meshes: vec![m],
        materials: vec![material],
        textures: vec![("m".into(), texture)],
        ..Default::default()
    };
    convert_model(
        &model,
        &path,
        ConvertOptions { target: 4.0, grid: None, bvh: true, form: Default::default() },
        &mut |_, _| None,
    )
    .unwrap();
    path
}

/// What shading reads at each of `rays`' hits on `s`: face normal, shading normal and texture
/// coordinates, as bits.
fn shading(s: &Scene, rays: &[Ray]) -> Vec<Option<Vec<u32>>> {
    let mut ctx = TraceCtx::new(s);
    rays.iter()
        .map(|r| {
            s.intersect(r, &mut ctx).map(|h| {
                let m = &s.meshes[s.instances[h.instance as usize].mesh as usize];
                let n = m.face_normal(h.stored).to_array();
                let sn = m.shading_normal(h.prim, h.stored, h.u, h.v).to_array();
                let uv = m.texcoord(h.prim, h.stored, h.u, h.v).unwrap_or([-1.0; 2]);
                n.iter().chain(&sn).chain(&uv).map(|f| f.to_bits()).collect()
            })
        })
        .collect()
}

#[test]
fn shading_table_and_blocks_give_the_blobs_values_and_version_2_is_rebuilt() {
    let dir = tempfile::tempdir().unwrap();
    let obj = convert_textured(dir.path());
    let (blob, bvh_path) = first_mesh(&obj);
    assert!(blob.has_texcoords());
    let table = coray_accel::surface::Surface::from_blob(&blob);
    table.check().unwrap();
    // Shared corners are one vertex: the sheet's 625 vertices, not 3 per triangle.
    assert_eq!(table.corners.len(), blob.source_triangles() as usize);
    assert_eq!(table.normals.len(), 25 * 25);
    // Each source triangle's face normal from the stored tree's block, by its place there.
    let loaded = MeshBvh::load(&bvh_path, &blob, Width::best()).unwrap();
    let mut face_of = vec![None; blob.source_triangles() as usize];
    for bi in 0..loaded.leaves.len() {
        for (l, &prim) in loaded.leaves.prims(bi).iter().enumerate() {
            if prim != u32::MAX {
                assert!(face_of[prim as usize].is_none(), "triangle {prim} in two lanes");
                face_of[prim as usize] = loaded.face_normal(coray_accel::bvh::mesh::place(bi, l));
            }
        }
    }
    assert_eq!(loaded.face_normal(u32::MAX), None);
    // Every stored copy of every triangle reads the same bits from the table and the blocks as
    // from the blob.
    let (pos, nrm, uv, ids) = (blob.positions(), blob.normals(), blob.texcoords().unwrap(), blob.prim_ids());
    let mut copies = 0;
    for (k, &id) in ids.iter().enumerate() {
        let p = |j: usize| Vec3::from_slice(&pos[3 * k + j]);
        let face = coray_accel::surface::face_normal(p(0), p(1), p(2));
        let from_block = face_of[id as usize].expect("every triangle is in a block");
        assert_eq!(from_block.to_array().map(f32::to_bits), face.to_array().map(f32::to_bits));
        for (u, v) in [(0.25f32, 0.5f32), (0.0, 0.0), (1.0, 0.0), (0.1, 0.9)] {
            let n =
                coray_accel::surface::interpolate_normal([nrm[3 * k], nrm[3 * k + 1], nrm[3 * k + 2]], u, v);
            assert_eq!(
                table.normal(id, u, v).unwrap().to_array().map(f32::to_bits),
                n.to_array().map(f32::to_bits)
            );
            let t =
                coray_accel::surface::interpolate_texcoord([uv[3 * k], uv[3 * k + 1], uv[3 * k + 2]], u, v);
            assert_eq!(table.texcoord(id, u, v).unwrap().map(f32::to_bits), t.map(f32::to_bits));
        }
        copies += 1;
    }
    assert!(copies > table.corners.len(), "the grid stores some triangles twice");

    // The stored file carries the table; a scene shades its hits from it and the blocks exactly
    // as a scene that builds its trees (and their tables from the blob), and as the grids,
    // which shade from the blob.
    assert!(loaded.surface.as_ref().is_some_and(|s| s.is_mapped()));
    let rs: Vec<Ray> = (0..3000)
        .map(|i| {
            let (x, y) = ((i % 60) as f32 / 7.5 - 4.0, (i / 60) as f32 / 6.25 - 4.0);
            Ray::new(Vec3::new(x * 0.9, y * 1.1, 5.0), Vec3::new(0.01 * x, -0.02 * y, -1.0))
        })
        .collect();
    let stored = scene(&obj);
    assert!(stored.warnings.is_empty(), "{:?}", stored.warnings);
    assert!(stored.meshes[0].bvh().is_some_and(|b| b.surface.as_ref().is_some_and(|s| s.is_mapped())));
    let with_table = shading(&stored, &rs);
    assert!(with_table.iter().filter(|h| h.is_some()).count() > 2000);
    let d2 = tempfile::tempdir().unwrap();
    let obj2 = convert_textured(d2.path());
    let o2 = read_object(&obj2).unwrap();
    std::fs::remove_file(o2.meshes[0].bvh_path.as_ref().unwrap()).unwrap();
    let built = scene(&obj2);
    assert!(built
        .meshes
        .iter()
        .all(|m| m.bvh().is_some_and(|b| b.surface.as_ref().is_some_and(|s| !s.is_mapped()))));
    assert_eq!(with_table, shading(&built, &rs));
    let grids = scene_with(&obj, Accel::GRIDS);
    assert_eq!(with_table, shading(&grids, &rs));

    // A held triangle whose corners read as absent is refused, texture coordinates and all
    // (their lookup once indexed the table with the absent index).
    let good = std::fs::read(&bvh_path).unwrap();
    let mut absent = good.clone();
    assert_eq!(
        u32::from_le_bytes(absent[104..108].try_into().unwrap()),
        3,
        "texture coordinates, 2-byte indices"
    );
    let at = u64::from_le_bytes(absent[88..96].try_into().unwrap()) as usize;
    absent[at..at + 6].fill(0xFF);
    reseal(&mut absent);
    std::fs::write(&bvh_path, &absent).unwrap();
    let e = MeshBvh::load(&bvh_path, &blob, Width::best()).map(|_| ()).unwrap_err().to_string();
    assert!(e.contains("triangle 0's corner 0 is not the blob's"), "{e}");
    std::fs::write(&bvh_path, &good).unwrap();

    // A file of an earlier version (blocks that named stored copies, a table with face normals)
    // is refused, so the scene rebuilds the tree with a warning and shades the same; `coray bvh`
    // replaces the file, and keeps a current one.
    let mut old = std::fs::read(&bvh_path).unwrap();
    old[8] = 2;
    reseal(&mut old);
    std::fs::write(&bvh_path, &old).unwrap();
    let e = MeshBvh::load(&bvh_path, &blob, Width::best()).map(|_| ()).unwrap_err().to_string();
    assert!(e.contains("BVH version 2; this build reads version 3"), "{e}");
    let s2 = scene(&obj);
    assert!(s2.warnings.len() == 1 && !s2.meshes[0].bvh_is_stored(), "{:?}", s2.warnings);
    assert_eq!(with_table, shading(&s2, &rs));
    let report = coray_accel::meshconv::store_bvhs(&obj, false, Default::default()).unwrap();
    assert!(!report[0].kept);
    assert_eq!(std::fs::read(&bvh_path).unwrap()[8], 3);
    assert!(coray_accel::meshconv::store_bvhs(&obj, false, Default::default()).unwrap()[0].kept);
}

/// A mesh of 65,535 vertices or more keeps four-byte corner indices (fewer take two: the
/// sheets above); both shade the blob's values.
#[test]
fn wide_corner_indices_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let obj = convert_sheet(dir.path(), 255);
    let (blob, bvh_path) = first_mesh(&obj);
    let loaded = MeshBvh::load(&bvh_path, &blob, Width::best()).unwrap();
    let table = loaded.surface.as_ref().unwrap();
    assert_eq!(table.normals.len(), 256 * 256);
    assert!(!table.corners.is_narrow() && table.corners.is_mapped());
    assert_eq!(table.corners.bytes(), 12 * blob.source_triangles() as usize);
    let fresh = coray_accel::surface::Surface::from_blob(&blob);
    assert!(fresh.corners.iter().eq(table.corners.iter()));
    let (nrm, ids) = (blob.normals(), blob.prim_ids());
    for (k, &id) in ids.iter().enumerate().step_by(97) {
        let n =
            coray_accel::surface::interpolate_normal([nrm[3 * k], nrm[3 * k + 1], nrm[3 * k + 2]], 0.3, 0.2);
        assert_eq!(
            table.normal(id, 0.3, 0.2).unwrap().to_array().map(f32::to_bits),
            n.to_array().map(f32::to_bits)
        );
    }
    // Its 65,536 positions still take two-byte places in indexed leaves, its 130,050
    // triangles four-byte ids; a sheet of 66,049 positions (n = 256) takes four-byte both, and
    // one of 32,258 triangles (n = 127) two-byte both, as does one of 65,535 (n = 181 and 13
    // more: the most whose ids, up to 65,534, fit beside the unused lanes' 65,535), where one
    // more takes four-byte ids; each stores, maps back and makes the blocks bit for bit.
    for (n, extra, form) in [
        (255, 0, SlotForm::Mixed),
        (256, 0, SlotForm::Wide),
        (127, 0, SlotForm::Narrow),
        (181, 13, SlotForm::Narrow),
        (181, 14, SlotForm::Mixed),
    ] {
        let d = tempfile::tempdir().unwrap();
        let (blob, bvh_path) = first_mesh(&convert_sheet_with(d.path(), n, extra));
        assert_eq!(blob.source_triangles(), 2 * n * n + extra);
        let built = MeshBvh::build_from_blob(&blob, Width::best());
        built.clone().indexed_from_blob(&blob).unwrap().save(&bvh_path, &blob).unwrap();
        let loaded = MeshBvh::load(&bvh_path, &blob, Width::best()).unwrap();
        let Leaves::Indexed(x) = &loaded.leaves else { panic!("indexed leaves") };
        assert_eq!((x.slots.form(), x.positions.len()), (form, ((n + 1) * (n + 1)) as usize));
        let (places, ids) = form.widths();
        assert_eq!(loaded.leaves.bytes().0, loaded.leaves.len() * 8 * (3 * places + ids));
        assert!((0..built.leaves.len()).all(|i| same_bits(&built.leaves.block(i), &loaded.leaves.block(i))));
    }
    assert_eq!(Slots::form_for(1 << 16, 65_535), SlotForm::Narrow);
    assert_eq!(Slots::form_for(1 << 16, 65_536), SlotForm::Mixed);
    assert_eq!(Slots::form_for((1 << 16) + 1, 10), SlotForm::Wide);
    // A sheet of 625 vertices takes two-byte indices.
    let d2 = tempfile::tempdir().unwrap();
    let obj2 = convert_sheet(d2.path(), 24);
    let (blob2, _) = first_mesh(&obj2);
    let narrow = coray_accel::surface::Surface::from_blob(&blob2);
    assert!(narrow.corners.is_narrow() && narrow.corners.bytes() == 6 * blob2.source_triangles() as usize);
    assert!(
        coray_accel::surface::Corners::narrow_for(65534) && !coray_accel::surface::Corners::narrow_for(65535)
    );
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
    // The root's first slot that holds a node (not a leaf).
    let w = le(&good, 12) as usize;
    let inner = (0..w)
        .find(|&k| {
            let c = le(&good, 128 + 24 * w + 4 * k);
            c != u32::MAX && c & (1 << 31) == 0
        })
        .expect("a root with a child node");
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
        ("version", resealed(&|b| b[8] = 4), "version 4"),
        ("width", resealed(&|b| b[12] = 6), "node width 6"),
        ("node size", resealed(&|b| b[16] ^= 8), "node and block sizes"),
        ("stale", resealed(&|b| b[48] ^= 1), "stale"),
        ("flags", resealed(&|b| b[52] = 1), "flags"),
        (
            // A child node's box in the root shrunk to its lowest x (its maximum on x set to its
            // minimum), checksums made good: the triangles of the leaves below that node, whose
            // own boxes are whole, would be missed.
            "box shrunk",
            resealed(&|b| {
                let k = inner;
                let min_x = b[128 + 4 * k..132 + 4 * k].to_vec();
                b[128 + 4 * (w + k)..132 + 4 * (w + k)].copy_from_slice(&min_x);
            }),
            "outside its leaf's box",
        ),
        ("counts", resealed(&|b| b[24] ^= 1), "section offsets"),
        ("table counts", resealed(&|b| b[100] ^= 1), "section offsets"),
        ("table offset", resealed(&|b| b[88] ^= 64), "section offsets"),
        ("table flags", resealed(&|b| b[104] = 4), "byte 104"),
        ("table index width", resealed(&|b| b[104] ^= 2), "corner indices"),
        ("reserved", resealed(&|b| b[120] = 1), "byte 120"),
        ("table texcoords", resealed(&|b| b[104] ^= 1), "section offsets"),
        (
            // The first triangle's first corner is another vertex.
            "table value",
            resealed(&|b| {
                let at = u64::from_le_bytes(b[88..96].try_into().unwrap()) as usize;
                b[at] ^= 1;
            }),
            "does not fit its blob",
        ),
        (
            // The last triangle's corner names a vertex beyond the table (two-byte indices:
            // the mesh has few vertices).
            "table corner",
            resealed(&|b| {
                assert_eq!(le(b, 104) & 2, 2);
                let t = le(b, 96) as usize;
                let at = u64::from_le_bytes(b[88..96].try_into().unwrap()) as usize + 6 * t - 2;
                let beyond = le(b, 100) as u16;
                b[at..at + 2].copy_from_slice(&beyond.to_le_bytes());
            }),
            "shading table is inconsistent",
        ),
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
            // The first block's first lane names a triangle beyond the blob.
            "block id",
            resealed(&|b| {
                let o = blocks_off + 288;
                b[o..o + 4].copy_from_slice(&(1u32 << 30).to_le_bytes());
            }),
            "is not in the blob",
        ),
        (
            // The first block's first lane's edge is not the blob's (a face normal shading
            // would take from it).
            "block edge",
            resealed(&|b| {
                let o = blocks_off + 96;
                let e = f32::from_le_bytes(b[o..o + 4].try_into().unwrap());
                b[o..o + 4].copy_from_slice(&(e * 1.5 + 0.25).to_le_bytes());
            }),
            "corner and edges are not the blob's",
        ),
        (
            // The first block's second lane names its first lane's triangle.
            "block id twice",
            resealed(&|b| {
                let o = blocks_off + 288;
                let first: [u8; 4] = b[o..o + 4].try_into().unwrap();
                b[o + 4..o + 8].copy_from_slice(&first);
            }),
            "appears twice",
        ),
        (
            // An unused lane that could be hit.
            "blank lane",
            resealed(&|b| {
                let blocks = le(b, 32) as usize;
                let (bi, l) = (0..blocks * 8)
                    .map(|p| (p / 8, p % 8))
                    .find(|&(bi, l)| le(b, blocks_off + 320 * bi + 288 + 4 * l) == u32::MAX)
                    .expect("a block with an unused lane");
                let o = blocks_off + 320 * bi + 96 + 4 * l;
                b[o..o + 4].copy_from_slice(&1f32.to_le_bytes());
            }),
            "unused but not blank",
        ),
        (
            // A triangle left out: the last used lane of the first block blanked, the tree's
            // count lowered to match.
            "left out",
            resealed(&|b| {
                let o = blocks_off;
                let l = (0..8).rev().find(|&l| le(b, o + 288 + 4 * l) != u32::MAX).unwrap();
                for row in 0..9 {
                    b[o + 32 * row + 4 * l..o + 32 * row + 4 * l + 4].fill(0);
                }
                b[o + 288 + 4 * l..o + 292 + 4 * l].copy_from_slice(&u32::MAX.to_le_bytes());
                let t = le(b, 36) - 1;
                b[36..40].copy_from_slice(&t.to_le_bytes());
            }),
            "is in no block",
        ),
        (
            // The first block's first lane blanked, its others used.
            "blank first",
            resealed(&|b| {
                let o = blocks_off;
                assert_ne!(le(b, o + 292), u32::MAX, "a block of two triangles or more");
                for row in 0..9 {
                    b[o + 32 * row..o + 32 * row + 4].fill(0);
                }
                b[o + 288..o + 292].copy_from_slice(&u32::MAX.to_le_bytes());
                let t = le(b, 36) - 1;
                b[36..40].copy_from_slice(&t.to_le_bytes());
            }),
            "used after an unused lane",
        ),
        (
            // A padding byte set (between the nodes and the blocks, or the blocks and the table).
            "padding",
            resealed(&|b| {
                let (blocks, nodes_end) = (le(b, 32) as usize, BVH_HEADER_BYTES + nodes * node_bytes);
                let table = u64::from_le_bytes(b[88..96].try_into().unwrap()) as usize;
                let at = if nodes_end < blocks_off { nodes_end } else { blocks_off + 320 * blocks };
                assert!(at < table, "a padded gap");
                b[at] = 1;
            }),
            "padding between sections is not zero",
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
    for (indexed, quantised) in [(false, false), (true, false), (false, true), (true, true)] {
        random_damage(indexed, quantised);
    }
}

fn random_damage(indexed: bool, quantised: bool) {
    let dir = tempfile::tempdir().unwrap();
    let obj = convert(dir.path(), 3, true);
    let (blob, bvh_path) = first_mesh(&obj);
    let mut t = MeshBvh::build_from_blob(&blob, Width::best());
    if indexed {
        t = t.indexed_from_blob(&blob).unwrap();
    }
    if quantised {
        t = t.quantised();
    }
    t.save(&bvh_path, &blob).unwrap();
    let good = std::fs::read(&bvh_path).unwrap();
    let back = MeshBvh::load(&bvh_path, &blob, Width::best()).unwrap();
    assert_eq!((back.leaves.is_indexed(), back.is_quantised()), (indexed, t.is_quantised()));
    let p = dir.path().join("r.bvh");
    let mut rng = Rng::lcg(7 + indexed as u64 + 2 * quantised as u64);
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
            // Its shading table answers every id, in range or not, without a panic, and as
            // the blob does: a table that passes the checks is the one written. Its blocks
            // give a face normal for every place, in range or not, without one.
            let s = t.surface.as_ref().expect("a loaded tree has its table");
            let fresh = coray_accel::surface::Surface::from_blob(&blob);
            for id in (0..blob.source_triangles() + 2).chain([u32::MAX]) {
                let got = (s.normal(id, 0.3, 0.3), s.texcoord(id, 0.3, 0.3));
                let want = (fresh.normal(id, 0.3, 0.3), fresh.texcoord(id, 0.3, 0.3));
                assert_eq!(format!("{got:?}"), format!("{want:?}"), "damage {i}, triangle {id}");
            }
            let places = 8 * t.leaves.len() as u32;
            for p in (0..places + 2).chain([u32::MAX, coray_accel::hit::IN_BLOCKS]) {
                let _ = t.face_normal(p);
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
