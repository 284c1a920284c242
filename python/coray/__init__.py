"""coray: exact, fast ray queries and renders on triangle meshes and instanced scenes.

The work is done by coray's Rust crates (the same code as the ``coray`` command) with the GIL
released: ``Scene.intersect`` answers bit for bit what ``coray trace`` answers on the same rays.
Ray arrays that are already float32 and C-contiguous are read in place, not copied: do not write
to them from another thread while a query on them runs. Ctrl-C stops a render (the tiles under
way finish first).

>>> import numpy as np, coray
>>> v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
>>> scene = coray.Scene(meshes=[(v, np.array([[0, 1, 2]]))])
>>> hits = scene.intersect([0.2, 0.2, 1.0], [0.0, 0.0, -1.0])
>>> float(hits["t"]), int(hits["prim_id"]), int(hits["inst_id"])
(1.0, 0, 0)
"""

from __future__ import annotations

import json
import math
import os
import sys

import numpy as np

from . import _coray

__version__ = _coray.__version__
__all__ = ["Scene", "render", "stats", "look_at", "__version__"]


def _fail(msg):
    raise ValueError(msg)


def _first_bad_row(mask):
    """Index of the first row where ``mask`` (rows of booleans: bad) holds."""
    return int(np.flatnonzero(mask)[0])


def _vertices(arr, name):
    try:
        a = np.asarray(arr)
    except Exception as e:  # an object numpy cannot make an array of
        _fail(f"{name}: expected an (V, 3) array of floats ({e})")
    if a.ndim != 2 or a.shape[1] != 3:
        _fail(f"{name}: expected shape (V, 3), got {a.shape}")
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        _fail(f"{name}: expected floats, got dtype {a.dtype}")
    a = np.ascontiguousarray(a, dtype=np.float32)
    bad = ~np.isfinite(a).all(axis=1)
    if bad.any():
        i = _first_bad_row(bad)
        _fail(f"{name}: vertex {i} is {a[i].tolist()}: every coordinate must be finite (as float32)")
    return a


def _faces(arr, name, nverts):
    try:
        a = np.asarray(arr)
    except Exception as e:
        _fail(f"{name}: expected an (F, 3) array of integers ({e})")
    if a.ndim != 2 or a.shape[1] != 3:
        _fail(f"{name}: expected shape (F, 3), got {a.shape}")
    if not np.issubdtype(a.dtype, np.integer):
        _fail(f"{name}: expected integers (int32 or uint32), got dtype {a.dtype}")
    if a.size:
        bad = ((a < 0) | (a >= nverts)).any(axis=1)
        if bad.any():
            i = _first_bad_row(bad)
            _fail(f"{name}: face {i} is {a[i].tolist()}: indices must lie in 0..{nverts - 1} ({nverts} vertices)")
    if len(a) > 2**32 - 1:
        _fail(f"{name}: at most 4294967295 faces per mesh")
    return np.ascontiguousarray(a, dtype=np.uint32)


def _transform(arr, name):
    a = np.asarray(arr, dtype=np.float64)
    if a.shape == (4, 4):
        if not np.array_equal(a[3], [0.0, 0.0, 0.0, 1.0]):
            _fail(f"{name}: the last row of a (4, 4) transform must be [0, 0, 0, 1], got {a[3].tolist()}")
        a = a[:3]
    if a.shape != (3, 4):
        _fail(f"{name}: expected a (3, 4) or (4, 4) transform, got shape {a.shape}")
    if not np.isfinite(a).all():
        _fail(f"{name}: every entry must be finite, got {a.tolist()}")
    if abs(np.linalg.det(a[:, :3])) == 0.0:
        _fail(f"{name}: the transform cannot be inverted (its 3x3 part is singular)")
    return np.ascontiguousarray(a)


def _interval(x, name, lead):
    a = np.asarray(x, dtype=np.float32)
    if a.ndim == 0:
        return a.reshape(1)
    try:
        return np.ascontiguousarray(np.broadcast_to(a, lead).reshape(-1))
    except ValueError:
        _fail(f"{name}: shape {a.shape} does not broadcast to the rays' shape {lead}")


