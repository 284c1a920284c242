// Device mode: the whole two-tier walk on the GPU. Primary rays are generated here from the
// camera (no ray crosses the bus); shadow rays come from the host (which shades) and get the
// any-hit program. The walk mirrors coray_accel's Dda and Scene::trace_inner step for step;
// results match the CPU within the tolerance of f32 arithmetic on the device.

struct Grid {
    bmin: vec4<f32>,      // xyz: the grid box's minimum (for voxel coordinates)
    cmin: vec4<f32>,      // xyz: the clip box's minimum
    cmax: vec4<f32>,      // xyz: the clip box's maximum
    cell: vec4<f32>,      // xyz: the cell size
    inv_cell: vec4<f32>,  // xyz: 1 / cell size
    dims: vec4<u32>,      // xyz: resolution; w: first cell (meshes) or unused
    base: vec4<u32>,      // x: first stored triangle (meshes); y: first triangle id
}

struct Instance {
    m0: vec4<f32>,        // object_from_world rows
    m1: vec4<f32>,
    m2: vec4<f32>,
    wmin: vec4<f32>,      // xyz world box min; w: mesh index (bitcast)
    wmax: vec4<f32>,
    rlo: vec4<u32>,       // xyz: scene voxel range low; w: 1 if the instance is in the grid
    rhi: vec4<u32>,
}

struct Params {
    cam0: vec4<f32>,      // world_from_camera rows
    cam1: vec4<f32>,
    cam2: vec4<f32>,
    view: vec4<f32>,      // tan_half, aspect, near, unused
    size: vec4<u32>,      // width, height, samples per side, first sample of this dispatch
    count: vec4<u32>,     // rays in this dispatch, row stride, instances, unused
}

@group(0) @binding(0) var<storage, read> grids: array<Grid>;          // [0] scene, [1 + m] mesh m
@group(0) @binding(1) var<storage, read> instances: array<Instance>;
@group(0) @binding(2) var<storage, read> scene_cells: array<u32>;    // offsets (V + 1), then items
@group(0) @binding(3) var<storage, read> mesh_cells: array<vec2<u32>>;
@group(0) @binding(4) var<storage, read> tris: array<f32>;           // 9 per stored triangle
@group(0) @binding(5) var<storage, read> prims: array<u32>;
@group(0) @binding(6) var<storage, read> in_rays: array<vec4<f32>>;  // origin+tmin, dir+tmax
@group(0) @binding(7) var<storage, read_write> out: array<vec4<u32>>;
@group(0) @binding(8) var<uniform> params: Params;

const EDGE_EPS: f32 = 1e-6;
const INF_BITS: u32 = 0x7f800000u;
const NONE: u32 = 0xffffffffu;

struct Ray { o: vec3<f32>, d: vec3<f32>, tmin: f32, tmax: f32 }

struct Dda {
    v: vec3<i32>,
    step: vec3<i32>,
    t_next: vec3<f32>,
    t_delta: vec3<f32>,
    t_enter: f32,
    t_end: f32,
    started: bool,
    ok: bool,
}

fn inf() -> f32 { return bitcast<f32>(INF_BITS); }

fn slab(bmin: vec3<f32>, bmax: vec3<f32>, r: Ray) -> vec3<f32> {
    // x: t0, y: t1, z: 1 if hit
    var t0 = r.tmin;
    var t1 = r.tmax;
    for (var a = 0; a < 3; a = a + 1) {
        let o = r.o[a];
        let d = r.d[a];
        if (d == 0.0) {
            if (o < bmin[a] || o > bmax[a]) { return vec3<f32>(0.0, 0.0, 0.0); }
            continue;
        }
        let inv = 1.0 / d;
        var tn = (bmin[a] - o) * inv;
        var tf = (bmax[a] - o) * inv;
        if (tn > tf) { let x = tn; tn = tf; tf = x; }
        if (tn > t0) { t0 = tn; }
        if (tf < t1) { t1 = tf; }
        if (t0 > t1) { return vec3<f32>(0.0, 0.0, 0.0); }
    }
    return vec3<f32>(t0, t1, 1.0);
}

fn dda_start(g: Grid, r: Ray) -> Dda {
    var s: Dda;
    s.ok = false;
    let c = slab(g.cmin.xyz, g.cmax.xyz, r);
    if (c.z == 0.0) { return s; }
    let p = r.o + r.d * c.x;
    for (var a = 0; a < 3; a = a + 1) {
        let f = floor((p[a] - g.bmin[a]) * g.inv_cell[a]);
        var vi = 0i;
        if (f >= 0.0) { vi = min(i32(f), i32(g.dims[a]) - 1); }
        s.v[a] = vi;
        s.t_next[a] = inf();
        s.t_delta[a] = inf();
        s.step[a] = 0;
        let d = r.d[a];
        if (d > 0.0) {
            s.step[a] = 1;
            let edge = g.bmin[a] + f32(vi + 1) * g.cell[a];
            s.t_next[a] = (edge - r.o[a]) / d;
            s.t_delta[a] = g.cell[a] / d;
        } else if (d < 0.0) {
            s.step[a] = -1;
            let edge = g.bmin[a] + f32(vi) * g.cell[a];
            s.t_next[a] = (edge - r.o[a]) / d;
            s.t_delta[a] = -g.cell[a] / d;
        }
    }
    s.t_enter = c.x;
    s.t_end = c.y;
    s.started = false;
    s.ok = true;
    return s;
}

