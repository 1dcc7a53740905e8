"""The executor: local processes and a real Dask LocalCluster give the same outputs; dead workers and
failing tasks; manifests, journals and logs."""
import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from whugen.formats.atomic import LOCK_NAME, atomic_write_text
from whugen.manifest import JOURNAL, LOG, MANIFEST, StepRecord, verify_manifest
from whugen.flight import FlightConfig, plan_flight
from whugen.parallel import ExecutorConfig, TaskFailures, run_tasks
from whugen.steps.render import render_flight

from conftest import SMALL_FLIGHT

distributed = pytest.importorskip("distributed")

UNSTABLE = {LOG, JOURNAL, "render.json"}    # times, completion order, the scene's path


def _init(out):
    return Path(out)


def _square(out, x):
    atomic_write_text(out / f"{x}.txt", f"{x * x}\n")
    return x * x


def _kill_once(out, x):
    """Kills its own worker process (SIGKILL, mid-task) the first time it sees task 2."""
    marker = out / f"killed-{x}"
    if x == 2 and not marker.exists():
        marker.write_text("1")
        os.kill(os.getpid(), signal.SIGKILL)
    return _square(out, x)


def _fails_on_3(out, x):
    if x == 3:
        raise RuntimeError("task 3 always breaks")
    return _square(out, x)


EXECUTORS = [ExecutorConfig(jobs=1), ExecutorConfig(jobs=2), ExecutorConfig(dask_local=2)]


def _data_files(root):
    root = Path(root)
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file() and p.name not in UNSTABLE}


@pytest.mark.parametrize("ex", EXECUTORS, ids=["jobs1", "jobs2", "dask2"])
def test_every_executor_runs_every_task(tmp_path, ex):
    got = dict(run_tasks(_square, range(6), executor=ex, init=_init, init_args=(str(tmp_path),)))
    assert got == {i: i * i for i in range(6)}
    assert sorted(p.name for p in tmp_path.glob("*.txt")) == [f"{i}.txt" for i in range(6)]


@pytest.mark.parametrize("ex", EXECUTORS[1:], ids=["jobs2", "dask2"])
def test_a_worker_killed_mid_task_is_retried(tmp_path, ex):
    rec = StepRecord(tmp_path, "test")
    got = dict(run_tasks(_kill_once, range(5), executor=ex, init=_init, init_args=(str(tmp_path),),
                         record=rec))
    rec.close()
    assert got == {i: i * i for i in range(5)}
    assert (tmp_path / "killed-2").exists()                 # it really died once
    assert all((tmp_path / f"{i}.txt").read_text() == f"{i * i}\n" for i in range(5))
    assert set(rec.entries()) == {str(i) for i in range(5)}


@pytest.mark.parametrize("ex", EXECUTORS, ids=["jobs1", "jobs2", "dask2"])
def test_a_task_failing_three_times_is_reported_and_the_rest_finish(tmp_path, ex):
    rec = StepRecord(tmp_path, "test")
    done = {}
    with pytest.raises(TaskFailures, match=r"1 of 5 tasks failed \(3: RuntimeError: task 3 always breaks\)") as e:
        for t, r in run_tasks(_fails_on_3, range(5), executor=ex, init=_init, init_args=(str(tmp_path),),
                              record=rec):
            done[t] = r
    rec.close()
    assert "\n" not in str(e.value)
    assert done == {0: 0, 1: 1, 2: 4, 4: 16}
    log = (tmp_path / LOG).read_text()
    if not ex.uses_dask:          # Dask retries inside the cluster; locally every attempt is logged
        assert log.count("3 failed (attempt") == 3
    assert "4 of 5 tasks" in log and "1 failed" in log


def _stopped_inside_compiled_code(out, x):
    """Task 2 ends as SIGTERM inside a compiled call ends: the handler's Terminated raised while the call
    returns, which CPython turns into a SystemError caused by it."""
    from whugen.cli import Terminated
    if x == 2:
        try:
            raise Terminated
        except Terminated as stop:
            raise SystemError("CPUDispatcher(<function k>) returned a result with an exception set") from stop
    return _square(out, x)


