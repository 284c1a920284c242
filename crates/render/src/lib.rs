//! Rendering: the camera of a view, shading with shadows, and the two tracers that drive the
//! one walk (`coray_accel::walk`): the direct (reference) tracer, the thesis's `rt`, which
//! answers each of the walk's stops at once, and the [`deferred`] tracer, the thesis's
//! `rt_def`, which parks the walks and sends their batches to a co-processor through the
//! `Coprocessor` trait; the band loop ([`bands`]) through which the GPU's device mode renders;
//! the ray-query interface behind `coray trace`; and the measurements of `coray bench` and
//! `--profile` (the thesis's table 2).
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

pub mod bands;
pub mod bench;
pub mod camera;
pub mod deferred;
pub mod direct;
pub mod export;
pub mod profile;
pub mod query;
pub mod shade;
pub mod stats;
