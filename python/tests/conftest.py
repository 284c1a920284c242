"""Fixtures: the `coray` command (to compare the package with), and a generated scene."""

import os
import pathlib
import subprocess

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]


def coray_bin():
    """The command built beside the package: $CORAY_BIN, else target/release, else target/debug."""
    env = os.environ.get("CORAY_BIN")
    if env:
        return env
    for profile in ("release", "debug"):
        p = ROOT / "target" / profile / "coray"
        if p.is_file():
            return str(p)
    pytest.skip("the coray command is not built (cargo build --release, or set CORAY_BIN)")


@pytest.fixture(scope="session")
def coray_cmd():
    exe = coray_bin()

    def run(*args):
        r = subprocess.run([exe, *map(str, args)], capture_output=True, text=True)
        assert r.returncode == 0, f"coray {' '.join(map(str, args))} failed:\n{r.stderr}"
        return r

    return run


@pytest.fixture(scope="session")
def dragons(tmp_path_factory, coray_cmd):
    """The built-in "dragons" scene at a small detail and size: (scene file, view file)."""
    d = tmp_path_factory.mktemp("dragons")
    coray_cmd("gen", "dragons", "-o", d, "--detail", "0.05", "--size", "96x72", "--multisample", "1")
    return d / "dragons.scene", d / "dragons.view"


def random_rays(scene_bounds, n, seed):
    """Rays from points around the scene's box towards points inside it, (n, 8) float32 rows."""
    rng = np.random.default_rng(seed)
    lo, hi = scene_bounds
    c, e = 0.5 * (lo + hi), hi - lo
    o = c + (rng.random((n, 3)) - 0.5) * 3.0 * e
    t = c + (rng.random((n, 3)) - 0.5) * e
    rays = np.zeros((n, 8), np.float32)
    rays[:, 0:3] = o
    rays[:, 4:7] = t - o
    rays[:, 7] = np.inf
    return rays


def read_npy(path):
    return np.load(path)


def read_hdfb(path):
    b = pathlib.Path(path).read_bytes()
    assert b[:4] == b"HDFB"
    w, h, c = np.frombuffer(b[8:20], "<u4")
    return np.frombuffer(b[20:], "<f4").reshape(h, w, c)