def _rays(origins, directions, tmin, tmax):
    """The native query's arguments and the rays' leading shape."""
    o = np.asarray(origins)
    if directions is None:
        if o.ndim < 1 or o.shape[-1] not in (6, 8):
            _fail(
                "origins: without directions, expected rays of shape (..., 8) (origin, tmin, direction, tmax;"
                f" coray trace's layout) or (..., 6) (origin, direction; Open3D's), got {o.shape}"
            )
        lead = o.shape[:-1]
        if o.shape[-1] == 8:
            if not (np.ndim(tmin) == 0 and tmin == 0.0 and np.ndim(tmax) == 0 and tmax == math.inf):
                _fail("tmin, tmax: rays of 8 columns carry their own interval; leave tmin and tmax out")
            rows = np.ascontiguousarray(o.reshape(-1, 8), dtype=np.float32)
            one = np.zeros(1, np.float32)
            return (rows, None, one, one), lead
        o, d = o[..., :3], o[..., 3:]
    else:
        d = np.asarray(directions)
        if o.shape[-1:] != (3,) or d.shape[-1:] != (3,):
            _fail(f"origins, directions: expected shapes (..., 3), got {o.shape} and {d.shape}")
        try:
            o, d = np.broadcast_arrays(o, d)
        except ValueError:
            _fail(f"origins, directions: shapes {o.shape} and {d.shape} do not broadcast")
        lead = o.shape[:-1]
    o = np.ascontiguousarray(o.reshape(-1, 3), dtype=np.float32)
    d = np.ascontiguousarray(d.reshape(-1, 3), dtype=np.float32)
    return (o, d, _interval(tmin, "tmin", lead), _interval(tmax, "tmax", lead)), lead


