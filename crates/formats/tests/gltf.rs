//! The glTF importer on the Khronos sample files in `../shared/testdata/gltf/` (their triangles
//! and world bounds checked against the numbers the files state, read with serde_json and
//! composed here independently of the `gltf` crate), and on a corpus of broken files, each of
//! which must give an error naming where it is broken, never a panic or a hang.

use coray_formats::import::gltf::read_gltf;
use coray_geom::{Aabb, Vec3};
use serde_json::Value;
use std::path::{Path, PathBuf};

fn testdata(rel: &str) -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/testdata/gltf").join(rel);
    if p.exists() {
        Some(p)
    } else {
        eprintln!("skipped: {} not found", p.display());
        None
    }
}

/// Column-major 4x4 of a node from the raw JSON: `matrix`, or T * R * S.
fn node_matrix(n: &Value) -> [[f64; 4]; 4] {
    let f = |v: &Value| v.as_f64().unwrap();
    if let Some(m) = n.get("matrix") {
        let m: Vec<f64> = m.as_array().unwrap().iter().map(f).collect();
        return std::array::from_fn(|c| std::array::from_fn(|r| m[4 * c + r]));
    }
    let get = |k: &str, d: Vec<f64>| n.get(k).map_or(d, |v| v.as_array().unwrap().iter().map(f).collect());
    let t = get("translation", vec![0.0; 3]);
    let q = get("rotation", vec![0.0, 0.0, 0.0, 1.0]);
    let s = get("scale", vec![1.0; 3]);
    let (x, y, z, w) = (q[0], q[1], q[2], q[3]);
    let r = [
        [1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)],
        [2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)],
        [2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)],
    ];
    std::array::from_fn(|c| {
        std::array::from_fn(|row| {
            if c == 3 {
                if row == 3 {
                    1.0
                } else {
                    t[row]
                }
            } else if row == 3 {
                0.0
            } else {
                r[row][c] * s[c]
            }
        })
    })
}

fn mul(a: &[[f64; 4]; 4], b: &[[f64; 4]; 4]) -> [[f64; 4]; 4] {
    std::array::from_fn(|c| std::array::from_fn(|r| (0..4).map(|k| a[k][r] * b[c][k]).sum()))
}

