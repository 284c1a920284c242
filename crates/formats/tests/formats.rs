//! The formats against the thesis's printed samples, round trips, a corpus of malformed
//! files (each must give its error, naming file and place), and the real `.3ds` files in
//! `../shared/testdata/` when that folder exists.

use coray_formats::import::import_model;
use coray_formats::object::{object_to_string, parse_object};
use coray_formats::scene::{parse_scene, read_scene, scene_to_string, LightDef, LightKind, SceneDef};
use coray_formats::view::{parse_view, read_view, view_to_string};
use coray_geom::Vec3;
use std::path::{Path, PathBuf};

fn data(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(p)
}

#[test]
fn thesis_view_sample_loads_as_printed() {
    let v = read_view(&data("thesis/dragon.view")).unwrap();
    assert_eq!((v.width, v.height, v.fov, v.near, v.multisample), (800, 600, 70.0, 4.0, 2));
    assert_eq!(v.samples_per_side(), 4);
    assert_eq!(v.output.as_deref(), Some("dragon.hdfb"));
    assert_eq!(v.output_path.as_deref(), Some(data("thesis/dragon.hdfb").as_path()));
    // camera_from_world moves the world 480 units down -z: the eye sits at +480 looking at the origin.
    let eye = v.camera_from_world().inverse().unwrap().apply_point(Vec3::ZERO);
    assert!((eye - Vec3::new(0.0, 0.0, 480.0)).length() < 1e-3);
    let again = parse_view(Path::new("x.view"), &view_to_string(&v)).unwrap();
    assert_eq!(again.camera, v.camera);
}

#[test]
fn thesis_scene_sample_loads_as_printed() {
    let s = read_scene(&data("thesis/dragon-10.scene")).unwrap();
    assert_eq!(s.grid, Some([10, 10, 20]));
    assert_eq!(s.resources.len(), 1);
    // Resolved relative to the scene file.
    assert_eq!(s.resources[0].path, data("thesis/../../data/s_10/dragon.object"));
    assert_eq!(s.instances.len(), 1);
    let m = s.instances[0].transform.matrix().unwrap();
    // Rotate 180 about x, then translate: (0, 10, 0) -> (0, -10, 0) -> (0, -190, 0).
    assert!((m.apply_point(Vec3::new(0.0, 10.0, 0.0)) - Vec3::new(0.0, -190.0, 0.0)).length() < 1e-3);
    assert_eq!(s.lights.len(), 2);
    assert_eq!(s.lights[1].position().unwrap(), Vec3::new(-400.0, 0.0, 0.0));
    assert_eq!(s.lights[0].specular, Vec3::splat(4.0));
    let again = parse_scene(Path::new("x.scene"), &scene_to_string(&s)).unwrap();
    assert_eq!(again.instances[0].transform, s.instances[0].transform);
    assert_eq!(again.lights, s.lights);
}

/// Each resource and instance knows its line (for later messages), counted in one pass.
#[test]
fn scene_elements_know_their_lines() {
    let mut text = String::from("<scene>\n<resource rel=\"object\" id=\"a\" source=\"a.object\"/>\n");
    for _ in 0..1000 {
        text.push_str("<instance rsrc=\"a\">\n</instance>\n\n");
    }
    text.push_str("<resource rel=\"object\" id=\"b\" source=\"b.object\"/></scene>\n");
    let s = parse_scene(Path::new("x.scene"), &text).unwrap();
    assert_eq!(s.resources[0].line, 2);
    for (k, i) in s.instances.iter().enumerate() {
        assert_eq!(i.line, 3 + 3 * k as u32);
    }
    assert_eq!(s.resources[1].line, 3003);
}