class Scene:
    """A scene to trace: meshes placed by instances, with lights for rendering.

    ``Scene(meshes=[(vertices (V, 3), faces (F, 3)), ...], instances=[(mesh_index, (3, 4) or
    (4, 4) world-from-object transform), ...])``; without ``instances`` each mesh is placed
    once, untransformed. ``lights`` are point lights ``(position, rgb)``; without them two are
    placed above the scene. A hit's ``prim_id`` is the face's row in its mesh's ``faces`` and its
    ``inst_id`` the instance's index. Faces of zero area and non-finite ones are never hit.

    ``accel`` picks the structures: ``"bvh"`` (the default), ``"grid"`` (the thesis's two tiers
    of uniform grids) or ``"grid,bvh"``; every choice gives the same hits, bit for bit.
    """

    def __init__(self, meshes, instances=None, lights=None, accel="bvh"):
        if isinstance(meshes, tuple) and len(meshes) == 2 and np.ndim(meshes[0]) == 2:
            _fail("meshes: expected a list of (vertices, faces) pairs; wrap one mesh in a list")
        try:
            meshes = list(meshes)
        except TypeError:
            _fail("meshes: expected a list of (vertices, faces) pairs")
        arrays = []
        for k, m in enumerate(meshes):
            try:
                v, f = m
            except (TypeError, ValueError):
                _fail(f"meshes[{k}]: expected a (vertices, faces) pair")
            v = _vertices(v, f"meshes[{k}] vertices")
            arrays.append((v, _faces(f, f"meshes[{k}] faces", len(v))))
        if instances is None:
            instances = [(k, np.eye(4)) for k in range(len(arrays))]
        placed = []
        for k, inst in enumerate(instances):
            try:
                mi, t = inst
            except (TypeError, ValueError):
                _fail(f"instances[{k}]: expected a (mesh_index, transform) pair")
            if isinstance(mi, (bool, np.bool_)) or not isinstance(mi, (int, np.integer)):
                _fail(f"instances[{k}]: the mesh index must be an integer, got {mi!r}")
            if not 0 <= mi < len(arrays):
                _fail(f"instances[{k}]: mesh index {mi} is out of range ({len(arrays)} meshes)")
            placed.append((int(mi), _transform(t, f"instances[{k}] transform")))
        if lights is not None:
            ls = []
            for k, light in enumerate(lights):
                try:
                    p, c = light
                    p, c = np.asarray(p, np.float32), np.asarray(c, np.float32)
                except (TypeError, ValueError):
                    _fail(f"lights[{k}]: expected a (position, rgb) pair")
                if p.shape != (3,) or c.shape != (3,) or not (np.isfinite(p).all() and np.isfinite(c).all()):
                    _fail(f"lights[{k}]: expected a finite position and rgb of three values each")
                ls.append((tuple(map(float, p)), tuple(map(float, c))))
            lights = ls
        self._native = _coray.NativeScene.build(arrays, placed, lights, accel)

    @classmethod
    def load(cls, path, accel="bvh"):
        """Loads a coray ``.scene`` file, or a glTF 2.0 (``.gltf``, ``.glb``) or pbrt-v4 (``.pbrt``)
        scene, imported first into ``NAME.coray/`` beside it (reused while the files it read are
        unchanged), as ``coray render -s`` does."""
        s = cls.__new__(cls)
        s._native = _coray.NativeScene.load(os.fspath(path), accel)
        return s

    @classmethod
    def from_trimesh(cls, obj, accel="bvh"):
        """A scene of a ``trimesh.Trimesh`` (one mesh, one instance) or a ``trimesh.Scene`` (one
        mesh per geometry, one instance per node that places one, with its world transform)."""
        if hasattr(obj, "graph") and hasattr(obj, "geometry"):
            names = [n for n, g in obj.geometry.items() if hasattr(g, "faces") and len(g.faces)]
            index = {n: k for k, n in enumerate(names)}
            meshes = [(obj.geometry[n].vertices, obj.geometry[n].faces) for n in names]
            instances = []
            for node in obj.graph.nodes_geometry:
                transform, geom = obj.graph[node]
                if geom in index:
                    instances.append((index[geom], transform))
            return cls(meshes, instances, accel=accel)
        if hasattr(obj, "vertices") and hasattr(obj, "faces"):
            return cls([(obj.vertices, obj.faces)], accel=accel)
        _fail(f"obj: expected a trimesh.Trimesh or trimesh.Scene, got {type(obj).__name__}")

    def intersect(self, origins, directions=None, tmin=0.0, tmax=math.inf, *, threads=None, normals=True):
        """Closest hits of rays of any leading shape. Rays come as ``origins`` and ``directions``
        (``(..., 3)`` each, broadcast together), or as one ``(..., 8)`` array (origin, tmin,
        direction, tmax: ``coray trace``'s layout) or ``(..., 6)`` (origin, direction: Open3D's).
        ``t`` is measured in units of the direction's length. Returns a dict of arrays of the
        rays' shape: ``t`` (inf on a miss), ``u``, ``v`` (barycentrics), ``prim_id`` (the face
        within its mesh; -1 on a miss), ``inst_id`` (-1 on a miss) and ``normal`` (``(..., 3)``,
        the unit geometric normal in world space; zero on a miss; left out with ``normals=False``)."""
        args, lead = _rays(origins, directions, tmin, tmax)
        native = self._native.intersect(*args, threads=threads, normals=normals)
        # Columns of the traced arrays, as views (no copies); ids of u32::MAX read as -1.
        tuv, ids = native["tuv"].reshape(lead + (3,)), native["ids"].view(np.int32).reshape(lead + (2,))
        out = {"t": tuv[..., 0], "u": tuv[..., 1], "v": tuv[..., 2], "prim_id": ids[..., 1], "inst_id": ids[..., 0]}
        if normals:
            out["normal"] = native["normal"].reshape(lead + (3,))
        return out

    def occluded(self, origins, directions=None, tmin=0.0, tmax=math.inf, *, threads=None):
        """Whether anything lies on each ray within ``[tmin, tmax]`` (any hit; stops at the
        first): a bool array of the rays' shape. Rays as for ``intersect``."""
        args, lead = _rays(origins, directions, tmin, tmax)
        return self._native.occluded(*args, threads=threads).view(np.bool_).reshape(lead)

    def intersect_all(self, origins, directions=None, tmin=0.0, tmax=math.inf, *, max_hits=256, threads=None):
        """Every hit along each ray, nearest first (at most ``max_hits`` per ray). Triangles hit at
        exactly the same ``t`` (a ray through a shared edge or vertex) count once. Returns a dict:
        ``count`` (the rays' shape) and, flat over all hits ray by ray, ``ray_index`` (into the
        flattened rays), ``t``, ``u``, ``v``, ``prim_id``, ``inst_id``."""
        if isinstance(max_hits, bool) or not isinstance(max_hits, (int, np.integer)) or max_hits < 1:
            _fail(f"max_hits: expected a positive integer, got {max_hits!r}")
        args, lead = _rays(origins, directions, tmin, tmax)
        out = self._native.intersect_all(*args, int(max_hits), threads=threads)
        out["count"] = out["count"].reshape(lead)
        return out

    def count_hits(self, origins, directions=None, tmin=0.0, tmax=math.inf, *, max_hits=256, threads=None):
        """The number of hits along each ray (as ``intersect_all`` counts them), of the rays' shape."""
        return self.intersect_all(origins, directions, tmin, tmax, max_hits=max_hits, threads=threads)["count"]

    triangle_count = property(lambda self: self._native.triangle_count, doc="Triangles over all instances.")
    instance_count = property(lambda self: self._native.instance_count, doc="Instances (mesh placements).")
    mesh_count = property(lambda self: self._native.mesh_count, doc="Distinct meshes.")
    light_count = property(lambda self: self._native.light_count, doc="Lights.")
    accel = property(lambda self: self._native.accel, doc="The structures traversal uses.")
    packet_isa = property(lambda self: self._native.packet_isa, doc="avx512, avx2 or single.")
    structure_bytes = property(lambda self: self._native.structure_bytes, doc="Bytes of the structures.")

    @property
    def bounds(self):
        """The world bounds as a (2, 3) array: minimum and maximum corner."""
        return np.array(self._native.bounds, dtype=np.float32)

    def __repr__(self):
        return (
            f"coray.Scene({self.mesh_count} meshes, {self.instance_count} instances, "
            f"{self.triangle_count} triangles, accel={self.accel!r})"
        )


