/*
 * embree_bench: traces the rays of a coray .npy file with Embree 3 (Debian's libembree-dev),
 * the way Embree's C users run it at its best, and compares the answers with coray's.
 *
 *   embree_bench SCENE.flat RAYS.npy --mode closest|occluded [--threads N] [--runs R]
 *                [--quality low|medium|high] [--ref-tuv T.npy --ref-ids I.npy | --ref-occ O.npy]
 *
 * SCENE.flat is written by `coray export` (docs/formats.md): each mesh becomes a triangle
 * geometry in its own scene, each instance an instance geometry in the top scene (two-level
 * instancing, as coray traces it). Rays are (N, 8) float32 rows: origin, tmin, direction, tmax.
 *
 * Each of three ways of calling Embree is timed over R runs (median): rtcIntersect1 /
 * rtcOccluded1 per ray, rtcIntersect16 / rtcOccluded16 on packets of 16 consecutive rays, and
 * rtcIntersect1M / rtcOccluded1M on streams of 256 rays, the last two with the coherent
 * context flag. Work is spread over N threads in chunks of 4096 rays, like `coray trace`.
 * Prints one JSON object: build seconds, peak resident memory, rays per second per way and the
 * best, and, given coray's answers, how many rays agree on hit or miss, on the instance and
 * triangle hit, and the largest relative difference in t.
 */
#include <embree3/rtcore.h>
#include <math.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <time.h>

#define CHUNK 4096
#define STREAM 256

static void die(const char *what, const char *detail) {
    fprintf(stderr, "embree_bench: %s%s%s\n", what, detail ? ": " : "", detail ? detail : "");
    exit(1);
}

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static void *read_file(const char *path, size_t *len) {
    FILE *f = fopen(path, "rb");
    if (!f) die("cannot open", path);
    fseek(f, 0, SEEK_END);
    long n = ftell(f);
    fseek(f, 0, SEEK_SET);
    void *buf = malloc(n > 0 ? n : 1);
    if (!buf || fread(buf, 1, n, f) != (size_t)n) die("cannot read", path);
    fclose(f);
    *len = n;
    return buf;
}

/* A .npy file's data: checks the magic and skips the header; returns the payload. */
static void *npy_data(const char *path, size_t *payload_len, void **owner) {
    size_t len;
    unsigned char *b = read_file(path, &len);
    if (len < 10 || memcmp(b, "\x93NUMPY", 6) != 0) die("not a .npy file", path);
    size_t hl = b[8] | (b[9] << 8), off = 10 + hl;
    if (b[6] >= 2) {
        hl = b[8] | (b[9] << 8) | (b[10] << 16) | ((size_t)b[11] << 24);
        off = 12 + hl;
    }
    if (off > len) die("truncated .npy header", path);
    *owner = b;
    *payload_len = len - off;
    return b + off;
}

typedef struct {
    RTCScene scene;
    const float *rays;
    size_t n;
    int mode; /* 0: single, 1: packets of 16, 2: streams */
    int occluded;
    float *out_t;      /* closest: t (inf on a miss) */
    uint32_t *out_ids; /* closest: instance, geometry-local triangle */
    uint8_t *out_occ;  /* occluded: 1 if blocked */
    atomic_size_t next;
} Job;

static void fill_ray(struct RTCRay *r, const float *row) {
    r->org_x = row[0]; r->org_y = row[1]; r->org_z = row[2]; r->tnear = row[3];
    r->dir_x = row[4]; r->dir_y = row[5]; r->dir_z = row[6]; r->tfar = row[7];
    r->time = 0; r->mask = 0xFFFFFFFF; r->id = 0; r->flags = 0;
}

static void store_hit(Job *j, size_t i, const struct RTCRayHit *rh) {
    if (rh->hit.geomID == RTC_INVALID_GEOMETRY_ID) {
        j->out_t[i] = INFINITY;
        j->out_ids[2 * i] = j->out_ids[2 * i + 1] = UINT32_MAX;
    } else {
        j->out_t[i] = rh->ray.tfar;
        j->out_ids[2 * i] = rh->hit.instID[0];
        j->out_ids[2 * i + 1] = rh->hit.primID;
    }
}

