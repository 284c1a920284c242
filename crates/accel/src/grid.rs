//! A uniform grid's geometry and the Amanatides-Woo 3D-DDA ("A fast voxel traversal algorithm
//! for ray tracing", 1987; the thesis's reference 29).

use coray_geom::{Aabb, Ray, Vec3};
use std::ops::ControlFlow;

/// The geometry of a uniform grid: its box and resolution. Voxel `(i, j, k)` has the linear
/// index `i + I * (j + J * k)` (x fastest), the order of the object file's cells.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GridGeom {
    pub bounds: Aabb,
    pub dims: [u32; 3],
    cell: Vec3,
    inv_cell: Vec3,
    /// `bounds` grown by a hair: rays are clipped to it, so that a ray grazing the box still
    /// reaches triangles that lie on its faces.
    clip: Aabb,
}

impl GridGeom {
    /// A grid over `bounds`, which must be non-empty with a positive extent on every axis.
    pub fn new(bounds: Aabb, dims: [u32; 3]) -> GridGeom {
        let e = bounds.extent();
        let cell = Vec3::new(e.x / dims[0] as f32, e.y / dims[1] as f32, e.z / dims[2] as f32);
        let inv_cell = Vec3::new(dims[0] as f32 / e.x, dims[1] as f32 / e.y, dims[2] as f32 / e.z);
        let clip =
            bounds.expanded(e.max_elem() * 1e-6 + bounds.min.abs().max(bounds.max.abs()).max_elem() * 1e-7);
        GridGeom { bounds, dims, cell, inv_cell, clip }
    }

    pub fn voxel_count(&self) -> usize {
        self.dims[0] as usize * self.dims[1] as usize * self.dims[2] as usize
    }

    #[inline]
    pub fn index(&self, v: [u32; 3]) -> usize {
        v[0] as usize + self.dims[0] as usize * (v[1] as usize + self.dims[1] as usize * v[2] as usize)
    }

    pub fn cell_size(&self) -> Vec3 {
        self.cell
    }

    /// `1 / cell_size`, per axis, as the walk uses it.
    pub fn inv_cell_size(&self) -> Vec3 {
        self.inv_cell
    }

    /// The box rays are clipped to (the grid's box grown by a hair).
    pub fn clip_bounds(&self) -> Aabb {
        self.clip
    }

    /// The voxel holding `p`, clamped into the grid.
    #[inline]
    pub fn voxel_of(&self, p: Vec3) -> [u32; 3] {
        let mut v = [0u32; 3];
        for a in 0..3 {
            // Truncation is the floor where it is taken (`f >= 0`; NaN and below 0 give voxel 0,
            // `as` saturates): the same voxels as `floor()`, without its library call on x86-64.
            let f = (p[a] - self.bounds.min[a]) * self.inv_cell[a];
            v[a] = if f >= 0.0 { (f as u32).min(self.dims[a] - 1) } else { 0 };
        }
        v
    }

    /// The range of voxels (inclusive) a box touches, clamped into the grid, or `None` if the
    /// box misses the grid.
    pub fn voxel_range(&self, b: &Aabb) -> Option<([u32; 3], [u32; 3])> {
        if b.is_empty() || !b.overlaps(&self.bounds) {
            return None;
        }
        Some((self.voxel_of(b.min), self.voxel_of(b.max)))
    }

    pub fn voxel_bounds(&self, v: [u32; 3]) -> Aabb {
        let mut mn = Vec3::ZERO;
        let mut mx = Vec3::ZERO;
        let m = self.bounds.min;
        let (lo, hi) = (&mut mn, &mut mx);
        *lo = Vec3::new(
            m.x + v[0] as f32 * self.cell.x,
            m.y + v[1] as f32 * self.cell.y,
            m.z + v[2] as f32 * self.cell.z,
        );
        *hi = Vec3::new(
            if v[0] + 1 == self.dims[0] { self.bounds.max.x } else { m.x + (v[0] + 1) as f32 * self.cell.x },
            if v[1] + 1 == self.dims[1] { self.bounds.max.y } else { m.y + (v[1] + 1) as f32 * self.cell.y },
            if v[2] + 1 == self.dims[2] { self.bounds.max.z } else { m.z + (v[2] + 1) as f32 * self.cell.z },
        );
        Aabb::new(mn, mx)
    }

