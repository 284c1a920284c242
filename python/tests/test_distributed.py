"""coray.distributed on a LocalCluster of 2 worker processes on loopback: the image equals
coray.render's bit for bit, also when a worker is killed with SIGKILL mid-render; a scene the
workers cannot open is a clear error, not a hang."""

import os
import signal
import time

import numpy as np
import pytest

import coray
import coray.distributed

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                       dashboard_address=None, host="127.0.0.1")
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


@pytest.fixture(scope="module")
def scene(tmp_path_factory, coray_cmd):
    d = tmp_path_factory.mktemp("dist")
    coray_cmd("gen", "dragons", "-o", d, "--detail", "0.1", "--size", "160x120", "--multisample", "2")
    return d / "dragons.scene", d / "dragons.view"


def test_distributed_image_equals_render(client, scene):
    scene_file, view_file = scene
    ref = coray.render(coray.Scene.load(scene_file), view_file, progress=False)
    for tile in (32, 50):
        report = {}
        img = coray.distributed.render(scene_file, view_file, client=client, tile=tile, progress=False,
                                       report=report)
        assert img.shape == ref.shape == (120, 160, 3)
        np.testing.assert_array_equal(img.view(np.uint32), ref.view(np.uint32))
        assert report["tasks"] == len(coray.distributed.tiles(160, 120, tile))
    # Workers keep the scene open between tasks: on each worker, it was opened once.
    opened = client.run(lambda: len(coray.distributed._OPEN))
    assert all(v == 1 for v in opened.values()), opened


def test_a_worker_killed_mid_render_and_the_image_is_the_same(client, scene):
    scene_file, view_file = scene
    ref = coray.render(coray.Scene.load(scene_file), view_file, progress=False)
    pids = client.run(os.getpid)
    killed = []

    def kill_one(done, total):
        # A quarter of the way in, SIGKILL the worker process that is not this one's.
        if not killed and done >= total // 4:
            pid = sorted(pids.values())[0]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    img = coray.distributed.render(scene_file, view_file, client=client, tile=16, progress=kill_one, retries=5)
    assert killed
    np.testing.assert_array_equal(img.view(np.uint32), ref.view(np.uint32))
    # The nanny has restarted the worker (a new process).
    client.wait_for_workers(2, timeout=60)
    assert killed[0] not in client.run(os.getpid).values()


def test_a_scene_the_workers_cannot_open_is_a_clear_error(client, tmp_path):
    missing = tmp_path / "nowhere" / "x.scene"
    view = tmp_path / "x.view"
    view.write_text('<view><buffer width="8" height="8"/><camera fov="50" near="0.01" multisample="0">'
                    '<transform type="translate" x="0" y="0" z="-5"/></camera></view>\n')
    t0 = time.perf_counter()
    with pytest.raises(OSError) as e:
        coray.distributed.render(missing, view, client=client, tile=4, retries=1, progress=False)
    assert "x.scene" in str(e.value)
    assert time.perf_counter() - t0 < 60
    with pytest.raises(ValueError, match="path"):
        coray.distributed.render(coray.Scene([(np.eye(3, dtype=np.float32), [[0, 1, 2]])]), view, client=client)
    with pytest.raises(ValueError, match="tile"):
        coray.distributed.render(missing, view, client=client, tile=0)
