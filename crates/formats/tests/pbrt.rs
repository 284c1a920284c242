//! The pbrt-v4 reader on files written here for each directive: the world-space triangles,
//! instances, camera, lights and materials it reads are checked against numbers worked out by
//! hand from the format's documentation (<https://pbrt.org/fileformat-v4>), and broken files
//! give errors that name the file and line.

use coray_formats::import::pbrt::read_pbrt;
use coray_formats::import::{FovAxis, ImportedScene};
use coray_formats::scene::LightKind;
use coray_geom::Vec3;
use std::io::Write;
use std::path::{Path, PathBuf};

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

/// Every triangle the scene places, in world space, each rounded to 1e-4 and sorted, with its
/// material's diffuse colour and emission.
/// A triangle's corners (sorted), its diffuse colour and emission, each in 1e-4 units.
type Tri = ([[i64; 3]; 3], [i64; 3], [i64; 3]);

fn world_triangles(s: &ImportedScene) -> Vec<Tri> {
    let q = |v: Vec3| [(v.x * 1e4).round() as i64, (v.y * 1e4).round() as i64, (v.z * 1e4).round() as i64];
    let mut out = Vec::new();
    for (obj, t) in &s.instances {
        let model = &s.objects[*obj].1;
        for m in &model.meshes {
            let mat =
                model.materials.iter().find(|x| Some(&x.name) == m.material.as_ref()).expect("material");
            for tri in &m.triangles {
                let mut v = tri.map(|i| q(t.apply_point(m.positions[i as usize])));
                v.sort();
                out.push((v, q(mat.diffuse), q(mat.emission)));
            }
        }
    }
    out.sort();
    out
}

fn tri(a: [f32; 3], b: [f32; 3], c: [f32; 3], diffuse: [f32; 3]) -> Tri {
    let q = |v: [f32; 3]| v.map(|x| (x * 1e4).round() as i64);
    let mut v = [q(a), q(b), q(c)];
    v.sort();
    (v, q(diffuse), [0; 3])
}

const G: [f32; 3] = [0.5, 0.5, 0.5];

