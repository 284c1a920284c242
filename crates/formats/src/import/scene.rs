//! A whole scene as an importer reads it (glTF 2.0, pbrt-v4): objects of meshes, instances of
//! them with their world transforms, cameras, lights, and what the file asks of the image.

use super::ImportedModel;
use crate::scene::LightDef;
use coray_geom::{Aabb, Transform};

/// Which side of the image a camera's field of view spans.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FovAxis {
    /// The vertical one (glTF's `yfov`, and ours).
    Vertical,
    /// The shorter one (pbrt's `fov`).
    Shorter,
}

/// A camera of the scene, placed in the world.
#[derive(Clone, Debug)]
pub struct ImportedCamera {
    pub name: String,
    /// In our camera convention: looking down `-z`, `+y` up, `+x` to the image's right.
    pub world_from_camera: Transform,
    /// The field of view in degrees, across `fov_axis`.
    pub fov_degrees: f32,
    pub fov_axis: FovAxis,
    /// Width over height, where the file gives it.
    pub aspect: Option<f32>,
    pub znear: f32,
}

impl ImportedCamera {
    /// The vertical field of view in degrees of an image `width` by `height`.
    pub fn yfov_degrees(&self, width: u32, height: u32) -> f32 {
        match self.fov_axis {
            FovAxis::Vertical => self.fov_degrees,
            FovAxis::Shorter if width >= height => self.fov_degrees,
            FovAxis::Shorter => {
                let half = (self.fov_degrees.to_radians() * 0.5).tan() * height as f32 / width as f32;
                2.0 * half.atan().to_degrees()
            }
        }
    }
}

/// A scene, flattened to two tiers: objects and instances of them.
#[derive(Clone, Debug, Default)]
pub struct ImportedScene {
    /// Per object: its name and its meshes (each with its material).
    pub objects: Vec<(String, ImportedModel)>,
    /// `(object, world_from_object)` per instance.
    pub instances: Vec<(usize, Transform)>,
    pub cameras: Vec<ImportedCamera>,
    pub lights: Vec<LightDef>,
    /// The world bounds of the instances.
    pub bounds: Aabb,
    /// The image size the file asks for.
    pub resolution: Option<(u32, u32)>,
    /// The samples per pixel the file asks for.
    pub samples_per_pixel: Option<u32>,
    pub warnings: Vec<String>,
    /// Every file read: the scene file first, then what it includes and references (pbrt's
    /// `Include`d files, PLY meshes and images; glTF's external buffers).
    pub sources: Vec<std::path::PathBuf>,
}
