//! The loaded scene and its two-tier grid: a scene grid of mesh instances built at load time
//! from their world-space bounds, and each mesh's stored grid used as it is.

use crate::build::suggest_dims;
use crate::bvh::instances_file::ibvh_path;
use crate::bvh::treelets::Treelets;
use crate::bvh::{InstanceBvh, MeshBvh, PacketHits, PacketRays, SourceTri, Width, MAX_PACKET};
use crate::clock;
use crate::grid::GridGeom;
use crate::hit::{intersect_own, ray_is_valid, replaces, Hit};
use crate::surface::Surface;
use crate::walk::{Driver, Unit, Walk, Walked};
use coray_formats::blob::MeshBlob;
use coray_formats::instances::InstanceTable;
use coray_formats::object::{read_object, GridCell, Material};
use coray_formats::scene::{read_scene, LightDef, SceneDef};
use coray_formats::texture::Texture;
use coray_formats::{Error, Result};
use coray_geom::{Aabb, Affine, Ray, Transform, Vec3};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// One mesh: its blob (memory-mapped), its stored grid and, when the mesh tier is a BVH, its
/// BVH.
#[derive(Debug)]
pub struct Mesh {
    pub name: String,
    pub blob: MeshBlob,
    pub grid: GridGeom,
    pub cells: Vec<GridCell>,
    /// Present when the mesh tier is [`Tier::Bvh`]; traversal then uses it instead of the grid.
    /// Installed by [`Mesh::set_bvh`], which gives it a shading table (a BVH's hits name their
    /// triangles by their places in its blocks, which only the table resolves): read it with
    /// [`Mesh::bvh`].
    pub(crate) bvh: Option<MeshBvh>,
    /// The stored BVH the object file names (meshconv writes one next to the blob).
    pub bvh_path: Option<PathBuf>,
    /// Present when the deferred tracer batches this mesh by BVH treelet instead of by voxel
    /// ([`Scene::prepare_treelets`]).
    pub treelets: Option<Treelets>,
}

/// The structure of one tier.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Tier {
    /// The thesis's uniform grid.
    Grid,
    /// A binned-SAH BVH (wide nodes, SIMD box tests).
    Bvh,
}

impl Tier {
    pub fn name(self) -> &'static str {
        match self {
            Tier::Grid => "grid",
            Tier::Bvh => "bvh",
        }
    }
}

impl std::str::FromStr for Tier {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Tier, String> {
        match s {
            "grid" => Ok(Tier::Grid),
            "bvh" => Ok(Tier::Bvh),
            _ => Err(format!("unknown structure \"{s}\": expected grid or bvh")),
        }
    }
}

/// The structure chosen at each tier: the scene tier over instances, the mesh tier over
/// triangles.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Accel {
    pub scene: Tier,
    pub mesh: Tier,
}

impl Accel {
    /// The thesis's two tiers of grids.
    pub const GRIDS: Accel = Accel { scene: Tier::Grid, mesh: Tier::Grid };
    /// BVHs at both tiers.
    pub const BVHS: Accel = Accel { scene: Tier::Bvh, mesh: Tier::Bvh };
    /// The default, chosen by measurement (docs/benchmarks.md): BVHs at both tiers.
    pub const DEFAULT: Accel = Accel::BVHS;

    /// Parses `grid`, `bvh`, or `SCENE,MESH` (for example `grid,bvh`: a scene grid over
    /// instances whose meshes have BVHs).
    pub fn parse(s: &str) -> std::result::Result<Accel, String> {
        match s.split_once(',') {
            None => {
                let t: Tier = s.parse()?;
                Ok(Accel { scene: t, mesh: t })
            }
            Some((a, b)) => Ok(Accel { scene: a.parse()?, mesh: b.parse()? }),
        }
    }

    pub fn name(&self) -> String {
        if self.scene == self.mesh {
            self.scene.name().to_string()
        } else {
            format!("{},{}", self.scene.name(), self.mesh.name())
        }
    }
}

/// A mesh placed in the world: 52 bytes, kept per instance (its material is the scene's
/// [`InstanceMaterials`]). Its world box is a function of these ([`Instance::world_bounds`]),
/// held by the structure that tests it (the instance BVH's leaves, or the scene grid), not
/// here.
#[derive(Clone, Debug)]
pub struct Instance {
    /// The `f32` rows that take world-space rays into the mesh's space (the inverse of its
    /// placement, computed in `f64` and rounded once): all that traversal and shading use.
    pub object_from_world: Affine,
    pub mesh: u32,
}

/// Which material each instance shades with: one per mesh where every instance of a mesh
/// shades with the same one (the materials come with the meshes' objects: the island's ten
/// million instances need no copy each), else one per instance (an object that places one
/// mesh twice with two materials, say).
#[derive(Clone, Debug)]
pub enum InstanceMaterials {
    /// Indexed by mesh (a mesh without instances: 0).
    PerMesh(Vec<u32>),
    /// Indexed by instance.
    PerInstance(Vec<u32>),
}

impl InstanceMaterials {
    /// From each instance's material (`materials[i]` is `instances[i]`'s) over `meshes` meshes.
    pub fn new(instances: &[Instance], materials: Vec<u32>, meshes: usize) -> InstanceMaterials {
        debug_assert_eq!(instances.len(), materials.len());
        let mut per_mesh: Vec<Option<u32>> = vec![None; meshes];
        for (inst, &m) in instances.iter().zip(&materials) {
            match per_mesh.get_mut(inst.mesh as usize) {
                Some(slot @ None) => *slot = Some(m),
                Some(Some(had)) if *had == m => {}
                _ => return InstanceMaterials::PerInstance(materials),
            }
        }
        InstanceMaterials::PerMesh(per_mesh.into_iter().map(|m| m.unwrap_or(0)).collect())
    }

    /// Bytes held.
    pub fn bytes(&self) -> usize {
        match self {
            InstanceMaterials::PerMesh(v) | InstanceMaterials::PerInstance(v) => size_of_val(&v[..]),
        }
    }
}

impl Instance {
    /// `mesh` (index `mi`) placed in the world by `object_from_world` (the
    /// inverse of its placement), with its world bounds; `None` where the rounded rows, or the
    /// box, are not finite, or the rows cannot be inverted.
    pub fn place(mesh: &Mesh, mi: u32, object_from_world: &Transform) -> Option<(Instance, Aabb)> {
        let inst = Instance { object_from_world: object_from_world.affine(), mesh: mi };
        let b = inst.try_world_bounds(mesh)?;
        Some((inst, b))
    }

    /// World-space bounds of this instance of `mesh`: the corners of the mesh grid's box, grown
    /// as a BVH grows its triangles' boxes ([`crate::bvh::mesh::triangle_box`], which hold the
    /// boxes every hit is placed by, `bvh::wide::own_t`), through the inverse of the kept rows
    /// (inverted in `f64`, rounded to `f32` rows and applied in `f32`, so within rounding of the
    /// preimage of what the rows see, which the growth covers), grown by a hair; empty where
    /// [`Instance::place`] would have refused the instance.
    pub fn world_bounds(&self, mesh: &Mesh) -> Aabb {
        self.try_world_bounds(mesh).unwrap_or(Aabb::EMPTY)
    }

    fn try_world_bounds(&self, mesh: &Mesh) -> Option<Aabb> {
        if !self.object_from_world.rows.iter().flatten().all(|v| v.is_finite()) {
            return None;
        }
        let m = mesh.grid.bounds;
        let grow = m.extent().max_elem() * (4.0 * coray_geom::EDGE_EPS)
            + m.min.abs().max(m.max.abs()).max_elem() * 4e-7;
        let b = self.object_from_world.to_transform().inverse()?.apply_aabb(&m.expanded(grow));
        let pad = b.extent().max_elem() * 1e-5 + b.min.abs().max(b.max.abs()).max_elem() * 1e-6;
        let b = b.expanded(pad);
        (b.min.is_finite() && b.max.is_finite()).then_some(b)
    }

