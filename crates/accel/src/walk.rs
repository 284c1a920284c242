//! The two-tier walk, written once: a ray's way through the scene grid's voxels, the instances
//! in each, and inside an instance through its mesh's units (grid voxels, BVH treelets, or the
//! whole mesh when it has a BVH), as a value that stops at every unit with triangles and asks
//! for them to be intersected.
//!
//! [`Walk::advance`] walks on to the next [`Request`] ("intersect this ray with this unit of
//! this mesh"); the caller answers with [`Walk::offer`] and advances again. The direct tracer
//! ([`crate::Scene::intersect`] on a scene grid) answers at once with its own triangle loop; the
//! deferred tracer (crates/render) parks the walk, sends the unit's triangles and rays to a
//! co-processor in batches, and resumes it with the co-processor's answer. Both see the same
//! units with the same intervals, stop at the same rule (a hit before the current unit's exit is
//! final), skip instances met before (the scene grid's mailbox) and keep the least hit under
//! [`Hit::precedes`], so they find the same hit bit for bit.

use crate::bvh::wide::{cull_limit, own_t, BoxRay};
use crate::grid::Dda;
use crate::hit::{intersect_own, ray_is_valid, replaces, Hit};
use crate::scene::{Mesh, Scene};
use coray_geom::Ray;

/// A unit of a mesh that a walk waits on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Unit {
    /// A non-empty voxel of the mesh's grid (its index in the grid).
    Voxel(u32),
    /// A treelet of the mesh's BVH ([`crate::bvh::treelets::Treelets`]).
    Treelet(u32),
    /// The whole mesh, through its BVH (the direct tracer's mesh tier).
    Mesh,
}

impl Unit {
    /// The voxel's or treelet's index (0 for the whole mesh).
    pub fn index(self) -> u32 {
        match self {
            Unit::Voxel(k) | Unit::Treelet(k) => k,
            Unit::Mesh => 0,
        }
    }
}

/// What a walk asks for: the ray, in the mesh's space ([`Walk::mesh_ray`]), against one unit of
/// the mesh of instance `instance`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Request {
    pub instance: u32,
    pub mesh: u32,
    pub unit: Unit,
}

/// What walks went through: mesh voxels (or treelets), scene voxels, and instances whose box
/// the ray met.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Walked {
    pub mesh_voxels: u64,
    pub scene_voxels: u64,
    pub instances: u64,
}

impl std::ops::Add for Walked {
    type Output = Walked;
    fn add(self, o: Walked) -> Walked {
        Walked {
            mesh_voxels: self.mesh_voxels + o.mesh_voxels,
            scene_voxels: self.scene_voxels + o.scene_voxels,
            instances: self.instances + o.instances,
        }
    }
}

/// Who answers a walk's requests, which decides the units it stops at inside a mesh.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Driver {
    /// The direct tracer, at once: a mesh with a BVH is one unit (its BVH walk is the answer).
    Direct,
    /// A co-processor, in batches: a mesh's treelets, else its grid's voxels.
    Batched,
}

/// How a mesh is cut into the units a walk stops at.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Units {
    Voxels,
    Treelets,
    Whole,
}

impl Units {
    /// Treelets where the mesh was cut into them (the deferred tracer's choice), else (for the
    /// direct tracer) the whole mesh where it has a BVH, else its grid's voxels.
    fn of(mesh: &Mesh, driver: Driver) -> Units {
        if mesh.treelets.is_some() {
            Units::Treelets
        } else if driver == Driver::Direct && mesh.bvh.is_some() {
            Units::Whole
        } else {
            Units::Voxels
        }
    }
}

/// The walk inside one instance.
#[derive(Clone, Copy, Debug)]
struct InstWalk {
    ii: u32,
    mesh: u32,
    /// The closest hit's distance when the ray entered the instance: the interval end of its
    /// ray in the mesh's space ([`InstWalk::mray`], remade when needed rather than kept).
    entry_tmax: f32,
    units: Units,
    /// The walk through the mesh grid (with [`Units::Voxels`]).
    dda: Option<Dda>,
    /// The unit the ray waits on (or waited on last; `u32::MAX` before the first): a mesh voxel
    /// and its exit, or a treelet and its entry distance.
    unit: u32,
    t_exit: f32,
}

impl InstWalk {
    /// The ray in the mesh's space, as made when it entered the instance (the same transform
    /// of the same values, so the same bits).
    fn mray(&self, scene: &Scene, ray: &Ray) -> Ray {
        scene.instances[self.ii as usize].object_from_world.apply_ray(&Ray { tmax: self.entry_tmax, ..*ray })
    }
}