/// Version 2's lights (spot, directional, environment) are written and read back as they were;
/// a scene of point lights only is still written as version 1.
#[test]
fn version_2_lights_round_trip() {
    let c = |r: f32, g: f32, b: f32| Vec3::new(r, g, b);
    let mut s = SceneDef::default();
    s.lights.push(LightDef::point(c(1.0, 2.0, 3.0), c(0.1, 0.1, 0.1), c(1.0, 0.5, 0.25), Vec3::ONE));
    let text = scene_to_string(&s);
    assert!(text.contains("<scene>\n"), "{text}");
    s.lights.push(LightDef {
        kind: LightKind::Spot {
            position: c(0.0, 10.0, 0.0),
            direction: c(0.0, -1.0, 0.1),
            inner_degrees: 12.5,
            outer_degrees: 30.0,
        },
        ambient: Vec3::ZERO,
        diffuse: c(0.3, 0.6, 0.9),
        specular: c(0.3, 0.3, 0.3),
    });
    s.lights.push(LightDef {
        kind: LightKind::Directional { direction: c(0.3, -1.0, -0.2) },
        ambient: c(0.01, 0.02, 0.03),
        diffuse: Vec3::ONE,
        specular: Vec3::ONE,
    });
    s.lights.push(LightDef {
        kind: LightKind::Environment,
        ambient: Vec3::ZERO,
        diffuse: c(0.2, 0.3, 0.5),
        specular: Vec3::ZERO,
    });
    let text = scene_to_string(&s);
    assert!(text.contains("<scene version=\"2\">"), "{text}");
    let again = parse_scene(Path::new("x.scene"), &text).unwrap();
    assert_eq!(again.lights, s.lights);
    // An instance table makes it version 3, and reads back resolved beside the scene.
    s.instance_tables.push(coray_formats::scene::InstanceTableDef {
        source: "many.instances".into(),
        path: Path::new("dir").join("many.instances"),
        line: 0,
    });
    let text = scene_to_string(&s);
    assert!(
        text.contains("<scene version=\"3\">") && text.contains("<instances source=\"many.instances\" />"),
        "{text}"
    );
    let again = parse_scene(Path::new("dir/x.scene"), &text).unwrap();
    assert_eq!(again.instance_tables[0].path, Path::new("dir").join("many.instances"));
    assert_eq!(again.lights, s.lights);
}

#[test]
fn thesis_object_sample_is_read_up_to_its_snipped_grid() {
    // The thesis prints the object file "slightly edited": its grid holds 9 of 4608 cells.
    // Everything up to the grid reads; the grid gets an error naming its line and the count.
    let p = data("thesis/example.object");
    let text = std::fs::read_to_string(&p).unwrap();
    let e = parse_object(&p, &text).unwrap_err().to_string();
    assert!(
        e.contains("example.object")
            && e.contains("line 29")
            && e.contains("needs 4608")
            && e.contains("found 9"),
        "{e}"
    );
    // With the snipped cells filled in it loads whole.
    let cells: String = std::iter::repeat_n("( 0 0 ) ", 4608 - 9).collect();
    let full = text.replacen("<!-- snip -->", &cells, 1);
    let o = parse_object(&p, &full).unwrap();
    assert_eq!(o.materials[0].diffuse, Vec3::new(0.439216, 0.352941, 0.247059));
    let m = &o.meshes[0];
    assert_eq!((m.vertices, m.grid.dims, m.grid.cells.len()), (164031, [16, 18, 16], 4608));
    assert_eq!(m.blob_path, data("thesis/example-OBJ01.blob"));
    assert!((m.aabb.max.y - (197.42 + 164.5)).abs() < 1e-3);
    assert!((m.sphere.unwrap().1 - 107.35).abs() < 1e-3);
    assert_eq!(o.instances[0].material.as_deref(), Some("example:material"));
    let again = parse_object(&p, &object_to_string(&o)).unwrap();
    assert_eq!(again.meshes[0].grid, o.meshes[0].grid);
    assert_eq!(again.materials, o.materials);
}

/// `r` is an error that names the file `name` and a line first, then says `want`.
fn refused<T: std::fmt::Debug>(r: coray_formats::Result<T>, name: &str, want: &str) {
    let e = r.unwrap_err().to_string();
    assert!(e.starts_with(&format!("{name}: line ")), "{e}");
    assert!(e.contains(want), "expected \"{want}\" in: {e}");
}