def test_sigterm_inside_a_compiled_call_stops_the_run_and_is_not_retried(tmp_path):
    """In-process tasks (one job): a stop that surfaces as a SystemError is the stop, not a failed attempt
    (before, the task was retried and the run went on to the end, the SIGTERM lost)."""
    from whugen.cli import Terminated
    rec = StepRecord(tmp_path, "test")
    done = {}
    with pytest.raises(Terminated):
        for t, r in run_tasks(_stopped_inside_compiled_code, range(5), executor=ExecutorConfig(jobs=1),
                              init=_init, init_args=(str(tmp_path),), record=rec):
            done[t] = r
    rec.close()
    assert done == {0: 0, 1: 1}
    assert not (tmp_path / "3.txt").exists()
    log = (tmp_path / LOG).read_text()
    assert "failed (attempt" not in log
    assert "2 of 5 tasks done" in log and "3 not run (stopped)" in log


def _plan(small_town):
    from whugen.flight import FlightConfig, plan_flight
    return plan_flight(FlightConfig(**{**SMALL_FLIGHT, "strips": 2, "images_per_strip": 3}), small_town.bounds_xy,
                       small_town.ground_z_m)


def test_dask_render_is_byte_identical_to_local_and_survives_a_killed_worker(tmp_path, small_town, small_town_dir):
    plan = _plan(small_town)
    render_flight(str(small_town_dir), plan, tmp_path / "local", jobs=1)
    # a two-worker LocalCluster of our own, so that the test can kill one of its workers mid-run
    from distributed import Client, LocalCluster
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as client:
        pids = list(client.run(os.getpid).values())
        out = tmp_path / "dask"

        def killer():
            t0 = time.time()
            while time.time() - t0 < 60 and not (out / "Images").is_dir():
                time.sleep(0.01)
            while time.time() - t0 < 60 and not any((out / "Images").glob("*.png")):
                time.sleep(0.01)
            os.kill(pids[0], signal.SIGKILL)

        th = threading.Thread(target=killer)
        th.start()
        res = render_flight(str(small_town_dir), plan, out, executor=ExecutorConfig(scheduler=cluster.scheduler_address),
                            )
        th.join()
    assert res["rendered"] == len(plan.images)
    assert list(out.rglob("*.tmp-*")) == []
    a, b = _data_files(tmp_path / "local"), _data_files(out)
    assert a.keys() == b.keys() and MANIFEST in a
    assert [k for k in a if a[k] != b[k]] == []


def test_manifest_lists_every_file_and_check_manifest_finds_damage(tmp_path, small_town, capsys):
    from whugen.cli import main
    plan = _plan(small_town)
    out = tmp_path / "fs"
    render_flight(small_town, plan, out, provenance={"recipe": {"seed": 11}})
    doc = json.loads((out / MANIFEST).read_text())
    assert doc["step"] == "render" and doc["seed"] == 11 and doc["recipe"] == {"seed": 11}
    assert doc["whugen_version"]
    files = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file()
                   and p.name not in (MANIFEST, LOG, JOURNAL, LOCK_NAME))
    assert sorted(doc["files"]) == files
    import hashlib
    p = out / "Cams" / f"{plan.images[1].name}.txt"
    assert doc["files"][f"Cams/{p.name}"]["sha256"] == hashlib.sha256(p.read_bytes()).hexdigest()
    with pytest.raises(SystemExit) as e:
        main(["check", "--manifest", str(out)])
    assert e.value.code == 0
    # damage one depth map: check --manifest names it, and a re-run renders that frame alone again
    dp = out / "Depths" / f"{plan.images[2].name}.png"
    raw = bytearray(dp.read_bytes())
    raw[100] ^= 0xFF
    dp.write_bytes(bytes(raw))
    assert verify_manifest(out)["changed"] == [f"Depths/{dp.name}"]
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main(["check", "--manifest", str(out)])
    assert e.value.code == 1 and f"changed: Depths/{dp.name}" in capsys.readouterr().out
    res = render_flight(small_town, plan, out, provenance={"recipe": {"seed": 11}})
    assert res["rendered"] == 1 and res["skipped"] == len(plan.images) - 1
    assert verify_manifest(out)["ok"]


