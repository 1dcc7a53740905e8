"""One writer per folder, folders that remember what they hold, and the careless user's inputs: every case
ends in one line (exit 2), nothing corrupt under a final name, and nothing of the finished work lost."""
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from whugen import WhugenError
from whugen.formats.atomic import FolderLock, LOCK_NAME, atomic_write_text, recording
from whugen.manifest import JOURNAL, MANIFEST, StepRecord, read_manifest, verify_manifest

from test_reliability import WHUGEN, _one_line_error, _run, _temporaries

FLIGHT = ["--strips", 3, "--images-per-strip", 5, "--image-size", 1152, 768, "--gsd", 0.25]
BIG_FLIGHT = ["--strips", 3, "--images-per-strip", 5, "--image-size", 2304, 1536, "--gsd", 0.125]


@pytest.fixture(scope="module")
def rendered(tmp_path_factory, small_town_dir):
    out = tmp_path_factory.mktemp("careless") / "fs"
    res = _run(["render", "--scene", small_town_dir, "-o", out, *FLIGHT, "--quiet"])
    assert res.returncode == 0, res.stderr
    return out


def _copy(src, dst):
    shutil.copytree(src, dst)
    (dst / LOCK_NAME).unlink(missing_ok=True)
    return dst


def _snapshot(root):
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(Path(root).rglob("*"))
            if p.is_file() and p.name not in ("whugen.log", JOURNAL, LOCK_NAME)}


# ------------------------------------------------------------------------------------------ per-task records
def test_records_of_tasks_running_at_once_in_threads_stay_apart(tmp_path):
    """The Dask --nthreads 2 case: two tasks in two threads of one process, writes interleaved."""
    start = threading.Barrier(2)
    got = {}

    def task(k):
        with recording() as rec:
            start.wait()
            for i in range(20):
                atomic_write_text(tmp_path / f"{k}-{i}.txt", f"{k} {i}\n")
                time.sleep(0.001)
        got[k] = sorted(Path(p).name for p, _, _ in rec.files)

    ts = [threading.Thread(target=task, args=(k,)) for k in ("a", "b")]
    for t in ts:
        t.start()
    for t in ts:
        t.join()
    assert got["a"] == sorted(f"a-{i}.txt" for i in range(20))
    assert got["b"] == sorted(f"b-{i}.txt" for i in range(20))


def test_a_file_is_on_disk_before_it_is_renamed(tmp_path, monkeypatch):
    """fdatasync of the temporary comes before os.replace: a power loss cannot leave a renamed empty file."""
    events = []
    real_sync, real_replace = os.fdatasync, os.replace
    monkeypatch.setattr(os, "fdatasync", lambda fd: (events.append("sync"), real_sync(fd))[1])
    monkeypatch.setattr(os, "replace", lambda a, b: (events.append("rename"), real_replace(a, b))[1])
    atomic_write_text(tmp_path / "x.txt", "hello\n")
    assert events == ["sync", "rename"] and (tmp_path / "x.txt").read_text() == "hello\n"


def test_a_tasks_files_are_flushed_together_before_any_is_renamed(tmp_path, monkeypatch):
    """Inside a task nothing reaches its final name until the task ends; then the file system is flushed
    once (syncfs), before the first rename, and every file is complete with no temporary left."""
    import whugen.formats.atomic as atomic
    events = []
    real_sync, real_replace = atomic.sync_files, os.replace
    monkeypatch.setattr(atomic, "sync_files", lambda paths: (events.append("sync"), real_sync(paths))[1])
    monkeypatch.setattr(os, "replace", lambda a, b: (events.append("rename"), real_replace(a, b))[1])
    with recording() as rec:
        for i in range(30):
            atomic_write_text(tmp_path / f"t{i}.txt", f"tile {i}\n" * 1000)
        assert not list(tmp_path.glob("t*.txt")) and len(_temporaries(tmp_path)) == 30
    assert events == ["sync"] + ["rename"] * 30
    assert [(tmp_path / f"t{i}.txt").read_text() for i in range(30)] == [f"tile {i}\n" * 1000 for i in range(30)]
    assert not _temporaries(tmp_path) and len(rec.files) == 30


