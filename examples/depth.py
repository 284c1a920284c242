"""Casts a camera's rays on a trimesh model with coray and shows the depth image.

    pip install . trimesh matplotlib
    python examples/depth.py [MODEL.{ply,obj,stl,glb,...}] [-o depth.png]

Without a model it traces trimesh's icosphere, twisted a little (80k triangles).
"""

import argparse
import math
import time

import numpy as np
import trimesh

import coray


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("model", nargs="?", help="a mesh file trimesh reads (default: a twisted icosphere)")
    ap.add_argument("-o", "--output", default="depth.png", help="the image to write (default depth.png)")
    ap.add_argument("--size", default="640x480", help="WxH pixels (default 640x480)")
    a = ap.parse_args()
    w, h = map(int, a.size.lower().split("x"))
    if a.model:
        mesh = trimesh.load(a.model, force="mesh")
    else:
        mesh = trimesh.creation.icosphere(subdivisions=6)
        x, y, z = mesh.vertices.T
        ang = 1.5 * z
        mesh.vertices = np.column_stack([x * np.cos(ang) - y * np.sin(ang) * 0.6, x * np.sin(ang) + y * np.cos(ang), z])
    t0 = time.perf_counter()
    scene = coray.Scene.from_trimesh(mesh)
    print(f"{scene}: built in {time.perf_counter() - t0:.2f} s")

    # A pinhole camera looking at the model's centre from +z, one ray per pixel.
    lo, hi = scene.bounds
    centre, radius = 0.5 * (lo + hi), 0.5 * np.linalg.norm(hi - lo)
    fov = math.radians(40.0)
    eye = centre + [0.0, 0.0, radius / math.sin(fov / 2)]
    py, px = np.mgrid[0:h, 0:w]
    tan = math.tan(fov / 2)
    dirs = np.stack(
        [(2 * (px + 0.5) / w - 1) * tan * w / h, (1 - 2 * (py + 0.5) / h) * tan, -np.ones_like(px, float)], axis=-1
    )
    t0 = time.perf_counter()
    hits = scene.intersect(eye, dirs)  # origins broadcast against the (h, w, 3) directions
    dt = time.perf_counter() - t0
    print(f"{w * h} rays in {dt * 1e3:.1f} ms ({w * h / dt / 1e6:.1f} Mrays/s, {scene.packet_isa})")
    depth = hits["t"]  # along the view axis: the directions have depth 1

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(2 * w / 100, h / 100), dpi=100)
    ax[0].imshow(np.where(np.isfinite(depth), depth, np.nan), cmap="viridis")
    ax[0].set_title("depth")
    ax[1].imshow(0.5 + 0.5 * hits["normal"])
    ax[1].set_title("normal")
    for x in ax:
        x.axis("off")
    fig.tight_layout()
    fig.savefig(a.output)
    print(f"wrote {a.output}")


if __name__ == "__main__":
    main()
