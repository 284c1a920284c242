//! Shading: per light, ambient, diffuse and specular (Phong) terms with the material's colours,
//! a shadow ray per light that stops at the first occluder, plus the material's emission.

use coray_accel::{Hit, Scene, TraceCtx, SHADOW};
use coray_geom::{Ray, Transform, Vec3};

/// The colour seen along `ray` given its closest hit.
pub fn shade(scene: &Scene, ray: &Ray, hit: &Hit, ctx: &mut TraceCtx, shadows: bool) -> Vec3 {
    let inst = &scene.instances[hit.instance as usize];
    let mesh = &scene.meshes[inst.mesh as usize];
    let mat = &scene.materials[inst.material as usize];
    let [a, b, c] = mesh.triangle(hit.stored as usize);
    let p = ray.at(hit.t);
    let mut ng =
        Transform::apply_normal_with_inverse(&inst.object_from_world, (b - a).cross(c - a)).normalized();
    let mut n = Transform::apply_normal_with_inverse(
        &inst.object_from_world,
        mesh.shading_normal(hit.stored as usize, hit.u, hit.v),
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
    let view = -ray.dir.normalized();
    let mut color = mat.emission;
    let eps = (p.abs().max_elem() * 4e-5).max(scene.bounds.extent().max_elem() * 1e-6);
    let origin = p + ng * eps;
    let class = ctx.class;
    for light in &scene.lights {
        color += light.ambient.mul_elem(mat.ambient);
        let to_light = light.position - origin;
        let ldir = to_light.normalized();
        let ndl = n.dot(ldir);
        if ndl <= 0.0 || ng.dot(ldir) <= 0.0 {
            continue;
        }
        if shadows {
            ctx.class = SHADOW;
            let occluded = scene.occluded(&Ray::with_interval(origin, to_light, 0.0, 1.0 - 1e-5), ctx);
            ctx.class = class;
            if occluded {
                continue;
            }
        }
        color += light.diffuse.mul_elem(mat.diffuse) * ndl;
        if mat.specular != Vec3::ZERO {
            let r = n * (2.0 * ndl) - ldir;
            let rv = r.dot(view);
            if rv > 0.0 {
                color += light.specular.mul_elem(mat.specular) * rv.powf(mat.shininess);
            }
        }
    }
    color
}