fn dda_axis(s: Dda) -> i32 {
    let t = s.t_next;
    if (t.x < t.y) {
        if (t.x < t.z) { return 0; }
        return 2;
    }
    if (t.y < t.z) { return 1; }
    return 2;
}

// Advances; returns the exit t of the new current voxel, or -1 when the walk is over.
fn dda_next(s: ptr<function, Dda>, g: Grid) -> f32 {
    if ((*s).started) {
        let a = dda_axis(*s);
        let t_exit = max(min((*s).t_next[a], (*s).t_end), (*s).t_enter);
        if (t_exit >= (*s).t_end) { return -1.0; }
        let nv = (*s).v[a] + (*s).step[a];
        if (nv < 0 || nv >= i32(g.dims[a])) { return -1.0; }
        (*s).v[a] = nv;
        (*s).t_enter = t_exit;
        (*s).t_next[a] = (*s).t_next[a] + (*s).t_delta[a];
    }
    (*s).started = true;
    let a = dda_axis(*s);
    return max(min((*s).t_next[a], (*s).t_end), (*s).t_enter);
}

fn vindex(g: Grid, v: vec3<i32>) -> u32 {
    return u32(v.x) + g.dims.x * (u32(v.y) + g.dims.y * u32(v.z));
}

struct Best { t: f32, u: f32, v: f32, inst: u32, stored: u32, prim: u32 }

fn mt(r: Ray, k: u32) -> vec3<f32> {
    // x: t, y: u, z: v; t = -inf if no hit
    let b = 9u * k;
    let a = vec3<f32>(tris[b], tris[b + 1u], tris[b + 2u]);
    let e1 = vec3<f32>(tris[b + 3u], tris[b + 4u], tris[b + 5u]) - a;
    let e2 = vec3<f32>(tris[b + 6u], tris[b + 7u], tris[b + 8u]) - a;
    let d = r.d;
    let p = vec3<f32>(d.y * e2.z - d.z * e2.y, d.z * e2.x - d.x * e2.z, d.x * e2.y - d.y * e2.x);
    let det = (e1.x * p.x + e1.y * p.y) + e1.z * p.z;
    let adet = abs(det);
    let miss = vec3<f32>(-inf(), 0.0, 0.0);
    if (!(adet > 0.0 && adet <= 3.4028235e38)) { return miss; }
    let inv = 1.0 / det;
    let s = r.o - a;
    let u = ((s.x * p.x + s.y * p.y) + s.z * p.z) * inv;
    if (!(u >= -EDGE_EPS && u <= 1.0 + EDGE_EPS)) { return miss; }
    let q = vec3<f32>(s.y * e1.z - s.z * e1.y, s.z * e1.x - s.x * e1.z, s.x * e1.y - s.y * e1.x);
    let v = ((d.x * q.x + d.y * q.y) + d.z * q.z) * inv;
    if (!(v >= -EDGE_EPS && u + v <= 1.0 + EDGE_EPS)) { return miss; }
    let t = ((e2.x * q.x + e2.y * q.y) + e2.z * q.z) * inv;
    if (t >= r.tmin && t <= r.tmax) { return vec3<f32>(t, u, v); }
    return miss;
}

fn precedes(t: f32, inst: u32, prim: u32, b: Best) -> bool {
    if (b.inst == NONE) { return true; }
    if (t != b.t) { return t < b.t; }
    if (inst != b.inst) { return inst < b.inst; }
    return prim < b.prim;
}