def test_the_flush_is_real_syncfs_or_each_file(tmp_path, monkeypatch):
    """sync_files reaches the disk: through syncfs where the C library has it, else an fdatasync a file."""
    import whugen.formats.atomic as atomic
    files = [tmp_path / f"f{i}" for i in range(3)]
    for f in files:
        f.write_bytes(b"x" * 4096)
    calls = []
    real = os.fdatasync
    monkeypatch.setattr(os, "fdatasync", lambda fd: (calls.append(fd), real(fd))[1])
    atomic.sync_files(files)
    assert calls == [] if atomic._SYNCFS is not None else len(calls) == 3
    monkeypatch.setattr(atomic, "_SYNCFS", None)
    atomic.sync_files(files)
    assert len(calls) == 3


def test_a_task_that_fails_leaves_none_of_its_files(tmp_path):
    """A failing task: no file under a final name, no temporary; the step re-runs it whole."""
    (tmp_path / "old.txt").write_text("kept\n")
    with pytest.raises(RuntimeError, match="encoder broke"):
        with recording():
            atomic_write_text(tmp_path / "a.txt", "a\n")
            atomic_write_text(tmp_path / "old.txt", "replaced\n")
            raise RuntimeError("encoder broke")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old.txt"]
    assert (tmp_path / "old.txt").read_text() == "kept\n"


# ------------------------------------------------------------------------------------------ one writer
def test_a_second_writer_is_refused_naming_the_first(tmp_path, small_town_dir):
    out = tmp_path / "fs"
    args = ["render", "--scene", small_town_dir, "-o", out, *BIG_FLIGHT, "--quiet"]
    first = subprocess.Popen(WHUGEN + [str(a) for a in args], stderr=subprocess.PIPE, text=True)
    t0 = time.time()
    while not (out / LOCK_NAME).is_file() or not (out / LOCK_NAME).read_text().strip():
        assert time.time() - t0 < 60 and first.poll() is None
        time.sleep(0.02)
    # another flight into the same folder at the same time
    second = _run(["render", "--scene", small_town_dir, "-o", out, *BIG_FLIGHT, "--height", 400])
    _one_line_error(second, "another whugen run is writing here", f"pid {first.pid}")
    assert first.wait(120) == 0, first.stderr.read()
    assert _run(["check", out, "--quiet"]).returncode == 0
    assert verify_manifest(out)["ok"]


def test_the_lock_of_a_killed_run_is_taken_over(tmp_path, small_town_dir):
    out = tmp_path / "fs"
    args = ["render", "--scene", small_town_dir, "-o", out, *BIG_FLIGHT, "--quiet"]
    proc = subprocess.Popen(WHUGEN + [str(a) for a in args], stderr=subprocess.DEVNULL, start_new_session=True)
    t0 = time.time()
    while not (out / "Cams").is_dir() or not list((out / "Cams").glob("*.txt")):
        assert time.time() - t0 < 60
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert f"pid {proc.pid}" in (out / LOCK_NAME).read_text()        # the dead holder's note is still there
    res = _run(args)
    assert res.returncode == 0, res.stderr
    assert len(list((out / "Cams").glob("*.txt"))) == 15 and verify_manifest(out)["ok"]


def test_one_process_cannot_hold_a_folder_twice(tmp_path):
    with FolderLock(tmp_path, "render"):
        with pytest.raises(WhugenError, match="already being written by this process"):
            FolderLock(tmp_path, "crop").acquire()
    with FolderLock(tmp_path, "crop"):      # released: free again
        pass


# ------------------------------------------------------------------------------------------ remembered inputs
@pytest.mark.parametrize("change,what", [(["--height", 400], "of another flight"),
                                         (["--interval", 0.2], r"made with other settings \(--interval\)")])
