"""Small real inputs shared by the tests: analytic planes and boxes, a small built-in town."""
import numpy as np
import pytest

from whugen.scene.core import Scene, single_texture_scene


def plane_scene(z_m=0.0, half_m=400.0, texture=None, uv_repeat=1.0):
    """A square plane at height z_m, two triangles, uv (0..uv_repeat) across it (image convention)."""
    tex = np.full((8, 8, 3), 128, np.uint8) if texture is None else texture
    V = np.array([[-half_m, -half_m, z_m], [half_m, -half_m, z_m], [half_m, half_m, z_m], [-half_m, half_m, z_m]])
    F = np.array([[0, 1, 2], [0, 2, 3]])
    UV = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], float) * uv_repeat
    return single_texture_scene(V, F, UV, tex)


def box_on_plane(box_xy=(-10.0, -10.0, 10.0, 10.0), height_m=30.0, ground_half_m=300.0):
    """A closed box (4 walls + roof) standing on a ground plane at z = 0; materials: 0 ground, 1 wall, 2 roof.

    The atlas holds three flat colours so every pixel tells which surface it sees.
    """
    x0, y0, x1, y1 = box_xy
    g = ground_half_m
    V = [[-g, -g, 0], [g, -g, 0], [g, g, 0], [-g, g, 0]]
    F = [[0, 1, 2], [0, 2, 3]]
    M = [0, 0]
    corners = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    for k in range(4):
        (ax, ay), (bx, by) = corners[k], corners[(k + 1) % 4]
        n = len(V)
        V += [[ax, ay, 0], [bx, by, 0], [bx, by, height_m], [ax, ay, height_m]]
        F += [[n, n + 1, n + 2], [n, n + 2, n + 3]]
        M += [1, 1]
    n = len(V)
    V += [[x, y, height_m] for x, y in corners]
    F += [[n, n + 1, n + 2], [n, n + 2, n + 3]]
    M += [2, 2]
    atlas = np.zeros((4, 12, 3), np.uint8)
    atlas[:, 0:4] = (50, 200, 50)     # ground: green
    atlas[:, 4:8] = (200, 50, 50)     # walls: red
    atlas[:, 8:12] = (50, 50, 200)    # roof: blue
    mats = np.array([[0, 0, 4, 4, 0, 1], [4, 0, 4, 4, 0, 1], [8, 0, 4, 4, 0, 1]], np.int32)
    V = np.array(V, float)
    return Scene(V, np.array(F), np.zeros((len(V), 2)), np.array(M), np.full((len(F), 3), 128), atlas, mats, {})


@pytest.fixture(scope="session")
def small_town():
    from whugen.scene.synth import SynthConfig, synth_town
    return synth_town(SynthConfig(size_x_m=360, size_y_m=360, seed=11))


@pytest.fixture(scope="session")
def small_town_dir(tmp_path_factory, small_town):
    d = tmp_path_factory.mktemp("town")
    small_town.save(d)
    return d


SMALL_FLIGHT = dict(strips=3, images_per_strip=5, width_px=1152, height_px=768, gsd_m=0.25)


@pytest.fixture(scope="session")
def small_fullsize(tmp_path_factory, small_town):
    """A full-size set of the small town: 3 strips of 5 images, 1152 x 768 px at 0.25 m."""
    from whugen.flight import FlightConfig, plan_flight
    from whugen.steps.render import render_flight
    plan = plan_flight(FlightConfig(**SMALL_FLIGHT), small_town.bounds_xy, small_town.ground_z_m)
    out = tmp_path_factory.mktemp("fullsize") / "fs"
    render_flight(small_town, plan, out)
    return out


@pytest.fixture(scope="session")
def small_mvs(tmp_path_factory, small_fullsize):
    from whugen.steps.crop import CropConfig, crop
    out = tmp_path_factory.mktemp("mvs") / "mvs"
    res = crop(small_fullsize, out, CropConfig(tile_w=256, tile_h=128))
    return out, res


# ------------------------------------------------------------------------------------------ a real cluster
@pytest.fixture(scope="session")
def dask_cluster():
    """A real `dask scheduler` and a real `dask worker --nthreads 2` (the usual way to start one), as separate
    processes on localhost; yields the scheduler address."""
    import os
    import signal
    import socket
    import time
    import subprocess
    import shutil as _sh
    if _sh.which("dask") is None:
        pytest.skip("the dask command is not installed")
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    addr = f"tcp://127.0.0.1:{port}"
    procs = [subprocess.Popen(["dask", "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)]
    from distributed import Client
    procs.append(subprocess.Popen(["dask", "worker", addr, "--nthreads", "2", "--nworkers", "1", "--no-dashboard"],
                                  stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
    t0 = time.time()
    while True:
        try:
            with Client(addr, timeout=5) as c:
                info = c.scheduler_info()["workers"]
                if info:
                    assert [w["nthreads"] for w in info.values()] == [2]
                    break
        except (OSError, TimeoutError):
            pass
        assert time.time() - t0 < 60, "the cluster did not come up"
        time.sleep(0.5)
    yield addr
    for p in procs[::-1]:
        os.killpg(p.pid, signal.SIGTERM)
        p.wait(30)