    /// The placement (world from object), as the inverse of the rows kept: within rounding of
    /// the transform the scene gave, for exporting the scene to other tracers (the identity
    /// where the rows are singular, which [`Instance::place`] refuses: only an instance made
    /// by hand can have them).
    pub fn world_from_object(&self) -> Transform {
        self.object_from_world.to_transform().inverse().unwrap_or(Transform::IDENTITY)
    }
}

/// What a line of [`Scene::memory`] grows with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Per {
    /// The distinct triangles (a mesh's, however often it is instanced).
    Triangle,
    /// The instances.
    Instance,
    /// Neither (textures, materials one per mesh).
    Scene,
}

/// One line of [`Scene::memory`].
#[derive(Clone, Debug)]
pub struct MemoryLine {
    pub what: &'static str,
    pub bytes: u64,
    /// Mapped from a file (paged in as used) rather than held in memory.
    pub mapped: bool,
    pub per: Per,
    /// Read by the direct tracer's render (traversal and shading); the other lines are kept
    /// for the other tracers (the deferred one, the grid tier) or for checks at load.
    pub read: bool,
}

/// A mesh given as arrays ([`Scene::from_arrays`]): vertex positions and triangles by index.
pub struct ArrayMesh<'a> {
    pub positions: &'a [Vec3],
    pub triangles: &'a [[u32; 3]],
}

/// The scene grid: for each voxel, the instances whose world bounds overlap it (CSR layout).
#[derive(Clone, Debug)]
pub struct SceneGrid {
    pub geom: GridGeom,
    pub offsets: Vec<u32>,
    pub items: Vec<u32>,
    /// Per instance, the box of scene voxels it was inserted into.
    pub ranges: Vec<Option<([u32; 3], [u32; 3])>>,
    /// Per instance, its world box ([`Instance::world_bounds`]), which the walk tests.
    pub boxes: Vec<Aabb>,
}

impl SceneGrid {
    /// Whether the ray met instance `ii` already, given the scene voxel it visited before the
    /// current one. A ray's walk is monotone on each axis, so it passes through an instance's
    /// box of voxels in one contiguous run: it has met the instance before if and only if the
    /// previous voxel lies in that box. This is the instance mailbox, without per-ray storage.
    #[inline]
    pub fn seen_before(&self, ii: u32, prev: Option<[u32; 3]>) -> bool {
        match (prev, &self.ranges[ii as usize]) {
            (Some(p), Some((lo, hi))) => (0..3).all(|a| p[a] >= lo[a] && p[a] <= hi[a]),
            _ => false,
        }
    }
}

/// Why [`Instance::place`] refuses an instance.
const PLACE_ERROR: &str =
    "its transform or its inverse is beyond f32's range, or singular once rounded to f32";

/// Ray classes the statistics tell apart.
pub const PRIMARY: usize = 0;
pub const SHADOW: usize = 1;

/// Counters for one class of rays.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TraceStats {
    pub rays: u64,
    pub hits: u64,
    /// Ray-triangle intersection tests.
    pub tests: u64,
    pub scene_voxels: u64,
    pub mesh_voxels: u64,
    /// Instances entered (mesh traversals).
    pub instance_visits: u64,
    /// Ticks spent in the triangle loops (only with profiling on).
    pub isect_ticks: u64,
    /// Ticks spent in whole traces (only with profiling on).
    pub trace_ticks: u64,
}

impl TraceStats {
    /// The counts accumulated since `earlier` (an older copy of the same counters).
    pub fn since(&self, earlier: &TraceStats) -> TraceStats {
        TraceStats {
            rays: self.rays - earlier.rays,
            hits: self.hits - earlier.hits,
            tests: self.tests - earlier.tests,
            scene_voxels: self.scene_voxels - earlier.scene_voxels,
            mesh_voxels: self.mesh_voxels - earlier.mesh_voxels,
            instance_visits: self.instance_visits - earlier.instance_visits,
            isect_ticks: self.isect_ticks - earlier.isect_ticks,
            trace_ticks: self.trace_ticks - earlier.trace_ticks,
        }
    }

    pub fn add(&mut self, o: &TraceStats) {
        self.rays += o.rays;
        self.hits += o.hits;
        self.tests += o.tests;
        self.scene_voxels += o.scene_voxels;
        self.mesh_voxels += o.mesh_voxels;
        self.instance_visits += o.instance_visits;
        self.isect_ticks += o.isect_ticks;
        self.trace_ticks += o.trace_ticks;
    }
}

/// Per-thread scratch for tracing: the mailboxes that make sure no triangle and no instance is
/// tested twice for one ray, and the statistics. A context is made for a scene as it is (its
/// meshes' sizes, whether packets can walk it): make a new one after changing the scene's
/// structures (`Scene::set_accel`, `Mesh::set_bvh`).
pub struct TraceCtx {
    tri_stamp: Vec<u32>,
    tri_stamp_len: usize,
    tri_epoch: u32,
    pub class: usize,
    pub profile: bool,
    pub stats: [TraceStats; 2],
    /// [`Scene::packet_size`] of the scene the context was made for, asked once (it looks at
    /// every mesh: hundreds per packet on the island).
    packet: usize,
}

impl TraceCtx {
    pub fn new(scene: &Scene) -> TraceCtx {
        let max_tris = scene.meshes.iter().map(|m| m.blob.source_triangles()).max().unwrap_or(0) as usize;
        TraceCtx {
            // Only grid traversal uses the triangle mailbox; it is sized on first use.
            tri_stamp: Vec::new(),
            tri_stamp_len: max_tris,
            tri_epoch: 0,
            class: PRIMARY,
            profile: false,
            stats: [TraceStats::default(); 2],
            packet: scene.packet_size(),
        }
    }

    fn next_tri_epoch(&mut self) {
        if self.tri_stamp.is_empty() {
            self.tri_stamp = vec![0; self.tri_stamp_len];
        }
        self.tri_epoch = self.tri_epoch.wrapping_add(1);
        if self.tri_epoch == 0 {
            self.tri_stamp.fill(0);
            self.tri_epoch = 1;
        }
    }
}

/// Each material's texture (an index into the second list), every file decoded once, in
/// parallel.
fn load_textures(materials: &[Material]) -> Result<(Vec<Option<u32>>, Vec<Texture>)> {
    use rayon::prelude::*;
    let mut index: HashMap<&Path, u32> = HashMap::new();
    let mut files: Vec<&Path> = Vec::new();
    let of: Vec<Option<u32>> = materials
        .iter()
        .map(|m| {
            m.texture.as_ref().map(|t| {
                *index.entry(t.path.as_path()).or_insert_with(|| {
                    files.push(t.path.as_path());
                    files.len() as u32 - 1
                })
            })
        })
        .collect();
    let textures = files.par_iter().map(|f| Texture::read(f)).collect::<Result<Vec<_>>>()?;
    Ok((of, textures))
}

/// An error unless a scene of `n` instances fits the instance BVH's leaves (at most
/// [`crate::bvh::instances::MAX_INSTANCES`]).
fn instance_count_fits(path: &Path, n: usize) -> Result<()> {
    use crate::bvh::instances::{LEAF_COUNT_BITS, MAX_INSTANCES};
    if n > MAX_INSTANCES {
        let bits = 31 - LEAF_COUNT_BITS;
        return Err(Error::in_file(
            path,
            format!("{n} instances in all; a scene holds at most {MAX_INSTANCES} (the instance BVH's leaves name them in {bits} bits)"),
        ));
    }
    Ok(())
}