/// Per node that places a mesh, in the importer's order (depth first, children in order): the
/// mesh's index and the world box of its POSITION accessors' stated min and max.
fn expected(path: &Path) -> Vec<(usize, Aabb)> {
    let d: Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
    let nodes = d["nodes"].as_array().unwrap();
    let scene = d.get("scene").and_then(Value::as_u64).unwrap_or(0) as usize;
    let mut out = Vec::new();
    let id: [[f64; 4]; 4] = std::array::from_fn(|c| std::array::from_fn(|r| (c == r) as u8 as f64));
    let mut stack: Vec<(usize, [[f64; 4]; 4])> = d["scenes"][scene]["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .rev()
        .map(|n| (n.as_u64().unwrap() as usize, id))
        .collect();
    while let Some((k, parent)) = stack.pop() {
        let world = mul(&parent, &node_matrix(&nodes[k]));
        if let Some(m) = nodes[k].get("mesh").and_then(Value::as_u64) {
            let mut b = Aabb::EMPTY;
            for p in d["meshes"][m as usize]["primitives"].as_array().unwrap() {
                let acc = &d["accessors"][p["attributes"]["POSITION"].as_u64().unwrap() as usize];
                let (lo, hi) = (&acc["min"], &acc["max"]);
                for corner in 0..8 {
                    let v: Vec<f64> = (0..3)
                        .map(|a| {
                            if corner >> a & 1 == 0 {
                                lo[a].as_f64().unwrap()
                            } else {
                                hi[a].as_f64().unwrap()
                            }
                        })
                        .collect();
                    let w: Vec<f64> = (0..3)
                        .map(|r| (0..3).map(|c| world[c][r] * v[c]).sum::<f64>() + world[3][r])
                        .collect();
                    b.extend(Vec3::new(w[0] as f32, w[1] as f32, w[2] as f32));
                }
            }
            out.push((m as usize, b));
        }
        if let Some(ch) = nodes[k].get("children") {
            for c in ch.as_array().unwrap().iter().rev() {
                stack.push((c.as_u64().unwrap() as usize, world));
            }
        }
    }
    out
}

fn close(a: &Aabb, b: &Aabb) -> bool {
    (a.min - b.min).abs().max_elem() < 1e-5 && (a.max - b.max).abs().max_elem() < 1e-5
}

#[test]
fn sample_files_give_their_triangles_and_world_boxes() {
    for (rel, json, tris) in [
        ("Box/Box.gltf", None, 12),
        ("BoxInterleaved-binary/BoxInterleaved.glb", Some("Box/Box.gltf"), 12),
        ("CubeHierarchy/CubeHierarchy.gltf", None, 36),
    ] {
        let Some(path) = testdata(rel) else { return };
        let s = read_gltf(&path).unwrap();
        // The GLB holds the same box as Box.gltf (its JSON is inside the binary container).
        let want = expected(&testdata(json.unwrap_or(rel)).unwrap());
        assert_eq!(s.instances.len(), want.len(), "{rel}: instances");
        let distinct: usize =
            s.objects.iter().map(|(_, m)| m.meshes.iter().map(|p| p.triangles.len()).sum::<usize>()).sum();
        assert_eq!(distinct, tris, "{rel}: distinct triangles");
        for (k, ((obj, world), (_, b))) in s.instances.iter().zip(&want).enumerate() {
            let got = Aabb::from_points(
                s.objects[*obj]
                    .1
                    .meshes
                    .iter()
                    .flat_map(|m| m.positions.iter().map(|p| world.apply_point(*p))),
            );
            assert!(close(&got, b), "{rel}: instance {k}: {got:?} against {b:?}");
        }
        // The same glTF mesh placed twice is one object, two instances.
        let objects: std::collections::HashSet<usize> = want.iter().map(|(m, _)| *m).collect();
        assert_eq!(s.objects.len(), objects.len(), "{rel}: objects");
    }
}

/// A glTF document around one buffer (a data: URI), with `patch` applied to its JSON.
fn gltf_with(buffer: &[u8], patch: impl FnOnce(&mut Value)) -> Vec<u8> {
    use base64::Engine;
    let uri = format!(
        "data:application/octet-stream;base64,{}",
        base64::engine::general_purpose::STANDARD.encode(buffer)
    );
    let mut d = serde_json::json!({
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": [{"mesh": 0}],
        "meshes": [{"primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
        "buffers": [{"uri": uri, "byteLength": buffer.len()}],
        "bufferViews": [
            {"buffer": 0, "byteOffset": 0, "byteLength": 36},
            {"buffer": 0, "byteOffset": 36, "byteLength": 6}
        ],
        "accessors": [
            {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3", "min": [0, 0, 0], "max": [1, 1, 0]},
            {"bufferView": 1, "componentType": 5123, "count": 3, "type": "SCALAR"}
        ]
    });
    patch(&mut d);
    serde_json::to_vec(&d).unwrap()
}

/// One triangle's positions (three VEC3 floats) and its indices (three u16).
fn triangle_buffer(indices: [u16; 3]) -> Vec<u8> {
    let mut b = Vec::new();
    for v in [[0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]] {
        v.iter().for_each(|x| b.extend_from_slice(&x.to_le_bytes()));
    }
    indices.iter().for_each(|i| b.extend_from_slice(&i.to_le_bytes()));
    b
}

#[test]
fn broken_files_are_errors_that_say_where() {
    let dir = tempfile::tempdir().unwrap();
    let good = triangle_buffer([0, 1, 2]);
    // The well-formed document first: the corpus below breaks one thing each.
    let ok = dir.path().join("ok.gltf");
    std::fs::write(&ok, gltf_with(&good, |_| {})).unwrap();
    let s = read_gltf(&ok).unwrap();
    assert_eq!((s.instances.len(), s.objects[0].1.meshes[0].triangles.len()), (1, 1));

    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("not json", b"{ this is not json".to_vec(), "not a valid glTF"),
        ("empty", Vec::new(), "not a valid glTF"),
        (
            "index beyond the vertices",
            gltf_with(&triangle_buffer([0, 1, 7]), |_| {}),
            "indices (accessor 1): index 2 is 7",
        ),
        (
            "huge count",
            gltf_with(&good, |d| d["accessors"][0]["count"] = 1_000_000_000u64.into()),
            "accessor 0",
        ),
        (
            "view outside the buffer",
            gltf_with(&good, |d| d["bufferViews"][1]["byteOffset"] = 4000.into()),
            "outside its buffer",
        ),
        ("stride below the element", gltf_with(&good, |d| d["bufferViews"][0]["byteStride"] = 4.into()), ""),
        ("short buffer", gltf_with(&good[..20], |_| {}), ""),
        (
            "bad base64",
            gltf_with(&good, |d| d["buffers"][0]["uri"] = "data:application/octet-stream;base64,@@@@".into()),
            "buffers[0]",
        ),
        (
            "missing buffer file",
            gltf_with(&good, |d| d["buffers"][0]["uri"] = "nowhere.bin".into()),
            "buffers[0]",
        ),
        (
            "remote buffer",
            gltf_with(&good, |d| d["buffers"][0]["uri"] = "https://example.com/x.bin".into()),
            "buffers[0]",
        ),
        (
            "cyclic nodes",
            gltf_with(&good, |d| {
                d["nodes"] = serde_json::json!([{"children": [1]}, {"children": [0], "mesh": 0}])
            }),
            "",
        ),
        (
            "node with two parents",
            gltf_with(&good, |d| {
                d["nodes"] = serde_json::json!([{"children": [2]}, {"children": [2]}, {"mesh": 0}]);
                d["scenes"][0]["nodes"] = serde_json::json!([0, 1]);
            }),
            "",
        ),
        (
            "no POSITION",
            gltf_with(&good, |d| {
                d["meshes"][0]["primitives"][0]["attributes"] = serde_json::json!({"NORMAL": 0})
            }),
            "",
        ),
        ("positions as integers", gltf_with(&good, |d| d["accessors"][0]["componentType"] = 5125.into()), ""),
        (
            "sparse accessor",
            gltf_with(
                &good,
                |d| d["accessors"][0]["sparse"] = serde_json::json!({"count": 1, "indices": {"bufferView": 1, "componentType": 5123}, "values": {"bufferView": 0}}),
            ),
            "",
        ),
        (
            "required extension",
            gltf_with(&good, |d| d["extensionsRequired"] = serde_json::json!(["KHR_draco_mesh_compression"])),
            "",
        ),
        ("dangling mesh index", gltf_with(&good, |d| d["nodes"][0]["mesh"] = 9.into()), ""),
        (
            "spot light without its cone",
            gltf_with(&good, |d| {
                d["extensionsUsed"] = serde_json::json!(["KHR_lights_punctual"]);
                d["extensions"] = serde_json::json!({"KHR_lights_punctual": {"lights": [{"type": "spot"}]}});
                d["nodes"][0]["extensions"] = serde_json::json!({"KHR_lights_punctual": {"light": 0}});
            }),
            "",
        ),
        (
            "no scene",
            gltf_with(&good, |d| {
                d.as_object_mut().unwrap().remove("scene");
                d["scenes"] = serde_json::json!([]);
            }),
            "",
        ),
        ("truncated GLB", b"glTF\x02\x00\x00\x00\xff\xff\x00\x00".to_vec(), "byte 8: GLB length 65535"),
        (
            "GLB length below its header",
            b"glTF\x02\x00\x00\x00\x06\x00\x00\x00JSON".to_vec(),
            "byte 8: GLB length 6",
        ),
        ("GLB version 1", b"glTF\x01\x00\x00\x00\x0c\x00\x00\x00".to_vec(), "GLB version 1"),
        (
            "texture coordinates as VEC3",
            gltf_with(&good, |d| {
                d["meshes"][0]["primitives"][0]["attributes"]["TEXCOORD_0"] = 0.into();
                d["materials"] =
                    serde_json::json!([{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]);
                d["meshes"][0]["primitives"][0]["material"] = 0.into();
                d["textures"] = serde_json::json!([{"source": 0}]);
                d["images"] = serde_json::json!([{"bufferView": 1, "mimeType": "image/png"}]);
            }),
            "TEXCOORD_0 (accessor 0): expected VEC2",
        ),
        (
            "image view outside its buffer",
            gltf_with(&good, |d| {
                d["accessors"].as_array_mut().unwrap().push(serde_json::json!(
                    {"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC2"}
                ));
                d["meshes"][0]["primitives"][0]["attributes"]["TEXCOORD_0"] = 2.into();
                d["materials"] =
                    serde_json::json!([{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]);
                d["meshes"][0]["primitives"][0]["material"] = 0.into();
                d["textures"] = serde_json::json!([{"source": 0}]);
                d["bufferViews"].as_array_mut().unwrap().push(serde_json::json!(
                    {"buffer": 0, "byteOffset": 40, "byteLength": 4000}
                ));
                d["images"] = serde_json::json!([{"bufferView": 2, "mimeType": "image/png"}]);
            }),
            "images[0]: its view (bytes 40 + 4000) lies outside its buffer of 42",
        ),
        // The gltf crate's validation indexed this one without a check (a panic, found by the
        // mutation test); the importer checks it first.
        (
            "POSITION naming no accessor",
            gltf_with(&good, |d| {
                d.as_object_mut().unwrap().remove("accessors");
            }),
            "accessor 0 does not exist",
        ),
    ];
    let mut errors = 0;
    for (what, bytes, says) in &cases {
        let p = dir.path().join(format!("{}.gltf", what.replace(' ', "_")));
        std::fs::write(&p, bytes).unwrap();
        match read_gltf(&p) {
            Ok(s) if *what == "spot light without its cone" => {
                // Read as a point light, or refused: either is fine, a panic is not.
                assert_eq!(s.lights.len(), 1);
            }
            Ok(s) => panic!("{what}: read without an error ({} instances)", s.instances.len()),
            Err(e) => {
                let m = e.to_string();
                eprintln!("{what}: {m}");
                assert!(m.contains(&*p.to_string_lossy()), "{what}: the error names no file: {m}");
                assert!(m.contains(says), "{what}: expected \"{says}\" in: {m}");
                errors += 1;
            }
        }
    }
    assert!(errors >= cases.len() - 1, "{errors} errors of {} cases", cases.len());
}

/// `EXT_mesh_gpu_instancing`: a node with 2,000 instances (translations on a grid, turns about
/// an axis, scales) under a parent's translation gives 2,000 instances of one object, each box
/// where the independently composed node, translation, rotation and scale put it.
#[test]
fn gpu_instancing_gives_an_instance_per_entry() {
    let n = 2000usize;
    let mut b = triangle_buffer([0, 1, 2]);
    b.extend_from_slice(&[0, 0]); // align the instance data to 4 bytes
    let (mut t, mut r, mut s) = (Vec::new(), Vec::new(), Vec::new());
    for i in 0..n {
        let a = i as f32 * 0.01;
        t.push([(i % 50) as f32 * 2.0, 0.5, (i / 50) as f32 * 2.0]);
        r.push([0.0, (a / 2.0).sin(), 0.0, (a / 2.0).cos()]);
        s.push([1.0 + (i % 3) as f32, 1.0, 0.5]);
    }
    let base = b.len();
    for v in t.iter().flatten().chain(r.iter().flatten()).chain(s.iter().flatten()) {
        b.extend_from_slice(&v.to_le_bytes());
    }
    let doc = gltf_with(&b, |d| {
        d["extensionsUsed"] = serde_json::json!(["EXT_mesh_gpu_instancing"]);
        d["nodes"] = serde_json::json!([
            {"children": [1], "translation": [10.0, -3.0, 0.0]},
            {"mesh": 0, "extensions": {"EXT_mesh_gpu_instancing": {"attributes": {"TRANSLATION": 2, "ROTATION": 3, "SCALE": 4}}}}
        ]);
        let views = d["bufferViews"].as_array_mut().unwrap();
        views.push(serde_json::json!({"buffer": 0, "byteOffset": base, "byteLength": 12 * n}));
        views.push(serde_json::json!({"buffer": 0, "byteOffset": base + 12 * n, "byteLength": 16 * n}));
        views.push(serde_json::json!({"buffer": 0, "byteOffset": base + 28 * n, "byteLength": 12 * n}));
        let accs = d["accessors"].as_array_mut().unwrap();
        accs.push(serde_json::json!({"bufferView": 2, "componentType": 5126, "count": n, "type": "VEC3"}));
        accs.push(serde_json::json!({"bufferView": 3, "componentType": 5126, "count": n, "type": "VEC4"}));
        accs.push(serde_json::json!({"bufferView": 4, "componentType": 5126, "count": n, "type": "VEC3"}));
    });
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("instanced.gltf");
    std::fs::write(&p, &doc).unwrap();
    let scene = read_gltf(&p).unwrap();
    assert_eq!(scene.objects.len(), 1);
    assert_eq!(scene.instances.len(), n);
    let parent = node_matrix(&serde_json::json!({"translation": [10.0, -3.0, 0.0]}));
    let tri = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];
    for (i, (obj, world)) in scene.instances.iter().enumerate() {
        let local = node_matrix(&serde_json::json!({"translation": t[i], "rotation": r[i], "scale": s[i]}));
        let m = mul(&parent, &local);
        let want = Aabb::from_points(tri.iter().map(|v: &[f64; 3]| {
            let w: Vec<f64> =
                (0..3).map(|row| (0..3).map(|c| m[c][row] * v[c]).sum::<f64>() + m[3][row]).collect();
            Vec3::new(w[0] as f32, w[1] as f32, w[2] as f32)
        }));
        let got = Aabb::from_points(
            scene.objects[*obj].1.meshes[0].positions.iter().map(|p| world.apply_point(*p)),
        );
        assert!(close(&got, &want), "instance {i}: {got:?} against {want:?}");
    }
    // Accessors of different counts are an error naming the extension.
    let bad = String::from_utf8(doc)
        .unwrap()
        .replace(&format!("\"count\":{n},\"type\":\"VEC4\""), "\"count\":7,\"type\":\"VEC4\"");
    std::fs::write(&p, bad).unwrap();
    let e = read_gltf(&p).unwrap_err().to_string();
    assert!(e.contains("EXT_mesh_gpu_instancing") && e.contains("counts differ"), "{e}");
}

/// `KHR_lights_punctual`: a point light at its node's place, a spot light there shining down the
/// node's -z with its cone (radians in the file, degrees in ours), a directional light down its
/// node's -z; each node turned so that -z is not an axis the reader could assume.
#[test]
fn punctual_lights_keep_their_kind_place_direction_and_cone() {
    use coray_formats::scene::LightKind;
    // A quarter turn about x takes -z to +y; a quarter turn about y takes -z to -x.
    let h = std::f32::consts::FRAC_1_SQRT_2;
    let doc = gltf_with(&triangle_buffer([0, 1, 2]), |d| {
        d["extensionsUsed"] = serde_json::json!(["KHR_lights_punctual"]);
        d["extensions"] = serde_json::json!({"KHR_lights_punctual": {"lights": [
            {"type": "point", "color": [1.0, 0.5, 0.25]},
            {"type": "spot", "spot": {"innerConeAngle": 0.25, "outerConeAngle": 0.5}},
            {"type": "directional"}
        ]}});
        d["scenes"][0]["nodes"] = serde_json::json!([0, 1, 2, 3]);
        d["nodes"] = serde_json::json!([
            {"mesh": 0},
            {"translation": [1.0, 2.0, 3.0], "extensions": {"KHR_lights_punctual": {"light": 0}}},
            {"translation": [0.0, 5.0, 0.0], "rotation": [h, 0.0, 0.0, h],
             "extensions": {"KHR_lights_punctual": {"light": 1}}},
            {"rotation": [0.0, h, 0.0, h], "extensions": {"KHR_lights_punctual": {"light": 2}}}
        ]);
    });
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("lights.gltf");
    std::fs::write(&p, &doc).unwrap();
    let s = read_gltf(&p).unwrap();
    assert_eq!(s.lights.len(), 3);
    let near = |a: Vec3, b: Vec3| (a - b).length() < 1e-5;
    match s.lights[0].kind {
        LightKind::Point { position } => assert!(near(position, Vec3::new(1.0, 2.0, 3.0))),
        k => panic!("light 0 is {k:?}"),
    }
    assert_eq!(s.lights[0].diffuse, Vec3::new(1.0, 0.5, 0.25));
    match s.lights[1].kind {
        LightKind::Spot { position, direction, inner_degrees, outer_degrees } => {
            assert!(near(position, Vec3::new(0.0, 5.0, 0.0)), "{position:?}");
            assert!(near(direction.normalized(), Vec3::new(0.0, 1.0, 0.0)), "{direction:?}");
            assert!((inner_degrees - 0.25f32.to_degrees()).abs() < 1e-4, "{inner_degrees}");
            assert!((outer_degrees - 0.5f32.to_degrees()).abs() < 1e-4, "{outer_degrees}");
        }
        k => panic!("light 1 is {k:?}"),
    }
    match s.lights[2].kind {
        LightKind::Directional { direction } => {
            assert!(near(direction.normalized(), Vec3::new(-1.0, 0.0, 0.0)), "{direction:?}")
        }
        k => panic!("light 2 is {k:?}"),
    }
}
