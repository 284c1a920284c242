// The batch kernel of the co-processor protocol (docs/coprocessor-protocol.md), one invocation
// per ray: the ray's batch comes from `ray_batch`, its triangles from the task buffer itself
// (version 1) or from the triangles the GPU holds (version 2: `held`, every held mesh one after
// another, mesh m from float `held_base[m]`).
// Moller-Trumbore in the same order of operations as coray_geom::intersect_triangle; WGSL does
// not promise a correctly rounded division, so results agree with the CPU within a tolerance.

struct Params {
    total_rays: u32,
    program: u32,
    rays_per_bundle: u32,
    row_stride: u32,
    // 1: the task's triangles are held (version 2).
    held: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

@group(0) @binding(0) var<storage, read> task: array<u32>;
@group(0) @binding(1) var<storage, read> ray_batch: array<u32>;
@group(0) @binding(2) var<storage, read_write> results: array<vec4<u32>>;
@group(0) @binding(3) var<uniform> params: Params;
@group(0) @binding(4) var<storage, read> held: array<f32>;
@group(0) @binding(5) var<storage, read> held_base: array<u32>;

const EDGE_EPS: f32 = 1e-6;
const HEADER_WORDS: u32 = 8u;
const BATCH_WORDS: u32 = 8u;
const MISS: u32 = 0xffffffffu;

fn f(i: u32) -> f32 {
    return bitcast<f32>(task[i]);
}

// Float i of the batch's triangles: from the task or from the held ones (a uniform branch).
fn tri(i: u32) -> f32 {
    if (params.held == 1u) {
        return held[i];
    }
    return f(i);
}

@compute @workgroup_size(64)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row_stride;
    if (i >= params.total_rays) {
        return;
    }
    let b = ray_batch[i];
    let c = HEADER_WORDS + BATCH_WORDS * b;
    let ray_off = task[c];
    // Version 2: word 3 is the first triangle in held mesh task[c + 7].
    var tri_off = task[c + 3u];
    if (params.held == 1u) {
        tri_off = held_base[task[c + 7u]] + 9u * tri_off;
    }
    let tri_count = task[c + 4u];
    let k = i - task[c + 6u];
    let rb = params.rays_per_bundle;
    let base = ray_off + (k / rb) * rb * 8u + (k % rb);
    let o = vec3<f32>(f(base), f(base + rb), f(base + 2u * rb));
    let d = vec3<f32>(f(base + 3u * rb), f(base + 4u * rb), f(base + 5u * rb));
    let tmin = f(base + 6u * rb);
    var tmax = f(base + 7u * rb);
    var best = vec4<u32>(bitcast<u32>(0x7f800000u), 0u, 0u, MISS);
    let any = params.program == 1u;
    for (var j = 0u; j < tri_count; j = j + 1u) {
        let t0 = tri_off + 9u * j;
        let a = vec3<f32>(tri(t0), tri(t0 + 1u), tri(t0 + 2u));
        let e1 = vec3<f32>(tri(t0 + 3u), tri(t0 + 4u), tri(t0 + 5u)) - a;
        let e2 = vec3<f32>(tri(t0 + 6u), tri(t0 + 7u), tri(t0 + 8u)) - a;
        let p = vec3<f32>(d.y * e2.z - d.z * e2.y, d.z * e2.x - d.x * e2.z, d.x * e2.y - d.y * e2.x);
        let det = (e1.x * p.x + e1.y * p.y) + e1.z * p.z;
        let adet = abs(det);
        // Rejects zero, infinite and NaN determinants (NaN fails both comparisons).
        if (!(adet > 0.0 && adet <= 3.4028235e38)) {
            continue;
        }
        let inv = 1.0 / det;
        let s = o - a;
        let u = ((s.x * p.x + s.y * p.y) + s.z * p.z) * inv;
        if (!(u >= -EDGE_EPS && u <= 1.0 + EDGE_EPS)) {
            continue;
        }
        let q = vec3<f32>(s.y * e1.z - s.z * e1.y, s.z * e1.x - s.x * e1.z, s.x * e1.y - s.y * e1.x);
        let v = ((d.x * q.x + d.y * q.y) + d.z * q.z) * inv;
        if (!(v >= -EDGE_EPS && u + v <= 1.0 + EDGE_EPS)) {
            continue;
        }
        let t = ((e2.x * q.x + e2.y * q.y) + e2.z * q.z) * inv;
        let first = best.w == MISS;
        if (t >= tmin && t <= tmax && (first || t < tmax)) {
            best = vec4<u32>(bitcast<u32>(t), bitcast<u32>(u), bitcast<u32>(v), j);
            tmax = t;
            if (any) {
                break;
            }
        }
    }
    results[i] = best;
}