/// Appends the instances of a binary instance table, records converted in parallel (each
/// record's resource gives one instance per mesh of its object, as an `<instance>` does). An
/// error names the first bad record by its byte.
fn place_table(
    table: &InstanceTable,
    parts: &[&[(u32, u32)]],
    meshes: &[Mesh],
    instances: &mut Vec<Instance>,
    boxes: &mut Vec<Aabb>,
    materials: &mut Vec<u32>,
) -> Result<()> {
    use rayon::prelude::*;
    const BLOCK: usize = 1 << 16;
    let n = table.len();
    let blocks: Vec<std::ops::Range<usize>> =
        (0..n.div_ceil(BLOCK)).map(|b| b * BLOCK..n.min((b + 1) * BLOCK)).collect();
    let per_block: Vec<usize> = blocks
        .par_iter()
        .map(|r| r.clone().map(|i| parts.get(table.record(i).resource as usize).map_or(0, |p| p.len())).sum())
        .collect();
    let total: usize = per_block.iter().sum();
    instance_count_fits(table.path(), instances.len() + total)?;
    // Room for the table's records, or an error saying how much it would take.
    fn reserve<T>(v: &mut Vec<T>, total: usize, table: &InstanceTable, what: &str) -> Result<()> {
        v.try_reserve_exact(total).map_err(|_| {
            let gb = (total * std::mem::size_of::<T>()) as f64 / 1e9;
            Error::in_file(
                table.path(),
                format!("its {total} {what} need {gb:.1} GB, which could not be allocated"),
            )
        })
    }
    reserve(instances, total, table, "instances")?;
    reserve(boxes, total, table, "instances' boxes")?;
    reserve(materials, total, table, "instances' materials")?;
    let start = instances.len();
    let blank = Instance { object_from_world: Transform::IDENTITY.affine(), mesh: 0 };
    instances.resize(start + total, blank);
    boxes.resize(start + total, Aabb::EMPTY);
    materials.resize(start + total, 0);
    let (mut rest, mut rest_boxes, mut rest_mats) =
        (&mut instances[start..], &mut boxes[start..], &mut materials[start..]);
    let mut slices = Vec::with_capacity(blocks.len());
    for &k in &per_block {
        let (a, b) = rest.split_at_mut(k);
        let (ab, bb) = rest_boxes.split_at_mut(k);
        let (am, bm) = rest_mats.split_at_mut(k);
        slices.push((a, ab, am));
        (rest, rest_boxes, rest_mats) = (b, bb, bm);
    }
    let results: Vec<Result<()>> = blocks
        .into_par_iter()
        .zip(slices)
        .map(|(range, (out, out_boxes, out_mats))| {
            let mut out = out.iter_mut().zip(out_boxes.iter_mut()).zip(out_mats.iter_mut());
            for i in range {
                let rec = table.record(i);
                let at =
                    |msg: String| Error::at_byte(table.path(), table.offset(i), format!("record {i}: {msg}"));
                let Some(list) = parts.get(rec.resource as usize) else {
                    return Err(at(format!(
                        "resource index {}, but the scene has {} resources",
                        rec.resource,
                        parts.len()
                    )));
                };
                if !rec.rows.iter().flatten().all(|v| v.is_finite()) {
                    return Err(at("its transform has a value that is not finite".into()));
                }
                let world_from_object = Transform::from_rows(rec.rows.map(|r| r.map(f64::from)));
                let object_from_world = world_from_object
                    .inverse()
                    .ok_or_else(|| at("its transform cannot be inverted".into()))?;
                for &(mesh, material) in list.iter() {
                    let Some(placed) = Instance::place(&meshes[mesh as usize], mesh, &object_from_world)
                    else {
                        return Err(at(PLACE_ERROR.into()));
                    };
                    let ((inst, b), m) = out.next().expect("counted");
                    ((*inst, *b), *m) = (placed, material);
                }
            }
            Ok(())
        })
        .collect();
    match results.into_iter().find(|r| r.is_err()) {
        Some(e) => {
            instances.truncate(start);
            boxes.truncate(start);
            materials.truncate(start);
            e
        }
        None => Ok(()),
    }
}

/// A scene ready to trace.
pub struct Scene {
    pub meshes: Vec<Mesh>,
    pub materials: Vec<Material>,
    /// Per material, its texture's index in `textures`.
    pub material_textures: Vec<Option<u32>>,
    /// The materials' textures, each file decoded once.
    pub textures: Vec<Texture>,
    pub instances: Vec<Instance>,
    /// The instances' materials.
    pub instance_materials: InstanceMaterials,
    pub lights: Vec<LightDef>,
    /// Present when the scene tier is [`Tier::Grid`] and the scene has instances.
    pub grid: Option<SceneGrid>,
    /// The scene grid's subdivision the scene file asks for (else the thesis's formula).
    grid_dims: Option<[u32; 3]>,
    /// The instance BVH, present when the scene tier is [`Tier::Bvh`].
    pub instance_bvh: Option<InstanceBvh>,
    /// The stored instance BVH beside the scene file (`.ibvh`), where there is one: mapped
    /// instead of built when it fits the instances.
    stored_instance_bvh: Option<PathBuf>,
    /// The instances' world boxes computed at loading, until [`Scene::set_accel`] gives them
    /// to the structure it builds (and drops them).
    pending_boxes: Option<Vec<Aabb>>,
    /// The structures traversal uses.
    pub accel: Accel,
    /// World bounds of everything.
    pub bounds: Aabb,
    /// Seconds spent loading (files, blobs, scene grid).
    pub load_seconds: f64,
    /// What went wrong but was recovered from while loading (a stored BVH that did not match
    /// its blob and was rebuilt, say), for the caller to show.
    pub warnings: Vec<String>,
}

impl Mesh {
    /// Each source triangle once (its first stored copy), for building a BVH.
    pub fn distinct_triangles(&self) -> Vec<SourceTri> {
        self.distinct_stored().iter().map(|&(prim, stored)| self.source_triangle(prim, stored)).collect()
    }

    /// Each source triangle once: its id and the index of its first stored copy, in id order.
    pub fn distinct_stored(&self) -> Vec<(u32, u32)> {
        crate::bvh::mesh::distinct_stored(&self.blob)
    }

    fn source_triangle(&self, prim: u32, stored: u32) -> SourceTri {
        SourceTri { corners: self.triangle(stored as usize), prim }
    }

    /// The mesh's stored BVH, mapped from its file, when it names one that matches its blob;
    /// else a BVH built from the blob, and (when a stored one was named but refused) a warning
    /// that says why.
    pub fn stored_or_built_bvh(&self, width: Width) -> (MeshBvh, Option<String>) {
        let Some(path) = &self.bvh_path else { return (self.build_bvh(width), None) };
        match MeshBvh::load(path, &self.blob, width) {
            Ok(b) => (b, None),
            Err(e) => (
                self.build_bvh(width),
                Some(format!("{e}; built the BVH of mesh \"{}\" from its blob instead (`coray bvh` on its object, or on the scene, stores a new one)", self.name)),
            ),
        }
    }

    /// Whether the BVH in use was mapped from a stored file rather than built.
    pub fn bvh_is_stored(&self) -> bool {
        self.bvh.as_ref().is_some_and(|b| b.leaves.is_mapped())
    }

    /// Builds this mesh's BVH from the mapped blob (no copy of the triangles is held).
    pub fn build_bvh(&self, width: Width) -> MeshBvh {
        MeshBvh::build_from_blob(&self.blob, width)
    }

    /// The three corners of a stored triangle.
    #[inline]
    pub fn triangle(&self, stored: usize) -> [Vec3; 3] {
        let p = &self.blob.positions()[3 * stored..3 * stored + 3];
        [Vec3::from_slice(&p[0]), Vec3::from_slice(&p[1]), Vec3::from_slice(&p[2])]
    }

    /// The shading table of the BVH in use (mapped from its file, or made with it), if any.
    #[inline]
    pub fn surface(&self) -> Option<&Surface> {
        self.bvh.as_ref()?.surface.as_ref()
    }

    /// The BVH the mesh tier traverses, if it is one.
    #[inline]
    pub fn bvh(&self) -> Option<&MeshBvh> {
        self.bvh.as_ref()
    }

    /// Makes `bvh` (built from this mesh's blob, or mapped from its file) the mesh's tree,
    /// with the blob's shading table where it has none (a tree built from bare triangles).
    pub fn set_bvh(&mut self, mut bvh: MeshBvh) {
        if bvh.surface.is_none() {
            bvh.surface = Some(Surface::from_blob(&self.blob));
        }
        self.bvh = Some(bvh);
    }

