//! Shading: per light, ambient, diffuse and specular (Phong) terms with the material's colours,
//! a shadow ray per light that stops at the first occluder, plus the material's emission.
//! Point, spot and directional lights cast shadows; an environment light adds its diffuse
//! colour times the material's everywhere, unshadowed, and is what rays that miss see
//! ([`background`]).

use coray_accel::{Hit, Scene};
use coray_formats::object::Material;
use coray_formats::scene::{LightDef, LightKind};
use coray_geom::{Affine, Ray, Vec3};

/// One light's share of a shading point.
#[derive(Clone, Copy, Debug)]
pub struct LightTerm {
    pub ambient: Vec3,
    /// If the light is in front of the surface: the diffuse term, the specular term (if the
    /// material has one and the highlight faces the viewer) and the shadow ray to the light.
    pub lit: Option<(Vec3, Option<Vec3>, Ray)>,
}

/// Everything shading a hit needs except the shadow rays' answers: computed once per hit, so
/// that the direct tracer (which traces each shadow ray at once) and the deferred tracer
/// (which traces them all later, in batches) add up exactly the same numbers.
#[derive(Clone, Debug)]
pub struct ShadePoint {
    pub emission: Vec3,
    pub lights: Vec<LightTerm>,
}

impl ShadePoint {
    /// The colour, given which lights' shadow rays were blocked.
    pub fn finish(&self, occluded: impl FnMut(usize) -> bool) -> Vec3 {
        finish(self.emission, &self.lights, occluded)
    }
}

/// The colour of a shading point from its emission and its lights' terms (in light order),
/// given which lights' shadow rays were blocked (asked only of lit lights, in order).
#[inline]
pub fn finish(emission: Vec3, lights: &[LightTerm], occluded: impl FnMut(usize) -> bool) -> Vec3 {
    finish_with(
        emission,
        lights.len(),
        |i| (lights[i].ambient, lights[i].lit.map(|(d, s, _)| (d, s))),
        occluded,
    )
}

/// [`finish`] of `n` terms that `term(i)` gives as `(ambient, lit: (diffuse, specular))`: the
/// order of the additions, which every tracer keeps.
#[inline(always)]
fn finish_with(
    emission: Vec3,
    n: usize,
    mut term: impl FnMut(usize) -> (Vec3, Option<(Vec3, Option<Vec3>)>),
    mut occluded: impl FnMut(usize) -> bool,
) -> Vec3 {
    let mut color = emission;
    for i in 0..n {
        let (ambient, lit) = term(i);
        color += ambient;
        if let Some((diffuse, specular)) = lit {
            if occluded(i) {
                continue;
            }
            color += diffuse;
            if let Some(s) = specular {
                color += s;
            }
        }
    }
    color
}

/// How far a shadow ray starts off the surface at `p`: relative to `p`'s magnitude (its f32
/// rounding) and to the scene's size, times `scale` (1 for `f32` hits; see [`offset_scale`]).
#[inline]
pub fn shadow_offset(scene: &Scene, p: Vec3, scale: f32) -> f32 {
    offset_at(p, offset_floor(scene), scale)
}

/// The least shadow offset in `scene`: a millionth of its size.
#[inline]
fn offset_floor(scene: &Scene) -> f32 {
    scene.bounds.extent().max_elem() * 1e-6
}

/// [`shadow_offset`] given the scene's [`offset_floor`].
#[inline(always)]
fn offset_at(p: Vec3, floor: f32, scale: f32) -> f32 {
    (p.abs().max_elem() * SHADOW_OFFSET).max(floor) * scale
}

/// The shadow offset relative to the hit's magnitude, for `f32` hits.
const SHADOW_OFFSET: f32 = 4e-5;

/// The shadow offset's scale for hits computed with `fraction_bits` of precision: the offset
/// (`4e-5` of the hit's magnitude, about 335 `f32` ulps) is kept at 20 ulps of the
/// co-processor's format or more. 1 for `f32` (23 bits); 3.8 for the FPGA design's narrow
/// variant (17 bits), whose shadow rays otherwise find their own surface (measured in
/// docs/fpga.md, "Reduced precision").
pub fn offset_scale(fraction_bits: u32) -> f32 {
    (20.0 * (-(fraction_bits.min(23) as f32)).exp2() / SHADOW_OFFSET).max(1.0)
}

