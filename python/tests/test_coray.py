"""The Python package against `coray trace` and `coray render` (bit for bit), against trimesh's
own ray test, on edges and vertices of closed meshes, with bad arguments and threads."""

import gc
import math
import threading

import numpy as np
import pytest

import coray
from conftest import random_rays, read_hdfb

trimesh = pytest.importorskip("trimesh")


def sphere(subdivisions=3):
    m = trimesh.creation.icosphere(subdivisions=subdivisions)
    return m.vertices.astype(np.float32), m.faces.astype(np.int64)


# --- shapes and dtypes ---------------------------------------------------------------------


def test_shapes_dtypes_and_layouts():
    v, f = sphere(2)
    s = coray.Scene([(v, f)])
    rng = np.random.default_rng(1)
    o = (rng.random((4, 5, 3)) - 0.5) * 0.2 + np.array([0, 0, 3.0])
    d = np.broadcast_to([0.0, 0.0, -1.0], o.shape)
    h = s.intersect(o, d)
    assert set(h) == {"t", "u", "v", "prim_id", "inst_id", "normal"}
    for k in ("t", "u", "v"):
        assert h[k].shape == (4, 5) and h[k].dtype == np.float32
    for k in ("prim_id", "inst_id"):
        assert h[k].shape == (4, 5) and h[k].dtype == np.int32
    assert h["normal"].shape == (4, 5, 3) and h["normal"].dtype == np.float32
    assert np.isfinite(h["t"]).all() and (h["inst_id"] == 0).all()
    # One ray: a scalar's shape; the (..., 6) and (..., 8) layouts give the same answers.
    one = s.intersect([0, 0, 3.0], [0, 0, -1.0])
    assert one["t"].shape == () and one["normal"].shape == (3,)
    six = np.concatenate([o, d], axis=-1)
    eight = np.zeros((4, 5, 8), np.float32)
    eight[..., 0:3], eight[..., 4:7], eight[..., 7] = o, d, np.inf
    for alt in (s.intersect(six), s.intersect(eight)):
        for k in h:
            np.testing.assert_array_equal(alt[k], h[k])
    # tmin and tmax as scalars or arrays broadcast to the rays' shape.
    far = s.intersect(o, d, tmin=0.0, tmax=np.full((4, 5), 1.0))
    assert np.isinf(far["t"]).all() and (far["inst_id"] == -1).all() and (far["prim_id"] == -1).all()
    assert (far["normal"] == 0).all()
    assert s.occluded(o, d).dtype == np.bool_ and s.occluded(o, d).all()
    assert not s.occluded(o, d, tmax=1.0).any()


def test_normals_are_unit_world_space_and_face_the_transform():
    v, f = sphere(2)
    t = np.eye(4)
    t[:3, :3] = np.diag([2.0, 1.0, 1.0])
    t[:3, 3] = [10.0, 0.0, 0.0]
    s = coray.Scene([(v, f)], [(0, t)])
    h = s.intersect([[13.0, 0.01, 0.02]], [[-1.0, 0.0, 0.0]])
    assert h["t"][0] == pytest.approx(1.0, abs=0.05)
    n = h["normal"][0]
    assert np.linalg.norm(n) == pytest.approx(1.0, abs=1e-5)
    # The hit face's normal through the inverse transpose, computed here.
    a, b, c = v[f[h["prim_id"][0]]].astype(np.float64)
    want = np.linalg.inv(t[:3, :3]).T @ np.cross(b - a, c - a)
    np.testing.assert_allclose(n, want / np.linalg.norm(want), atol=1e-5)
    assert n[0] > 0.9


# --- against the command line, bit for bit -------------------------------------------------