    /// Per source triangle id, a [`Hit::stored`] that names it, for shading hits that carry
    /// only ids: its place in the BVH's blocks where the mesh has a BVH, else its first copy
    /// in the blob; `u32::MAX` for an id neither holds.
    pub fn places(&self) -> Vec<u32> {
        let Some(bvh) = &self.bvh else {
            return crate::bvh::mesh::first_copies(&self.blob);
        };
        let mut v = vec![u32::MAX; self.blob.source_triangles() as usize];
        for bi in 0..bvh.leaves.len() {
            for (l, &prim) in bvh.leaves.prims(bi).iter().enumerate() {
                if let Some(p) = v.get_mut(prim as usize) {
                    *p = crate::bvh::mesh::place(bi, l);
                }
            }
        }
        v
    }

    /// The blob's stored triangle a hit names (`stored`, [`Hit::stored`]), if it names one
    /// rather than a place in the BVH's blocks.
    #[inline]
    fn blob_triangle(&self, stored: u32) -> Option<usize> {
        let k = stored as usize;
        (stored & crate::hit::IN_BLOCKS == 0 && k < self.blob.triangle_count()).then_some(k)
    }

    /// The unnormalised face normal `(b - a) × (c - a)` of a hit's triangle (`stored`, as
    /// [`Hit::stored`] names it), in object space: from the BVH's block for a BVH's hit, else
    /// from the blob's copy; the same bits either way (zero for a triangle neither holds).
    #[inline]
    pub fn face_normal(&self, stored: u32) -> Vec3 {
        if let Some(k) = self.blob_triangle(stored) {
            let [a, b, c] = self.triangle(k);
            return crate::surface::face_normal(a, b, c);
        }
        self.bvh.as_ref().and_then(|b| b.face_normal(stored)).unwrap_or(Vec3::ZERO)
    }

    /// The interpolated texture coordinates at a hit, where the mesh has them: from the
    /// shading table by source id `prim` where the BVH carries one, else from the blob's copy.
    #[inline]
    pub fn texcoord(&self, prim: u32, stored: u32, u: f32, v: f32) -> Option<[f32; 2]> {
        if let Some(s) = self.surface() {
            return s.texcoord(prim, u, v);
        }
        let k = self.blob_triangle(stored)?;
        let t = &self.blob.texcoords()?[3 * k..3 * k + 3];
        Some(crate::surface::interpolate_texcoord([t[0], t[1], t[2]], u, v))
    }

    /// The interpolated (unnormalised) vertex normal at a hit, in object space: as
    /// [`Mesh::texcoord`] finds its corners (the face normal for a triangle neither holds).
    #[inline]
    pub fn shading_normal(&self, prim: u32, stored: u32, u: f32, v: f32) -> Vec3 {
        if let Some(n) = self.surface().and_then(|s| s.normal(prim, u, v)) {
            return n;
        }
        match self.blob_triangle(stored) {
            Some(k) => {
                let n = &self.blob.normals()[3 * k..3 * k + 3];
                crate::surface::interpolate_normal([n[0], n[1], n[2]], u, v)
            }
            None => self.face_normal(stored),
        }
    }

    /// The one immediate intersection of a mesh-space ray with a unit of this mesh (the direct
    /// tracer's answer to a walk's [`Request`]): the closest (or, with `ANY`, first) hit as
    /// `(t, u, v, stored, source triangle id)`, `stored` as [`Hit::stored`] names the triangle
    /// (a place in the blocks for [`Unit::Mesh`], a blob index for the others). A grid voxel's triangles are tested once per instance
    /// entry (the triangle mailbox in `ctx`, which the caller renews on entry).
    #[inline]
    fn intersect_unit<const ANY: bool>(
        &self,
        unit: Unit,
        ray: &Ray,
        near: f32,
        ctx: &mut TraceCtx,
    ) -> Option<(f32, f32, f32, u32, u32)> {
        let c0 = if ctx.profile { clock::ticks() } else { 0 };
        let (epoch, class, profile) = (ctx.tri_epoch, ctx.class, ctx.profile);
        if let Unit::Mesh = unit {
            // The BVH's blocks name the source triangle: the blob is not read.
            let bvh = self.bvh.as_ref().expect("a mesh walked whole has a BVH");
            let hit = bvh.intersect_in::<ANY>(ray, near, &mut ctx.stats[class].tests);
            if profile {
                ctx.stats[class].isect_ticks += clock::ticks().wrapping_sub(c0);
            }
            return hit.map(|(h, stored, prim)| (h.t, h.u, h.v, stored, prim));
        }
        let (stamps, stats) = (&mut ctx.tri_stamp, &mut ctx.stats[class]);
        let (ids, positions) = (self.blob.prim_ids(), self.blob.positions());
        let mut r = *ray;
        let mut best: Option<(coray_geom::TriHit, u32)> = None;
        match unit {
            Unit::Mesh => {} // answered above
            Unit::Voxel(vi) => {
                let cell = self.cells[vi as usize];
                let first = cell.first as usize / 3;
                for k in first..first + cell.count as usize / 3 {
                    let id = ids[k] as usize;
                    if stamps[id] == epoch {
                        continue;
                    }
                    stamps[id] = epoch;
                    test_triangle::<ANY>(positions, ids, k, &mut r, &mut best, &mut stats.tests);
                    if ANY && best.is_some() {
                        break;
                    }
                }
            }
            Unit::Treelet(tk) => {
                let tl = self.treelets.as_ref().expect("a mesh walked by treelet has treelets");
                for &k in tl.triangles(tk) {
                    test_triangle::<ANY>(positions, ids, k as usize, &mut r, &mut best, &mut stats.tests);
                    if ANY && best.is_some() {
                        break;
                    }
                }
            }
        }
        if profile {
            ctx.stats[class].isect_ticks += clock::ticks().wrapping_sub(c0);
        }
        best.map(|(h, k)| (h.t, h.u, h.v, k, ids[k as usize]))
    }
}

/// Stored triangle `k` against `r`: a hit that replaces the best (or, with `ANY`, any hit)
/// becomes the best and shortens `r`.
#[inline(always)]
fn test_triangle<const ANY: bool>(
    positions: &[[f32; 3]],
    ids: &[u32],
    k: usize,
    r: &mut Ray,
    best: &mut Option<(coray_geom::TriHit, u32)>,
    tests: &mut u64,
) {
    *tests += 1;
    let p = &positions[3 * k..3 * k + 3];
    let (a, b, c) = (Vec3::from_slice(&p[0]), Vec3::from_slice(&p[1]), Vec3::from_slice(&p[2]));
    if let Some(h) = intersect_own(r, a, b, c) {
        if ANY || replaces(h.t, ids[k], best.map(|(b, k)| (b.t, ids[k as usize]))) {
            r.tmax = h.t;
            *best = Some((h, k as u32));
        }
    }
}

impl Scene {
    /// The material instance `ii` shades with ([`InstanceMaterials`]). An instance pushed onto
    /// `instances` by hand shades with its mesh's material where they are one per mesh, and
    /// with material 0 where they are one per instance and the table ends before it.
    #[inline]
    pub fn material_of(&self, ii: u32) -> u32 {
        match &self.instance_materials {
            InstanceMaterials::PerMesh(v) => {
                self.instances.get(ii as usize).and_then(|i| v.get(i.mesh as usize)).copied().unwrap_or(0)
            }
            InstanceMaterials::PerInstance(v) => v.get(ii as usize).copied().unwrap_or(0),
        }
    }

    /// Loads a scene file, its objects and their blobs, with the thesis's grids at both tiers.
    pub fn load(path: &Path) -> Result<Scene> {
        let t0 = std::time::Instant::now();
        let def = read_scene(path)?;
        let mut s = Scene::from_def(path, &def)?;
        s.load_seconds = t0.elapsed().as_secs_f64();
        Ok(s)
    }

    /// Builds a scene from a parsed scene definition (`path` names it in errors), with the
    /// thesis's grids at both tiers.
    pub fn from_def(path: &Path, def: &SceneDef) -> Result<Scene> {
        let mut s = Scene::from_def_parts(path, def)?;
        s.set_accel(Accel::GRIDS);
        Ok(s)
    }

