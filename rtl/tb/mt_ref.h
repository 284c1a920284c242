// The scalar Moller-Trumbore of coray_geom::intersect_triangle, operation for operation
// (compile with -ffp-contract=off so that no multiply-add is fused).
#pragma once
#include <cmath>

struct MtHit { bool hit; float t, u, v; };

static inline MtHit mt_ref(const float* ray /* o, d, tmin, tmax */, const float* tri /* v0, v1, v2 */) {
    const float EPS = 1e-6f;
    float e1[3] = {tri[3] - tri[0], tri[4] - tri[1], tri[5] - tri[2]};
    float e2[3] = {tri[6] - tri[0], tri[7] - tri[1], tri[8] - tri[2]};
    const float* d = ray + 3;
    float p[3] = {d[1] * e2[2] - d[2] * e2[1], d[2] * e2[0] - d[0] * e2[2], d[0] * e2[1] - d[1] * e2[0]};
    float det = e1[0] * p[0] + e1[1] * p[1] + e1[2] * p[2];
    MtHit miss{false, 0, 0, 0};
    if (!(det != 0.0f) || !std::isfinite(det)) return miss;
    float inv = 1.0f / det;
    float s[3] = {ray[0] - tri[0], ray[1] - tri[1], ray[2] - tri[2]};
    float u = (s[0] * p[0] + s[1] * p[1] + s[2] * p[2]) * inv;
    if (!(u >= -EPS && u <= 1.0f + EPS)) return miss;
    float q[3] = {s[1] * e1[2] - s[2] * e1[1], s[2] * e1[0] - s[0] * e1[2], s[0] * e1[1] - s[1] * e1[0]};
    float v = (d[0] * q[0] + d[1] * q[1] + d[2] * q[2]) * inv;
    if (!(v >= -EPS && u + v <= 1.0f + EPS)) return miss;
    float t = (e2[0] * q[0] + e2[1] * q[1] + e2[2] * q[2]) * inv;
    if (t >= ray[6] && t <= ray[7]) return MtHit{true, t, u, v};
    return miss;
}