def test_intersect_matches_coray_trace(tmp_path, dragons, coray_cmd):
    scene_file, _ = dragons
    s = coray.Scene.load(scene_file)
    rays = random_rays(s.bounds, 20000, seed=7)
    np.save(tmp_path / "rays.npy", rays)
    coray_cmd("trace", "-s", scene_file, "--rays", tmp_path / "rays.npy", "-o", tmp_path / "hits.npy",
              "--ids", tmp_path / "ids.npy")
    coray_cmd("trace", "-s", scene_file, "--rays", tmp_path / "rays.npy", "-o", tmp_path / "occ.npy",
              "--occlusion")
    tuv, ids = np.load(tmp_path / "hits.npy"), np.load(tmp_path / "ids.npy").astype(np.int64)
    assert np.isfinite(tuv[:, 0]).sum() > 2000, "too few hits to compare"
    for h in (s.intersect(rays), s.intersect(rays[:, 0:3], rays[:, 4:7])):
        got = np.stack([h["t"], h["u"], h["v"]], axis=1)
        # Bit for bit, misses included (t = inf, u = v = 0).
        np.testing.assert_array_equal(got.view(np.uint32), tuv.view(np.uint32))
        np.testing.assert_array_equal(h["inst_id"], np.where(ids[:, 0] == 2**32 - 1, -1, ids[:, 0]))
        np.testing.assert_array_equal(h["prim_id"], np.where(ids[:, 1] == 2**32 - 1, -1, ids[:, 1]))
    np.testing.assert_array_equal(s.occluded(rays), np.load(tmp_path / "occ.npy").astype(bool))
    # The grid structures give the same hits, and the same normals bit for bit: the grids take
    # a hit's face normal from the blob's copy of its triangle, the BVHs from their blocks.
    g = coray.Scene.load(scene_file, accel="grid").intersect(rays)
    np.testing.assert_array_equal(g["t"].view(np.uint32), tuv[:, 0].view(np.uint32))
    np.testing.assert_array_equal(g["normal"].view(np.uint32), h["normal"].view(np.uint32))


def test_render_matches_coray_render(tmp_path, dragons, coray_cmd):
    scene_file, view_file = dragons
    coray_cmd("render", "-s", scene_file, "-v", view_file, "-o", tmp_path / "cli.hdfb")
    s = coray.Scene.load(scene_file)
    seen = []
    img = coray.render(s, view_file, progress=lambda done, total: seen.append((done, total)))
    ref = read_hdfb(tmp_path / "cli.hdfb")
    assert img.shape == ref.shape == (72, 96, 3) and img.dtype == np.float32
    np.testing.assert_array_equal(img.view(np.uint32), ref.view(np.uint32))
    assert seen and seen[-1] == (96 * 72, 96 * 72)
    # One thread or two: the same image.
    np.testing.assert_array_equal(coray.render(s, view_file, threads=1, progress=False), img)


def test_stats_match_the_command(tmp_path, dragons, coray_cmd):
    scene_file, view_file = dragons
    coray_cmd("stats", "-s", scene_file, "-v", view_file, "--json", tmp_path / "stats.json")
    import json

    ref = json.loads((tmp_path / "stats.json").read_text())
    # coray stats traces the thesis's grids.
    got = coray.stats(coray.Scene.load(scene_file, accel="grid"), view_file)
    assert "table 2" in got["tables"] and "table 3" in got["tables"]
    for k in ("width", "height", "samples_per_pixel"):
        assert got[k] == ref[k]
    for k in ("primary_rays", "shadow_rays", "primary_tests", "shadow_tests"):
        assert got["direct_phases"][k] == ref["direct_phases"][k]
    for k in ("primary_batches", "shadow_batches", "tasks"):
        assert got["batches"][k] == ref["batches"][k]