    /// The scene of a definition, before any structure is built.
    fn from_def_parts(path: &Path, def: &SceneDef) -> Result<Scene> {
        let mut meshes: Vec<Mesh> = Vec::new();
        let mut materials: Vec<Material> = vec![Material::default_named("coray:default")];
        // Per resource: the (mesh, material) pairs of its object's instances.
        let mut parts: HashMap<&str, Vec<(u32, u32)>> = HashMap::new();
        for r in &def.resources {
            let wrap = |e: Error| Error::at_line(path, r.line, 1, format!("resource \"{}\": {e}", r.id));
            let obj = read_object(&r.path).map_err(wrap)?;
            let mut mesh_index: HashMap<&str, u32> = HashMap::new();
            for m in &obj.meshes {
                let blob = MeshBlob::open(&m.blob_path, Some(m.vertices)).map_err(wrap)?;
                let e = m.aabb.extent();
                if !(e.x > 0.0 && e.y > 0.0 && e.z > 0.0) || !e.is_finite() || !m.aabb.min.is_finite() {
                    return Err(wrap(Error::in_file(
                        &r.path,
                        format!(
                            "mesh \"{}\": its box must have a positive, finite extent on every axis",
                            m.name
                        ),
                    )));
                }
                mesh_index.insert(&m.name, meshes.len() as u32);
                meshes.push(Mesh {
                    name: format!("{}:{}", r.id, m.name),
                    blob,
                    grid: GridGeom::new(m.aabb, m.grid.dims),
                    cells: m.grid.cells.clone(),
                    bvh: None,
                    bvh_path: m.bvh_path.clone(),
                    treelets: None,
                });
            }
            let mat_base = materials.len() as u32;
            materials.extend(obj.materials.iter().cloned());
            let list = obj
                .instances
                .iter()
                .map(|i| {
                    let mi = mesh_index[i.mesh.as_str()];
                    let mat = match &i.material {
                        Some(name) => {
                            mat_base + obj.materials.iter().position(|m| &m.name == name).unwrap_or(0) as u32
                        }
                        None => 0,
                    };
                    (mi, mat)
                })
                .collect();
            parts.insert(&r.id, list);
        }
        let (mut instances, mut boxes, mut inst_materials) = (Vec::new(), Vec::new(), Vec::new());
        for inst in &def.instances {
            let world_from_object = inst.transform.matrix().ok_or_else(|| {
                Error::at_line(path, inst.line, 1, "the instance's transform chain is singular")
            })?;
            let object_from_world = world_from_object.inverse().ok_or_else(|| {
                Error::at_line(path, inst.line, 1, "the instance's transform cannot be inverted")
            })?;
            for &(mesh, material) in &parts[inst.rsrc.as_str()] {
                let (placed, b) = Instance::place(&meshes[mesh as usize], mesh, &object_from_world)
                    .ok_or_else(|| Error::at_line(path, inst.line, 1, PLACE_ERROR))?;
                instances.push(placed);
                boxes.push(b);
                inst_materials.push(material);
            }
        }
        instance_count_fits(path, instances.len())?;
        if !def.instance_tables.is_empty() {
            let by_index: Vec<&[(u32, u32)]> =
                def.resources.iter().map(|r| parts[r.id.as_str()].as_slice()).collect();
            for t in &def.instance_tables {
                let wrap =
                    |e: Error| Error::at_line(path, t.line, 1, format!("instances \"{}\": {e}", t.source));
                let table = InstanceTable::open(&t.path).map_err(wrap)?;
                place_table(&table, &by_index, &meshes, &mut instances, &mut boxes, &mut inst_materials)
                    .map_err(wrap)?;
            }
        }
        let (material_textures, textures) = load_textures(&materials)?;
        let mut s = Scene::assemble(
            meshes,
            materials,
            material_textures,
            textures,
            (instances, boxes, inst_materials),
            def.lights.clone(),
            def.grid,
        );
        s.stored_instance_bvh = Some(ibvh_path(path)).filter(|p| p.is_file());
        Ok(s)
    }

    /// The scene of its parts, with no structure built yet ([`Scene::set_accel`] builds them;
    /// the scene grid over `grid_dims` voxels, or as many as the thesis's formula gives).
    fn assemble(
        meshes: Vec<Mesh>,
        materials: Vec<Material>,
        material_textures: Vec<Option<u32>>,
        textures: Vec<Texture>,
        (instances, boxes, inst_materials): (Vec<Instance>, Vec<Aabb>, Vec<u32>),
        lights: Vec<LightDef>,
        grid_dims: Option<[u32; 3]>,
    ) -> Scene {
        let bounds = boxes.iter().fold(Aabb::EMPTY, |a, b| a.union(b));
        let instance_materials = InstanceMaterials::new(&instances, inst_materials, meshes.len());
        Scene {
            meshes,
            materials,
            material_textures,
            textures,
            instances,
            instance_materials,
            lights,
            grid: None,
            grid_dims,
            instance_bvh: None,
            stored_instance_bvh: None,
            pending_boxes: Some(boxes),
            accel: Accel::GRIDS,
            bounds,
            load_seconds: 0.0,
            warnings: Vec::new(),
        }
    }

    /// A scene built in memory from meshes given as arrays and instances of them (a mesh index
    /// and its world-from-object transform), lit by `lights`, with the structures `accel`
    /// names. Each mesh goes through meshconv's steps (cleaned, gridded by the thesis's
    /// formula, its blob held in memory instead of written), so it traces exactly as the same
    /// mesh converted by `coray meshconv` would. A hit's triangle id is the triangle's index in
    /// its mesh's `triangles`; zero-area and non-finite triangles, which no ray can hit, are
    /// left out. Errors name the mesh or instance (`label` stands for the file).
    pub fn from_arrays(
        label: &Path,
        meshes: &[ArrayMesh],
        instances: &[(u32, Transform)],
        lights: Vec<LightDef>,
        accel: Accel,
    ) -> Result<Scene> {
        use rayon::prelude::*;
        let t0 = std::time::Instant::now();
        for (k, m) in meshes.iter().enumerate() {
            let n = m.positions.len();
            if let Some((f, t)) =
                m.triangles.iter().enumerate().find(|(_, t)| t.iter().any(|&i| i as usize >= n))
            {
                return Err(Error::in_file(
                    label,
                    format!("mesh {k}: triangle {f} is {t:?}, but the mesh has {n} vertices"),
                ));
            }
        }
        let built: Vec<Mesh> = meshes
            .par_iter()
            .enumerate()
            .map(|(k, m)| {
                let clean = crate::build::clean_mesh(m.positions, None, None, m.triangles);
                let mut b = crate::build::build_mesh_grid(&clean, 10.0, None);
                for id in &mut b.blob.prim_ids {
                    *id = clean.source[*id as usize];
                }
                b.blob.source_triangles = m.triangles.len() as u32;
                let name = format!("mesh {k}");
                let blob = MeshBlob::from_data(&b.blob, &label.join(&name))?;
                Ok(Mesh {
                    name,
                    blob,
                    grid: GridGeom::new(b.bounds, b.grid.dims),
                    cells: b.grid.cells,
                    bvh: None,
                    bvh_path: None,
                    treelets: None,
                })
            })
            .collect::<Result<_>>()?;
        let (mut placed, mut boxes) =
            (Vec::with_capacity(instances.len()), Vec::with_capacity(instances.len()));
        for (k, &(mesh, world_from_object)) in instances.iter().enumerate() {
            let Some(m) = built.get(mesh as usize) else {
                return Err(Error::in_file(
                    label,
                    format!("instance {k}: mesh {mesh} does not exist (there are {})", built.len()),
                ));
            };
            let object_from_world = world_from_object.inverse().ok_or_else(|| {
                Error::in_file(label, format!("instance {k}: its transform cannot be inverted"))
            })?;
            let (inst, b) = Instance::place(m, mesh, &object_from_world)
                .ok_or_else(|| Error::in_file(label, format!("instance {k}: {PLACE_ERROR}")))?;
            placed.push(inst);
            boxes.push(b);
        }
        instance_count_fits(label, placed.len())?;
        let materials = vec![Material::default_named("coray:default")];
        let shade_with = vec![0; placed.len()];
        let mut s = Scene::assemble(
            built,
            materials,
            vec![None],
            Vec::new(),
            (placed, boxes, shade_with),
            lights,
            None,
        );
        s.set_accel(accel);
        s.load_seconds = t0.elapsed().as_secs_f64();
        Ok(s)
    }