    /// Starts a walk along the ray (clipped to the grid box and to `[ray.tmin, ray.tmax]`), or
    /// `None` if the ray misses the grid.
    #[inline]
    pub fn start(&self, ray: &Ray) -> Option<Dda> {
        let (t0, t1) = self.clip.intersect_ray(ray)?;
        let p = ray.at(t0);
        let v = self.voxel_of(p);
        let mut step = [0i8; 3];
        let mut t_next = [f32::INFINITY; 3];
        let mut t_delta = [f32::INFINITY; 3];
        for a in 0..3 {
            let d = ray.dir[a];
            if d > 0.0 {
                step[a] = 1;
                let edge = self.bounds.min[a] + (v[a] + 1) as f32 * self.cell[a];
                t_next[a] = (edge - ray.origin[a]) / d;
                t_delta[a] = self.cell[a] / d;
            } else if d < 0.0 {
                step[a] = -1;
                let edge = self.bounds.min[a] + v[a] as f32 * self.cell[a];
                t_next[a] = (edge - ray.origin[a]) / d;
                t_delta[a] = -self.cell[a] / d;
            }
        }
        Some(Dda { v, step, t_next, t_delta, t_enter: t0, t_end: t1, started: false })
    }

    /// Walks the voxels the ray passes through, in order, calling `visit(voxel_index, t_enter,
    /// t_exit)`; `visit` stops the walk with `Break` or continues it with `Continue(t_end)`,
    /// which may shorten the walk (a closer hit). Returns `Break` if `visit` stopped it.
    #[inline]
    pub fn traverse<F>(&self, ray: &Ray, mut visit: F) -> ControlFlow<()>
    where
        F: FnMut(usize, f32, f32) -> ControlFlow<(), f32>,
    {
        let Some(mut dda) = self.start(ray) else {
            return ControlFlow::Continue(());
        };
        while let Some(step) = dda.next(self) {
            match visit(self.index(step.voxel), step.t_enter, step.t_exit) {
                ControlFlow::Break(()) => return ControlFlow::Break(()),
                ControlFlow::Continue(t_end) => dda.shorten(t_end),
            }
        }
        ControlFlow::Continue(())
    }
}

/// One voxel of a walk: its coordinates and the ray interval inside it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DdaStep {
    pub voxel: [u32; 3],
    pub t_enter: f32,
    pub t_exit: f32,
}

/// The state of an Amanatides-Woo walk through a [`GridGeom`], as a value: the direct tracer
/// drives it in a loop, the deferred tracer keeps one per waiting ray. Both see the same voxels
/// with the same intervals, by construction.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Dda {
    v: [u32; 3],
    step: [i8; 3],
    t_next: [f32; 3],
    t_delta: [f32; 3],
    t_enter: f32,
    t_end: f32,
    started: bool,
}

impl Dda {
    /// The next voxel, or `None` when the walk has left the grid or passed `t_end`.
    #[inline]
    pub fn next(&mut self, grid: &GridGeom) -> Option<DdaStep> {
        if self.started {
            // Step out of the voxel returned last.
            let axis = self.axis();
            let t_exit = self.exit(axis);
            if t_exit >= self.t_end {
                return None;
            }
            let nv = self.v[axis] as i64 + self.step[axis] as i64;
            if nv < 0 || nv >= grid.dims[axis] as i64 {
                return None;
            }
            self.v[axis] = nv as u32;
            self.t_enter = t_exit;
            self.t_next[axis] += self.t_delta[axis];
        }
        self.started = true;
        let axis = self.axis();
        let t_exit = self.exit(axis);
        Some(DdaStep { voxel: self.v, t_enter: self.t_enter, t_exit })
    }