#[test]
fn every_directive_places_its_triangles_where_the_format_says() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    write(d, "inc.pbrt", "# included inside an attribute block: its transform applies\nShape \"trianglemesh\" \"point3 P\" [0 0 0 1 0 0 0 1 0]\n");
    write(d, "imp.pbrt", "Shape \"trianglemesh\" \"point3 P\" [0 0 0 0 0 1 0 1 0]\n");
    // A quad as an ASCII PLY (two triangles by fan), a triangle as little-endian binary PLY,
    // and the ASCII one gzipped.
    let ascii = "ply\nformat ascii 1.0\nelement vertex 4\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n1 1 0\n0 1 0\n4 0 1 2 3\n";
    write(d, "quad.ply", ascii);
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::default());
    gz.write_all(ascii.as_bytes()).unwrap();
    std::fs::write(d.join("quad.ply.gz"), gz.finish().unwrap()).unwrap();
    let mut bin = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar uint vertex_indices\nend_header\n".to_vec();
    for v in [0f32, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 2.0, 0.0] {
        bin.extend(v.to_le_bytes());
    }
    bin.push(3);
    for i in [0u32, 1, 2] {
        bin.extend(i.to_le_bytes());
    }
    std::fs::write(d.join("tri.ply"), bin).unwrap();
    let main = write(
        d,
        "main.pbrt",
        r#"LookAt 0 0 5  0 0 0  0 1 0   # line 1
Camera "perspective" "float fov" [ 60 ]
Film "rgb" "integer xresolution" 100 "integer yresolution" 200
Sampler "zsobol" "integer pixelsamples" 64
Integrator "volpath"
WorldBegin
LightSource "point" "point3 from" [1 2 3] "rgb I" [10 5 0]
AttributeBegin
  Translate 0 10 0
  LightSource "spot" "point3 from" [0 0 0] "point3 to" [0 -1 0] "float coneangle" 40 "float conedelta" 10
AttributeEnd
LightSource "distant" "point3 from" [0 0 0] "point3 to" [0 -1 0] LightSource "infinite" "rgb L" [0.2 0.4 0.8]
AttributeBegin
  Translate 1 2 3
  Shape "trianglemesh" "point3 P" [0 0 0 1 0 0 0 1 0] "integer indices" [0 1 2]
AttributeEnd
AttributeBegin
  Rotate 90 0 0 1
  Scale 2 2 2
  Material "diffuse" "rgb reflectance" [0.1 0.2 0.3]
  Shape "trianglemesh" "point3 P" [1 0 0  0 1 0  0 0 1]
AttributeEnd
AttributeBegin
  Transform [1 0 0 0  0 1 0 0  0 0 1 0  5 6 7 1]
  ConcatTransform [0 1 0 0  -1 0 0 0  0 0 1 0  0 0 0 1]
  Shape "trianglemesh" "point3 P" [1 0 0  0 0 0  0 0 1]
AttributeEnd
Translate 10 0 0
CoordinateSystem "shifted"
Identity
TransformBegin
  Scale 3 3 3
TransformEnd
ActiveTransform EndTime
Translate 50 0 0
ActiveTransform All
CoordSysTransform "shifted"
Shape "bilinearmesh" "point3 P" [0 0 0  1 0 0  0 1 0  1 1 0]
Identity
MakeNamedMaterial "red" "string type" "coateddiffuse" "rgb reflectance" [0.9 0 0]
Texture "blue" "spectrum" "constant" "rgb value" [0 0 0.8]
AttributeBegin
  Translate 0 0 20
  NamedMaterial "red"
  Include "inc.pbrt"
  Material "diffuse" "texture reflectance" "blue"
  Import "imp.pbrt"
AttributeEnd
AttributeBegin
  Translate 0 0 30
  Shape "plymesh" "string filename" "quad.ply"
  Translate 0 0 1
  Shape "plymesh" "string filename" "quad.ply.gz"
  Translate 0 0 1
  AreaLightSource "diffuse" "rgb L" [4 4 2]
  Shape "plymesh" "string filename" "tri.ply"
AttributeEnd
AttributeBegin
  Translate 100 0 0
  ObjectBegin "o"
    Translate 0 0 1
    Shape "trianglemesh" "point3 P" [0 0 0 1 0 0 0 1 0]
  ObjectEnd
AttributeEnd
AttributeBegin
  Scale 2 2 2
  ObjectInstance "o"
AttributeEnd
Translate 0 5 0
ObjectInstance "o"
Shape "sphere" "float radius" 1
Shape "sphere" "float radius" 2
Shape "curve" "point3 P" [0 0 0 1 1 1 2 2 2 3 3 3]
"#,
    );
    let s = read_pbrt(&main).unwrap();
    let r = [0.1, 0.2, 0.3];
    let mut want = vec![
        tri([1.0, 2.0, 3.0], [2.0, 2.0, 3.0], [1.0, 3.0, 3.0], G),
        // Rotate 90 about z then scale 2: (x, y, z) -> (-2y, 2x, 2z).
        tri([0.0, 2.0, 0.0], [-2.0, 0.0, 0.0], [0.0, 0.0, 2.0], r),
        // Translate (5 6 7) times a quarter turn about z.
        tri([5.0, 7.0, 7.0], [5.0, 6.0, 7.0], [5.0, 6.0, 8.0], G),
        // The bilinear patch p00 p10 p01 p11 at x + 10 (the EndTime translation changes nothing).
        tri([10.0, 0.0, 0.0], [11.0, 0.0, 0.0], [11.0, 1.0, 0.0], G),
        tri([10.0, 0.0, 0.0], [11.0, 1.0, 0.0], [10.0, 1.0, 0.0], G),
        // The included and imported files inside their attribute block.
        tri([0.0, 0.0, 20.0], [1.0, 0.0, 20.0], [0.0, 1.0, 20.0], [0.9, 0.0, 0.0]),
        tri([0.0, 0.0, 20.0], [0.0, 0.0, 21.0], [0.0, 1.0, 20.0], [0.0, 0.0, 0.8]),
        // The PLY quad (fan 0 1 2, 0 2 3), plain and gzipped.
        tri([0.0, 0.0, 30.0], [1.0, 0.0, 30.0], [1.0, 1.0, 30.0], G),
        tri([0.0, 0.0, 30.0], [1.0, 1.0, 30.0], [0.0, 1.0, 30.0], G),
        tri([0.0, 0.0, 31.0], [1.0, 0.0, 31.0], [1.0, 1.0, 31.0], G),
        tri([0.0, 0.0, 31.0], [1.0, 1.0, 31.0], [0.0, 1.0, 31.0], G),
        // The object: its shape at x + 100, z + 1 from where it was defined, placed twice.
        tri([200.0, 0.0, 2.0], [202.0, 0.0, 2.0], [200.0, 2.0, 2.0], G),
        tri([100.0, 5.0, 1.0], [101.0, 5.0, 1.0], [100.0, 6.0, 1.0], G),
    ];
    // The binary PLY triangle under the area light: emission L scaled to its largest part.
    let mut lit = tri([0.0, 0.0, 32.0], [2.0, 0.0, 32.0], [0.0, 2.0, 32.0], G);
    lit.2 = [10000, 10000, 5000];
    want.push(lit);
    want.sort();
    assert_eq!(world_triangles(&s), want);
    // Two objects: "o" and the world's shapes; three instances.
    assert_eq!(s.objects.len(), 2);
    assert_eq!(s.instances.len(), 3);
    // The camera: LookAt from +z; pbrt's image right is the camera's +x, which LookAt points
    // at world -x (pbrt is left-handed), and its fov spans the shorter side.
    let cam = &s.cameras[0];
    let close = |a: Vec3, b: Vec3| (a - b).length() < 1e-5;
    assert!(close(cam.world_from_camera.apply_point(Vec3::ZERO), Vec3::new(0.0, 0.0, 5.0)));
    assert!(close(cam.world_from_camera.apply_vector(Vec3::new(0.0, 0.0, -1.0)), Vec3::new(0.0, 0.0, -1.0)));
    assert!(close(cam.world_from_camera.apply_vector(Vec3::new(0.0, 1.0, 0.0)), Vec3::new(0.0, 1.0, 0.0)));
    assert!(close(cam.world_from_camera.apply_vector(Vec3::new(1.0, 0.0, 0.0)), Vec3::new(-1.0, 0.0, 0.0)));
    assert_eq!(cam.fov_axis, FovAxis::Shorter);
    // 100 wide, 200 high: 60 degrees across; vertically 2 atan(2 tan 30).
    assert!((cam.yfov_degrees(100, 200) - 98.2132).abs() < 1e-3, "{}", cam.yfov_degrees(100, 200));
    assert_eq!(cam.yfov_degrees(200, 100), 60.0);
    assert_eq!(s.resolution, Some((100, 200)));
    assert_eq!(s.samples_per_pixel, Some(64));
    // Lights: the point light at its place with its colour scaled to 1; the spot light at its
    // place down -y with its cone (40 degrees, full within 30); the distant one shining along
    // to - from; the infinite one as an environment of its radiance.
    assert_eq!(s.lights.len(), 4);
    assert_eq!(s.lights[0].kind, LightKind::Point { position: Vec3::new(1.0, 2.0, 3.0) });
    assert_eq!(s.lights[0].diffuse, Vec3::new(1.0, 0.5, 0.0));
    assert_eq!(
        s.lights[1].kind,
        LightKind::Spot {
            position: Vec3::new(0.0, 10.0, 0.0),
            direction: Vec3::new(0.0, -1.0, 0.0),
            inner_degrees: 30.0,
            outer_degrees: 40.0
        }
    );
    assert_eq!(s.lights[2].kind, LightKind::Directional { direction: Vec3::new(0.0, -1.0, 0.0) });
    assert_eq!(s.lights[3].kind, LightKind::Environment);
    assert_eq!(s.lights[3].diffuse, Vec3::new(0.2, 0.4, 0.8));
    // What is not shown is said, by name, with a count and the first place.
    let w = s.warnings.join("\n");
    let at = |line: u32| format!("{}:{line}", main.display());
    for want in [
        format!("Shape \"sphere\": 2 times, first at {}", at(71)),
        format!("Shape \"curve\": 1 time, first at {}", at(73)),
        format!("Integrator (no effect on what coray renders): 1 time, first at {}", at(5)),
        "TransformBegin/End".to_owned(),
        "area lights".to_owned(),
    ] {
        assert!(w.contains(&want), "warnings lack \"{want}\":\n{w}");
    }
}

