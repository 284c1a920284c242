//! Acceleration structures and the walk through them: uniform grids (the thesis's) and BVHs,
//! at either of the two tiers (instances over the scene, triangles within a mesh).
//!
//! - [`grid::GridGeom`] is one uniform grid's geometry with the Amanatides-Woo 3D-DDA.
//! - [`build`] subdivides a mesh by the thesis's formula and inserts each triangle into every
//!   voxel it truly overlaps (a separating-axis triangle-box test), laying the triangles out in
//!   voxel order for the blob: this is `meshconv`'s core.
//! - [`bvh`] holds the binned-SAH BVHs: over a mesh's triangles (wide nodes, SIMD leaves,
//!   packets, treelets, stored next to the blob) and over a scene's instances.
//! - [`walk::Walk`] is the one resumable two-tier walk: it stops at each unit with triangles
//!   (a grid voxel, a BVH treelet, or a whole mesh behind its BVH) and asks for it to be
//!   intersected. The direct tracer answers at once; the deferred tracer (crates/render) parks
//!   the walk and answers with a co-processor's results.
//! - [`hit::Hit`] and [`hit::Hit::precedes`]: the closest hit and the one tie rule (t, instance,
//!   triangle) that every tracer and backend keeps; [`hit::ray_is_valid`] says which rays can be
//!   traced at all.
//! - [`scene::Scene`] is a loaded scene: its meshes (blobs mapped, stored grids and BVHs), its
//!   instances with their transforms, the scene grid or instance BVH, and closest-hit and any-hit
//!   queries, ray by ray or in packets.
//!
//! Every structure returns the same hits bit for bit: tests compare each with
//! [`scene::Scene::intersect_brute_force`].

pub mod build;
pub mod bvh;
pub mod clock;
pub mod grid;
pub mod hit;
pub mod import;
pub mod meshconv;
pub mod scene;
pub mod surface;
pub mod walk;

pub use hit::Hit;
pub use scene::{
    Accel, ArrayMesh, Instance, MemoryLine, Mesh, Per, Scene, SceneGrid, Tier, TraceCtx, TraceStats, PRIMARY,
    SHADOW,
};

/// Hands the heap memory freed so far (a builder's scratch space) back to the OS, so that what
/// follows does not sit on top of it (glibc keeps freed small blocks for reuse otherwise).
pub fn release_free_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: malloc_trim only returns free heap pages to the kernel.
    unsafe {
        libc::malloc_trim(0);
    }
}
