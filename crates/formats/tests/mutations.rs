//! A deterministic, in-process fuzz pass that runs in every test run: each parser gets
//! thousands of mutations (bit flips, byte changes, truncations, duplicated and deleted
//! spans) of a valid input and must return, never panic. The `fuzz/` targets explore further.

use coray_formats::import::{obj::parse_obj, ply::parse_ply, tds, ImportedMesh, ImportedModel};
use coray_geom::Vec3;
use coray_testkit::Rng;
use std::path::Path;

fn mutate(rng: &mut Rng, src: &[u8]) -> Vec<u8> {
    let mut b = src.to_vec();
    for _ in 0..1 + rng.below(4) {
        if b.is_empty() {
            b.push(rng.next_u64() as u8);
        }
        let i = rng.below(b.len());
        match rng.below(6) {
            0 => b[i] ^= 1 << rng.below(8),
            1 => b[i] = rng.next_u64() as u8,
            2 => b.truncate(i),
            3 => {
                let j = (i + rng.below(16)).min(b.len());
                let span = b[i..j].to_vec();
                b.splice(i..i, span);
            }
            4 => {
                let j = (i + rng.below(16)).min(b.len());
                b.drain(i..j);
            }
            _ => {
                // Interesting values: zero, all ones, large lengths.
                let v: [u8; 4] =
                    [[0, 0, 0, 0], [0xff; 4], [0xff, 0xff, 0xff, 0x7f], [1, 0, 0, 0]][rng.below(4)];
                for (k, x) in v.iter().enumerate() {
                    if i + k < b.len() {
                        b[i + k] = *x;
                    }
                }
            }
        }
    }
    b
}

fn run(name: &str, seed: u64, n: usize, src: &[u8], parse: impl Fn(&[u8])) {
    let mut rng = Rng::xorshift(seed);
    parse(src);
    for k in 0..n {
        let m = mutate(&mut rng, src);
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| parse(&m)));
        assert!(r.is_ok(), "{name}: mutation {k} panicked; input bytes: {m:?}");
    }
}

fn model() -> ImportedModel {
    let mut m = coray_formats::object::Material::default_named("m");
    m.specular = Vec3::ONE;
    ImportedModel {
        materials: vec![m],
        meshes: vec![ImportedMesh {
            name: "a".into(),
            positions: vec![Vec3::ZERO, Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0), Vec3::ONE],
            normals: None,
            triangles: vec![[0, 1, 2], [1, 2, 3]],
            texcoords: None,
            material: Some("m".into()),
        }],
        textures: Vec::new(),
        warnings: vec![],
    }
}