def test_crop_and_stereo_on_dask_match_local_processes(tmp_path, small_fullsize):
    from whugen.steps.crop import CropConfig, crop
    from whugen.steps.stereo import StereoConfig, stereo
    cfg = CropConfig(views=3, tile_w=256, tile_h=128)
    crop(small_fullsize, tmp_path / "mvs1", cfg, jobs=1)
    crop(small_fullsize, tmp_path / "mvs2", cfg, executor=ExecutorConfig(dask_local=2))
    a, b = _data_files(tmp_path / "mvs1"), _data_files(tmp_path / "mvs2")
    assert a.keys() == b.keys() and [k for k in a if a[k] != b[k]] == []
    scfg = StereoConfig(tile_w=256, tile_h=128)
    stereo(small_fullsize, tmp_path / "st1", scfg, jobs=2)
    stereo(small_fullsize, tmp_path / "st2", scfg, executor=ExecutorConfig(dask_local=2))
    a, b = _data_files(tmp_path / "st1"), _data_files(tmp_path / "st2")
    assert a.keys() == b.keys() and [k for k in a if a[k] != b[k]] == []
    assert verify_manifest(tmp_path / "mvs2")["ok"] and verify_manifest(tmp_path / "st2")["ok"]


def test_sample_tiles_in_parallel_match_one_process(tmp_path, small_town, small_town_dir):
    from whugen.steps.sample import sample_scene
    sample_scene(small_town, tmp_path / "a", 1.0, 100.0)
    sample_scene(small_town, tmp_path / "b", 1.0, 100.0, executor=ExecutorConfig(jobs=2),
                 scene_dir=small_town_dir)
    a, b = _data_files(tmp_path / "a"), _data_files(tmp_path / "b")
    assert a.keys() == b.keys() and len(a) > 3 and [k for k in a if a[k] != b[k]] == []


def test_a_real_cluster_with_two_thread_workers_keeps_complete_journals(tmp_path, small_town, small_town_dir,
                                                                        dask_cluster):
    plan = plan_flight(FlightConfig(**SMALL_FLIGHT), small_town.bounds_xy, small_town.ground_z_m)
    render_flight(str(small_town_dir), plan, tmp_path / "local")
    out = tmp_path / "dask"
    render_flight(str(small_town_dir), plan, out, executor=ExecutorConfig(scheduler=dask_cluster))
    a, b = _data_files(tmp_path / "local"), _data_files(out)
    assert a.keys() == b.keys() and [k for k in a if a[k] != b[k]] == []
    # every journal line credits a frame with exactly its own three files, with their true hashes
    import hashlib
    entries = StepRecord(out, "render").entries()
    assert sorted(entries) == sorted(im.name for im in plan.images)
    for name, files in entries.items():
        assert sorted(files) == sorted([f"Images/{name}.png", f"Depths/{name}.png", f"Cams/{name}.txt"])
        for rel, (size, sha) in files.items():
            raw = (out / rel).read_bytes()
            assert size == len(raw) and sha == hashlib.sha256(raw).hexdigest()
    # damage one frame's image and camera file: the re-run renders that frame alone and repairs both
    victim = plan.images[7].name
    img, cam = out / "Images" / f"{victim}.png", out / "Cams" / f"{victim}.txt"
    raw = bytearray(img.read_bytes())
    raw[5000] ^= 0xFF
    img.write_bytes(bytes(raw))
    cam.write_text(cam.read_text() + "\n")
    assert set(verify_manifest(out)["changed"]) == {f"Images/{victim}.png", f"Cams/{victim}.txt"}
    res = render_flight(str(small_town_dir), plan, out, executor=ExecutorConfig(scheduler=dask_cluster))
    assert res["rendered"] == 1 and res["frames_detail"][0]["name"] == victim
    assert verify_manifest(out)["ok"]
    assert _data_files(out) == b
    # crop and stereo on the same cluster give the local bytes too
    from whugen.steps.crop import CropConfig, crop
    from whugen.steps.stereo import StereoConfig, stereo
    cfg = CropConfig(views=3, tile_w=256, tile_h=128)
    crop(out, tmp_path / "mvs_local", cfg)
    crop(out, tmp_path / "mvs_dask", cfg, executor=ExecutorConfig(scheduler=dask_cluster))
    assert _data_files(tmp_path / "mvs_local") == _data_files(tmp_path / "mvs_dask")
    stereo(out, tmp_path / "st_local", StereoConfig(tile_w=256, tile_h=128))
    stereo(out, tmp_path / "st_dask", StereoConfig(tile_w=256, tile_h=128), executor=ExecutorConfig(scheduler=dask_cluster))
    assert _data_files(tmp_path / "st_local") == _data_files(tmp_path / "st_dask")