/// Where a hit is shaded from: its normals, facing the viewer, and the shadow rays' origin.
struct Frame {
    /// The shading normal and the geometric one.
    n: Vec3,
    ng: Vec3,
    origin: Vec3,
}

fn frame(scene: &Scene, ray: &Ray, hit: &Hit, offset_scale: f32) -> Frame {
    let inst = &scene.instances[hit.instance as usize];
    let (ng, n) = object_normals(scene, hit);
    frame_at(ray.dir, ray.at(hit.t), ng, n, &inst.object_from_world, offset_floor(scene), offset_scale)
}

/// A hit's face normal and interpolated vertex normal in its mesh's space.
#[inline]
fn object_normals(scene: &Scene, hit: &Hit) -> (Vec3, Vec3) {
    let mesh = &scene.meshes[scene.instances[hit.instance as usize].mesh as usize];
    (mesh.face_normal(hit.stored), mesh.shading_normal(hit.prim, hit.stored, hit.u, hit.v))
}

/// The frame of a hit at `p` on a ray along `dir`, from its object-space face normal `ng`
/// and vertex normal `n` and its instance's `object_from_world` (whose transpose takes
/// normals to world space); `floor` is the scene's [`offset_floor`]. One hit at a time and
/// lanes of them ([`prepare_many`]) compute it with this, so they agree bit for bit.
#[inline(always)]
fn frame_at(
    dir: Vec3,
    p: Vec3,
    ng: Vec3,
    n: Vec3,
    object_from_world: &Affine,
    floor: f32,
    scale: f32,
) -> Frame {
    let mut ng = Affine::apply_normal_with_inverse(object_from_world, ng).normalized();
    let mut n = Affine::apply_normal_with_inverse(object_from_world, n).normalized();
    // Two-sided: face the viewer.
    if ng.dot(dir) > 0.0 {
        ng = -ng;
    }
    if n == Vec3::ZERO {
        n = ng;
    } else if n.dot(ng) < 0.0 {
        n = -n;
    }
    let eps = offset_at(p, floor, scale);
    Frame { n, ng, origin: p + ng * eps }
}

/// The way from `origin` to `light` as a shadow ray's direction over `[0, 1)`, and the light's
/// strength there (1, or a spot light's falloff): to a point or spot light's place; towards a
/// directional light, past the scene's bounds. `None` for an environment light (it casts no
/// shadow) and where a spot light does not reach.
#[inline]
pub fn to_light(scene: &Scene, light: &LightDef, origin: Vec3) -> Option<(Vec3, f32)> {
    match light.kind {
        LightKind::Point { position } => point_way(position, origin),
        LightKind::Spot { position, direction, inner_degrees, outer_degrees } => {
            let to_light = position - origin;
            let cos = (-to_light).normalized().dot(direction.normalized());
            let (cos_inner, cos_outer) = (inner_degrees.to_radians().cos(), outer_degrees.to_radians().cos());
            let f = smoothstep(cos_outer, cos_inner, cos);
            (f > 0.0).then_some((to_light, f))
        }
        LightKind::Directional { direction } => {
            // Far enough to leave the scene's bounds from anywhere inside them.
            let b = &scene.bounds;
            let reach = 2.0 * (b.extent().length() + (origin - b.center()).length()) + 1.0;
            let reach = if reach.is_finite() { reach } else { f32::MAX.sqrt() };
            Some((-direction.normalized() * reach, 1.0))
        }
        LightKind::Environment => None,
    }
}

/// [`to_light`]'s way to a point light at `position`.
#[inline(always)]
fn point_way(position: Vec3, origin: Vec3) -> Option<(Vec3, f32)> {
    Some((position - origin, 1.0))
}

