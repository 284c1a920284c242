//! Bounding volume hierarchies, the adaptive structure the thesis proposed as future work
//! (3.1, 3.2.1): a binned-SAH binary tree ([`build::Bvh`], the canonical form, with
//! `validate()`), its 4- and 8-wide layouts ([`wide`]), the mesh-level tree with triangles in
//! 8-lane blocks ([`mesh::MeshBvh`]), the instance-level tree ([`instances::InstanceBvh`]), and
//! packet traversal of 8 (AVX2, [`packet`]) or 16 (AVX-512, [`packet16`]) coherent rays.
//!
//! Every traversal returns exactly the hit the brute-force reference returns: the leaf kernels
//! perform Moller-Trumbore's IEEE operations in its order, triangle boxes are grown to hold
//! every hit it accepts, and the box tests are conservative (see [`wide::FAR_SCALE`]).

pub mod along;
pub mod build;
pub mod file;
pub mod instances;
pub mod instances_file;
mod lane;
pub mod leaves;
pub mod mesh;
pub mod packet;
pub mod packet16;
pub mod quant;
pub mod soa;
pub mod store;
pub mod treelets;
pub mod wide;

pub use build::{BuildParams, Bvh, BvhNode};
pub use instances::InstanceBvh;
pub use mesh::{MeshBvh, SourceTri, Width};
pub use soa::{PacketHits, PacketRays, MAX_PACKET};