def test_another_flight_or_setting_on_a_finished_folder_is_refused(tmp_path, rendered, small_town_dir, change, what):
    out = _copy(rendered, tmp_path / "fs")
    before = _snapshot(out)
    res = _run(["render", "--scene", small_town_dir, "-o", out, *FLIGHT, *change])
    _one_line_error(res, f"already holds a render {what}", "--overwrite")
    assert _snapshot(out) == before


def test_another_scene_on_a_finished_folder_is_refused_and_overwrite_renders_it(tmp_path, rendered):
    out = _copy(rendered, tmp_path / "fs")
    other = tmp_path / "town2"
    assert _run(["scene", "synth", "-o", other, "--size", 360, "--seed", 12, "--quiet"]).returncode == 0
    before = _snapshot(out)
    _one_line_error(_run(["render", "--scene", other, "-o", out, *FLIGHT]), "another (flight and )?scene")
    assert _snapshot(out) == before
    res = _run(["render", "--scene", other, "-o", out, *FLIGHT, "--overwrite", "--quiet"])
    assert res.returncode == 0, res.stderr
    assert _snapshot(out)["Images/002_3.png"] != before["Images/002_3.png"]
    assert _run(["check", out, "--quiet"]).returncode == 0 and verify_manifest(out)["ok"]


def test_overwrite_with_a_smaller_flight_leaves_no_frame_of_the_old_one(tmp_path, rendered, small_town_dir):
    out = _copy(rendered, tmp_path / "fs")
    res = _run(["render", "--scene", small_town_dir, "-o", out, "--strips", 1, "--images-per-strip", 3,
                "--image-size", 1152, 768, "--gsd", 0.25, "--overwrite", "--quiet"])
    assert res.returncode == 0, res.stderr
    names = sorted(p.stem for p in (out / "Cams").glob("*.txt"))
    assert names == ["001_1", "001_2", "001_3"]
    assert sorted(p.stem for p in (out / "Images").glob("*.png")) == names
    assert verify_manifest(out)["ok"] and not verify_manifest(out)["extra"]


def test_flight_options_with_a_plan_are_refused(tmp_path, rendered, small_town_dir):
    res = _run(["render", "--scene", small_town_dir, "--plan", rendered / "plan.yaml", "-o", tmp_path / "x",
                "--strips", 4, "--image-size", 500, 500])
    _one_line_error(res, r"--image-size, --strips cannot be combined with --plan|--strips, --image-size cannot")
    assert not (tmp_path / "x").exists()


def test_crop_of_a_changed_full_size_set_is_refused(tmp_path, rendered, small_town_dir):
    fs = _copy(rendered, tmp_path / "fs")
    mvs = tmp_path / "mvs"
    assert _run(["crop", fs, "-o", mvs, "--views", 3, "--tile-size", 256, 128, "--quiet"]).returncode == 0
    assert _run(["render", "--scene", small_town_dir, "-o", fs, *FLIGHT, "--height", 500, "--overwrite",
                 "--quiet"]).returncode == 0
    before = _snapshot(mvs)
    _one_line_error(_run(["crop", fs, "-o", mvs, "--views", 3, "--tile-size", 256, 128]),
                    "already holds a crop of another full-size set")
    assert _snapshot(mvs) == before


@pytest.mark.parametrize("inside", [False, True])
def test_crop_or_stereo_into_the_full_size_set_is_refused(tmp_path, rendered, inside):
    fs = _copy(rendered, tmp_path / "fs")
    before = _snapshot(fs)
    target = fs / "mvs" if inside else fs
    for step in ("crop", "stereo"):
        _one_line_error(_run([step, fs, "-o", target]), "must not be the full-size set")
    assert _snapshot(fs) == before and json.loads((fs / MANIFEST).read_text())["step"] == "render"


