//! Acceleration structures: the thesis's two tiers of uniform grids.
//!
//! - [`grid::GridGeom`] is one uniform grid's geometry with the Amanatides-Woo 3D-DDA.
//! - [`build`] subdivides a mesh by the thesis's formula and inserts each triangle into every
//!   voxel it truly overlaps (a separating-axis triangle-box test), laying the triangles out in
//!   voxel order for the blob: this is `meshconv`'s core.
//! - [`scene::Scene`] is a loaded scene: a scene grid of mesh instances built at load time from
//!   their world bounds, each mesh's stored grid used as it is, world-to-mesh transforms per
//!   instance, and closest-hit and any-hit traversal through both tiers.
//!
//! Closest hit is exact across voxels and instances: a hit beyond the current voxel does not end
//! the search, and per-ray mailboxes ([`scene::TraceCtx`]) make sure no triangle and no instance
//! is tested twice for one ray. Tests compare every traversal with
//! [`scene::Scene::intersect_brute_force`].

pub mod build;
pub mod bvh;
pub mod clock;
pub mod grid;
pub mod meshconv;
pub mod scene;

pub use scene::{Accel, Hit, Instance, Mesh, Scene, SceneGrid, Tier, TraceCtx, TraceStats, PRIMARY, SHADOW};