    /// Stores the instance BVH of the scene file at `path` beside it (`.ibvh`, read by later
    /// loads instead of building the tree), unless a stored one already fits its instances
    /// (and is compact, where `compact` asks for that; `rebuild` writes it anew, compact only
    /// where asked). `compact`: leaves of up to [`crate::bvh::instances::COMPACT_LEAF`]
    /// instances, for scenes whose memory matters more than their speed. Returns the instance
    /// count and whether it wrote the file.
    pub fn store_instance_bvh(path: &Path, rebuild: bool, compact: bool) -> Result<(usize, bool)> {
        let def = read_scene(path)?;
        let mut s = Scene::from_def_parts(path, &def)?;
        let (held, out) = (s.instance_boxes(), ibvh_path(path));
        let (n, boxes) = (held.len(), |i: usize| held[i]);
        if !rebuild
            && out.is_file()
            && InstanceBvh::load(&out, n, boxes).is_ok_and(|b| b.leaves.is_some() || !compact)
        {
            return Ok((n, false));
        }
        let group = if compact { crate::bvh::instances::COMPACT_LEAF } else { 1 };
        InstanceBvh::build_grouped(n, boxes, group).save(&out, n, boxes)?;
        Ok((n, true))
    }

    /// Loads a scene and prepares the structures `accel` names (and only those: with BVHs at
    /// the scene tier no scene grid is built).
    pub fn load_with(path: &Path, accel: Accel) -> Result<Scene> {
        let t0 = std::time::Instant::now();
        let def = read_scene(path)?;
        let mut s = Scene::from_def_parts(path, &def)?;
        s.set_accel(accel);
        s.load_seconds = t0.elapsed().as_secs_f64();
        Ok(s)
    }

    /// Switches the structures traversal uses, building what is missing (mesh BVHs in
    /// parallel) and dropping what is no longer used: the scene tier keeps only its own
    /// structure (the scene grid or the instance BVH). The mesh grids stay: the deferred tracer
    /// and the co-processors batch rays by mesh voxel.
    pub fn set_accel(&mut self, accel: Accel) {
        self.accel = accel;
        match accel.mesh {
            Tier::Grid => self.meshes.iter_mut().for_each(|m| m.bvh = None),
            Tier::Bvh => {
                use rayon::prelude::*;
                let width = Width::best();
                let warnings: Vec<String> = self
                    .meshes
                    .par_iter_mut()
                    .filter(|m| m.bvh.is_none())
                    .filter_map(|m| {
                        let (bvh, warning) = m.stored_or_built_bvh(width);
                        m.set_bvh(bvh);
                        warning
                    })
                    .collect();
                self.warnings.extend(warnings);
            }
        }
        // The scene tier's structure, built where missing; the other one is dropped.
        match accel.scene {
            Tier::Grid => {
                self.instance_bvh = None;
                if self.grid.is_none() && !self.instances.is_empty() {
                    let boxes = self.instance_boxes();
                    self.grid = Some(build_scene_grid(boxes, self.bounds, self.grid_dims));
                }
            }
            Tier::Bvh => {
                // The grid's copy of the boxes, where it had one, saves computing them again.
                let from_grid = self.grid.take().map(|g| g.boxes);
                if self.instance_bvh.is_none() {
                    let held = from_grid.unwrap_or_else(|| self.instance_boxes());
                    let (n, boxes) = (held.len(), |i: usize| held[i]);
                    let stored = self.stored_instance_bvh.as_ref().map(|p| InstanceBvh::load(p, n, boxes));
                    self.instance_bvh = Some(match stored {
                        Some(Ok(b)) => b,
                        Some(Err(e)) => {
                            self.warnings.push(format!(
                                "{e}; built the instance BVH instead (`coray bvh` on the scene stores a new one)"
                            ));
                            InstanceBvh::build_with(n, boxes)
                        }
                        None => InstanceBvh::build_with(n, boxes),
                    });
                }
            }
        }
        self.pending_boxes = None;
    }

    /// The instances' world boxes ([`Instance::world_bounds`]): those computed at loading,
    /// where a structure has not yet taken them, else computed again.
    fn instance_boxes(&mut self) -> Vec<Aabb> {
        use rayon::prelude::*;
        self.pending_boxes.take().unwrap_or_else(|| {
            let meshes = &self.meshes;
            self.instances.par_iter().map(|i| i.world_bounds(&meshes[i.mesh as usize])).collect()
        })
    }

    /// Instance `ii`'s world box ([`Instance::world_bounds`]): the scene grid's copy where it
    /// has one, else computed.
    pub fn instance_box(&self, ii: usize) -> Aabb {
        match &self.grid {
            Some(g) => g.boxes[ii],
            None => {
                let i = &self.instances[ii];
                i.world_bounds(&self.meshes[i.mesh as usize])
            }
        }
    }

    /// Cuts every mesh into BVH treelets of at most `max_tris` triangles, so that the deferred
    /// tracer batches rays by treelet instead of by mesh voxel (`None` goes back to voxels).
    /// Uses each mesh's BVH (stored, built, or the one in use), which it does not keep unless
    /// the mesh tier is a BVH.
    pub fn prepare_treelets(&mut self, max_tris: Option<u32>) {
        use rayon::prelude::*;
        let width = Width::best();
        let warnings: Vec<String> = self
            .meshes
            .par_iter_mut()
            .filter_map(|m| {
                let Some(max) = max_tris else {
                    m.treelets = None;
                    return None;
                };
                if m.treelets.as_ref().is_some_and(|t| t.max_tris == max) {
                    return None;
                }
                let (bvh, warning) = match m.bvh.take() {
                    Some(b) => (b, None),
                    None => m.stored_or_built_bvh(width),
                };
                m.treelets = Some(Treelets::build(&bvh, &m.blob, max));
                if self.accel.mesh == Tier::Bvh {
                    m.set_bvh(bvh);
                }
                warning
            })
            .collect();
        self.warnings.extend(warnings);
    }

    /// Bytes of memory the traversal structures hold: grids, BVH nodes and the BVHs' triangle
    /// blocks (not the memory-mapped blobs, which the OS pages in and out).
    pub fn structure_bytes(&self) -> u64 {
        use std::mem::size_of_val;
        let mesh: usize = self
            .meshes
            .iter()
            .map(|m| {
                let bvh = m.bvh.as_ref().map_or(0, |b| {
                    size_of_val(&b.nodes8.nodes[..])
                        + size_of_val(&b.nodes4.nodes[..])
                        + b.quant8.as_ref().map_or(0, |q| q.bytes())
                        + b.leaves.bytes().0
                        + b.leaves.bytes().1
                });
                size_of_val(&m.cells[..]) + bvh
            })
            .sum();
        let grid = self.grid.as_ref().map_or(0, |g| {
            size_of_val(&g.offsets[..])
                + size_of_val(&g.items[..])
                + size_of_val(&g.ranges[..])
                + size_of_val(&g.boxes[..])
        });
        let ibvh = self.instance_bvh.as_ref().map_or(0, |b| b.bytes() + b.binary_bytes());
        (mesh + grid + ibvh + size_of_val(&self.instances[..]) + self.instance_materials.bytes()) as u64
    }