def look_at(eye, target, up=(0.0, 1.0, 0.0)):
    """The (3, 4) world-from-camera transform of a camera at ``eye`` looking at ``target``
    (coray's cameras look down -z with +y up)."""
    eye, target, up = (np.asarray(x, np.float64) for x in (eye, target, up))
    f = target - eye
    if not np.linalg.norm(f) > 0:
        _fail("eye, target: the camera must look somewhere (eye and target coincide)")
    f /= np.linalg.norm(f)
    r = np.cross(f, up)
    if not np.linalg.norm(r) > 1e-12:
        _fail("up: must not be parallel to the viewing direction")
    r /= np.linalg.norm(r)
    u = np.cross(r, f)
    return np.ascontiguousarray(np.column_stack([r, u, -f, eye]))


def _camera(bounds, view, eye, target, up, fov, width, height, spp, near):
    """The native camera: (world_from_camera (3, 4), width, height, fov, near, samples per pixel
    side). ``bounds()`` gives the scene's box, asked for only to frame it."""
    if view is not None:
        if eye is not None or target is not None:
            _fail("view: give a view file or eye and target, not both")
        m, w, h, vfov, vnear, sides = _coray.read_view(os.fspath(view))
        w, h = (width or w), (height or h)
        sides = sides if spp is None else _sides(spp)
        return m, w, h, float(fov if fov is not None else vfov), float(near if near is not None else vnear), sides
    fov = 45.0 if fov is None else float(fov)
    if target is None or eye is None:
        lo, hi = bounds()
        c, r = 0.5 * (lo + hi), 0.5 * max(float(np.linalg.norm(hi - lo)), 1e-6)
        if target is None:
            target = c
        if eye is None:
            eye = c + np.array([0.0, 0.0, r / math.sin(math.radians(fov) / 2)])
    m = look_at(eye, target, up)
    if near is None:
        near = 0.0
    return m, int(width or 800), int(height or 600), fov, float(near), _sides(16 if spp is None else spp)


def _sides(spp):
    sides = {1: 1, 4: 2, 16: 4}.get(spp)
    if sides is None:
        _fail(f"spp: expected 1, 4 or 16 samples per pixel (a regular grid in each pixel), got {spp!r}")
    return sides