#[test]
fn a_scale_before_lookat_unmirrors_the_camera() {
    // Exporters from right-handed tools write `Scale -1 1 1` before LookAt: the image's right
    // is then world +x.
    let dir = tempfile::tempdir().unwrap();
    let p = write(
        dir.path(),
        "s.pbrt",
        "Scale -1 1 1\nLookAt 0 0 5  0 0 0  0 1 0\nCamera \"perspective\"\nWorldBegin\nShape \"trianglemesh\" \"point3 P\" [0 0 0 1 0 0 0 1 0]\n",
    );
    let s = read_pbrt(&p).unwrap();
    let c = &s.cameras[0];
    let right = c.world_from_camera.apply_vector(Vec3::new(1.0, 0.0, 0.0));
    assert!((right - Vec3::new(1.0, 0.0, 0.0)).length() < 1e-6, "{right:?}");
    assert_eq!(c.fov_degrees, 90.0);
    // No Film: pbrt's default resolution is not assumed; the importer's is used.
    assert_eq!(s.resolution, None);
}

/// Broken files: each is an error that names the file (the one at fault, for includes) and the
/// line, with what was expected.
#[test]
fn broken_files_are_errors_that_say_where() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let ok_tri = "Shape \"trianglemesh\" \"point3 P\" [0 0 0 1 0 0 0 1 0]";
    write(d, "loop_a.pbrt", "Include \"loop_b.pbrt\"\n");
    write(d, "loop_b.pbrt", "\n\nInclude \"loop_a.pbrt\"\n");
    write(d, "lying.ply", "ply\nformat ascii 1.0\nelement vertex 1000\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n");
    let mut trunc = b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_vec();
    trunc.extend([0u8; 20]);
    std::fs::write(d.join("trunc.ply"), trunc).unwrap();
    std::fs::write(d.join("bad.ply.gz"), [0x1f, 0x8b, 8, 0, 0, 0, 0, 0, 0, 3, 0xde, 0xad, 0xbe, 0xef])
        .unwrap();
    std::fs::write(d.join("bad.pbrt.gz"), [0x1f, 0x8b, 8, 0, 0, 0, 0, 0, 0, 3, 1, 2, 3]).unwrap();
    // A chain of includes deeper than the limit.
    for k in 0..70 {
        write(d, &format!("deep{k}.pbrt"), &format!("Include \"deep{}.pbrt\"\n", k + 1));
    }
    write(d, "deep70.pbrt", "WorldBegin\n");
    let w = "WorldBegin\n";
    let cases: Vec<(&str, String, &str, u32, &str)> = vec![
        ("string", format!("{w}Shape \"trianglemesh\" \"point3 P [0 0 0]\n"), "f.pbrt", 2, "does not end"),
        ("type", format!("{w}{ok_tri} \"float3 x\" [1 2 3]\n"), "f.pbrt", 2, "unknown type \"float3\""),
        ("decl", format!("{w}{ok_tri} \"indices\" [0 1 2]\n"), "f.pbrt", 2, "expected \"type name\""),
        ("bounds", format!("{w}{ok_tri} \"integer indices\" [0 1 3]\n"), "f.pbrt", 2, "below 3"),
        ("multiple", format!("{w}{ok_tri} \"integer indices\" [0 1]\n"), "f.pbrt", 2, "not a multiple of 3"),
        ("fraction", format!("{w}{ok_tri} \"integer indices\" [0 1 1.5]\n"), "f.pbrt", 2, "vertex index"),
        ("no P", format!("{w}Shape \"trianglemesh\" \"integer indices\" [0 1 2]\n"), "f.pbrt", 2, "no \"P\""),
        (
            "no indices",
            format!("{w}Shape \"trianglemesh\" \"point3 P\" [0 0 0 1 0 0 0 1 0 1 1 1]\n"),
            "f.pbrt",
            2,
            "no \"indices\"",
        ),
        (
            "P not 3",
            format!("{w}Shape \"trianglemesh\" \"point3 P\" [0 0 0 1]\n"),
            "f.pbrt",
            2,
            "not a multiple of 3",
        ),
        ("instance", format!("{w}\nObjectInstance \"nothing\"\n"), "f.pbrt", 3, "not defined"),
        ("nested", format!("{w}ObjectBegin \"a\"\nObjectBegin \"b\"\n"), "f.pbrt", 3, "inside another"),
        (
            "twice",
            format!("{w}ObjectBegin \"a\"\nObjectEnd\nObjectBegin \"a\"\n"),
            "f.pbrt",
            4,
            "defined twice",
        ),
        ("open object", format!("{w}ObjectBegin \"a\"\n{ok_tri}\n"), "f.pbrt", 0, "ends inside ObjectBegin"),
        ("end", format!("{w}ObjectEnd\n"), "f.pbrt", 2, "outside an object"),
        ("recursive", "Include \"loop_a.pbrt\"\n".into(), "loop_b.pbrt", 3, "includes itself"),
        ("missing include", "\nInclude \"nowhere.pbrt\"\n".into(), "f.pbrt", 2, "nowhere.pbrt"),
        (
            "missing ply",
            format!("{w}\n\nShape \"plymesh\" \"string filename\" \"nowhere.ply\"\n"),
            "f.pbrt",
            4,
            "nowhere.ply",
        ),
        (
            "lying ply",
            format!("{w}Shape \"plymesh\" \"string filename\" \"lying.ply\"\n"),
            "f.pbrt",
            2,
            "lying.ply: line 9, column 1: element \"vertex\" claims 1000",
        ),
        (
            "truncated ply",
            format!("{w}Shape \"plymesh\" \"string filename\" \"trunc.ply\"\n"),
            "f.pbrt",
            2,
            "trunc.ply",
        ),
        (
            "bad gzip ply",
            format!("{w}Shape \"plymesh\" \"string filename\" \"bad.ply.gz\"\n"),
            "f.pbrt",
            2,
            "gzip",
        ),
        ("bad gzip include", "Include \"bad.pbrt.gz\"\n".into(), "f.pbrt", 1, "gzip"),
        ("deep", "Include \"deep0.pbrt\"\n".into(), "deep", 1, "more than 64 deep"),
        ("rotate", format!("{w}Rotate 90 0 1\n"), "f.pbrt", 2, "expected 4"),
        ("lookat", "LookAt 0 0 5  0 0 0  0 0 1\n".into(), "f.pbrt", 1, "parallel"),
        (
            "uv count",
            format!("{w}{ok_tri} \"integer indices\" [0 1 2] \"point2 uv\" [0 0 1 0]\n"),
            "f.pbrt",
            2,
            "\"uv\" has 4 values for 3 points",
        ),
        (
            "spot cone",
            format!("{w}LightSource \"spot\" \"float coneangle\" 200\n"),
            "f.pbrt",
            2,
            "expected 0 < coneangle < 180",
        ),
        (
            "zero distant",
            format!("{w}LightSource \"distant\" \"point3 from\" [1 1 1] \"point3 to\" [1 1 1]\n"),
            "f.pbrt",
            2,
            "not finite or zero",
        ),
        ("projective", "Transform [1 0 0 1  0 1 0 0  0 0 1 0  0 0 0 1]\n".into(), "f.pbrt", 1, "projective"),
        ("bracket", format!("{w}Translate 1 2 3 ]\n"), "f.pbrt", 2, "without its ["),
        (
            "list end",
            format!("{w}{ok_tri} \"integer indices\" [0 1 2\n"),
            "f.pbrt",
            2,
            "ends inside the [ list",
        ),
        (
            "mixed list",
            format!("{w}Shape \"trianglemesh\" \"point3 P\" [0 0 \"x\"]\n"),
            "f.pbrt",
            2,
            "another kind",
        ),
        ("before world", format!("{ok_tri}\n"), "f.pbrt", 1, "before WorldBegin"),
        ("huge film", "Film \"rgb\" \"integer xresolution\" 1e12\n".into(), "f.pbrt", 1, "1 to 65536"),
        ("infinite number", "Translate 1e999 0 0\n".into(), "f.pbrt", 1, "finite number"),
        ("samples", "Sampler \"halton\" \"integer pixelsamples\" -4\n".into(), "f.pbrt", 1, "positive"),
        ("fov", "Camera \"perspective\" \"float fov\" 200\n".into(), "f.pbrt", 1, "between 0 and 180"),
        (
            "overflow",
            format!("{w}Scale 1e30 1e30 1e30\nShape \"trianglemesh\" \"point3 P\" [1e30 0 0 0 1 0 0 0 1]\n"),
            "f.pbrt",
            3,
            "not finite",
        ),
        ("not a directive", "42 Translate 1 2 3\n".into(), "f.pbrt", 1, "expected a directive"),
        ("junk", "WorldBegin\n\u{1}\u{2}\n".into(), "f.pbrt", 2, "expected a directive"),
        ("camera after world", format!("{w}Camera \"perspective\"\n"), "f.pbrt", 2, "after WorldBegin"),
    ];
    let n = cases.len();
    for (what, text, file, line, phrase) in cases {
        let p = write(d, "f.pbrt", &text);
        let e = match read_pbrt(&p) {
            Ok(_) => panic!("{what}: read without an error"),
            Err(e) => e.to_string(),
        };
        assert!(e.contains(file), "{what}: the error does not name {file}: {e}");
        if line > 0 {
            assert!(e.contains(&format!("line {line},")), "{what}: the error does not name line {line}: {e}");
        }
        assert!(e.contains(phrase), "{what}: the error lacks \"{phrase}\": {e}");
    }
    assert!(n >= 30, "{n} cases");
}

