// Moller-Trumbore (Moller and Trumbore 1997), the one triangle test of both kernels, in the
// same order of operations as coray_geom::intersect_triangle. WGSL does not promise a correctly
// rounded division, so results agree with the CPU's within a tolerance.

// Where a ray's line meets a triangle: `hit` is false where it misses (or the determinant is
// zero, infinite or NaN); `t`, `u`, `v` otherwise.
struct TriHit { t: f32, u: f32, v: f32, hit: bool }

// The ray (o, d) against the triangle (a, b, c), its barycentrics within EDGE_EPS of the
// triangle; the ray's interval is the caller's to check.
fn intersect_triangle(o: vec3<f32>, d: vec3<f32>, a: vec3<f32>, b: vec3<f32>, c: vec3<f32>) -> TriHit {
    var h: TriHit;
    h.hit = false;
    let e1 = b - a;
    let e2 = c - a;
    let p = vec3<f32>(d.y * e2.z - d.z * e2.y, d.z * e2.x - d.x * e2.z, d.x * e2.y - d.y * e2.x);
    let det = (e1.x * p.x + e1.y * p.y) + e1.z * p.z;
    let adet = abs(det);
    // Rejects zero, infinite and NaN determinants (NaN fails both comparisons).
    if (!(adet > 0.0 && adet <= 3.4028235e38)) {
        return h;
    }
    let inv = 1.0 / det;
    let s = o - a;
    let u = ((s.x * p.x + s.y * p.y) + s.z * p.z) * inv;
    if (!(u >= -EDGE_EPS && u <= 1.0 + EDGE_EPS)) {
        return h;
    }
    let q = vec3<f32>(s.y * e1.z - s.z * e1.y, s.z * e1.x - s.x * e1.z, s.x * e1.y - s.y * e1.x);
    let v = ((d.x * q.x + d.y * q.y) + d.z * q.z) * inv;
    if (!(v >= -EDGE_EPS && u + v <= 1.0 + EDGE_EPS)) {
        return h;
    }
    h.t = ((e2.x * q.x + e2.y * q.y) + e2.z * q.z) * inv;
    h.u = u;
    h.v = v;
    h.hit = true;
    return h;
}