/// The instances of the scene voxel a ray is in (the voxel is the scene walk's current one).
#[derive(Clone, Copy, Debug)]
struct SceneStep {
    t_exit: f32,
    item: u32,
    end: u32,
}

/// Where the walk is in the scene tier.
#[derive(Clone, Copy, Debug)]
enum SceneWalk {
    /// In the scene grid: its walk, the voxel before the current one (the instance mailbox),
    /// and the instances of the current voxel still to visit.
    Grid { dda: Dda, prev: Option<[u32; 3]>, step: Option<SceneStep> },
    /// Through the instance BVH's boxes, one at a time in (entry, instance) order: the instance
    /// the ray entered last and its box's entry distance.
    Bvh { after: Option<(f32, u32)> },
    /// No scene tier: one instance's mesh only ([`Walk::in_instance`]).
    Alone,
}

/// A ray's place in the two-tier walk, kept between requests (a few hundred bytes: what can be
/// remade from the rest is not kept, since the deferred tracer keeps one per waiting ray).
#[derive(Clone, Copy, Debug)]
pub struct Walk {
    ray: Ray,
    best: Option<Hit>,
    scene: SceneWalk,
    inst: Option<InstWalk>,
    driver: Driver,
    done: bool,
}

impl Walk {
    /// A world-space ray at the start of its walk through the scene tier: the instance BVH
    /// where the scene has one, else the scene grid (done at once if the ray is not valid or
    /// misses everything).
    pub fn new(scene: &Scene, ray: Ray, driver: Driver) -> Walk {
        let scene_walk = match (&scene.instance_bvh, &scene.grid) {
            (Some(_), _) => Some(SceneWalk::Bvh { after: None }),
            (None, Some(g)) => g.geom.start(&ray).map(|dda| SceneWalk::Grid { dda, prev: None, step: None }),
            (None, None) => None,
        };
        let done = !ray_is_valid(&ray) || scene_walk.is_none();
        let scene = scene_walk.unwrap_or(SceneWalk::Alone);
        Walk { ray, best: None, scene, inst: None, driver, done }
    }

    /// A world-space ray entering instance `ii` (whose box it meets within `[tmin, tmax]`), to
    /// walk that instance's mesh only: the scene tier belongs to the caller.
    pub fn in_instance(scene: &Scene, ray: Ray, ii: u32, driver: Driver) -> Walk {
        let inst = Walk::enter(scene, &ray, driver, ii, ray.tmax);
        Walk { ray, best: None, scene: SceneWalk::Alone, inst, driver, done: inst.is_none() }
    }

    /// The closest hit so far (with an any-hit walk, the hit that ended it).
    pub fn best(&self) -> Option<Hit> {
        self.best
    }

    /// The end of the ray's interval: its closest hit so far, else its own end.
    #[inline]
    pub fn tmax(&self) -> f32 {
        self.best.map_or(self.ray.tmax, |b| b.t)
    }

    /// The unit the walk waits on: the request [`Walk::advance`] returned last.
    pub fn waiting_on(&self) -> Option<Request> {
        let w = self.inst.as_ref().filter(|w| w.unit != u32::MAX)?;
        let unit = match w.units {
            Units::Voxels => Unit::Voxel(w.unit),
            Units::Treelets => Unit::Treelet(w.unit),
            Units::Whole => Unit::Mesh,
        };
        Some(Request { instance: w.ii, mesh: w.mesh, unit })
    }

    /// The ray in the space of the mesh it waits on, its interval cut at the closest hit so far.
    pub fn mesh_ray(&self, scene: &Scene) -> Ray {
        let w = self.inst.as_ref().expect("a waiting walk is inside an instance");
        Ray { tmax: self.tmax(), ..w.mray(scene, &self.ray) }
    }

    /// The answer for the unit the walk waits on: the hit `(t, u, v, stored)` on the mesh's
    /// stored triangle `stored` (an index into its blob), if any. With `any` a hit ends the
    /// walk; otherwise it is kept if it precedes the best so far.
    ///
    /// A co-processor answers with Moller-Trumbore's closest (or first) hit among the unit's
    /// triangles. Where that hit does not count where it was computed but where the ray
    /// enters its triangle's box ([`crate::hit::intersect_own`]: rare, on slivers and far,
    /// grazing rays), the unit is answered again here with every hit so placed, so the walk
    /// keeps the hit the direct tracer keeps.
    pub fn offer(&mut self, scene: &Scene, any: bool, hit: Option<(f32, f32, f32, u32)>) {
        let w = self.inst.as_ref().expect("a waiting walk is inside an instance");
        let mesh = &scene.meshes[w.mesh as usize];
        let hit = match hit {
            Some((t, _, _, stored)) => {
                let ray = self.mesh_ray(scene);
                if mesh.counts_at(&ray, t, stored) {
                    hit
                } else {
                    let unit = self.waiting_on().expect("a walk with an answer waits on a unit").unit;
                    mesh.answer_unit(unit, &ray, any)
                }
            }
            None => None,
        };
        self.offer_hit(
            any,
            hit.map(|(t, u, v, stored)| (t, u, v, stored, mesh.blob.prim_ids()[stored as usize])),
        );
    }

