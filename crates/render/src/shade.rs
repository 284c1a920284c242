//! Shading: per light, ambient, diffuse and specular (Phong) terms with the material's colours,
//! a shadow ray per light that stops at the first occluder, plus the material's emission.
//! Point, spot and directional lights cast shadows; an environment light adds its diffuse
//! colour times the material's everywhere, unshadowed, and is what rays that miss see
//! ([`background`]).

use coray_accel::{Hit, Scene};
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
pub fn finish(emission: Vec3, lights: &[LightTerm], mut occluded: impl FnMut(usize) -> bool) -> Vec3 {
    let mut color = emission;
    for (i, l) in lights.iter().enumerate() {
        color += l.ambient;
        if let Some((diffuse, specular, _)) = l.lit {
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
    (p.abs().max_elem() * SHADOW_OFFSET).max(scene.bounds.extent().max_elem() * 1e-6) * scale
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
    let mesh = &scene.meshes[inst.mesh as usize];
    let p = ray.at(hit.t);
    let mut ng =
        Affine::apply_normal_with_inverse(&inst.object_from_world, mesh.face_normal(hit.stored)).normalized();
    let mut n = Affine::apply_normal_with_inverse(
        &inst.object_from_world,
        mesh.shading_normal(hit.prim, hit.stored, hit.u, hit.v),
    )
    .normalized();
    // Two-sided: face the viewer.
    if ng.dot(ray.dir) > 0.0 {
        ng = -ng;
    }
    if n == Vec3::ZERO {
        n = ng;
    } else if n.dot(ng) < 0.0 {
        n = -n;
    }
    let eps = shadow_offset(scene, p, offset_scale);
    Frame { n, ng, origin: p + ng * eps }
}

/// The way from `origin` to `light` as a shadow ray's direction over `[0, 1)`, and the light's
/// strength there (1, or a spot light's falloff): to a point or spot light's place; towards a
/// directional light, past the scene's bounds. `None` for an environment light (it casts no
/// shadow) and where a spot light does not reach.
#[inline]
pub fn to_light(scene: &Scene, light: &LightDef, origin: Vec3) -> Option<(Vec3, f32)> {
    match light.kind {
        LightKind::Point { position } => Some((position - origin, 1.0)),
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
    fn towards(&self, scene: &Scene, light: &LightDef) -> Option<(Vec3, Vec3, f32, f32)> {
        let (to_light, strength) = to_light(scene, light, self.origin)?;
        let ldir = to_light.normalized();
        let ndl = self.n.dot(ldir);
        if ndl <= 0.0 || self.ng.dot(ldir) <= 0.0 {
            return None;
        }
        Some((to_light, ldir, ndl, strength))
    }

    fn shadow_ray(&self, to_light: Vec3) -> Ray {
        Ray::with_interval(self.origin, to_light, 0.0, 1.0 - 1e-5)
    }
}

/// The material's ambient and diffuse colours at a hit: times its texture at the hit's texture
/// coordinates where it has a texture and the mesh has coordinates.
#[inline]
fn base_colours(scene: &Scene, hit: &Hit) -> (Vec3, Vec3) {
    let inst = &scene.instances[hit.instance as usize];
    let mat = &scene.materials[inst.material as usize];
    let texel = scene.material_textures[inst.material as usize].and_then(|t| {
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
    let inst = &scene.instances[hit.instance as usize];
    let mat = &scene.materials[inst.material as usize];
    let (mat_ambient, mat_diffuse) = base_colours(scene, hit);
    let f = frame(scene, ray, hit, offset_scale);
    let view = -ray.dir.normalized();
    lights.extend(scene.lights.iter().map(|light| {
        let ambient = light.ambient.mul_elem(mat_ambient);
        if light.kind == LightKind::Environment {
            return LightTerm { ambient: ambient + light.diffuse.mul_elem(mat_diffuse), lit: None };
        }
        let Some((to_light, ldir, ndl, strength)) = f.towards(scene, light) else {
            return LightTerm { ambient, lit: None };
        };
        let diffuse = light.diffuse.mul_elem(mat_diffuse) * (ndl * strength);
        let mut specular = None;
        if mat.specular != Vec3::ZERO {
            let r = f.n * (2.0 * ndl) - ldir;
            let rv = r.dot(view);
            if rv > 0.0 {
                specular = Some(light.specular.mul_elem(mat.specular) * (rv.powf(mat.shininess) * strength));
            }
        }
        LightTerm { ambient, lit: Some((diffuse, specular, f.shadow_ray(to_light))) }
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