def test_gltf_scene_loads_through_the_import(tmp_path):
    import shutil

    src = coray.__file__  # noqa: F841 (the package is installed; the test data is beside the repo)
    from conftest import ROOT

    box = ROOT.parent / "shared" / "testdata" / "gltf" / "CubeHierarchy"
    if not box.is_dir():
        pytest.skip("../shared/testdata not found")
    shutil.copytree(box, tmp_path / "c")
    s = coray.Scene.load(tmp_path / "c" / "CubeHierarchy.gltf")
    assert s.instance_count == 4 and s.triangle_count == 48
    assert (tmp_path / "c" / "CubeHierarchy.gltf.coray" / "import.stamp").is_file()
    # The same file through trimesh's own glTF loader: the same surfaces where rays hit.
    ref = coray.Scene.from_trimesh(trimesh.load(tmp_path / "c" / "CubeHierarchy.gltf"))
    assert ref.triangle_count == 48
    lo, hi = s.bounds
    np.testing.assert_allclose(ref.bounds, s.bounds, atol=1e-3 * (hi - lo).max())
    rng = np.random.default_rng(4)
    o = lo + rng.random((2000, 3)) * (hi - lo)
    o[:, 2] = hi[2] + (hi - lo).max()
    d = np.broadcast_to([0.01, 0.02, -1.0], o.shape)
    a, b = s.intersect(o, d), ref.intersect(o, d)
    hit = np.isfinite(a["t"])
    assert hit.sum() > 200 and (hit != np.isfinite(b["t"])).sum() <= 2
    both = hit & np.isfinite(b["t"])
    np.testing.assert_allclose(a["t"][both], b["t"][both], rtol=1e-4)


# --- against trimesh's own triangle test ---------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_against_trimesh_triangle_test(seed):
    rng = np.random.default_rng(seed)
    m = trimesh.creation.icosphere(subdivisions=2)
    m.vertices += rng.normal(scale=0.05, size=m.vertices.shape)
    m = trimesh.Trimesh(m.vertices.astype(np.float32).astype(np.float64), m.faces)
    s = coray.Scene.from_trimesh(m)
    n = 400
    o = rng.normal(size=(n, 3)) * 3
    d = rng.normal(size=(n, 3)) * 0.3 - o
    ref = trimesh.ray.ray_triangle.RayMeshIntersector(m)
    tri, ray, loc = ref.intersects_id(o, d, multiple_hits=False, return_locations=True)
    h = s.intersect(o, d)
    hit = np.isfinite(h["t"])
    expect = np.zeros(n, bool)
    expect[ray] = True
    # The tests differ in arithmetic: agree on all but rays that graze an edge.
    assert (hit != expect).sum() <= 2
    both = ray[hit[ray]]
    tri_of = dict(zip(ray, tri))
    loc_of = dict(zip(ray, loc))
    agree = sum(h["prim_id"][i] == tri_of[i] for i in both)
    assert agree >= len(both) - 2
    for i in both:
        p = o[i] + h["t"][i] * d[i]
        assert np.linalg.norm(p - loc_of[i]) < 1e-4
    # All hits: the same count per ray (a closed surface: 0 or 2, a graze aside).
    tri_all, ray_all = ref.intersects_id(o, d, multiple_hits=True)[:2]
    ref_count = np.bincount(ray_all, minlength=n)
    assert (s.count_hits(o, d) != ref_count).sum() <= 2


def test_intersect_all_against_brute_force():
    v, f = sphere(3)
    s = coray.Scene([(v, f), (v * 0.5, f)], [(0, np.eye(4)), (1, np.eye(4))])
    rng = np.random.default_rng(5)
    o = rng.normal(size=(300, 3)) * 4
    d = rng.normal(size=(300, 3)) * 0.2 - o
    a = s.intersect_all(o, d)
    assert a["count"].shape == (300,)
    # Nearest first, per ray; the first is the closest hit.
    first = s.intersect(o, d)
    starts = np.concatenate([[0], np.cumsum(a["count"])[:-1]])
    for i in range(300):
        ts = a["t"][starts[i]:starts[i] + a["count"][i]]
        assert (np.diff(ts) > 0).all()
        if a["count"][i]:
            assert ts[0] == first["t"][i] and a["prim_id"][starts[i]] == first["prim_id"][i]
        else:
            assert np.isinf(first["t"][i])
    # Through both spheres' centre: 4 crossings.
    c = s.count_hits([[0.01, 0.02, 5.0]], [[0.0, 0.0, -1.0]])
    assert c.tolist() == [4]
    assert s.count_hits([[0.01, 0.02, 5.0]], [[0.0, 0.0, -1.0]], max_hits=3).tolist() == [3]