    /// [`Walk::offer`] of a hit `(t, u, v, stored, prim)` that names its source triangle
    /// `prim`, and its triangle as [`Hit::stored`] does (a mesh BVH's answer).
    pub fn offer_hit(&mut self, any: bool, hit: Option<(f32, f32, f32, u32, u32)>) {
        let w = self.inst.as_ref().expect("a waiting walk is inside an instance");
        if let Some((t, u, v, stored, prim)) = hit {
            let h = Hit { t, u, v, instance: w.ii, stored, prim };
            if any {
                self.best = Some(h);
                self.done = true;
            } else if h.beats(self.best) {
                self.best = Some(h);
            }
        }
    }

    /// The walk of instance `ii`'s mesh, if the ray (cut at `tmax`) enters it.
    fn enter(scene: &Scene, ray: &Ray, driver: Driver, ii: u32, tmax: f32) -> Option<InstWalk> {
        let inst = &scene.instances[ii as usize];
        let mesh = &scene.meshes[inst.mesh as usize];
        let units = Units::of(mesh, driver);
        let dda = match units {
            Units::Voxels => {
                let mray = inst.object_from_world.apply_ray(&Ray { tmax, ..*ray });
                Some(mesh.grid.start(&mray)?)
            }
            Units::Treelets | Units::Whole => None,
        };
        Some(InstWalk { ii, mesh: inst.mesh, entry_tmax: tmax, units, dda, unit: u32::MAX, t_exit: 0.0 })
    }

    /// Walks on until the ray waits on a unit with triangles (returns it) or is done (returns
    /// `None`), counting what it goes through into `n`.
    #[inline]
    pub fn advance(&mut self, scene: &Scene, n: &mut Walked) -> Option<Request> {
        if self.done {
            return None;
        }
        'walk: loop {
            let tmax = self.tmax();
            // Inside an instance: the mesh's units.
            if let Some(w) = self.inst.as_mut() {
                let mesh = &scene.meshes[w.mesh as usize];
                let request = |unit| Request { instance: w.ii, mesh: w.mesh, unit };
                match w.units {
                    Units::Whole => {
                        if w.unit == u32::MAX {
                            w.unit = 0;
                            return Some(request(Unit::Mesh));
                        }
                    }
                    Units::Treelets => {
                        // The next treelet in (entry, id) order within the cull limit of the
                        // closest hit so far (the BVH tracers' limit), or out of the instance.
                        let tl = mesh.treelets.as_ref().expect("a mesh batched by treelet has treelets");
                        let after = (w.unit != u32::MAX).then_some((w.t_exit, w.unit));
                        if let Some((t, k)) = tl.next(&w.mray(scene, &self.ray), after, cull_limit(tmax)) {
                            n.mesh_voxels += 1;
                            (w.unit, w.t_exit) = (k, t);
                            return Some(request(Unit::Treelet(k)));
                        }
                    }
                    Units::Voxels => {
                        let dda = w.dda.as_mut().expect("a mesh walked by voxel has a grid walk");
                        // Leaving the voxel the ray waited on, or an empty one: a hit before its
                        // exit is final.
                        let stay = w.unit == u32::MAX || tmax > w.t_exit;
                        if stay {
                            if w.unit != u32::MAX {
                                dda.shorten(tmax);
                            }
                            if let Some(s) = dda.next(&mesh.grid) {
                                n.mesh_voxels += 1;
                                let vi = mesh.grid.index(s.voxel) as u32;
                                (w.unit, w.t_exit) = (vi, s.t_exit);
                                if mesh.cells[vi as usize].count > 0 {
                                    return Some(request(Unit::Voxel(vi)));
                                }
                                continue 'walk;
                            }
                        }
                    }
                }
                self.inst = None;
                continue 'walk;
            }
            match &mut self.scene {
                SceneWalk::Alone => {
                    self.done = true;
                    return None;
                }
                SceneWalk::Bvh { after } => {
                    // The next instance box in (entry, instance) order within the cull limit.
                    let binary = scene.instance_binary_bvh().expect("a walk by instance BVH has one");
                    let boxes = |ii: u32| scene.instance_box(ii as usize);
                    let Some((t, ii)) = binary.next_along(&self.ray, boxes, *after, cull_limit(tmax)) else {
                        self.done = true;
                        return None;
                    };
                    *after = Some((t, ii));
                    n.instances += 1;
                    self.inst = Walk::enter(scene, &self.ray, self.driver, ii, tmax);
                }
                SceneWalk::Grid { dda, prev, step } => {
                    let grid = scene.grid.as_ref().expect("a walk by scene grid has one");
                    // In a scene voxel: the next instance.
                    if let Some(st) = step.as_mut() {
                        while st.item < st.end {
                            let ii = grid.items[st.item as usize];
                            st.item += 1;
                            if grid.seen_before(ii, *prev) {
                                continue;
                            }
                            let wr = Ray { tmax, ..self.ray };
                            if grid.boxes[ii as usize].intersect_ray(&wr).is_none() {
                                continue;
                            }
                            n.instances += 1;
                            if let Some(w) = Walk::enter(scene, &self.ray, self.driver, ii, tmax) {
                                self.inst = Some(w);
                                continue 'walk;
                            }
                        }
                        if tmax <= st.t_exit {
                            self.done = true;
                            return None;
                        }
                        dda.shorten(tmax);
                        *prev = Some(dda.voxel());
                        *step = None;
                    }
                    // The next scene voxel.
                    let Some(s) = dda.next(&grid.geom) else {
                        self.done = true;
                        return None;
                    };
                    n.scene_voxels += 1;
                    let vi = grid.geom.index(s.voxel);
                    *step = Some(SceneStep {
                        t_exit: s.t_exit,
                        item: grid.offsets[vi],
                        end: grid.offsets[vi + 1],
                    });
                }
            }
        }
    }
}