    /// Where a loaded scene's bytes go, structure by structure (`coray render --memory`): each
    /// line's bytes, whether they are mapped from files (paged in by the OS as traversal
    /// touches them, and out again under memory pressure) or held, and whether they grow with
    /// the distinct triangles or with the instances.
    pub fn memory(&self) -> Vec<MemoryLine> {
        use std::mem::size_of_val;
        let mut out = Vec::new();
        let mut line = |what: &'static str, bytes: u64, mapped: bool, per: Per, read: bool| {
            if bytes > 0 {
                out.push(MemoryLine { what, bytes, mapped, per, read });
            }
        };
        // Per mesh structure, whether mapped and whether the direct tracer's render reads it:
        // a mesh's BVH and shading table where it has them (a BVH render then leaves the blob
        // alone), else its grid and blob. Summed over the meshes, in the order first met.
        let mut parts: Vec<(&'static str, bool, bool, u64)> = Vec::new();
        let mut add = |what: &'static str, bytes: usize, mapped: bool, read: bool| match parts
            .iter_mut()
            .find(|p| (p.0, p.1, p.2) == (what, mapped, read))
        {
            Some(p) => p.3 += bytes as u64,
            None => parts.push((what, mapped, read, bytes as u64)),
        };
        for m in &self.meshes {
            let (v, mapped) = (m.blob.vertex_count(), m.blob.is_mapped());
            let shades_from_blob = m.bvh.as_ref().is_none_or(|b| b.surface.is_none());
            add("blob positions", 12 * v, mapped, shades_from_blob);
            add("blob normals", 12 * v, mapped, shades_from_blob);
            if m.blob.has_texcoords() {
                add("blob texture coordinates", 8 * v, mapped, shades_from_blob);
            }
            add("blob triangle ids", 4 * m.blob.triangle_count(), mapped, m.bvh.is_none());
            add("mesh grid cells", size_of_val(&m.cells[..]), false, m.bvh.is_none());
            if let Some(b) = &m.bvh {
                add(
                    "mesh BVH 8-wide nodes",
                    size_of_val(&b.nodes8.nodes[..]),
                    b.nodes8.nodes.is_mapped(),
                    true,
                );
                if let Some(q) = &b.quant8 {
                    add("mesh BVH 8-wide quantised nodes", q.bytes(), q.nodes.is_mapped(), true);
                }
                add(
                    "mesh BVH 4-wide nodes",
                    size_of_val(&b.nodes4.nodes[..]),
                    b.nodes4.nodes.is_mapped(),
                    true,
                );
                let (blocks, positions) = b.leaves.bytes();
                if b.leaves.is_indexed() {
                    add(
                        "mesh BVH indexed leaves (corner places and ids)",
                        blocks,
                        b.leaves.is_mapped(),
                        true,
                    );
                    add("mesh BVH distinct positions", positions, b.leaves.is_mapped(), true);
                } else {
                    add("mesh BVH triangle blocks", blocks, b.leaves.is_mapped(), true);
                }
                if let Some(s) = &b.surface {
                    add("shading tables (corners, vertices)", s.bytes(), s.is_mapped(), true);
                }
            }
            if let Some(t) = &m.treelets {
                add("mesh BVH treelets (deferred tracer)", t.bytes(), false, false);
            }
        }
        for (what, mapped, read, bytes) in parts {
            line(what, bytes, mapped, Per::Triangle, read);
        }
        line(
            "instances (object-from-world rows, mesh)",
            size_of_val(&self.instances[..]) as u64,
            false,
            Per::Instance,
            true,
        );
        let (what, per) = match self.instance_materials {
            InstanceMaterials::PerMesh(_) => ("instances' materials (one per mesh)", Per::Scene),
            InstanceMaterials::PerInstance(_) => ("instances' materials (one per instance)", Per::Instance),
        };
        line(what, self.instance_materials.bytes() as u64, false, per, true);
        if let Some(g) = &self.grid {
            let b = size_of_val(&g.offsets[..])
                + size_of_val(&g.items[..])
                + size_of_val(&g.ranges[..])
                + size_of_val(&g.boxes[..]);
            line("scene grid (and its instances' boxes)", b as u64, false, Per::Instance, true);
        }
        if let Some(b) = &self.instance_bvh {
            let what = match b.leaves {
                Some(_) => "instance BVH (compact: its nodes and leaf order)",
                None => "instance BVH",
            };
            line(what, b.bytes() as u64, b.is_stored(), Per::Instance, true);
            line(
                "instance BVH binary tree (deferred tracer)",
                b.binary_bytes() as u64,
                false,
                Per::Instance,
                false,
            );
        }
        line("textures", self.textures.iter().map(|t| t.bytes()).sum(), false, Per::Scene, true);
        out
    }

    /// The binary tree of the instance BVH that the resumable walk ([`crate::walk`]) steps
    /// through, built on first use (`None` without an instance BVH). A caller that walks on
    /// several threads calls [`Scene::prepare_walk`] first.
    pub fn instance_binary_bvh(&self) -> Option<&crate::bvh::Bvh> {
        let ib = self.instance_bvh.as_ref()?;
        Some(ib.binary(self.instances.len(), |i| self.instance_box(i)))
    }

    /// Builds what the resumable walk needs and the direct tracer does not (the instance BVH's
    /// binary tree), on this thread: a walk that built it inside a thread pool's task would
    /// wait on that pool (its build is parallel).
    pub fn prepare_walk(&self) {
        let _ = self.instance_binary_bvh();
    }

    /// Distinct triangles: each mesh's source triangles once, however often it is instanced.
    pub fn distinct_triangles(&self) -> u64 {
        self.meshes.iter().map(|m| m.blob.source_triangles() as u64).sum()
    }

    /// Triangles over all instances (a mesh instanced twice counts twice).
    pub fn triangle_count(&self) -> u64 {
        self.instances.iter().map(|i| self.meshes[i.mesh as usize].blob.source_triangles() as u64).sum()
    }

    /// The closest hit along the ray within `[tmin, tmax]`, through both grid tiers.
    pub fn intersect(&self, ray: &Ray, ctx: &mut TraceCtx) -> Option<Hit> {
        self.trace::<false>(ray, ctx)
    }

    /// The most rays [`Scene::intersect_packet`] takes at once here: 16 where AVX2 runs (in one
    /// AVX-512 register, or in two AVX2 halves), 0 where there is no packet path (a grid tier,
    /// or another processor).
    pub fn packet_size(&self) -> usize {
        #[cfg(target_arch = "x86_64")]
        return crate::bvh::packet::packet_size(self);
        #[cfg(not(target_arch = "x86_64"))]
        0
    }

