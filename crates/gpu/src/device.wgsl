// Device mode: the whole two-tier walk on the GPU. Primary rays are generated here from the
// camera (no ray crosses the bus); shadow rays come from the host (which shades) and get the
// any-hit program. The walk mirrors coray_accel's Dda and Scene::trace_inner step for step;
// results match the CPU within the tolerance of f32 arithmetic on the device.

// The host-visible structs are coray_gpu::layout's, member for member (checked by a test).
struct GpuGrid {
    bmin: vec4<f32>,      // xyz: the grid box's minimum (for voxel coordinates)
    cmin: vec4<f32>,      // xyz: the clip box's minimum
    cmax: vec4<f32>,      // xyz: the clip box's maximum
    cell: vec4<f32>,      // xyz: the cell size
    inv_cell: vec4<f32>,  // xyz: 1 / cell size
    dims: vec4<u32>,      // xyz: resolution; w: first cell (meshes) or unused
    base: vec4<u32>,      // x: first stored triangle (meshes)
}

struct GpuInstance {
    m0: vec4<f32>,        // object_from_world rows
    m1: vec4<f32>,
    m2: vec4<f32>,
    wmin: vec4<f32>,      // xyz world box min; w: mesh index (bitcast)
    wmax: vec4<f32>,
    rlo: vec4<u32>,       // xyz: scene voxel range low; w: 1 if the instance is in the grid
    rhi: vec4<u32>,
}

struct GpuCamera {
    world_from_camera: array<vec4<f32>, 3>,  // rows
    tan_half: f32,
    aspect: f32,
    near: f32,
    pad0: f32,
    width: u32,
    height: u32,
    samples_per_side: u32,
    pad1: u32,
}

struct DeviceParams {
    camera: GpuCamera,
    rays: u32,            // rays in this dispatch
    row_stride: u32,
    first_sample: u32,    // the image sample of this dispatch's first primary ray
    pad0: u32,
}

struct GpuRay { origin: vec3<f32>, tmin: f32, dir: vec3<f32>, tmax: f32 }

struct GpuHit { t: f32, u: f32, v: f32, instance: u32, stored: u32, prim: u32, pad0: u32, pad1: u32 }

@group(0) @binding(0) var<storage, read> grids: array<GpuGrid>;          // [0] scene, [1 + m] mesh m
@group(0) @binding(1) var<storage, read> instances: array<GpuInstance>;
@group(0) @binding(2) var<storage, read> scene_cells: array<u32>;    // offsets (V + 1), then items
@group(0) @binding(3) var<storage, read> mesh_cells: array<vec2<u32>>;
@group(0) @binding(4) var<storage, read> tris: array<f32>;           // 9 per stored triangle
@group(0) @binding(5) var<storage, read> prims: array<u32>;
@group(0) @binding(6) var<storage, read> in_rays: array<GpuRay>;
@group(0) @binding(7) var<storage, read_write> out: array<GpuHit>;
@group(0) @binding(8) var<uniform> params: DeviceParams;

const INF_BITS: u32 = 0x7f800000u;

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

fn dda_start(g: GpuGrid, r: Ray) -> Dda {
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
fn dda_next(s: ptr<function, Dda>, g: GpuGrid) -> f32 {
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

fn vindex(g: GpuGrid, v: vec3<i32>) -> u32 {
    return u32(v.x) + g.dims.x * (u32(v.y) + g.dims.y * u32(v.z));
}

struct Best { t: f32, u: f32, v: f32, inst: u32, stored: u32, prim: u32 }

fn mt(r: Ray, k: u32) -> vec3<f32> {
    // x: t, y: u, z: v; t = -inf if no hit within the ray's interval
    let b = TRI_WORDS * k;
    let h = intersect_triangle(
        r.o,
        r.d,
        vec3<f32>(tris[b], tris[b + 1u], tris[b + 2u]),
        vec3<f32>(tris[b + 3u], tris[b + 4u], tris[b + 5u]),
        vec3<f32>(tris[b + 6u], tris[b + 7u], tris[b + 8u]));
    if (h.hit && h.t >= r.tmin && h.t <= r.tmax) { return vec3<f32>(h.t, h.u, h.v); }
    return vec3<f32>(-inf(), 0.0, 0.0);
}

fn precedes(t: f32, inst: u32, prim: u32, b: Best) -> bool {
    if (b.inst == MISS) { return true; }
    if (t != b.t) { return t < b.t; }
    if (inst != b.inst) { return inst < b.inst; }
    return prim < b.prim;
}

fn trace(world: Ray, any: bool) -> Best {
    var best: Best;
    best.inst = MISS;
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
    out[i] = GpuHit(b.t, b.u, b.v, b.inst, b.stored, b.prim, 0u, 0u);
}

@compute @workgroup_size(WORKGROUP)
fn primary(@builtin(global_invocation_id) gid: vec3<u32>) {
    let local = gid.x + gid.y * params.row_stride;
    if (local >= params.rays) { return; }
    let cam = params.camera;
    let i = params.first_sample + local;
    let n = cam.samples_per_side;
    let sx = i % n;
    let sy = (i / n) % n;
    let px = (i / (n * n)) % cam.width;
    let py = i / (n * n * cam.width);
    let nf = f32(n);
    let fx = (f32(px) + (f32(sx) + 0.5) / nf) / f32(cam.width);
    let fy = (f32(py) + (f32(sy) + 0.5) / nf) / f32(cam.height);
    let th = cam.tan_half;
    let dc = vec3<f32>((2.0 * fx - 1.0) * th * cam.aspect, (1.0 - 2.0 * fy) * th, -1.0);
    let m = cam.world_from_camera;
    var r: Ray;
    r.o = vec3<f32>(m[0].w, m[1].w, m[2].w);
    r.d = vec3<f32>(
        (m[0].x * dc.x + m[0].y * dc.y) + m[0].z * dc.z,
        (m[1].x * dc.x + m[1].y * dc.y) + m[1].z * dc.z,
        (m[2].x * dc.x + m[2].y * dc.y) + m[2].z * dc.z);
    r.tmin = cam.near;
    r.tmax = inf();
    write(local, trace(r, false));
}

@compute @workgroup_size(WORKGROUP)
fn shadow(@builtin(global_invocation_id) gid: vec3<u32>) {
    let local = gid.x + gid.y * params.row_stride;
    if (local >= params.rays) { return; }
    let a = in_rays[local];
    var r: Ray;
    r.o = a.origin; r.tmin = a.tmin; r.d = a.dir; r.tmax = a.tmax;
    write(local, trace(r, true));
}