# --- edges and vertices: no ray through a shared edge misses both triangles ----------------


def edge_targets(v, f):
    """Every vertex, every edge's midpoint and the point a third of the way along each edge."""
    edges = np.unique(np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1), axis=0)
    a, b = v[edges[:, 0]].astype(np.float64), v[edges[:, 1]].astype(np.float64)
    return np.concatenate([v.astype(np.float64), 0.5 * (a + b), (2 * a + b) / 3])


@pytest.mark.parametrize("accel", ["bvh", "grid"])
def test_no_ray_through_an_edge_or_vertex_of_a_closed_mesh_misses(accel):
    v, f = sphere(3)
    s = coray.Scene([(v, f)], accel=accel)
    targets = edge_targets(v, f)
    # From the centre outwards, and from points near the surface inwards.
    h = s.intersect(np.zeros_like(targets), targets)
    assert np.isfinite(h["t"]).all(), f"{np.isinf(h['t']).sum()} rays from the centre missed"
    for scale in (1.2, 1.5):
        h = s.intersect(targets * scale, -targets)
        assert np.isfinite(h["t"]).all(), f"{np.isinf(h['t']).sum()} rays from {scale} radii missed"
    # Axis-aligned rays through a cube's edges and corners: a hit every time.
    box = trimesh.creation.box()
    sb = coray.Scene.from_trimesh(box, accel=accel)
    pts = np.array([[x, y, 0.0] for x in (-0.5, 0.0, 0.5) for y in (-0.5, 0.0, 0.5)])
    h = sb.intersect(pts + [0, 0, 3.0], np.broadcast_to([0, 0, -1.0], pts.shape))
    assert np.isfinite(h["t"]).all() and np.allclose(h["t"], 2.5)


@pytest.mark.xfail(
    strict=True,
    reason="Moller-Trumbore in f32 with a fixed edge tolerance (EDGE_EPS, 1e-6 barycentric) is not "
    "watertight when the ray starts far from the triangle compared with its size: about 1 to 4% of "
    "rays aimed at edges and vertices from 5 radii away miss both triangles. A watertight test "
    "has to change every backend's arithmetic at once (CPU lanes, WGSL, the RTL).",
)
def test_rays_from_afar_through_edges_and_vertices_do_not_miss():
    v, f = sphere(3)
    s = coray.Scene([(v, f)])
    targets = edge_targets(v, f)
    rng = np.random.default_rng(3)
    for eye in rng.normal(size=(4, 3)) * 5:
        h = s.intersect(np.broadcast_to(eye, targets.shape), targets - eye)
        assert np.isfinite(h["t"]).all(), f"{np.isinf(h['t']).sum()} of {len(targets)} rays missed"


# --- scenes from arrays and trimesh ---------------------------------------------------------


def test_trimesh_scene_instances_and_degenerate_faces():
    box = trimesh.creation.box()
    move = trimesh.transformations.translation_matrix
    sc = trimesh.Scene()
    sc.add_geometry(box, node_name="a", geom_name="box", transform=move([3, 0, 0]))
    sc.graph.update(frame_to="b", frame_from=sc.graph.base_frame, matrix=move([-3, 0, 0]), geometry="box")
    s = coray.Scene.from_trimesh(sc)
    assert (s.mesh_count, s.instance_count, s.triangle_count) == (1, 2, 24)
    h = s.intersect([[3, 0.1, 5], [-3, 0.1, 5], [0, 0, 5]], [0, 0, -1.0])
    assert sorted(h["inst_id"].tolist()) == [-1, 0, 1]
    # A zero-area face is never hit, and the ids stay the input's rows.
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0]], np.float32)
    f = np.array([[0, 1, 3], [0, 0, 0], [0, 1, 2]])
    h = coray.Scene([(v, f)]).intersect([0.2, 0.2, 1], [0, 0, -1.0])
    assert int(h["prim_id"]) == 2