static void trace_chunk(Job *j, size_t a, size_t b) {
    struct RTCIntersectContext ctx;
    rtcInitIntersectContext(&ctx);
    if (j->mode != 0) ctx.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
    if (j->mode == 0) {
        for (size_t i = a; i < b; i++) {
            if (j->occluded) {
                struct RTCRay r;
                fill_ray(&r, j->rays + 8 * i);
                rtcOccluded1(j->scene, &ctx, &r);
                j->out_occ[i] = r.tfar < 0;
            } else {
                struct RTCRayHit rh;
                fill_ray(&rh.ray, j->rays + 8 * i);
                rh.hit.geomID = rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
                rtcIntersect1(j->scene, &ctx, &rh);
                store_hit(j, i, &rh);
            }
        }
    } else if (j->mode == 1) {
        for (size_t p = a; p < b; p += 16) {
            size_t m = b - p < 16 ? b - p : 16;
            int valid[16] __attribute__((aligned(64)));
            struct RTCRayHit16 rh __attribute__((aligned(64)));
            for (size_t k = 0; k < 16; k++) {
                valid[k] = k < m ? -1 : 0;
                const float *row = j->rays + 8 * (p + (k < m ? k : 0));
                rh.ray.org_x[k] = row[0]; rh.ray.org_y[k] = row[1]; rh.ray.org_z[k] = row[2];
                rh.ray.tnear[k] = row[3]; rh.ray.dir_x[k] = row[4]; rh.ray.dir_y[k] = row[5];
                rh.ray.dir_z[k] = row[6]; rh.ray.tfar[k] = row[7]; rh.ray.time[k] = 0;
                rh.ray.mask[k] = 0xFFFFFFFF; rh.ray.id[k] = 0; rh.ray.flags[k] = 0;
                rh.hit.geomID[k] = rh.hit.instID[0][k] = RTC_INVALID_GEOMETRY_ID;
            }
            if (j->occluded) {
                rtcOccluded16(valid, j->scene, &ctx, &rh.ray);
                for (size_t k = 0; k < m; k++) j->out_occ[p + k] = rh.ray.tfar[k] < 0;
            } else {
                rtcIntersect16(valid, j->scene, &ctx, &rh);
                for (size_t k = 0; k < m; k++) {
                    struct RTCRayHit one;
                    one.ray.tfar = rh.ray.tfar[k];
                    one.hit.geomID = rh.hit.geomID[k];
                    one.hit.primID = rh.hit.primID[k];
                    one.hit.instID[0] = rh.hit.instID[0][k];
                    store_hit(j, p + k, &one);
                }
            }
        }
    } else {
        struct RTCRayHit *buf = aligned_alloc(64, sizeof(struct RTCRayHit) * STREAM);
        for (size_t p = a; p < b; p += STREAM) {
            size_t m = b - p < STREAM ? b - p : STREAM;
            for (size_t k = 0; k < m; k++) {
                fill_ray(&buf[k].ray, j->rays + 8 * (p + k));
                buf[k].hit.geomID = buf[k].hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
            }
            if (j->occluded) {
                /* An RTCRayHit starts with its RTCRay; the stride skips the hit part. */
                rtcOccluded1M(j->scene, &ctx, (struct RTCRay *)buf, m, sizeof(struct RTCRayHit));
                for (size_t k = 0; k < m; k++) j->out_occ[p + k] = buf[k].ray.tfar < 0;
            } else {
                rtcIntersect1M(j->scene, &ctx, buf, m, sizeof(struct RTCRayHit));
                for (size_t k = 0; k < m; k++) store_hit(j, p + k, &buf[k]);
            }
        }
        free(buf);
    }
}

static void *worker(void *arg) {
    Job *j = arg;
    for (;;) {
        size_t a = atomic_fetch_add(&j->next, CHUNK);
        if (a >= j->n) break;
        trace_chunk(j, a, a + CHUNK < j->n ? a + CHUNK : j->n);
    }
    return NULL;
}

static double run_once(Job *j, int threads) {
    pthread_t t[256];
    atomic_store(&j->next, 0);
    double t0 = now();
    for (int k = 0; k < threads; k++) pthread_create(&t[k], NULL, worker, j);
    for (int k = 0; k < threads; k++) pthread_join(t[k], NULL);
    return now() - t0;
}