    /// How [`Scene::intersect_packet`] traces here, as `coray trace` reports it: `"avx512"`
    /// (one ray per lane of a 16-lane register), `"avx2"` (8 lanes; a packet of more than eight
    /// rays in two halves) or `"single"` (no packet path: ray by ray). The processor picks it
    /// at run time; the hits are the same whichever runs.
    pub fn packet_isa(&self) -> &'static str {
        #[cfg(target_arch = "x86_64")]
        if self.packet_size() > 0 {
            return if crate::bvh::packet16::available() { "avx512" } else { "avx2" };
        }
        "single"
    }

    /// Closest hits of up to [`Scene::packet_size`] coherent rays (neighbouring camera samples)
    /// traced together as a packet: the same hits as [`Scene::intersect`] ray by ray, bit for
    /// bit. Returns `false`, leaving `out` untouched, where there is no packet path for that
    /// many rays; then trace ray by ray.
    pub fn intersect_packet(&self, rays: &[Ray], out: &mut [Option<Hit>], ctx: &mut TraceCtx) -> bool {
        self.packet::<false>(rays, out, ctx)
    }

    /// [`Scene::occluded`] for up to [`Scene::packet_size`] rays at once; `out[k]` is `Some` where ray `k` is
    /// blocked. Returns `false` where there is no packet path.
    pub fn occluded_packet(&self, rays: &[Ray], out: &mut [Option<Hit>], ctx: &mut TraceCtx) -> bool {
        self.packet::<true>(rays, out, ctx)
    }

    fn packet<const ANY: bool>(&self, rays: &[Ray], out: &mut [Option<Hit>], ctx: &mut TraceCtx) -> bool {
        if rays.len() > MAX_PACKET {
            return false;
        }
        let mut hits = PacketHits::MISS;
        if !self.packet_soa::<ANY>(&PacketRays::from_rays(rays), &mut hits, ctx) {
            return false;
        }
        for (k, o) in out[..rays.len()].iter_mut().enumerate() {
            *o = hits.is_hit(k).then(|| Hit {
                t: hits.t[k],
                u: hits.u[k],
                v: hits.v[k],
                instance: hits.inst[k],
                stored: hits.stored[k],
                prim: hits.prim[k],
            });
        }
        true
    }

    /// [`Scene::intersect_packet`] on rays already laid out lane by lane: the closest hits go
    /// to `out` lane by lane. Returns `false`, leaving `out` untouched, where there is no packet
    /// path for `rays.len` rays.
    pub fn intersect_packet_soa(&self, rays: &PacketRays, out: &mut PacketHits, ctx: &mut TraceCtx) -> bool {
        self.packet_soa::<false>(rays, out, ctx)
    }

    /// [`Scene::occluded_packet`] on rays laid out lane by lane: `out.is_hit(k)` where ray `k`
    /// is blocked (only `out.inst` is meaningful).
    pub fn occluded_packet_soa(&self, rays: &PacketRays, out: &mut PacketHits, ctx: &mut TraceCtx) -> bool {
        self.packet_soa::<true>(rays, out, ctx)
    }

    fn packet_soa<const ANY: bool>(
        &self,
        rays: &PacketRays,
        out: &mut PacketHits,
        ctx: &mut TraceCtx,
    ) -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            let st = &mut ctx.stats[ctx.class];
            if crate::bvh::packet::trace_packet::<ANY>(self, ctx.packet, rays, out, &mut st.tests).is_none() {
                return false;
            }
            st.rays += rays.len as u64;
            st.hits += out.hits(rays.len) as u64;
            true
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            let _ = (rays, out, ctx);
            false
        }
    }

    /// Whether anything lies on the ray within `[tmin, tmax]` (stops at the first occluder).
    pub fn occluded(&self, ray: &Ray, ctx: &mut TraceCtx) -> bool {
        self.trace::<true>(ray, ctx).is_some()
    }

    fn trace<const ANY: bool>(&self, ray: &Ray, ctx: &mut TraceCtx) -> Option<Hit> {
        let c0 = if ctx.profile { clock::ticks() } else { 0 };
        ctx.stats[ctx.class].rays += 1;
        let hit = self.trace_inner::<ANY>(ray, ctx);
        let st = &mut ctx.stats[ctx.class];
        if hit.is_some() {
            st.hits += 1;
        }
        if ctx.profile {
            st.trace_ticks += clock::ticks().wrapping_sub(c0);
        }
        hit
    }

    fn trace_inner<const ANY: bool>(&self, ray: &Ray, ctx: &mut TraceCtx) -> Option<Hit> {
        if !ray_is_valid(ray) {
            return None;
        }
        match &self.instance_bvh {
            Some(ib) => self.trace_bvh::<ANY>(ib, ray, ctx),
            None => self.walk::<ANY>(Walk::new(self, *ray, Driver::Direct), ctx),
        }
    }

    /// Drives a walk to its end, answering each request at once ([`Mesh::intersect_unit`]).
    #[inline]
    fn walk<const ANY: bool>(&self, mut walk: Walk, ctx: &mut TraceCtx) -> Option<Hit> {
        let mut n = Walked::default();
        // The instance the walk is in and its ray in the mesh's space, made once per entry.
        let mut cur: Option<(u32, Ray)> = None;
        while let Some(req) = walk.advance(self, &mut n) {
            let mray = match cur {
                Some((ii, r)) if ii == req.instance => r,
                _ => {
                    if matches!(req.unit, Unit::Voxel(_)) {
                        ctx.next_tri_epoch();
                    }
                    let r = walk.mesh_ray(self);
                    cur = Some((req.instance, r));
                    r
                }
            };
            let r = Ray { tmax: walk.tmax(), ..mray };
            let hit =
                self.meshes[req.mesh as usize].intersect_unit::<ANY>(req.unit, &r, f32::NEG_INFINITY, ctx);
            walk.offer_hit(ANY, hit);
        }
        let st = &mut ctx.stats[ctx.class];
        st.scene_voxels += n.scene_voxels;
        st.mesh_voxels += n.mesh_voxels;
        st.instance_visits += n.instances;
        walk.best()
    }

    /// The closest (or first) hit of a world-space ray inside instance `ii` (the instance BVH's
    /// leaves), up to `tmax` (which stands for `world_ray.tmax`): the walk of that instance's
    /// mesh alone. `near`: where the ray enters the instance's box, or its leaf's in a compact
    /// tree ([`crate::bvh::wide::counts`]).
    #[inline]
    fn hit_instance<const ANY: bool>(
        &self,
        ii: u32,
        near: f32,
        world_ray: &Ray,
        tmax: f32,
        ctx: &mut TraceCtx,
    ) -> Option<Hit> {
        ctx.stats[ctx.class].instance_visits += 1;
        let inst = &self.instances[ii as usize];
        let mesh = &self.meshes[inst.mesh as usize];
        if mesh.walked_whole(Driver::Direct) {
            // Behind its BVH a mesh's walk is one stop (`Unit::Mesh`): answered here at once,
            // without a walk's state (the default structures' hot path).
            let r = Ray { tmax, ..inst.object_from_world.apply_ray(world_ray) };
            return mesh
                .intersect_unit::<ANY>(Unit::Mesh, &r, near, ctx)
                .map(|(t, u, v, stored, prim)| Hit { t, u, v, instance: ii, stored, prim });
        }
        self.walk::<ANY>(Walk::in_instance(self, Ray { tmax, ..*world_ray }, ii, Driver::Direct), ctx)
    }

    /// The scene tier through the instance BVH.
    fn trace_bvh<const ANY: bool>(&self, ib: &InstanceBvh, ray: &Ray, ctx: &mut TraceCtx) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        ib.walk(ray, ray.tmax, |ii, near, tmax| {
            // The caller's ray and the bound apart: a fresh ray built here and read back at
            // once stalled on store forwarding (a tenth of the time of rays that miss).
            if let Some(hit) = self.hit_instance::<ANY>(ii, near, ray, *tmax, ctx) {
                if ANY {
                    best = Some(hit);
                    return true;
                }
                if hit.beats(best) {
                    *tmax = hit.t;
                    best = Some(hit);
                }
            }
            false
        });
        best
    }

    /// The brute-force reference: every stored triangle of every instance, no grids. For tests.
    pub fn intersect_brute_force(&self, ray: &Ray) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        for (ii, inst) in self.instances.iter().enumerate() {
            let mesh = &self.meshes[inst.mesh as usize];
            let mr = inst.object_from_world.apply_ray(ray);
            for k in 0..mesh.blob.triangle_count() {
                let [a, b, c] = mesh.triangle(k);
                if let Some(h) = intersect_own(&mr, a, b, c) {
                    let prim = mesh.blob.prim_ids()[k];
                    let hit = Hit { t: h.t, u: h.u, v: h.v, instance: ii as u32, stored: k as u32, prim };
                    if hit.beats(best) {
                        best = Some(hit);
                    }
                }
            }
        }
        best
    }
}

/// Inserts each instance into the scene voxels its world box (`boxes`, one per instance)
/// overlaps.
fn build_scene_grid(boxes: Vec<Aabb>, bounds: Aabb, dims: Option<[u32; 3]>) -> SceneGrid {
    let dims = dims.unwrap_or_else(|| {
        let d = suggest_dims(boxes.len(), 1.0, bounds.extent());
        d.map(|v| v.min(64))
    });
    let geom = GridGeom::new(bounds, dims);
    let n = geom.voxel_count();
    let mut counts = vec![0u32; n + 1];
    let ranges: Vec<_> = boxes.iter().map(|b| geom.voxel_range(b)).collect();
    let each = |r: &([u32; 3], [u32; 3]), f: &mut dyn FnMut(usize)| {
        for k in r.0[2]..=r.1[2] {
            for j in r.0[1]..=r.1[1] {
                for i in r.0[0]..=r.1[0] {
                    f(geom.index([i, j, k]));
                }
            }
        }
    };
    for r in ranges.iter().flatten() {
        each(r, &mut |v| counts[v + 1] += 1);
    }
    for v in 0..n {
        counts[v + 1] += counts[v];
    }
    let mut items = vec![0u32; counts[n] as usize];
    let mut fill = counts.clone();
    for (ii, r) in ranges.iter().enumerate() {
        if let Some(r) = r {
            each(r, &mut |v| {
                items[fill[v] as usize] = ii as u32;
                fill[v] += 1;
            });
        }
    }
    SceneGrid { geom, offsets: counts, items, ranges, boxes }
}