class _Bar:
    """A progress bar: tqdm's (tqdm.auto, which notebooks show as a widget) where installed, else
    a line on stderr."""

    def __init__(self, total, desc):
        self.total, self.desc, self.shown = total, desc, 0
        try:
            from tqdm.auto import tqdm

            self.bar = tqdm(total=total, desc=desc, unit="px", unit_scale=True, leave=False)
        except ImportError:
            self.bar = None

    def __call__(self, done, total):
        if done == self.shown:
            return
        if self.bar is not None:
            self.bar.update(done - self.shown)
        else:
            sys.stderr.write(f"\r{self.desc}: {100.0 * done / max(total, 1):5.1f}%")
            if done >= total:
                sys.stderr.write("\n")
            sys.stderr.flush()
        self.shown = done

    def close(self):
        if self.bar is not None:
            self.bar.close()


def render(
    scene,
    view=None,
    *,
    eye=None,
    target=None,
    up=(0.0, 1.0, 0.0),
    fov=None,
    width=None,
    height=None,
    spp=None,
    near=None,
    threads=None,
    progress=True,
    region=None,
):
    """Renders ``scene`` into an (H, W, 3) float32 array of linear RGB (row 0 at the top), as
    ``coray render`` does: shading with shadow rays from every light, ``spp`` of 1, 4 or 16
    samples per pixel on a regular grid (16 by default). The camera is a view file (``view``),
    or ``eye`` and ``target`` (``fov`` degrees vertically, 45 by default), or without either one
    framing the scene from +z. ``progress``: True shows a bar (tqdm where installed), False
    none, a callable is called as ``progress(done_pixels, total_pixels)``. ``region`` (x0, y0, x1,
    y1) renders those pixels only, the whole render's bit for bit, into a (y1 - y0, x1 - x0, 3)
    array (as ``coray render --region`` does; coray.distributed renders by regions)."""
    if not isinstance(scene, Scene):
        _fail(f"scene: expected a coray.Scene, got {type(scene).__name__}")
    cam = _camera(lambda: scene.bounds, view, eye, target, up, fov, width, height, spp, near)
    w, h = cam[1], cam[2]
    if region is not None:
        try:
            region = tuple(int(x) for x in region)
        except (TypeError, ValueError):
            _fail(f"region: expected (x0, y0, x1, y1), got {region!r}")
        if len(region) != 4 or min(region) < 0:
            _fail(f"region: expected (x0, y0, x1, y1) of whole numbers, got {region!r}")
    bar = None
    if progress is True:
        x0, y0, x1, y1 = region if region is not None else (0, 0, w, h)
        bar = _Bar(max(x1 - x0, 0) * max(y1 - y0, 0), "coray render")
        cb = bar
    elif progress is False or progress is None:
        cb = None
    elif callable(progress):
        cb = progress
    else:
        _fail("progress: expected True, False or a callable")
    try:
        return scene._native.render(cam, threads=threads, progress=cb, region=region)
    finally:
        if bar is not None:
            bar.close()


def stats(scene, view=None, *, eye=None, target=None, up=(0.0, 1.0, 0.0), fov=None, width=None, height=None,
          spp=None, near=None, threads=None, direct=True, task_bytes=1 << 20):
    """The thesis's tables for a scene and camera (as ``coray stats --json`` writes them): the
    direct tracer's time per phase (``direct_phases``, table 2) and the deferred tracer's
    batches, transfers and phases on the CPU co-processor (``batches``, ``transfers``,
    ``deferred_phases``; table 3), as nested dicts; ``tables`` holds the printed tables. The
    camera as for ``render``."""
    if not isinstance(scene, Scene):
        _fail(f"scene: expected a coray.Scene, got {type(scene).__name__}")
    cam = _camera(lambda: scene.bounds, view, eye, target, up, fov, width, height, spp, near)
    text, tables = scene._native.stats(cam, threads=threads, direct=direct,
                                       task_bytes=int(task_bytes))
    out = json.loads(text)
    out["tables"] = tables
    return out