impl Mesh {
    /// Whether a hit that Moller-Trumbore puts at `t` on stored triangle `stored` (a blob
    /// index) counts there for the mesh-space `ray` (`bvh::wide::own_t`).
    pub fn counts_at(&self, ray: &Ray, t: f32, stored: u32) -> bool {
        let [a, b, c] = self.triangle(stored as usize);
        own_t(&BoxRay::new(ray), t, a.to_array(), (b - a).to_array(), (c - a).to_array()) == Some(t)
    }

    /// Unit `unit`'s answer for the mesh-space `ray`, as a co-processor gives it but with each
    /// hit where it counts ([`crate::hit::intersect_own`]): the closest under
    /// [`Hit::precedes`] (or, with `any`, the first) as `(t, u, v, stored)`.
    pub fn answer_unit(&self, unit: Unit, ray: &Ray, any: bool) -> Option<(f32, f32, f32, u32)> {
        let ids = self.blob.prim_ids();
        let mut r = *ray;
        let mut best: Option<(f32, f32, f32, u32)> = None;
        for j in 0..self.unit_tris(unit.index()) as u32 {
            let k = self.unit_stored(unit.index(), j);
            let [a, b, c] = self.triangle(k as usize);
            if let Some(h) = intersect_own(&r, a, b, c) {
                if any {
                    return Some((h.t, h.u, h.v, k));
                }
                if replaces(h.t, ids[k as usize], best.map(|x| (x.0, ids[x.3 as usize]))) {
                    r.tmax = h.t;
                    best = Some((h.t, h.u, h.v, k));
                }
            }
        }
        best
    }

    /// Whether a walk driven by `driver` stops at this mesh once, as a whole ([`Unit::Mesh`]).
    #[inline]
    pub fn walked_whole(&self, driver: Driver) -> bool {
        Units::of(self, driver) == Units::Whole
    }

    /// The units the deferred tracer batches this mesh by: its treelets where it has them, else
    /// its grid's voxels.
    pub fn batch_units(&self) -> u32 {
        self.treelets.as_ref().map_or(self.cells.len(), |t| t.len()) as u32
    }

    /// Triangles in batch unit `u` ([`Mesh::batch_units`]).
    pub fn unit_tris(&self, u: u32) -> usize {
        match &self.treelets {
            Some(t) => t.triangles(u).len(),
            None => self.cells[u as usize].count as usize / 3,
        }
    }

    /// The stored triangle (blob index) of triangle `j` of batch unit `u`; a unit's triangles
    /// are in source-id order, so their index orders ties as [`Hit::precedes`] does.
    pub fn unit_stored(&self, u: u32, j: u32) -> u32 {
        match &self.treelets {
            Some(t) => t.triangles(u)[j as usize],
            None => self.cells[u as usize].first / 3 + j,
        }
    }
}