/// An image texture as a material's reflectance: shapes with texture coordinates (a
/// trianglemesh's "uv", a PLY's u v) get the image itself (their v flipped to ours: down the
/// image), with the texture's scale (here a "scale" texture's times the image map's) as the
/// colour it multiplies; a shape without coordinates gets the image's average colour.
#[test]
fn image_textures_on_shapes_with_and_without_texture_coordinates() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    image::RgbImage::from_raw(2, 1, vec![255, 0, 0, 0, 0, 255]).unwrap().save(d.join("tex.png")).unwrap();
    write(
        d,
        "uv.ply",
        "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
         property float u\nproperty float v\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n\
         0 0 2 0.25 0.25\n1 0 2 0.5 0.25\n0 1 2 0.25 1\n3 0 1 2\n",
    );
    let main = write(
        d,
        "main.pbrt",
        r#"WorldBegin
Texture "wood-img" "spectrum" "imagemap" "string filename" "tex.png" "float scale" 0.25
Texture "wood" "spectrum" "scale" "texture tex" "wood-img" "float scale" 2
Material "diffuse" "texture reflectance" "wood"
Shape "trianglemesh" "point3 P" [0 0 0 1 0 0 0 1 0] "integer indices" [0 1 2] "point2 uv" [0 0 1 0 0 1]
Shape "plymesh" "string filename" "uv.ply"
Shape "trianglemesh" "point3 P" [0 0 1 1 0 1 0 1 1] "integer indices" [0 1 2]
"#,
    );
    let s = read_pbrt(&main).unwrap();
    assert_eq!(s.objects.len(), 1);
    let model = &s.objects[0].1;
    assert_eq!(model.meshes.len(), 2, "{:?}", model.meshes.iter().map(|m| &m.name).collect::<Vec<_>>());
    let textured = model.meshes.iter().find(|m| m.texcoords.is_some()).expect("a textured mesh");
    let plain = model.meshes.iter().find(|m| m.texcoords.is_none()).expect("an untextured mesh");
    // The trianglemesh's and the PLY's coordinates, v flipped.
    assert_eq!(
        textured.texcoords.as_deref().unwrap(),
        &[[0.0, 1.0], [1.0, 1.0], [0.0, 0.0], [0.25, 0.75], [0.5, 0.75], [0.25, 0.0]]
    );
    let mat =
        |name: &Option<String>| model.materials.iter().find(|m| Some(&m.name) == name.as_ref()).unwrap();
    assert_eq!(mat(&textured.material).diffuse, Vec3::splat(0.5));
    assert_eq!(mat(&plain.material).diffuse, Vec3::new(0.25, 0.0, 0.25));
    assert_eq!(model.textures.len(), 1);
    let (name, tex) = &model.textures[0];
    assert_eq!(Some(name), textured.material.as_ref());
    assert_eq!((tex.extension, &tex.bytes[..]), ("png", &std::fs::read(d.join("tex.png")).unwrap()[..]));
    assert!(s.sources.contains(&d.join("tex.png")), "{:?}", s.sources);
    assert!(s.warnings.join("\n").contains("image textures on shapes without texture coordinates"));
}
