//! coray-gen's scenes, written through the real pipeline and loaded with their cameras.

use coray_accel::Scene;
use coray_render::camera::Camera;
use std::path::Path;

/// Generates scene `name` ("dragons" or "colony") into `dir` at `detail`, its view `width` x
/// `height` with multisampling `ms`, and loads it as [`Scene::load`] does (switch structures
/// with [`Scene::set_accel`]); returns the scene and the view's camera.
pub fn load(name: &str, dir: &Path, detail: f32, (width, height, ms): (u32, u32, u32)) -> (Scene, Camera) {
    let g = coray_gen::generate(name, dir, detail, Some((width, height, ms))).unwrap();
    let scene = Scene::load(&g.scene).unwrap();
    let camera = Camera::from_view(&coray_formats::view::read_view(&g.view).unwrap());
    (scene, camera)
}