fn trace(world: Ray, any: bool) -> Best {
    var best: Best;
    best.inst = NONE;
    best.t = inf();
    var tmax = world.tmax;
    let sg = grids[0];
    var sd = dda_start(sg, world);
    if (!sd.ok) { return best; }
    var has_prev = false;
    var prev = vec3<i32>(0, 0, 0);
    loop {
        let s_exit = dda_next(&sd, sg);
        if (s_exit < 0.0) { break; }
        let svi = vindex(sg, sd.v);
        let a = scene_cells[svi];
        let b = scene_cells[svi + 1u];
        for (var it = a; it < b; it = it + 1u) {
            let ii = scene_cells[it];
            let inst = instances[ii];
            if (has_prev && all(prev >= vec3<i32>(inst.rlo.xyz)) && all(prev <= vec3<i32>(inst.rhi.xyz))) { continue; }
            var wr = world;
            wr.tmax = tmax;
            if (slab(inst.wmin.xyz, inst.wmax.xyz, wr).z == 0.0) { continue; }
            var mr: Ray;
            mr.o = vec3<f32>(
                ((inst.m0.x * wr.o.x + inst.m0.y * wr.o.y) + inst.m0.z * wr.o.z) + inst.m0.w,
                ((inst.m1.x * wr.o.x + inst.m1.y * wr.o.y) + inst.m1.z * wr.o.z) + inst.m1.w,
                ((inst.m2.x * wr.o.x + inst.m2.y * wr.o.y) + inst.m2.z * wr.o.z) + inst.m2.w);
            mr.d = vec3<f32>(
                (inst.m0.x * wr.d.x + inst.m0.y * wr.d.y) + inst.m0.z * wr.d.z,
                (inst.m1.x * wr.d.x + inst.m1.y * wr.d.y) + inst.m1.z * wr.d.z,
                (inst.m2.x * wr.d.x + inst.m2.y * wr.d.y) + inst.m2.z * wr.d.z);
            mr.tmin = wr.tmin;
            mr.tmax = tmax;
            let mesh = bitcast<u32>(inst.wmin.w);
            let mg = grids[1u + mesh];
            var md = dda_start(mg, mr);
            if (!md.ok) { continue; }
            loop {
                let m_exit = dda_next(&md, mg);
                if (m_exit < 0.0) { break; }
                let cell = mesh_cells[mg.dims.w + vindex(mg, md.v)];
                let first = mg.base.x + cell.x / 3u;
                let n = cell.y / 3u;
                for (var k = first; k < first + n; k = k + 1u) {
                    mr.tmax = tmax;
                    let h = mt(mr, k);
                    if (h.x == -inf()) { continue; }
                    let prim = prims[k];
                    if (any) {
                        best.t = h.x; best.u = h.y; best.v = h.z; best.inst = ii; best.stored = k - mg.base.x; best.prim = prim;
                        return best;
                    }
                    if (precedes(h.x, ii, prim, best)) {
                        best.t = h.x; best.u = h.y; best.v = h.z; best.inst = ii; best.stored = k - mg.base.x; best.prim = prim;
                        tmax = h.x;
                    }
                }
                if (tmax <= m_exit) { break; }
                md.t_end = min(md.t_end, tmax);
            }
        }
        if (tmax <= s_exit) { break; }
        sd.t_end = min(sd.t_end, tmax);
        has_prev = true;
        prev = sd.v;
    }
    return best;
}

fn write(i: u32, b: Best) {
    out[2u * i] = vec4<u32>(bitcast<u32>(b.t), bitcast<u32>(b.u), bitcast<u32>(b.v), b.inst);
    out[2u * i + 1u] = vec4<u32>(b.stored, b.prim, 0u, 0u);
}

@compute @workgroup_size(64)
fn primary(@builtin(global_invocation_id) gid: vec3<u32>) {
    let local = gid.x + gid.y * params.count.y;
    if (local >= params.count.x) { return; }
    let i = params.size.w + local;
    let n = params.size.z;
    let sx = i % n;
    let sy = (i / n) % n;
    let px = (i / (n * n)) % params.size.x;
    let py = i / (n * n * params.size.x);
    let nf = f32(n);
    let fx = (f32(px) + (f32(sx) + 0.5) / nf) / f32(params.size.x);
    let fy = (f32(py) + (f32(sy) + 0.5) / nf) / f32(params.size.y);
    let th = params.view.x;
    let dc = vec3<f32>((2.0 * fx - 1.0) * th * params.view.y, (1.0 - 2.0 * fy) * th, -1.0);
    var r: Ray;
    r.o = vec3<f32>(params.cam0.w, params.cam1.w, params.cam2.w);
    r.d = vec3<f32>(
        (params.cam0.x * dc.x + params.cam0.y * dc.y) + params.cam0.z * dc.z,
        (params.cam1.x * dc.x + params.cam1.y * dc.y) + params.cam1.z * dc.z,
        (params.cam2.x * dc.x + params.cam2.y * dc.y) + params.cam2.z * dc.z);
    r.tmin = params.view.z;
    r.tmax = inf();
    write(local, trace(r, false));
}

@compute @workgroup_size(64)
fn shadow(@builtin(global_invocation_id) gid: vec3<u32>) {
    let local = gid.x + gid.y * params.count.y;
    if (local >= params.count.x) { return; }
    let a = in_rays[2u * local];
    let b = in_rays[2u * local + 1u];
    var r: Ray;
    r.o = a.xyz; r.tmin = a.w; r.d = b.xyz; r.tmax = b.w;
    write(local, trace(r, true));
}
