"""Renders spread over a Dask cluster: one task per tile, the image assembled on the client.

>>> from dask.distributed import Client
>>> import coray.distributed
>>> client = Client("tcp://scheduler:8786")                        # doctest: +SKIP
>>> image = coray.distributed.render("/shared/scene/x.scene", "/shared/scene/x.view",
...                                  client=client, tile=128)      # doctest: +SKIP

Workers open the scene by its path (on storage they share: the scene folder, its objects, blobs
and stored BVHs, mapped rather than read), once per worker process, and keep it open for the
tasks that follow; nothing of the scene is pickled or scattered. Each task renders one tile
with ``coray.render(..., region=...)`` (the whole render's pixels bit for bit) on the worker's
threads and returns its pixels. A worker lost mid-task is replaced by Dask (its nanny) and the
scheduler runs its tiles again elsewhere (up to ``distributed.scheduler.allowed-failures`` times,
3 by default); ``retries`` re-runs a task that raised. A tile computed twice gives the same
pixels, and every tile's fingerprint is checked against the others', so the image is the
single-machine render's or an error.

As a command: ``python -m coray.distributed --scheduler tcp://HOST:8786 -s SCENE -v VIEW -o OUT``.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
import uuid

import numpy as np

from . import Scene, _Bar, _camera, _coray, _fail

__all__ = ["render", "tiles"]

# Per worker process: the scenes opened, by (path, accel, size, modification time), and the
# lock that a worker's task threads take to look them up.
_OPEN: dict = {}
_OPEN_LOCK = threading.Lock()


def _open(path, accel):
    st = os.stat(path)
    key = (path, accel, st.st_size, st.st_mtime_ns)
    with _OPEN_LOCK:
        s = _OPEN.get(key)
        if s is None:
            for k in [k for k in _OPEN if k[:2] == (path, accel)]:
                del _OPEN[k]  # the file changed: the old one is let go
            s = Scene.load(path, accel=accel)
            _OPEN[key] = s
    return s


def _worker_threads():
    try:
        from distributed import get_worker

        return get_worker().state.nthreads
    except Exception:
        return None


def _render_tile(path, accel, cam, region, threads):
    """One task: the pixels of ``region``; returns (region, pixels, the render's fingerprint,
    seconds opening, seconds rendering)."""
    t0 = time.perf_counter()
    s = _open(path, accel)
    t1 = time.perf_counter()
    px = s._native.render(cam, threads=threads or _worker_threads(), progress=None, region=region)
    return region, px, s._native.fingerprint(cam), t1 - t0, time.perf_counter() - t1


def tiles(width, height, tile):
    """The tiles of a ``width`` x ``height`` image: squares of side ``tile`` from its top-left
    corner, cut at its edges, row by row, as (x0, y0, x1, y1)."""
    if isinstance(tile, bool) or not isinstance(tile, (int, np.integer)) or tile < 1:
        _fail(f"tile: expected a positive number of pixels, got {tile!r}")
    return [(x, y, min(x + tile, width), min(y + tile, height))
            for y in range(0, height, tile) for x in range(0, width, tile)]


def render(scene, view=None, *, client=None, tile=128, retries=3, progress=True, threads=None, accel="bvh",
           report=None, eye=None, target=None, up=(0.0, 1.0, 0.0), fov=None, width=None, height=None, spp=None,
           near=None):
    """Renders the scene file ``scene`` (a path the workers can open: coray's ``.scene``, or a
    glTF or pbrt file, imported beside itself once) on a Dask cluster, as ``coray.render`` would
    on this machine, and returns the (H, W, 3) float32 image, bit for bit ``coray.render``'s.

    ``client``: a ``dask.distributed.Client`` (default: the current one). ``tile``: the side of
    each task's square, in pixels (128: at 800x600, 35 tasks, each long enough that Dask's
    per-task cost is small; see docs/benchmarks.md). ``retries``: how often a task that raised is
    run again (tasks of a lost worker are rescheduled by Dask anyway). ``threads``: per task (default: the worker's ``nthreads``). The camera
    as for ``coray.render``: a view file, or ``eye``/``target``/``fov``/``width``/``height``/``spp``.
    ``report``: a dict to fill with the tasks' timings (per task: seconds opening the scene and
    rendering; the wall time). A worker that cannot open the scene raises its error here.
    """
    if isinstance(scene, Scene):
        _fail("scene: expected the scene file's path (workers open it from shared storage), not a coray.Scene")
    path = os.path.abspath(os.fspath(scene))
    if client is None:
        from distributed import get_client

        try:
            client = get_client()
        except ValueError:
            _fail("client: no Dask client is running here; pass client= (dask.distributed.Client(...))")

    def bounds():
        return Scene.load(path, accel=accel).bounds

    cam = _camera(bounds, view, eye, target, up, fov, width, height, spp, near)
    w, h = cam[1], cam[2]
    parts = tiles(w, h, tile)
    token = uuid.uuid4().hex[:12]
    t0 = time.perf_counter()
    futures = [
        client.submit(_render_tile, path, accel, cam, r, threads, key=f"coray-tile-{token}-{r[0]}-{r[1]}",
                      retries=retries, pure=False)
        for r in parts
    ]
    from distributed import as_completed

    image = np.zeros((h, w, 3), np.float32)
    bar = _Bar(w * h, "coray.distributed") if progress is True else None
    cb = bar if bar is not None else (progress if callable(progress) else None)
    done, timings, first = 0, [], None
    try:
        for fut in as_completed(futures):
            (x0, y0, x1, y1), px, fingerprint, opened, rendered = fut.result()
            # Every worker must have rendered the same scene (a worker holding an older copy of
            # its files would not).
            first = fingerprint if first is None else first
            if fingerprint != first:
                raise RuntimeError(
                    f"tile {(x0, y0, x1, y1)} was rendered from another version of {path} (fingerprint"
                    f" {fingerprint:016x}, others {first:016x}): do all workers see the same files?")
            image[y0:y1, x0:x1] = px
            done += (x1 - x0) * (y1 - y0)
            timings.append({"region": (x0, y0, x1, y1), "open_seconds": opened, "render_seconds": rendered})
            if cb is not None:
                cb(done, w * h)
    except BaseException:
        client.cancel(futures)
        raise
    finally:
        if bar is not None:
            bar.close()
    if report is not None:
        report.update(tasks=len(parts), tile=tile, wall_seconds=time.perf_counter() - t0, per_task=timings)
    return image


def main(argv=None):
    ap = argparse.ArgumentParser(
        prog="python -m coray.distributed",
        description="Render a scene on a Dask cluster (workers open the scene from shared storage).")
    ap.add_argument("--scheduler", required=True, help="the Dask scheduler, such as tcp://HOST:8786")
    ap.add_argument("-s", "--scene", required=True, help="the scene file (.scene, .gltf, .glb, .pbrt), shared")
    ap.add_argument("-v", "--view", help="the view file (default: the imported view of a glTF or pbrt scene)")
    ap.add_argument("-o", "--output", required=True, help="the image: .hdfb, .png, .tga or .exr")
    ap.add_argument("--tile", type=int, default=128, help="pixels on a side of each task's tile (default 128)")
    ap.add_argument("--retries", type=int, default=3, help="re-runs of a task that raised (default 3)")
    a = ap.parse_args(argv)
    from distributed import Client

    view = a.view
    if view is None:
        # The import's names: NAME.coray/STEM.view, STEM the file's name less its last extension.
        stem = os.path.splitext(os.path.basename(a.scene))[0]
        view = os.path.join(a.scene + ".coray", stem + ".view")
        if not os.path.exists(view):
            Scene.load(a.scene)  # the import, once, here
    with Client(a.scheduler) as client:
        report = {}
        image = render(a.scene, view, client=client, tile=a.tile, retries=a.retries, report=report)
    _coray.write_image(a.output, image)
    print(f"rendered {image.shape[1]}x{image.shape[0]} in {report['tasks']} tasks in {report['wall_seconds']:.2f} s;"
          f" wrote {a.output}", file=sys.stderr)


if __name__ == "__main__":
    main()