# ------------------------------------------------------------------------------------------ resumed = once
@pytest.mark.parametrize("step", ["crop", "stereo"])
def test_a_resumed_step_writes_the_same_manifest_as_one_run(tmp_path, rendered, step):
    once, twice = tmp_path / "once", tmp_path / "twice"
    extra = ["--views", 3, "--tile-size", 256, 128] if step == "crop" else ["--tile-size", 256, 128]
    assert _run([step, rendered, "-o", once, *extra, "--quiet"]).returncode == 0
    assert _run([step, rendered, "-o", twice, *extra, "--quiet"]).returncode == 0
    # damage one task's output: the re-run redoes it alone
    reports = sorted((twice / "reports").rglob("*.json"))
    victim = reports[1]
    victim.unlink()
    res = _run([step, rendered, "-o", twice, *extra, "--quiet"])
    assert res.returncode == 0, res.stderr
    a, b = read_manifest(once), read_manifest(twice)
    assert a == b
    assert (once / f"{step}_report.json").read_bytes() == (twice / f"{step}_report.json").read_bytes()


# ------------------------------------------------------------------------------------------ bad files
def _edit_cam(path, line, text):
    lines = path.read_text().splitlines()
    lines[line] = text
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("damage,needle", [
    (lambda fs: _edit_cam(fs / "Cams" / "002_3.txt", 1, "1.0 0.0 0.0 nan"), "non-finite"),
    (lambda fs: _edit_cam(fs / "Cams" / "002_3.txt", 8, "nan 600.0 0.1"), "non-finite"),
    (lambda fs: (fs / "Cams" / "002_3.txt").unlink(), "002_3 has no camera file"),
    (lambda fs: (fs / "Depths" / "002_3.png").unlink(), "002_3 has no depth"),
])
def test_check_fails_bad_camera_files_in_one_report(tmp_path, rendered, damage, needle):
    fs = _copy(rendered, tmp_path / "fs")
    damage(fs)
    res = _run(["check", fs])
    assert res.returncode == 1 and "Traceback" not in res.stderr, res.stderr
    assert needle in res.stdout and "FAIL" in res.stdout


def test_check_fails_a_frame_of_another_size(tmp_path, rendered):
    import cv2
    fs = _copy(rendered, tmp_path / "fs")
    p = fs / "Images" / "002_3.png"
    cv2.imwrite(str(p), cv2.resize(cv2.imread(str(p)), (1000, 700)))
    res = _run(["check", fs])
    assert res.returncode == 1 and "1000 x 700" in res.stdout and "Traceback" not in res.stderr


@pytest.mark.parametrize("step", ["crop", "stereo"])
@pytest.mark.parametrize("damage,needle", [
    (lambda fs: (fs / "Cams" / "002_3.txt").unlink(), "incomplete full-size set.*002_3 has no camera file"),
    (lambda fs: (fs / "Images" / "002_4.png").unlink(), "incomplete full-size set.*002_4 has no image"),
    (lambda fs: __import__("cv2").imwrite(str(fs / "Images" / "002_3.png"), __import__("numpy").zeros((700, 1000, 3),
                                                                                                    "uint8")),
     r"002_3.png: 1000 x 700 px, but its camera file says 1152 x 768"),
    (lambda fs: _edit_cam(fs / "Cams" / "002_3.txt", 1, "1.0 0.0 0.0 inf"), "non-finite"),
])
def test_crop_and_stereo_refuse_broken_sets_before_writing(tmp_path, rendered, step, damage, needle):
    fs = _copy(rendered, tmp_path / "fs")
    damage(fs)
    out = tmp_path / "out"
    _one_line_error(_run([step, fs, "-o", out]), needle)
    assert not out.exists() or not [p for p in out.rglob("*.png")]


