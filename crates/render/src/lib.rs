//! Rendering: the camera of a view, shading with shadows, and the direct (reference) tracer,
//! the thesis's `rt`; the ray-query interface behind `coray trace`; and the measurements of
//! `coray bench` and `--profile` (the thesis's table 2).
//!
//! A minimal render (the same steps `coray render` takes):
//!
//! ```no_run
//! use coray_render::{camera::Camera, direct::{render, RenderOptions}};
//! let scene = coray_accel::Scene::load("dragons.scene".as_ref()).unwrap();
//! let view = coray_formats::view::read_view("dragons.view".as_ref()).unwrap();
//! let out = render(&scene, &Camera::from_view(&view), &RenderOptions::default(), &|_| {});
//! coray_formats::hdfb::write_hdfb("dragons.hdfb".as_ref(), &out.image).unwrap();
//! ```

pub mod bench;
pub mod camera;
pub mod deferred;
pub mod direct;
pub mod export;
pub mod profile;
pub mod query;
pub mod shade;
pub mod stats;
