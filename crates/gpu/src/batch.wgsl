// The batch kernel of the co-processor protocol (docs/coprocessor-protocol.md), one invocation
// per ray: the ray's batch comes from `ray_batch`, its triangles from the task buffer itself
// (version 1) or from the triangles the GPU holds (version 2: `held`, every held mesh one after
// another, mesh m from float `held_base[m]`). The constants (HEADER_WORDS, BATCH_*, RAY_*, ...)
// come from the prelude generated from the Rust definitions (coray_gpu::layout), the triangle
// test from mt.wgsl.

// coray_gpu::layout::BatchParams (checked by a test).
struct BatchParams {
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
@group(0) @binding(3) var<uniform> params: BatchParams;
@group(0) @binding(4) var<storage, read> held: array<f32>;
@group(0) @binding(5) var<storage, read> held_base: array<u32>;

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

// Vertex k (0, 1, 2) of the triangle whose floats start at t0.
fn vertex(t0: u32, k: u32) -> vec3<f32> {
    return vec3<f32>(tri(t0 + 3u * k), tri(t0 + 3u * k + 1u), tri(t0 + 3u * k + 2u));
}

@compute @workgroup_size(WORKGROUP)
fn main(@builtin(global_invocation_id) gid: vec3<u32>) {
    let i = gid.x + gid.y * params.row_stride;
    if (i >= params.total_rays) {
        return;
    }
    let b = ray_batch[i];
    let c = HEADER_WORDS + BATCH_WORDS * b;
    let ray_off = task[c + BATCH_RAY_OFFSET];
    // Version 2: the triangle offset is the first triangle in the held mesh BATCH_MESH.
    var tri_off = task[c + BATCH_TRI_OFFSET];
    if (params.held == 1u) {
        tri_off = held_base[task[c + BATCH_MESH]] + TRI_WORDS * tri_off;
    }
    let tri_count = task[c + BATCH_TRI_COUNT];
    let k = i - task[c + BATCH_RESULT_OFFSET];
    let rb = params.rays_per_bundle;
    // Field j of the ray is word j * rb of its place in the bundle.
    let base = ray_off + (k / rb) * rb * RAY_WORDS + (k % rb);
    let o = vec3<f32>(f(base + RAY_ORIGIN * rb), f(base + (RAY_ORIGIN + 1u) * rb), f(base + (RAY_ORIGIN + 2u) * rb));
    let d = vec3<f32>(f(base + RAY_DIR * rb), f(base + (RAY_DIR + 1u) * rb), f(base + (RAY_DIR + 2u) * rb));
    let tmin = f(base + RAY_TMIN * rb);
    var tmax = f(base + RAY_TMAX * rb);
    var best = vec4<u32>(bitcast<u32>(0x7f800000u), 0u, 0u, MISS);
    let any = params.program == PROGRAM_ANY_HIT;
    for (var j = 0u; j < tri_count; j = j + 1u) {
        let t0 = tri_off + TRI_WORDS * j;
        let h = intersect_triangle(o, d, vertex(t0, 0u), vertex(t0, 1u), vertex(t0, 2u));
        if (!h.hit) {
            continue;
        }
        // On equal t the lower triangle index wins.
        let first = best.w == MISS;
        if (h.t >= tmin && h.t <= tmax && (first || h.t < tmax)) {
            best = vec4<u32>(bitcast<u32>(h.t), bitcast<u32>(h.u), bitcast<u32>(h.v), j);
            tmax = h.t;
            if (any) {
                break;
            }
        }
    }
    results[i] = best;
}