def test_arrays_are_copied_and_scene_outlives_its_inputs():
    v, f = sphere(2)
    v = v.copy()
    s = coray.Scene([(v, f)])
    before = s.intersect([0, 0, 3.0], [0, 0, -1.0])["t"]
    v *= 10.0
    del v, f
    gc.collect()
    assert s.intersect([0, 0, 3.0], [0, 0, -1.0])["t"] == before


def test_scene_freed_while_a_query_runs_elsewhere():
    import weakref

    v, f = sphere(4)
    s = coray.Scene([(v, f)])
    rays = np.zeros((400_000, 8), np.float32)
    rng = np.random.default_rng(0)
    rays[:, 0:3] = [0, 0, 3.0]
    rays[:, 4:7] = rng.normal(scale=0.3, size=(len(rays), 3)) + [0, 0, -1.0]
    rays[:, 7] = np.inf
    ref = s.intersect(rays[:1000])["t"]
    out, started = {}, threading.Event()
    holder = [s]
    gone = weakref.ref(s)

    def work():
        scene = holder.pop()
        started.set()
        out["t"] = scene.intersect(rays)["t"]

    th = threading.Thread(target=work)
    del s
    th.start()
    started.wait()
    gc.collect()  # the last reference outside the query is gone while it runs
    th.join()
    np.testing.assert_array_equal(out["t"][:1000], ref)
    gc.collect()
    assert gone() is None, "the scene was not freed after its last query"


def test_render_region_and_a_failing_progress_callback():
    v, f = sphere(3)
    s = coray.Scene([(v, f)])
    kw = dict(eye=(0, 0, 4), target=(0, 0, 0), width=48, height=36, spp=4, progress=False)
    whole = coray.render(s, **kw)
    part = coray.render(s, region=(5, 7, 30, 36), **kw)
    assert part.shape == (29, 25, 3)
    np.testing.assert_array_equal(part.view(np.uint32), whole[7:36, 5:30].view(np.uint32))
    with pytest.raises(ValueError, match="region"):
        coray.render(s, region=(0, 0, 49, 10), **kw)
    with pytest.raises(ValueError, match="region"):
        coray.render(s, region=(10, 0, 10, 5), **kw)

    # An exception from the progress callback stops the render and is raised as it was.
    class Stop(Exception):
        pass

    def stop(done, total):
        raise Stop(f"{done} of {total}")

    big = coray.Scene([(*sphere(5),)])
    with pytest.raises(Stop):
        coray.render(big, eye=(0, 0, 4), target=(0, 0, 0), width=800, height=600, spp=16, progress=stop, threads=1)


# --- bad arguments --------------------------------------------------------------------------