/// Malformed XML: each case gives an error that names the file and a line, and says what was
/// expected.
#[test]
fn malformed_xml_gets_clear_errors() {
    let view = |body: &str| format!("<view>\n<buffer width=\"8\" height=\"6\" />\n{body}\n</view>");
    let cam = "<camera fov=\"70\" near=\"1\" multisample=\"0\"></camera>";
    let cases: Vec<(String, &str)> = vec![
        (view(cam).replace("<buffer width=\"8\" height=\"6\" />", ""), "needs a <buffer"),
        (view("<camera fov=\"wide\"></camera>"), "must be a number"),
        (view("<camera fov=\"70\" multisample=\"3\"></camera>"), "expected 0, 1 or 2"),
        (view("<camera fov=\"70\" nera=\"1\"></camera>"), "unknown attribute 'nera'"),
        (view("<camera fov=\"70\"><transform type=\"shear\" /></camera>"), "unknown transform type \"shear\""),
        (view("<camera fov=\"70\"><transform type=\"translate\" x=\"1\" y=\"2\" /></camera>"), "needs the attribute 'z'"),
        (view("<camera fov=\"70\"><transform type=\"rotate\" x=\"0\" y=\"0\" z=\"0\" degrees=\"9\" /></camera>"), "non-zero axis"),
        (view(&format!("{cam}<outptu file=\"a\" />")), "unknown element <outptu>"),
        (view("<camera fov=\"70\">"), "not well-formed"),
        (view(&format!("{cam}<camera fov=\"70\"/>")), "more than once"),
        ("<scene/>".replace("scene", "sceen"), "expected the root element <view>"),
    ];
    for (text, want) in &cases {
        refused(parse_view(Path::new("bad.view"), text), "bad.view", want);
    }
    let scene_cases = [
        ("<scene><instance rsrc=\"x\"/></scene>", "no <resource> before it"),
        ("<scene><resource rel=\"mesh\" id=\"x\" source=\"a\"/></scene>", "only rel=\"object\""),
        ("<scene><grid i=\"0\" j=\"1\" k=\"1\"/></scene>", "each must be from 1"),
        ("<scene><grid i=\"1024\" j=\"1024\" k=\"1024\"/></scene>", "more than the"),
        (
            "<scene><light><color name=\"ambient\" r=\"1\" g=\"1\" b=\"1\"/></light></scene>",
            "needs a <position",
        ),
        ("<scene><light><position x=\"1\" y=\"1\" z=\"1e999\"/></light></scene>", "must be finite"),
        ("<scene><ligth/></scene>", "unknown element <ligth>"),
        ("<scene version=\"4\"/>", "knows versions 1 to 3"),
        ("<scene version=\"2\"><instances source=\"a.instances\"/></scene>", "needs <scene version=\"3\">"),
        ("<scene version=\"3\"><instances/></scene>", "source"),
        ("<scene><light type=\"directional\"><direction x=\"0\" y=\"-1\" z=\"0\"/></light></scene>", "needs <scene version=\"2\">"),
        ("<scene version=\"2\"><light type=\"area\"/></scene>", "expected point, spot, directional or environment"),
        ("<scene version=\"2\"><light type=\"directional\"/></scene>", "needs a <direction x y z>"),
        ("<scene version=\"2\"><light type=\"directional\"><direction x=\"0\" y=\"0\" z=\"0\"/></light></scene>", "non-zero vector"),
        ("<scene version=\"2\"><light type=\"directional\"><position x=\"0\" y=\"0\" z=\"0\"/></light></scene>", "not for a directional light"),
        ("<scene version=\"2\"><light type=\"spot\"><position x=\"0\" y=\"0\" z=\"0\"/><direction x=\"0\" y=\"-1\" z=\"0\"/></light></scene>", "needs a <cone inner outer>"),
        ("<scene version=\"2\"><light type=\"spot\"><cone inner=\"50\" outer=\"40\"/></light></scene>", "0 <= inner <= outer"),
        ("<scene version=\"2\"><light type=\"point\"><cone inner=\"5\" outer=\"40\"/></light></scene>", "is for spot lights"),
        ("<scene version=\"2\"><light type=\"environment\"><direction x=\"0\" y=\"1\" z=\"0\"/></light></scene>", "not for a environment light"),
    ];
    for (text, want) in scene_cases {
        refused(parse_scene(Path::new("bad.scene"), text), "bad.scene", want);
    }
    let mesh = |grid: &str| {
        format!(
            "<object name=\"o\"><mesh name=\"m\" type=\"grid\"><blob vertices=\"6\" src=\"m.blob\"/>\
             <bounds type=\"aabb\" rel=\"origin\" x=\"0\" y=\"0\" z=\"0\"/><bounds type=\"aabb\" rel=\"extent\" x=\"1\" y=\"1\" z=\"1\"/>\
             {grid}</mesh></object>"
        )
    };
    let object_cases = [
        (mesh("<grid i=\"1\" j=\"1\" k=\"2\">( 0 3 ) ( 3 3 )</grid>"), ""),
        (mesh("<grid i=\"1\" j=\"1\" k=\"2\">( 0 3 ) ( 3 6 )</grid>"), "reaches past the blob's 6 vertices"),
        (mesh("<grid i=\"1\" j=\"1\" k=\"2\">( 0 3 ) ( 3 4 )</grid>"), "not a multiple of 3"),
        (mesh("<grid i=\"1\" j=\"1\" k=\"2\">( 0 3 ) ( 3 x )</grid>"), "expected the whole number 'count'"),
        (mesh("<grid i=\"1\" j=\"1\" k=\"2\">( 0 3 ) ( 3 3 ) ( 0 0 )</grid>"), "more than the 2"),
        (mesh("<grid i=\"1\" j=\"1\" k=\"2\">( 0 3  ( 3 3 )</grid>"), "expected ')'"),
        (mesh("<grid i=\"4096\" j=\"4096\" k=\"4096\"></grid>"), "more than the"),
        (mesh(""), "needs a <grid"),
        (
            mesh("<grid i=\"1\" j=\"1\" k=\"1\">( 0 6 )</grid>").replace("type=\"grid\"", "type=\"bvh\""),
            "only type=\"grid\"",
        ),
        (
            mesh("<grid i=\"1\" j=\"1\" k=\"1\">( 0 6 )</grid>").replace("vertices=\"6\"", "vertices=\"7\""),
            "not a multiple of 3",
        ),
    ];
    for (text, want) in &object_cases {
        let r = parse_object(Path::new("bad.object"), text);
        if want.is_empty() {
            r.unwrap();
        } else {
            refused(r, "bad.object", want);
        }
    }
}

