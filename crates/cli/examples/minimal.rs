//! The smallest complete use of coray's libraries: build a mesh, convert it (meshconv), place
//! it in a scene with a light, render it with the direct tracer and write a PNG.
//!
//! `cargo run --release --example minimal -- out.png`

use coray_accel::meshconv::{convert_model, ConvertOptions};
use coray_accel::Scene;
use coray_formats::image::{write_image, ToneMap};
use coray_formats::import::{ImportedMesh, ImportedModel};
use coray_formats::scene::{InstanceDef, LightDef, ResourceDef, SceneDef};
use coray_formats::view::ViewDef;
use coray_formats::{TransformChain, TransformOp};
use coray_geom::Vec3;
use coray_render::camera::Camera;
use coray_render::direct::{render, RenderOptions};

#[cfg_attr(test, allow(dead_code))]
fn main() -> anyhow::Result<()> {
    run(&std::env::args().nth(1).unwrap_or_else(|| "minimal.png".into()))
}

fn run(out: &str) -> anyhow::Result<()> {
    let dir = std::env::temp_dir().join(format!("coray-minimal-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;

    // A tetrahedron, converted to an object file and a blob.
    let positions = vec![
        Vec3::new(1.0, 1.0, 1.0),
        Vec3::new(-1.0, -1.0, 1.0),
        Vec3::new(-1.0, 1.0, -1.0),
        Vec3::new(1.0, -1.0, -1.0),
    ];
    let mesh = ImportedMesh {
        name: "tet".into(),
        positions,
        normals: None,
        triangles: vec![[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]],
        texcoords: None,
        material: None,
    };
    let object = dir.join("tet.object");
    convert_model(
        &ImportedModel { meshes: vec![mesh], ..Default::default() },
        &object,
        ConvertOptions::default(),
        &mut |_, _| None,
    )?;

    // Two instances and one light.
    let place = |x: f32, deg: f32| InstanceDef {
        rsrc: "tet".into(),
        transform: TransformChain::new(vec![
            TransformOp::Rotate { axis: Vec3::new(0.0, 1.0, 0.0), degrees: deg },
            TransformOp::Translate(Vec3::new(x, 0.0, 0.0)),
        ]),
        line: 0,
    };
    let def = SceneDef {
        grid: None,
        resources: vec![ResourceDef {
            rel: "object".into(),
            id: "tet".into(),
            source: "tet.object".into(),
            path: object,
            line: 0,
        }],
        instances: vec![place(-1.5, 20.0), place(1.5, -35.0)],
        instance_tables: Vec::new(),
        lights: vec![LightDef::point(Vec3::new(2.0, 4.0, 6.0), Vec3::splat(0.1), Vec3::ONE, Vec3::ONE)],
    };
    let scene = Scene::from_def(&dir.join("minimal.scene"), &def)?;

    // The camera 7 units back, looking down -z.
    let view = ViewDef {
        width: 320,
        height: 240,
        fov: 50.0,
        near: 0.1,
        multisample: 1,
        camera: TransformChain::new(vec![TransformOp::Translate(Vec3::new(0.0, 0.0, -7.0))]),
        output: None,
        output_path: None,
    };
    let result = render(&scene, &Camera::from_view(&view), &RenderOptions::default(), &|_| {});
    write_image(out.as_ref(), &result.image, ToneMap::ScaleToMax)?;
    println!("wrote {out}: {} primary and {} shadow rays", result.stats[0].rays, result.stats[1].rays);
    std::fs::remove_dir_all(&dir)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn example_runs() {
        let out = std::env::temp_dir().join(format!("coray-minimal-{}.png", std::process::id()));
        super::run(out.to_str().unwrap()).unwrap();
        assert!(std::fs::metadata(&out).unwrap().len() > 100);
        std::fs::remove_file(out).unwrap();
    }
}