def test_damaged_records_give_one_line_or_are_redone(tmp_path, rendered, small_town_dir):
    out = _copy(rendered, tmp_path / "fs")
    # a journal line of the wrong shape is ignored: its task is checked like any other and kept or redone
    with open(out / JOURNAL, "a") as fh:
        fh.write('{"task": "002_3", "files": ["Images/002_3.png"]}\n["not", "a", "record"]\n')
    res = _run(["render", "--scene", small_town_dir, "-o", out, *FLIGHT, "--quiet"])
    assert res.returncode == 0, res.stderr
    # a manifest whose files are a list
    doc = json.loads((out / MANIFEST).read_text())
    doc["files"] = list(doc["files"])
    (out / MANIFEST).write_text(json.dumps(doc))
    _one_line_error(_run(["check", "--manifest", out]), "not a whugen manifest")
    # a truncated render.json
    info = (out / "render.json").read_text()
    (out / "render.json").write_text(info[: len(info) // 2])
    _one_line_error(_run(["render", "--scene", small_town_dir, "-o", out, *FLIGHT]), "render.json: unreadable")
    _one_line_error(_run(["crop", out, "-o", tmp_path / "m"]), "render.json: unreadable")


@pytest.mark.parametrize("extra,needle", [
    (["--interval", "nan"], r"depth interval must be a number in \[0.0001, 100\] m, got nan"),
    (["--interval", "inf"], r"got inf"),
    (["--interval", "0"], r"got 0.0"),
    (["--gsd", "1e-9"], r"GSD must be a number in"),
    (["--gsd", "nan"], r"GSD must be a number in"),
    (["--height", "inf"], r"flying height must be a number in"),
    (["--image-size", "100000", "100000"], r"width_px must be an integer in \[1, 32768\]"),
    (["--image-size", "20000", "20000"], r"400 MP, more than the 200 MP"),
    (["--strips", "100000"], r"would see none of the scene"),
    (["--forward-overlap", "0.999999", "--area", "-3000,-3000,3000,3000"], r"more than the 100,000 a plan may hold"),
    (["--scheduler", "garbage"], r"cannot reach the Dask scheduler at 'garbage'"),
    (["--area", "nan,0,10,10"], r"area must be finite XMIN,YMIN,XMAX,YMAX"),
])
def test_absurd_numbers_are_refused_up_front(tmp_path, small_town_dir, extra, needle):
    out = tmp_path / "fs"
    t0 = time.time()
    res = _run(["render", "--scene", small_town_dir, "-o", out, *extra])
    _one_line_error(res, needle)
    assert time.time() - t0 < 30
    assert not out.exists() or not list(out.rglob("*.png"))


def test_absurd_plans_are_refused_fast(tmp_path, small_town_dir):
    for extra, needle in ((["--strips", "100000"], "would see none of the scene"),
                          (["--gsd", "1e-9"], "GSD must be a number in")):
        t0 = time.time()
        _one_line_error(_run(["plan", "--scene", small_town_dir, "-o", tmp_path / "p.yaml", *extra]), needle)
        assert time.time() - t0 < 20
    assert not (tmp_path / "p.yaml").exists()


def test_pairs_all_refuses_units_whose_order_differs(tmp_path, small_town_dir):
    """An irregular block (a shorter first strip): the distance order of views differs between units."""
    from whugen.flight import FlightConfig, FlightPlan, plan_flight
    from whugen.scene.core import Scene
    sc = Scene.load(small_town_dir)
    plan = plan_flight(FlightConfig(strips=3, images_per_strip=5, width_px=1152, height_px=768, gsd_m=0.25),
                       sc.bounds_xy, sc.ground_z_m)
    d = plan.to_dict()
    for im in d["images"]:            # strip 3 sits a little further off its neighbour on its west end
        if im["strip"] == 3 and im["index"] <= 2:
            im["C_world"][1] += 25.0
    p = tmp_path / "plan.yaml"
    FlightPlan.load_dict(d).save(p)
    fs = tmp_path / "fs"
    assert _run(["render", "--scene", small_town_dir, "--plan", p, "-o", fs, "--quiet"]).returncode == 0
    out = tmp_path / "mvs"
    _one_line_error(_run(["crop", fs, "-o", out, "--views", 5, "--tile-size", 256, 128, "--pairs", "all"]),
                    "--pairs all: one pair.txt serves every unit", "use --pairs default")
    assert not out.exists() or not list(out.rglob("*.png"))


# ------------------------------------------------------------------------------------------ signals
def _render_proc(out, small_town_dir):
    return subprocess.Popen(WHUGEN + [str(a) for a in ["render", "--scene", small_town_dir, "-o", out, *BIG_FLIGHT,
                                                       "--jobs", 2, "--quiet"]],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def _wait_frames(out, n, proc):
    t0 = time.time()
    while not (out / "Cams").is_dir() or len(list((out / "Cams").glob("*.txt"))) < n:
        assert time.time() - t0 < 90 and proc.poll() is None
        time.sleep(0.02)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["sigterm", "kill9"])
def test_workers_die_with_their_parent_and_write_nothing_after(tmp_path, small_town_dir, sig):
    out = tmp_path / "fs"
    proc = _render_proc(out, small_town_dir)
    _wait_frames(out, 2, proc)
    kids = subprocess.run(["pgrep", "-P", str(proc.pid)], capture_output=True, text=True).stdout.split()
    assert len(kids) >= 2
    proc.send_signal(sig)
    rc = proc.wait(60)
    if sig == signal.SIGTERM:
        assert rc == 143 and "terminated; the finished work is kept" in proc.stderr.read()
    time.sleep(1.0)
    assert [k for k in kids if Path(f"/proc/{k}").exists() and "zombie" not in
            Path(f"/proc/{k}/status").read_text().lower()] == []
    frames = sorted(p.name for p in (out / "Cams").iterdir())
    time.sleep(3.0)
    assert sorted(p.name for p in (out / "Cams").iterdir()) == frames      # nobody writes after the parent died
    res = _run(["render", "--scene", small_town_dir, "-o", out, *BIG_FLIGHT, "--jobs", 2, "--quiet"])
    assert res.returncode == 0, res.stderr
    assert len(list((out / "Cams").glob("*.txt"))) == 15 and _temporaries(out) == [] and verify_manifest(out)["ok"]


def test_crop_fixed_range_judges_tiles_as_check_does(tmp_path, rendered):
    """One validity rule: a fixed range the loaders would cut a tile's depths with is refused by crop, and the
    narrowest range crop accepts passes `whugen check`."""
    import numpy as np
    from whugen.steps.crop import CropConfig, crop
    from whugen.formats.images import read_depth_png
    iv = 0.1

    def cfg(rng):
        return CropConfig(views=3, tile_w=256, tile_h=128, depth_range="fixed", fixed_range_m=rng)

    crop(rendered, tmp_path / "wide", cfg((0.0, 1000.0)))
    tiles = [read_depth_png(p) for p in sorted((tmp_path / "wide").rglob("Depths/*/*/*.png"))]
    d = np.concatenate([t[t > 0] for t in tiles])
    lo, hi = float(d.min()), float(d.max())
    # loaders keep (min + iv, min + (D - 2) iv]: the narrowest range on the 0.1 m grid that keeps every depth
    dmin = np.floor((lo - iv) / iv - 1e-6) * iv
    dmax = dmin + (np.ceil((hi - dmin) / iv - 1e-6) + 2) * iv
    res = crop(rendered, tmp_path / "ok", cfg((round(dmin, 6), round(dmax, 6))))
    assert res["tiles"] > 0
    assert _run(["check", tmp_path / "ok", "--quiet"]).returncode == 0
    for k, bad in enumerate(((dmin + iv, dmax), (dmin, dmax - iv))):
        with pytest.raises(WhugenError, match="outside the fixed range"):
            crop(rendered, tmp_path / f"bad{k}", cfg((round(bad[0], 6), round(bad[1], 6))))


def test_a_resumed_render_writes_the_same_manifest_as_one_run(tmp_path, rendered, small_town_dir):
    out = _copy(rendered, tmp_path / "fs")
    for n in ("001_2", "003_5"):
        (out / "Images" / f"{n}.png").unlink()
    (out / MANIFEST).unlink()
    res = _run(["render", "--scene", small_town_dir, "-o", out, *FLIGHT, "--quiet"])
    assert res.returncode == 0, res.stderr
    assert read_manifest(out) == read_manifest(rendered)