#[test]
fn malformed_corpus_files_fail_cleanly() {
    // Each file in tests/data/malformed must be refused (no panic), naming the file.
    let dir = data("malformed");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let p = entry.unwrap().path();
        let ext = p.extension().and_then(|e| e.to_str()).unwrap_or("");
        let r = match ext {
            "view" => read_view(&p).map(|_| ()),
            "scene" => read_scene(&p).map(|_| ()),
            "object" => coray_formats::object::read_object(&p).map(|_| ()),
            "blob" => coray_formats::blob::MeshBlob::open(&p, None).map(|_| ()),
            "hdfb" => coray_formats::hdfb::read_hdfb(&p).map(|_| ()),
            "npy" => coray_formats::npy::read_npy_f32(&p, 8).map(|_| ()),
            _ => import_model(&p).map(|_| ()),
        };
        let e = r.expect_err(&format!("{} was accepted", p.display())).to_string();
        assert!(e.contains(p.file_name().unwrap().to_str().unwrap()), "{e}");
        n += 1;
    }
    assert!(n >= 10, "only {n} malformed files");
}

fn shared() -> Option<PathBuf> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/testdata");
    if p.is_dir() {
        Some(p)
    } else {
        eprintln!("skipped: ../shared/testdata not found");
        None
    }
}

#[test]
fn shared_3ds_files_import_with_their_triangle_counts() {
    let Some(dir) = shared() else { return };
    // Raw face counts; assimp reports the same after its clean-up except for test1.3ds, where
    // it drops 48 faces as degenerate although each has an area of about 2 (we keep them).
    for (file, faces, meshes) in [
        ("RotatingCube.3DS", 12, 1),
        ("cubes_with_alpha.3DS", 60, 5),
        ("fels.3ds", 768, 1),
        ("test1.3ds", 108, 9),
        ("CameraRollAnim.3ds", 12, 1),
    ] {
        let m = import_model(&dir.join("3ds").join(file)).unwrap();
        let total: usize = m.meshes.iter().map(|x| x.triangles.len()).sum();
        assert_eq!((total, m.meshes.len()), (faces, meshes), "{file}");
    }
    // Every valid file imports.
    for e in std::fs::read_dir(dir.join("3ds")).unwrap() {
        let p = e.unwrap().path();
        import_model(&p).unwrap_or_else(|e| panic!("{e}"));
    }
}

#[test]
fn shared_malformed_meshes_fail_or_import_without_panicking() {
    let Some(dir) = shared() else { return };
    let expect_err = [
        ("empty.3ds", "byte 0"),
        ("empty.ply", "line 1"),
        ("invalid-face-definition.obj", "line 15"),
        ("invalid-relative-vertex-index.obj", "line 1"),
        ("malformed.obj", "line 23"),
    ];
    for (f, want) in expect_err {
        let e = import_model(&dir.join("malformed").join(f)).unwrap_err().to_string();
        assert!(e.contains(f) && e.contains(want), "{e}");
    }
    for e in std::fs::read_dir(dir.join("malformed")).unwrap() {
        let _ = import_model(&e.unwrap().path());
    }
}