def test_bad_arguments_name_the_argument_and_the_element():
    v, f = sphere(1)
    bad = v.copy()
    bad[7, 1] = np.nan
    cases = [
        (lambda: coray.Scene([(bad, f)]), "meshes[0] vertices: vertex 7"),
        (lambda: coray.Scene([(v, f), (v[:, :2], f)]), "meshes[1] vertices: expected shape (V, 3)"),
        (lambda: coray.Scene([(v, f.astype(np.float32))]), "meshes[0] faces: expected integers"),
        (lambda: coray.Scene([(v, np.vstack([f, [[0, 1, len(v)]]]))]), f"meshes[0] faces: face {len(f)}"),
        (lambda: coray.Scene([(v, np.vstack([f[:3], [[0, -1, 2]]]))]), "meshes[0] faces: face 3"),
        (lambda: coray.Scene([(v, f)], [(1, np.eye(4))]), "instances[0]: mesh index 1 is out of range"),
        (lambda: coray.Scene([(v, f)], [(0, np.eye(4)), (0, np.zeros((4, 4)))]), "instances[1] transform"),
        (lambda: coray.Scene([(v, f)], [(0, np.eye(3))]), "instances[0] transform: expected a (3, 4)"),
        (lambda: coray.Scene([(v, f)], [(0, np.full((3, 4), np.inf))]), "instances[0] transform"),
        (lambda: coray.Scene((v, f)), "meshes: expected a list"),
        (lambda: coray.Scene([(v, f)], accel="octree"), "accel"),
    ]
    for make, msg in cases:
        with pytest.raises(ValueError) as e:
            make()
        assert msg in str(e.value), f"{msg!r} not in {str(e.value)!r}"
    s = coray.Scene([(v, f)])
    query_cases = [
        (lambda: s.intersect(np.zeros((5, 4))), "origins: without directions"),
        (lambda: s.intersect(np.zeros((5, 3)), np.zeros((4, 3))), "do not broadcast"),
        (lambda: s.intersect(np.zeros((5, 3)), np.ones((5, 3)), tmin=np.zeros(4)), "tmin"),
        (lambda: s.intersect(np.zeros((5, 8)), tmax=1.0), "carry their own interval"),
        (lambda: s.intersect(np.zeros((5, 3)), np.ones((5, 3)), threads=0), "threads"),
        (lambda: s.intersect_all(np.zeros((5, 3)), np.ones((5, 3)), max_hits=0), "max_hits"),
        (lambda: coray.render(s, width=8, height=8, spp=2), "spp"),
        (lambda: coray.render(s, width=8, height=8, fov=180), "fov"),
        (lambda: coray.render(s, eye=(0, 0, 0), target=(0, 0, 0)), "eye, target"),
        (lambda: coray.render("scene"), "scene: expected a coray.Scene"),
    ]
    for make, msg in query_cases:
        with pytest.raises(ValueError) as e:
            make()
        assert msg in str(e.value), f"{msg!r} not in {str(e.value)!r}"
    with pytest.raises(OSError):
        coray.Scene.load("/nonexistent/x.scene")


def test_a_bad_scene_file_names_file_and_line(tmp_path):
    p = tmp_path / "bad.scene"
    p.write_text('<?xml version="1.0"?>\n<scene version="1">\n  <instance rsrc="nothing" />\n</scene>\n')
    with pytest.raises(ValueError) as e:
        coray.Scene.load(p)
    assert "bad.scene" in str(e.value) and "line" in str(e.value)


# --- threads and the GIL --------------------------------------------------------------------


def test_threads_give_the_same_answers_and_the_gil_is_released():
    v, f = sphere(4)
    s = coray.Scene([(v, f)])
    rng = np.random.default_rng(2)
    o = rng.normal(size=(300_000, 3)) * 3
    d = -o + rng.normal(scale=0.5, size=o.shape)
    h1 = s.intersect(o, d, threads=1)
    h2 = s.intersect(o, d, threads=2)
    for k in h1:
        np.testing.assert_array_equal(h1[k], h2[k])
    # A Python thread keeps running while a query runs: the query does not hold the GIL.
    ticks, stop = [0], threading.Event()

    def spin():
        while not stop.is_set():
            ticks[0] += 1

    th = threading.Thread(target=spin)
    th.start()
    try:
        for _ in range(3):
            before = ticks[0]
            s.intersect(o, d, threads=1, normals=False)
            during = ticks[0] - before
            if during > 1000:
                break
        assert during > 1000, f"only {during} ticks of another thread during a query"
    finally:
        stop.set()
        th.join()


def test_render_of_an_array_scene_and_its_default_lights():
    v, f = sphere(3)
    s = coray.Scene([(v, f)])
    assert s.light_count == 2
    img = coray.render(s, eye=(0, 0, 4), target=(0, 0, 0), width=40, height=30, spp=4, progress=False)
    assert img.shape == (30, 40, 3)
    # The sphere is lit in the middle, the background (no environment light) black.
    assert img[15, 20].sum() > 0.1 and img[0, 0].sum() == 0.0
    lit = coray.Scene([(v, f)], lights=[((0, 0, 5), (1, 1, 1))])
    assert lit.light_count == 1
    assert not math.isnan(coray.render(lit, width=8, height=6, spp=1, progress=False).sum())