/// pbrt's smoothstep: 0 at or below `a`, 1 at or above `b`, a cubic between.
#[inline]
fn smoothstep(a: f32, b: f32, x: f32) -> f32 {
    if a == b {
        return if x < a { 0.0 } else { 1.0 };
    }
    let t = ((x - a) / (b - a)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

/// What rays that hit nothing see: the environment lights' diffuse colours (black without).
pub fn background(scene: &Scene) -> Vec3 {
    let mut c = Vec3::ZERO;
    for l in &scene.lights {
        if l.kind == LightKind::Environment {
            c += l.diffuse;
        }
    }
    c
}

impl Frame {
    /// If `light` is in front of the surface: the way to it, its direction, `n . l` and the
    /// light's strength.
    #[inline]
    fn towards(&self, scene: &Scene, light: &LightDef) -> Option<(Vec3, Vec3, f32, f32)> {
        self.facing(to_light(scene, light, self.origin))
    }

    /// [`Frame::towards`] given the light's way from here ([`to_light`]).
    #[inline(always)]
    fn facing(&self, way: Option<(Vec3, f32)>) -> Option<(Vec3, Vec3, f32, f32)> {
        let (to_light, strength) = way?;
        let ldir = to_light.normalized();
        let ndl = self.n.dot(ldir);
        if ndl <= 0.0 || self.ng.dot(ldir) <= 0.0 {
            return None;
        }
        Some((to_light, ldir, ndl, strength))
    }

    #[inline(always)]
    fn shadow_ray(&self, to_light: Vec3) -> Ray {
        shadow_ray(self.origin, to_light)
    }

    /// What a light whose way from here is `way` adds besides its ambient term, where it is
    /// in front of the surface: its diffuse term (`diffuse`: the light's diffuse colour times
    /// the material's), the way to it, its strength and the cosine of the highlight, which
    /// [`highlight`] raises to the material's power where the material has a specular colour
    /// and the cosine is positive. `view` points back along the camera ray.
    #[inline(always)]
    fn lit(&self, way: Option<(Vec3, f32)>, diffuse: Vec3, view: Vec3) -> Option<Lit> {
        let (to_light, ldir, ndl, strength) = self.facing(way)?;
        let r = self.n * (2.0 * ndl) - ldir;
        Some(Lit { diffuse: diffuse * (ndl * strength), to_light, strength, rv: r.dot(view) })
    }
}

/// The shadow ray from a shading point's `origin` along the way to a light.
#[inline(always)]
fn shadow_ray(origin: Vec3, to_light: Vec3) -> Ray {
    Ray::with_interval(origin, to_light, 0.0, 1.0 - 1e-5)
}

/// A light's share of a lit shading point ([`Frame::lit`]).
#[derive(Clone, Copy, Debug, Default)]
struct Lit {
    diffuse: Vec3,
    to_light: Vec3,
    strength: f32,
    rv: f32,
}

/// A light's specular term: the light's specular colour times the material's, the highlight's
/// cosine `rv` to the material's `shininess`, times the light's strength.
#[inline]
fn highlight(light: &LightDef, mat: &Material, rv: f32, strength: f32) -> Vec3 {
    light.specular.mul_elem(mat.specular) * (rv.powf(mat.shininess) * strength)
}

/// An environment light's term (it has no other): its ambient term (`ambient`) plus its
/// diffuse colour times the material's, unshadowed.
#[inline(always)]
fn environment(light: &LightDef, ambient: Vec3, mat_diffuse: Vec3) -> Vec3 {
    ambient + light.diffuse.mul_elem(mat_diffuse)
}

/// A light's specular term where it has one: where the material has a specular colour and
/// the highlight's cosine is positive.
#[inline(always)]
fn specular(light: &LightDef, mat: &Material, lit: &Lit) -> Option<Vec3> {
    (mat.specular != Vec3::ZERO && lit.rv > 0.0).then(|| highlight(light, mat, lit.rv, lit.strength))
}

/// The material's ambient and diffuse colours at a hit: times its texture at the hit's texture
/// coordinates where it has a texture and the mesh has coordinates.
#[inline]
fn base_colours(scene: &Scene, hit: &Hit) -> (Vec3, Vec3) {
    let inst = &scene.instances[hit.instance as usize];
    let material = scene.material_of(hit.instance) as usize;
    let mat = &scene.materials[material];
    let texel = scene.material_textures[material].and_then(|t| {
        let [u, v] = scene.meshes[inst.mesh as usize].texcoord(hit.prim, hit.stored, hit.u, hit.v)?;
        Some(scene.textures[t as usize].sample(u, v))
    });
    match texel {
        Some(c) => (mat.ambient.mul_elem(c), mat.diffuse.mul_elem(c)),
        None => (mat.ambient, mat.diffuse),
    }
}

/// The terms of a hit: emission, and per light ambient, diffuse, specular and its shadow ray.
pub fn prepare(scene: &Scene, ray: &Ray, hit: &Hit, offset_scale: f32) -> ShadePoint {
    let mut lights = Vec::with_capacity(scene.lights.len());
    let emission = prepare_into(scene, ray, hit, offset_scale, &mut lights);
    ShadePoint { emission, lights }
}

/// [`prepare`] into the caller's array: the hit's light terms (one per light, in order) are
/// appended to `lights`, and its emission returned.
pub fn prepare_into(
    scene: &Scene,
    ray: &Ray,
    hit: &Hit,
    offset_scale: f32,
    lights: &mut Vec<LightTerm>,
) -> Vec3 {
    let mat = &scene.materials[scene.material_of(hit.instance) as usize];
    let (mat_ambient, mat_diffuse) = base_colours(scene, hit);
    let f = frame(scene, ray, hit, offset_scale);
    let view = -ray.dir.normalized();
    lights.extend(scene.lights.iter().map(|light| {
        let ambient = light.ambient.mul_elem(mat_ambient);
        if light.kind == LightKind::Environment {
            return LightTerm { ambient: environment(light, ambient, mat_diffuse), lit: None };
        }
        let lit = f.lit(to_light(scene, light, f.origin), light.diffuse.mul_elem(mat_diffuse), view);
        LightTerm {
            ambient,
            lit: lit.map(|l| (l.diffuse, specular(light, mat, &l), f.shadow_ray(l.to_light))),
        }
    }));
    mat.emission
}

/// The shadow rays of a hit, in light order (those of [`prepare`]'s lit lights, the same
/// rays), appended to `out`: for a tracer that traces them before it shades, without the
/// colour terms.
pub fn shadow_rays(scene: &Scene, ray: &Ray, hit: &Hit, offset_scale: f32, out: &mut Vec<Ray>) {
    let f = frame(scene, ray, hit, offset_scale);
    out.extend(
        scene.lights.iter().filter_map(|l| f.towards(scene, l).map(|(to_light, ..)| f.shadow_ray(to_light))),
    );
}

/// Hits [`prepare_many`] shades at once.
const LANES: usize = 16;

/// Three coordinates of [`LANES`] vectors.
type V3s = [[f32; LANES]; 3];

#[inline(always)]
fn get(a: &V3s, k: usize) -> Vec3 {
    Vec3::new(a[0][k], a[1][k], a[2][k])
}

#[inline(always)]
fn put(a: &mut V3s, k: usize, v: Vec3) {
    (a[0][k], a[1][k], a[2][k]) = (v.x, v.y, v.z);
}

/// What [`prepare_many`] reads of [`LANES`] hits, and their frames, as structures of arrays.
#[derive(Default)]
struct HitLanes {
    dir: V3s,
    origin: V3s,
    t: [f32; LANES],
    /// Object-space face and vertex normals.
    ng: V3s,
    n: V3s,
    /// The instances' object-from-world rows' first three columns, row by row.
    m: [[f32; LANES]; 9],
    ambient: V3s,
    diffuse: V3s,
    /// The frames.
    f_n: V3s,
    f_ng: V3s,
    f_origin: V3s,
    view: V3s,
}

/// A light's terms at [`LANES`] frames.
#[derive(Default)]
struct LightLanes {
    lit: [bool; LANES],
    ambient: V3s,
    diffuse: V3s,
    to_light: V3s,
    strength: [f32; LANES],
    rv: [f32; LANES],
}

impl HitLanes {
    /// Lane `k`'s frame.
    #[inline(always)]
    fn frame(&self, k: usize) -> Frame {
        Frame { n: get(&self.f_n, k), ng: get(&self.f_ng, k), origin: get(&self.f_origin, k) }
    }

    /// Every lane's frame and view direction (lanes past a batch's hits compute whatever an
    /// earlier batch left there, which nothing reads).
    #[inline(always)]
    fn frames(&mut self, floor: f32, scale: f32) {
        for k in 0..LANES {
            let m = &self.m;
            let rows = Affine {
                rows: [
                    [m[0][k], m[1][k], m[2][k], 0.0],
                    [m[3][k], m[4][k], m[5][k], 0.0],
                    [m[6][k], m[7][k], m[8][k], 0.0],
                ],
            };
            let dir = get(&self.dir, k);
            let p = Ray::new(get(&self.origin, k), dir).at(self.t[k]);
            let f = frame_at(dir, p, get(&self.ng, k), get(&self.n, k), &rows, floor, scale);
            put(&mut self.f_n, k, f.n);
            put(&mut self.f_ng, k, f.ng);
            put(&mut self.f_origin, k, f.origin);
            put(&mut self.view, k, -dir.normalized());
        }
    }

    /// Every lane's terms of a light that is not an environment light, its way from each
    /// frame given by `way` ([`to_light`]).
    #[inline(always)]
    fn light(&self, light: &LightDef, out: &mut LightLanes, way: impl Fn(Vec3) -> Option<(Vec3, f32)>) {
        for k in 0..LANES {
            let f = self.frame(k);
            let lit = f.lit(way(f.origin), light.diffuse.mul_elem(get(&self.diffuse, k)), get(&self.view, k));
            out.lit[k] = lit.is_some();
            let l = lit.unwrap_or_default();
            put(&mut out.ambient, k, light.ambient.mul_elem(get(&self.ambient, k)));
            put(&mut out.diffuse, k, l.diffuse);
            put(&mut out.to_light, k, l.to_light);
            out.strength[k] = l.strength;
            out.rv[k] = l.rv;
        }
    }
}

/// The light terms of many hits, as [`prepare_many`] writes them for the direct tracer's
/// tiles: per hit its emission, per hit and light (hit by hit, one entry per light in order)
/// the terms of a [`LightTerm`], and per light the shadow rays of the hits it lights (in hit
/// order) with the entries they belong to.
#[derive(Default)]
pub struct Terms {
    lights: usize,
    emission: Vec<Vec3>,
    ambient: Vec<Vec3>,
    diffuse: Vec<Vec3>,
    specular: Vec<Vec3>,
    /// [`LIT`] and [`SPECULAR`].
    flags: Vec<u8>,
    shadow: Vec<(Vec<Ray>, Vec<u32>)>,
}

/// The light is in front of the surface (the term has a diffuse term and a shadow ray).
const LIT: u8 = 1;
/// The term has a specular term.
const SPECULAR: u8 = 2;

impl Terms {
    /// Hits with terms.
    pub fn hits(&self) -> usize {
        self.emission.len()
    }

    /// Light `light`'s shadow rays, and for each the entry (`hit * lights + light`) it
    /// belongs to.
    pub fn shadow(&self, light: usize) -> (&[Ray], &[u32]) {
        let (rays, entries) = &self.shadow[light];
        (rays, entries)
    }

    /// Hit `hit`'s colour ([`finish`]), given which lights' shadow rays were blocked.
    #[inline]
    pub fn finish(&self, hit: usize, occluded: impl FnMut(usize) -> bool) -> Vec3 {
        let first = hit * self.lights;
        finish_with(
            self.emission[hit],
            self.lights,
            |l| {
                let (i, f) = (first + l, self.flags[first + l]);
                let specular = (f & SPECULAR != 0).then(|| self.specular[i]);
                (self.ambient[i], (f & LIT != 0).then(|| (self.diffuse[i], specular)))
            },
            occluded,
        )
    }

    fn clear(&mut self, lights: usize) {
        self.lights = lights;
        for v in [&mut self.emission, &mut self.ambient, &mut self.diffuse, &mut self.specular] {
            v.clear();
        }
        self.flags.clear();
        self.shadow.resize_with(lights, Default::default);
        for (rays, entries) in &mut self.shadow {
            rays.clear();
            entries.clear();
        }
    }
}

/// [`prepare_into`] of every hit of `hits` (`None`: a miss, skipped) on its ray of `rays`,
/// in order, sixteen at a time, into `terms` (cleared first). The same numbers bit for bit
/// (the same functions compute them), the arithmetic as structures of arrays, which the
/// compiler vectorises.
pub fn prepare_many(scene: &Scene, rays: &[Ray], hits: &[Option<Hit>], offset_scale: f32, terms: &mut Terms) {
    #[cfg(target_arch = "x86_64")]
    if coray_accel::bvh::wide::avx2_level() {
        // SAFETY: the processor has AVX2 (and the bit-manipulation set).
        return unsafe { prepare_many_avx2(scene, rays, hits, offset_scale, terms) };
    }
    prepare_lanes(scene, rays, hits, offset_scale, terms)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,bmi1,bmi2,popcnt,lzcnt")]
unsafe fn prepare_many_avx2(
    scene: &Scene,
    rays: &[Ray],
    hits: &[Option<Hit>],
    offset_scale: f32,
    terms: &mut Terms,
) {
    prepare_lanes(scene, rays, hits, offset_scale, terms)
}

#[inline(always)]
fn prepare_lanes(scene: &Scene, rays: &[Ray], hits: &[Option<Hit>], offset_scale: f32, terms: &mut Terms) {
    let floor = offset_floor(scene);
    let nl = scene.lights.len();
    terms.clear(nl);
    let mut lanes = HitLanes::default();
    let mut out = LightLanes::default();
    // Each lane's material.
    let mut material = [0u32; LANES];
    let mut pending = rays.iter().zip(hits).filter_map(|(r, h)| h.as_ref().map(|h| (r, h))).peekable();
    while pending.peek().is_some() {
        // Gather: what each hit reads from the scene.
        let mut len = 0;
        for (r, h) in pending.by_ref().take(LANES) {
            let k = len;
            let inst = &scene.instances[h.instance as usize];
            let (ng, n) = object_normals(scene, h);
            let (ambient, diffuse) = base_colours(scene, h);
            put(&mut lanes.dir, k, r.dir);
            put(&mut lanes.origin, k, r.origin);
            lanes.t[k] = h.t;
            put(&mut lanes.ng, k, ng);
            put(&mut lanes.n, k, n);
            let rows = &inst.object_from_world.rows;
            for i in 0..9 {
                lanes.m[i][k] = rows[i / 3][i % 3];
            }
            put(&mut lanes.ambient, k, ambient);
            put(&mut lanes.diffuse, k, diffuse);
            material[k] = scene.material_of(h.instance);
            len += 1;
        }
        lanes.frames(floor, offset_scale);
        let base = terms.hits();
        for &m in &material[..len] {
            terms.emission.push(scene.materials[m as usize].emission);
        }
        let blank = Vec3::ZERO;
        for v in [&mut terms.ambient, &mut terms.diffuse, &mut terms.specular] {
            v.resize((base + len) * nl, blank);
        }
        terms.flags.resize((base + len) * nl, 0);
        for (l, light) in scene.lights.iter().enumerate() {
            match light.kind {
                LightKind::Environment => {
                    for k in 0..len {
                        let ambient = light.ambient.mul_elem(get(&lanes.ambient, k));
                        terms.ambient[(base + k) * nl + l] =
                            environment(light, ambient, get(&lanes.diffuse, k));
                    }
                    continue;
                }
                // Point lights without `to_light`'s match per lane, so that the loop vectorises.
                LightKind::Point { position } => lanes.light(light, &mut out, |o| point_way(position, o)),
                _ => lanes.light(light, &mut out, |o| to_light(scene, light, o)),
            }
            for (k, &m) in material[..len].iter().enumerate() {
                let i = (base + k) * nl + l;
                terms.ambient[i] = get(&out.ambient, k);
                if !out.lit[k] {
                    continue;
                }
                let lit = Lit {
                    diffuse: get(&out.diffuse, k),
                    to_light: get(&out.to_light, k),
                    strength: out.strength[k],
                    rv: out.rv[k],
                };
                let spec = specular(light, &scene.materials[m as usize], &lit);
                terms.diffuse[i] = lit.diffuse;
                terms.flags[i] = LIT | if spec.is_some() { SPECULAR } else { 0 };
                terms.specular[i] = spec.unwrap_or(blank);
                let (rays, entries) = &mut terms.shadow[l];
                rays.push(shadow_ray(get(&lanes.f_origin, k), lit.to_light));
                entries.push(i as u32);
            }
        }
    }
}
