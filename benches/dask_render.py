#!/usr/bin/env python3
"""coray.distributed on Dask against `coray render` on this machine, and what N machines would give.

    python3 benches/dask_render.py [--runs 5] [--size 800x600] [--tiles "64 128 256"]

Scene: the built-in "dragons" (`coray gen dragons`, 216k triangles, 6 instances, 4 lights),
800x600 at 16 samples per pixel. Timed, medians of --runs, interleaved:
- `coray render --threads 2`: its own "rendered ... in S s" figure (loading and writing excluded);
- coray.render(threads=2) in this process (the Python package, the same render);
- coray.distributed.render on a LocalCluster of 1 worker process of 1 thread, and of 2 worker
  processes of 1 thread each (loopback), the scene opened by the workers before timing (a warm
  run), for each --tiles size. Per task: the worker's own render time and the time to open the
  scene (a cached lookup after the first task); the overhead per task is the wall time times the
  workers, less the tasks' time, over the tasks (with one worker: Dask's scheduling, the pixels'
  transfer and the assembly; with two, also a worker's idle time at the end).

Setup: the virtual environment out/pybench (benches/python.py makes it) with coray and
dask[distributed] installed from this checkout and PyPI; the script runs itself in it.
"""

import argparse
import json
import os
import pathlib
import platform
import re
import statistics
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
VENV = pathlib.Path(os.environ.get("PYBENCH_VENV", ROOT / "out" / "pybench"))
OUT = pathlib.Path(os.environ.get("OUT", ROOT / "out" / "dask-bench"))


def setup():
    py = VENV / "bin" / "python"
    if not py.exists():
        subprocess.run([sys.executable, "-m", "venv", str(VENV)], check=True)
    subprocess.run([str(py), "-m", "pip", "install", "-q", "dask[distributed]", str(ROOT)], check=True)
    os.execv(str(py), [str(py), __file__, "--in-venv", *sys.argv[1:]])


def main():
    ap = argparse.ArgumentParser(description="coray.distributed against coray render")
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--size", default="800x600")
    ap.add_argument("--tiles", default="64 128 256")
    ap.add_argument("--in-venv", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if not a.in_venv:
        setup()
    import numpy as np
    from distributed import Client, LocalCluster

    import coray
    import coray.distributed

    OUT.mkdir(parents=True, exist_ok=True)
    subprocess.run(["cargo", "build", "--release", "--quiet"], cwd=ROOT, check=True)
    exe = str(ROOT / "target" / "release" / "coray")
    subprocess.run([exe, "gen", "dragons", "-o", str(OUT), "--size", a.size, "--multisample", "2"], check=True,
                   capture_output=True)
    scene, view = str(OUT / "dragons.scene"), str(OUT / "dragons.view")
    model = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")), "?")
    print(f"# {time.strftime('%Y-%m-%d', time.gmtime())} {platform.machine()}, {os.cpu_count()} cores, {model}")
    print(f"# benches/dask_render.py --runs {a.runs} --size {a.size} --tiles \"{a.tiles}\"")
    tiles = [int(t) for t in a.tiles.split()]
    clusters = {}
    for workers in (1, 2):
        cl = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                          host="127.0.0.1")
        clusters[workers] = (cl, Client(cl))
    s = coray.Scene.load(scene)
    ref = coray.render(s, view, threads=2, progress=False)
    runs = {k: [] for k in ["cli", "python"] + [f"dask{w}-{t}" for w in (1, 2) for t in tiles]}
    over = {f"dask{w}-{t}": [] for w in (1, 2) for t in tiles}
    task_render = {f"dask{w}-{t}": [] for w in (1, 2) for t in tiles}
    opens = []
    for w, (_, c) in clusters.items():  # warm: the workers open the scene
        rep = {}
        coray.distributed.render(scene, view, client=c, tile=tiles[0], progress=False, report=rep)
        opens.append(max(x["open_seconds"] for x in rep["per_task"]))
    for _ in range(a.runs):
        r = subprocess.run([exe, "render", "-s", scene, "-v", view, "-o", str(OUT / "x.hdfb"), "--threads", "2"],
                           check=True, capture_output=True, text=True)
        runs["cli"].append(float(re.search(r" in ([0-9.]+) s on", r.stderr).group(1)))
        t0 = time.perf_counter()
        coray.render(s, view, threads=2, progress=False)
        runs["python"].append(time.perf_counter() - t0)
        for w, (_, c) in clusters.items():
            for t in tiles:
                rep = {}
                img = coray.distributed.render(scene, view, client=c, tile=t, progress=False, report=rep)
                assert np.array_equal(img.view(np.uint32), ref.view(np.uint32)), "not the same image"
                k = f"dask{w}-{t}"
                runs[k].append(rep["wall_seconds"])
                busy = sum(x["render_seconds"] + x["open_seconds"] for x in rep["per_task"])
                over[k].append((rep["wall_seconds"] * w - busy) / rep["tasks"])
                task_render[k].append(statistics.mean(x["render_seconds"] for x in rep["per_task"]))
    for _, (cl, c) in clusters.items():
        c.close()
        cl.close()
    med = {k: statistics.median(v) for k, v in runs.items()}
    print(f"coray render --threads 2: {med['cli']:.3f} s; coray.render(threads=2): {med['python']:.3f} s;"
          f" a worker's first open of the scene: {max(opens) * 1e3:.0f} ms")
    res = {"cli": runs["cli"], "python": runs["python"], "dask": []}
    for t in tiles:
        n = len(coray.distributed.tiles(*map(int, a.size.split("x")), t))
        for w in (1, 2):
            k = f"dask{w}-{t}"
            o, tr = statistics.median(over[k]), statistics.median(task_render[k])
            print(f"tile {t:>3} ({n:>4} tasks), {w} worker(s) x 1 thread: {med[k]:.3f} s"
                  f" (x{med[f'dask1-{t}'] / med[k]:.2f} over 1 worker; {med[k] / med['cli']:.2f} x coray render --threads 2);"
                  f" per task: {'overhead' if w == 1 else 'overhead and idle'} {o * 1e3:.1f} ms,"
                  f" render {tr * 1e3:.1f} ms on average ({100 * o / tr:.1f}%)")
            res["dask"].append({"tile": t, "tasks": n, "workers": w, "wall": runs[k], "overhead_per_task": over[k],
                                "median_task_render": task_render[k]})
    (OUT / "results.json").write_text(json.dumps(res, indent=1) + "\n")
    print(f"# wrote {OUT / 'results.json'}")


if __name__ == "__main__":
    main()