#[test]
fn parsers_never_panic_on_mutated_input() {
    let p = Path::new("fuzz");
    let tds_bytes = tds::model_to_3ds(&model()).unwrap();
    run("3ds", 1, 20000, &tds_bytes, |b| {
        let _ = tds::parse_3ds(p, b);
    });
    let obj = b"# cube\nmtllib none.mtl\no c\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvn 0 0 1\nvt 0 0\nusemtl x\nf 1/1/1 2/1/1 3/1/1 4/1/1\nf -1 -2 -3\ng g\nf 1//1 2//1 3//1\n";
    run("obj", 2, 20000, obj, |b| {
        let _ = parse_obj(p, b);
    });
    let ply = b"ply\nformat ascii 1.0\ncomment x\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nproperty float nx\nproperty float ny\nproperty float nz\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n0 0 0 0 0 1\n1 0 0 0 0 1\n1 1 0 0 0 1\n0 1 0 0 0 1\n3 0 1 2\n3 0 2 3\n";
    run("ply-ascii", 3, 20000, ply, |b| {
        let _ = parse_ply(p, b);
    });
    let mut bin = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar uint vertex_indices\nend_header\n".to_vec();
    for v in [0f32, 0., 0., 1., 0., 0., 0., 1., 0.] {
        bin.extend_from_slice(&v.to_le_bytes());
    }
    bin.push(3);
    for i in [0u32, 1, 2] {
        bin.extend_from_slice(&i.to_le_bytes());
    }
    run("ply-binary", 4, 20000, &bin, |b| {
        let _ = parse_ply(p, b);
    });
    let view = br#"<?xml version="1.0" ?><view><buffer width="8" height="6" /><camera fov="70.0" near="4" multisample="2"><transform type="translate" x="0" y="0" z="-480.0" /><transform type="rotate" x="0" y="1" z="0" degrees="30" /><transform type="invert" /></camera><output file="d.hdfb" /></view>"#;
    run("view", 5, 20000, view, |b| {
        if let Ok(s) = std::str::from_utf8(b) {
            let _ = coray_formats::view::parse_view(p, s);
        }
    });
    let scene = br#"<scene><grid i="10" j="10" k="20" /><resource rel="object" id="d" source="d.object" /><instance rsrc="d"><transform type="rotate" x="1" y="0" z="0" degrees="180.0" /></instance><light><position x="400.0" y="0.0" z="0.0" /><color name="ambient" r="0.2" g="0.2" b="0.2" /></light></scene>"#;
    run("scene", 6, 20000, scene, |b| {
        if let Ok(s) = std::str::from_utf8(b) {
            let _ = coray_formats::scene::parse_scene(p, s);
        }
    });
    let object = br#"<object name="o"><material name="m"><color name="diffuse" r="1" g="0" b="0"/><shininess exponent="3"/></material><mesh name="m" type="grid"><blob vertices="6" src="m.blob"/><bounds type="aabb" rel="origin" x="0" y="0" z="0"/><bounds type="aabb" rel="extent" x="1" y="1" z="1"/><bounds type="sphere" rel="origin" x="0" y="0" z="0"/><bounds type="sphere" rel="radius" val="2"/><grid i="1" j="1" k="2">( 0 3 ) <!-- c --> ( 3 3 )</grid></mesh><instance mesh="m" material="m"/></object>"#;
    run("object", 7, 20000, object, |b| {
        if let Ok(s) = std::str::from_utf8(b) {
            let _ = coray_formats::object::parse_object(p, s);
        }
    });
    let img = coray_formats::hdfb::FloatImage { width: 2, height: 2, channels: 3, data: vec![1.0; 12] };
    run("hdfb", 8, 20000, &coray_formats::hdfb::hdfb_to_bytes(&img), |b| {
        let _ = coray_formats::hdfb::parse_hdfb(p, b);
    });
    // A self-contained glTF (its buffer a data: URI): a node tree, an indexed triangle.
    let gltf = br#"{"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [{"mesh": 0, "children": [1]}, {"mesh": 0, "translation": [1, 2, 3]}], "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}], "buffers": [{"uri": "data:application/octet-stream;base64,AAAAAAAAAAAAAAAAAACAPwAAAAAAAAAAAAAAAAAAgD8AAAAAAAABAAIA", "byteLength": 42}], "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": 36}, {"buffer": 0, "byteOffset": 36, "byteLength": 6}], "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0]}, {"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"}]}"#;
    run("gltf", 10, 5000, gltf, |b| {
        let _ = coray_formats::import::gltf::parse_gltf(p, b);
    });
    // A pbrt-v4 scene touching most directives (its includes resolve nowhere).
    let pbrt = br#"LookAt 0 0 5  0 0 0  0 1 0
Camera "perspective" "float fov" [ 45 ]
Film "rgb" "integer xresolution" 64 "integer yresolution" 48
WorldBegin
LightSource "point" "point3 from" [1 2 3] "blackbody I" 5000
MakeNamedMaterial "m" "string type" "coateddiffuse" "rgb reflectance" [0.5 0.2 0.1]
Texture "t" "spectrum" "constant" "rgb value" [0 0 1]
AttributeBegin
  Translate 1 2 3 Rotate 30 0 1 0 Scale 2 2 2
  NamedMaterial "m"
  AreaLightSource "diffuse" "rgb L" [4 4 4]
  Shape "trianglemesh" "point3 P" [0 0 0 1 0 0 0 1 0 1 1 0] "integer indices" [0 1 2 2 1 3] "normal N" [0 0 1 0 0 1 0 0 1 0 0 1]
AttributeEnd
ObjectBegin "o"
  Material "diffuse" "texture reflectance" "t"
  Shape "bilinearmesh" "point3 P" [0 0 0 1 0 0 0 1 0 1 1 0]
ObjectEnd
ConcatTransform [1 0 0 0 0 1 0 0 0 0 1 0 5 6 7 1]
ObjectInstance "o"
Shape "sphere"
"#;
    let seed = coray_formats::import::pbrt::parse_pbrt(Path::new("/nonexistent/m.pbrt"), pbrt).unwrap();
    assert_eq!((seed.objects.len(), seed.instances.len()), (2, 2));
    run("pbrt", 11, 5000, pbrt, |b| {
        let _ = coray_formats::import::pbrt::parse_pbrt(Path::new("/nonexistent/m.pbrt"), b);
    });
    let raw: Vec<u8> = [1f32; 16].iter().flat_map(|v| v.to_le_bytes()).collect();
    run("npy", 9, 20000, &coray_formats::npy::npy_bytes("<f4", &[2, 8], &raw), |b| {
        let _ = coray_formats::npy::parse_npy_f32(p, b, 8);
    });
}

#[test]
fn blob_reader_never_panics_on_mutated_files() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("m.blob");
    let data = coray_formats::blob::BlobData {
        positions: vec![
            [0.0; 3],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0; 3],
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
        ],
        normals: vec![[0.0, 0.0, 1.0]; 6],
        texcoords: Vec::new(),
        prim_ids: vec![0, 1],
        source_triangles: 2,
    };
    // Version 1, and version 2 with texture coordinates.
    let v1 = coray_formats::blob::blob_to_bytes(&data);
    let v2 = coray_formats::blob::blob_to_bytes(&coray_formats::blob::BlobData {
        texcoords: vec![[0.5, 0.25]; 6],
        ..data.clone()
    });
    let mut rng = Rng::xorshift(10);
    for k in 0..6000 {
        let m = mutate(&mut rng, if k % 2 == 0 { &v1 } else { &v2 });
        std::fs::write(&path, &m).unwrap();
        let r = std::panic::catch_unwind(|| {
            if let Ok(b) = coray_formats::blob::MeshBlob::open(&path, None) {
                // Whatever opened must be fully readable.
                let _ = (b.positions().len(), b.normals().len(), b.prim_ids().iter().sum::<u32>());
                let _ = b.texcoords().map(|t| t.iter().map(|c| c[0] + c[1]).sum::<f32>());
            }
        });
        assert!(r.is_ok(), "blob mutation panicked: {m:?}");
    }
}