    /// The current voxel's exit: `t_next[axis]`, no later than `t_end`, no earlier than
    /// `t_enter`. None of them is NaN (the clip's slab test never takes a NaN bound, and
    /// `t_next` starts finite and grows by a positive `t_delta`, at most to +inf), so plain
    /// compares give `f32::min`/`max`'s values without their NaN handling (one `minss` each
    /// instead of four instructions).
    #[inline]
    fn exit(&self, axis: usize) -> f32 {
        let t = self.t_next[axis];
        let t = if t < self.t_end { t } else { self.t_end };
        if t > self.t_enter {
            t
        } else {
            self.t_enter
        }
    }

    /// Ends the walk at `t` if that is sooner than its current end.
    #[inline]
    pub fn shorten(&mut self, t: f32) {
        self.t_end = self.t_end.min(t);
    }

    /// The voxel returned last.
    pub fn voxel(&self) -> [u32; 3] {
        self.v
    }

    #[inline]
    fn axis(&self) -> usize {
        let t = &self.t_next;
        if t[0] < t[1] {
            if t[0] < t[2] {
                0
            } else {
                2
            }
        } else if t[1] < t[2] {
            1
        } else {
            2
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every voxel that a densely sampled ray passes through is visited, in order, once.
    #[test]
    fn dda_visits_the_sampled_voxels_in_order() {
        let g = GridGeom::new(Aabb::new(Vec3::new(-1.0, -2.0, 0.0), Vec3::new(3.0, 2.0, 1.0)), [4, 5, 3]);
        let mut seed = 7u64;
        let mut rnd = || {
            seed = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((seed >> 33) as f32) / (1u64 << 31) as f32
        };
        for _ in 0..500 {
            let o = Vec3::new(rnd() * 8.0 - 3.0, rnd() * 8.0 - 4.0, rnd() * 4.0 - 1.5);
            let d = Vec3::new(rnd() - 0.5, rnd() - 0.5, rnd() - 0.5);
            let ray = Ray::new(o, d);
            let mut visited = Vec::new();
            let _ = g.traverse(&ray, |i, t0, t1| {
                assert!(t1 >= t0);
                visited.push(i);
                ControlFlow::Continue(f32::INFINITY)
            });
            let mut uniq = visited.clone();
            uniq.sort();
            uniq.dedup();
            assert_eq!(uniq.len(), visited.len(), "a voxel was visited twice");
            if let Some((t0, t1)) = g.clip.intersect_ray(&ray) {
                let n = 2000;
                for s in 1..n {
                    let t = t0 + (t1 - t0) * s as f32 / n as f32;
                    let p = ray.at(t);
                    let vi = g.index(g.voxel_of(p));
                    // Points well inside a voxel (not within a hair of a face) must be covered.
                    let vb = g.voxel_bounds(g.voxel_of(p));
                    let inner = vb.expanded(-1e-3);
                    let strictly = p.x > inner.min.x
                        && p.x < inner.max.x
                        && p.y > inner.min.y
                        && p.y < inner.max.y
                        && p.z > inner.min.z
                        && p.z < inner.max.z;
                    if strictly {
                        assert!(visited.contains(&vi), "voxel {vi} at t={t} not visited");
                    }
                }
            } else {
                assert!(visited.is_empty());
            }
        }
    }

    #[test]
    fn rays_along_faces_and_inside() {
        let g = GridGeom::new(Aabb::new(Vec3::ZERO, Vec3::splat(4.0)), [4, 4, 4]);
        // Along the plane y = 1 (a voxel face), starting inside the grid.
        let ray = Ray::new(Vec3::new(0.5, 1.0, 0.5), Vec3::new(1.0, 0.0, 0.0));
        let mut v = Vec::new();
        let _ = g.traverse(&ray, |i, _, _| {
            v.push(i);
            ControlFlow::Continue(f32::INFINITY)
        });
        assert_eq!(v.len(), 4);
        // Stopping early.
        let mut n = 0;
        let r = g.traverse(&ray, |_, _, _| {
            n += 1;
            ControlFlow::Break(())
        });
        assert!(r.is_break() && n == 1);
        // Shortening the ray stops at the voxel holding the new end.
        let mut m = 0;
        let _ = g.traverse(&ray, |_, _, _| {
            m += 1;
            ControlFlow::Continue(1.0)
        });
        assert_eq!(m, 2);
    }
}