static int cmp_double(const void *a, const void *b) {
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static uint32_t rd32(const unsigned char **p, const unsigned char *end) {
    if (*p + 4 > end) die("truncated scene file", NULL);
    uint32_t v;
    memcpy(&v, *p, 4);
    *p += 4;
    return v;
}

/* Embree's own allocations (its BVHs, and the geometry buffers it allocates for us), counted
   through its memory monitor: what it holds after the build and at most during it. */
static long long embree_bytes, embree_peak_bytes;
static bool memory_monitor(void *user, ssize_t bytes, bool post) {
    (void)user;
    (void)post;
    long long now_bytes = __atomic_add_fetch(&embree_bytes, (long long)bytes, __ATOMIC_RELAXED);
    long long peak = __atomic_load_n(&embree_peak_bytes, __ATOMIC_RELAXED);
    while (now_bytes > peak &&
           !__atomic_compare_exchange_n(&embree_peak_bytes, &peak, now_bytes, true, __ATOMIC_RELAXED, __ATOMIC_RELAXED)) {
    }
    return true;
}

int main(int argc, char **argv) {
    if (argc < 3) die("usage: embree_bench SCENE.flat RAYS.npy --mode closest|occluded [--threads N] [--runs R] [--quality high] [--ref-tuv F --ref-ids F | --ref-occ F]", NULL);
    const char *scene_path = argv[1], *rays_path = argv[2];
    const char *ref_tuv = NULL, *ref_ids = NULL, *ref_occ = NULL, *quality = "high";
    int occluded = 0, threads = 1, runs = 3;
    for (int i = 3; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!v) die("missing value for", a);
        if (!strcmp(a, "--mode")) occluded = !strcmp(v, "occluded");
        else if (!strcmp(a, "--threads")) threads = atoi(v);
        else if (!strcmp(a, "--runs")) runs = atoi(v);
        else if (!strcmp(a, "--quality")) quality = v;
        else if (!strcmp(a, "--ref-tuv")) ref_tuv = v;
        else if (!strcmp(a, "--ref-ids")) ref_ids = v;
        else if (!strcmp(a, "--ref-occ")) ref_occ = v;
        else die("unknown option", a);
        i++;
    }
    if (threads < 1 || threads > 256 || runs < 1) die("bad --threads or --runs", NULL);

    size_t slen;
    const unsigned char *sb = read_file(scene_path, &slen), *p = sb, *end = sb + slen;
    if (slen < 24 || memcmp(sb, "CORAYFLT", 8) != 0) die("not a coray flat scene (coray export)", scene_path);
    p += 8;
    if (rd32(&p, end) != 1) die("unsupported flat scene version", scene_path);
    uint32_t nm = rd32(&p, end), ni = rd32(&p, end);
    rd32(&p, end);

    char cfg[64];
    snprintf(cfg, sizeof cfg, "threads=%d", threads);
    RTCDevice dev = rtcNewDevice(cfg);
    if (!dev) die("rtcNewDevice failed", NULL);
    rtcSetDeviceMemoryMonitorFunction(dev, memory_monitor, NULL);
    enum RTCBuildQuality q = !strcmp(quality, "low") ? RTC_BUILD_QUALITY_LOW
                             : !strcmp(quality, "medium") ? RTC_BUILD_QUALITY_MEDIUM : RTC_BUILD_QUALITY_HIGH;
    double b0 = now();
    RTCScene *meshes = calloc(nm ? nm : 1, sizeof(RTCScene));
    const uint32_t **prim_ids = calloc(nm ? nm : 1, sizeof(uint32_t *));
    uint64_t triangles = 0;
    for (uint32_t m = 0; m < nm; m++) {
        uint32_t nv = rd32(&p, end), nt = rd32(&p, end);
        if ((size_t)(end - p) < (size_t)nv * 12 + (size_t)nt * 16) die("truncated mesh", scene_path);
        RTCGeometry g = rtcNewGeometry(dev, RTC_GEOMETRY_TYPE_TRIANGLE);
        /* Embree reads vertices 16 bytes at a time: one float of slack after the last. */
        float *vb = rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 12, nv);
        memcpy(vb, p, (size_t)nv * 12);
        p += (size_t)nv * 12;
        uint32_t *ib = rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 12, nt);
        memcpy(ib, p, (size_t)nt * 12);
        for (size_t k = 0; k < 3 * (size_t)nt; k++)
            if (ib[k] >= nv) die("vertex index out of range", scene_path);
        p += (size_t)nt * 12;
        prim_ids[m] = (const uint32_t *)p;
        p += (size_t)nt * 4;
        rtcCommitGeometry(g);
        meshes[m] = rtcNewScene(dev);
        rtcSetSceneBuildQuality(meshes[m], q);
        rtcAttachGeometry(meshes[m], g);
        rtcReleaseGeometry(g);
        rtcCommitScene(meshes[m]);
        triangles += nt;
    }
    RTCScene top = rtcNewScene(dev);
    uint32_t *inst_mesh = calloc(ni ? ni : 1, 4);
    for (uint32_t i = 0; i < ni; i++) {
        uint32_t m = rd32(&p, end);
        if (m >= nm || end - p < 48) die("bad instance", scene_path);
        float xfm[12];
        memcpy(xfm, p, 48);
        p += 48;
        inst_mesh[i] = m;
        RTCGeometry g = rtcNewGeometry(dev, RTC_GEOMETRY_TYPE_INSTANCE);
        rtcSetGeometryInstancedScene(g, meshes[m]);
        rtcSetGeometryTransform(g, 0, RTC_FORMAT_FLOAT3X4_ROW_MAJOR, xfm);
        rtcCommitGeometry(g);
        if (rtcAttachGeometry(top, g) != i) die("unexpected instance geometry id", NULL);
        rtcReleaseGeometry(g);
    }
    rtcCommitScene(top);
    double build = now() - b0;
    long long structure_bytes = __atomic_load_n(&embree_bytes, __ATOMIC_RELAXED);

    size_t rlen;
    void *rowner;
    const float *rays = npy_data(rays_path, &rlen, &rowner);
    size_t n = rlen / 32;
    Job j = {.scene = top, .rays = rays, .n = n, .occluded = occluded};
    if (occluded) j.out_occ = malloc(n ? n : 1);
    else {
        j.out_t = malloc(4 * (n ? n : 1));
        j.out_ids = malloc(8 * (n ? n : 1));
    }
    const char *names[3] = {"single", "packet16", "stream"};
    double rps[3];
    int best = 0;
    for (int mode = 0; mode < 3; mode++) {
        j.mode = mode;
        double *ts = malloc(sizeof(double) * runs);
        for (int r = 0; r < runs; r++) ts[r] = run_once(&j, threads);
        qsort(ts, runs, sizeof(double), cmp_double);
        rps[mode] = n / ts[runs / 2];
        free(ts);
        if (rps[mode] > rps[best]) best = mode;
    }
    /* The answers compared below are the last way's; every way gives the same answers. */
    struct rusage ru;
    getrusage(RUSAGE_SELF, &ru);
    printf("{\"tracer\": \"embree %d.%d.%d\", \"mode\": \"%s\", \"rays\": %zu, \"triangles\": %llu, \"instances\": %u, "
           "\"threads\": %d, \"runs\": %d, \"quality\": \"%s\", \"build_seconds\": %.4f, \"peak_rss_bytes\": %llu",
           RTC_VERSION_MAJOR, RTC_VERSION_MINOR, RTC_VERSION_PATCH, occluded ? "occluded" : "closest", n,
           (unsigned long long)triangles, ni, threads, runs, quality, build, (unsigned long long)ru.ru_maxrss * 1024);
    printf(", \"structure_bytes\": %lld, \"structure_peak_bytes\": %lld", structure_bytes,
           __atomic_load_n(&embree_peak_bytes, __ATOMIC_RELAXED));
    for (int mode = 0; mode < 3; mode++) printf(", \"%s_rays_per_second\": %.0f", names[mode], rps[mode]);
    printf(", \"best\": \"%s\", \"best_rays_per_second\": %.0f", names[best], rps[best]);

    if (occluded && ref_occ) {
        size_t len;
        void *own;
        const uint8_t *o = npy_data(ref_occ, &len, &own);
        if (len != n) die("reference occlusion has a different ray count", ref_occ);
        size_t agree = 0, blocked = 0;
        for (size_t i = 0; i < n; i++) {
            agree += (o[i] != 0) == (j.out_occ[i] != 0);
            blocked += j.out_occ[i] != 0;
        }
        printf(", \"occluded\": %zu, \"agree\": %zu, \"agree_share\": %.6f", blocked, agree, n ? (double)agree / n : 1.0);
    }
    if (!occluded && ref_tuv && ref_ids) {
        size_t l1, l2;
        void *o1, *o2;
        const float *tuv = npy_data(ref_tuv, &l1, &o1);
        const uint32_t *ids = npy_data(ref_ids, &l2, &o2);
        if (l1 != 12 * n || l2 != 8 * n) die("reference hits have a different ray count", ref_tuv);
        size_t same_hit = 0, same_prim = 0, hits = 0, both = 0;
        double max_rel = 0;
        for (size_t i = 0; i < n; i++) {
            int eh = j.out_ids[2 * i] != UINT32_MAX, ch = ids[2 * i] != UINT32_MAX;
            hits += eh;
            same_hit += eh == ch;
            if (eh && ch) {
                both++;
                uint32_t inst = j.out_ids[2 * i];
                uint32_t prim = prim_ids[inst_mesh[inst]][j.out_ids[2 * i + 1]];
                int same = inst == ids[2 * i] && prim == ids[2 * i + 1];
                same_prim += same;
                if (!same) continue;
                double rel = fabs((double)j.out_t[i] - tuv[3 * i]) / fmax(fabs((double)tuv[3 * i]), 1e-30);
                if (rel > max_rel) max_rel = rel;
            }
        }
        printf(", \"hits\": %zu, \"agree_hit_or_miss\": %zu, \"agree_share\": %.6f, \"both_hit\": %zu, "
               "\"same_triangle\": %zu, \"same_triangle_share\": %.6f, \"max_relative_t_difference_same_triangle\": %.3g",
               hits, same_hit, n ? (double)same_hit / n : 1.0, both, same_prim, both ? (double)same_prim / both : 1.0, max_rel);
    }
    printf("}\n");
    return 0;
}
