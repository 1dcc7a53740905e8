"""Crash tests (kill -9 part-way, then re-run) and the bad-input suite: one-line errors, non-zero exits,
and never a corrupt file under a final name."""
import os
import re
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from whugen.formats.atomic import TMP_MARK
from whugen.manifest import LOG, verify_manifest

from conftest import SMALL_FLIGHT

WHUGEN = [sys.executable, "-m", "whugen"]


def _run(args, **kw):
    return subprocess.run(WHUGEN + [str(a) for a in args], capture_output=True, text=True, **kw)


def _one_line_error(res, *needles):
    assert res.returncode != 0
    lines = [ln for ln in res.stderr.splitlines() if ln.strip() and "%|" not in ln and "it/s" not in ln]
    errs = [ln for ln in lines if ln.startswith("whugen: error:")]
    assert len(errs) == 1, res.stderr
    for n in needles:
        assert re.search(n, errs[0]), errs[0]
    return errs[0]


def _temporaries(root):
    return [p for p in Path(root).rglob(f"*{TMP_MARK}*")]


def _all_pngs_decode(root):
    for p in Path(root).rglob("*.png"):
        assert cv2.imread(str(p), cv2.IMREAD_UNCHANGED) is not None, p


def _kill_when(proc, cond, timeout=120):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if cond():
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
            return True
        if proc.poll() is not None:
            return False
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    return False


CRASH_FLIGHT = ["--strips", 3, "--images-per-strip", 5, "--image-size", 1600, 1152, "--gsd", 0.16]


def test_kill_9_during_render_then_rerun(tmp_path, small_town_dir):
    out = tmp_path / "fs"
    args = ["render", "--scene", small_town_dir, "-o", out, *CRASH_FLIGHT, "--jobs", 2]
    proc = subprocess.Popen(WHUGEN + [str(a) for a in args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    def complete_frames():     # a frame's three renames run in the background: its camera file may come first
        return {p.stem for p in (out / "Cams").glob("*.txt")
                if (out / "Images" / f"{p.stem}.png").is_file() and (out / "Depths" / f"{p.stem}.png").is_file()}

    assert _kill_when(proc, lambda: len(complete_frames()) >= 4 if (out / "Cams").is_dir() else False)
    complete = complete_frames()
    assert 4 <= len(complete) < 15, "the kill must land part-way"
    before = {n: (out / "Images" / f"{n}.png").stat().st_mtime_ns for n in complete}
    res = _run(args)
    assert res.returncode == 0, res.stderr
    names = sorted(p.stem for p in (out / "Cams").glob("*.txt"))
    assert len(names) == 15
    # no frame rendered twice: finished frames were kept, and the log has each frame done at most once
    assert {n: (out / "Images" / f"{n}.png").stat().st_mtime_ns for n in complete} == before
    log = (out / LOG).read_text()
    for n in names:
        assert log.count(f"render: {n} done") <= 1, n
    assert sum(log.count(f"render: {n} done") for n in names) >= 15 - len(complete)
    assert _temporaries(out) == []
    assert _run(["check", out]).returncode == 0
    assert verify_manifest(out)["ok"]


def test_kill_9_during_crop_then_rerun(tmp_path, small_fullsize):
    out = tmp_path / "mvs"
    args = ["crop", small_fullsize, "-o", out, "--views", 3, "--tile-size", 64, 32, "--jobs", 2]
    proc = subprocess.Popen(WHUGEN + [str(a) for a in args], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    units, frames = out / "reports" / "units", out / "reports" / "frames"
    # killed while frames are being cut (the unit reports come last, all in a moment, so a kill timed on
    # them lands after the end on a fast machine)
    assert _kill_when(proc, lambda: len(list(frames.glob("*.json"))) >= 2 if frames.is_dir() else False)
    n_done = len(list(units.glob("*.json"))) if units.is_dir() else 0
    assert n_done < 9 and len(list(frames.glob("*.json"))) < 15, "the kill must land part-way"
    res = _run(args)
    assert res.returncode == 0, res.stderr
    assert len(list(units.glob("*.json"))) == 9
    assert _temporaries(out) == []
    chk = _run(["check", out])
    assert chk.returncode == 0, chk.stdout
    assert verify_manifest(out)["ok"]


# ------------------------------------------------------------------------------------------ bad inputs
def test_truncated_png_in_a_full_size_set(tmp_path, small_fullsize):
    fs = tmp_path / "fs"
    shutil.copytree(small_fullsize, fs)
    victim = sorted((fs / "Images").glob("*.png"))[7]
    raw = victim.read_bytes()
    victim.write_bytes(raw[: len(raw) // 2])
    out = tmp_path / "mvs"
    res = _run(["crop", fs, "-o", out])
    _one_line_error(res, re.escape(str(victim)))
    assert _temporaries(out) == []
    _all_pngs_decode(out)


@pytest.mark.parametrize("kind", ["obj", "ply", "glb"])
def test_truncated_mesh_files(tmp_path, kind):
    import trimesh
    box = trimesh.creation.box((10, 10, 10))
    src = tmp_path / f"m.{kind}"
    box.export(src)
    raw = src.read_bytes()
    cut = raw[: raw.index(b"\nf ") + 4] if kind == "obj" else raw[: len(raw) - 40] if kind == "ply" else raw[: len(raw) // 2]
    src.write_bytes(cut)
    out = tmp_path / "scene"
    res = _run(["scene", "import", src, "-o", out])
    _one_line_error(res, re.escape(str(src)))
    assert not out.exists() or not any(p for p in out.rglob("*") if p.is_file())


def test_missing_texture(tmp_path):
    (tmp_path / "m.mtl").write_text("newmtl a\nmap_Kd gone.png\n")
    (tmp_path / "m.obj").write_text("mtllib m.mtl\nusemtl a\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvt 1 0\nvt 0 1\n"
                                    "f 1/1 2/2 3/3\n")
    res = _run(["scene", "import", tmp_path / "m.obj", "-o", tmp_path / "s"])
    _one_line_error(res, "m.obj", "texture")


@pytest.mark.parametrize("text,needle", [
    ("seed: 1\nflight: {strips: 2, wings: 3}\n", r"flight\.wings: unknown key"),
    ("seed: 1\nflight: {strips: two}\n", r"flight\.strips: expected int"),
    ("seed: [1]\n", r"seed: expected int"),
    ("seed: 1\nflight: {height_agl_m: 2000}\n", r"beyond the 16-bit depth PNG range"),
])
def test_bad_recipes(tmp_path, text, needle):
    rp = tmp_path / "r.yaml"
    rp.write_text("scene: {synth: {size_x_m: 150, size_y_m: 150}}\n" + text)
    out = tmp_path / "out"
    res = _run(["run", rp, "-o", out])
    _one_line_error(res, needle)
    for p in out.rglob("*.png") if out.exists() else []:
        assert cv2.imread(str(p), cv2.IMREAD_UNCHANGED) is not None


def _mount_tmpfs(path, opts):
    path.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(path)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")


def test_read_only_output_folder(tmp_path, small_town_dir):
    ro = tmp_path / "ro"
    if os.geteuid() == 0:
        _mount_tmpfs(ro, "ro,size=1m")
    else:
        ro.mkdir()
        ro.chmod(0o555)
    try:
        res = _run(["render", "--scene", small_town_dir, "-o", ro / "fs", "--image-size", 200, 200])
        _one_line_error(res, re.escape(str(ro / "fs")), "cannot write output|Read-only|Permission denied")
    finally:
        if os.geteuid() == 0:
            subprocess.run(["umount", str(ro)])


def test_full_disk_tmpfs(tmp_path, small_town_dir):
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root; the ulimit -f test covers this")
    disk = tmp_path / "disk"
    _mount_tmpfs(disk, "size=3m")
    try:
        out = disk / "fs"
        res = _run(["render", "--scene", small_town_dir, "-o", out, "--strips", 2, "--images-per-strip", 3,
                    "--image-size", 1152, 768, "--gsd", 0.25, "--force"])     # past the estimate's refusal
        _one_line_error(res, "No space left on device")
        assert _temporaries(out) == []
        _all_pngs_decode(out)
    finally:
        subprocess.run(["umount", str(disk)])


def test_full_disk_ulimit_f(tmp_path, small_town_dir):
    out = tmp_path / "fs"
    limit = 400_000          # bytes: the small files fit, the first frame's PNGs do not

    def cap():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    res = subprocess.run(WHUGEN + ["render", "--scene", str(small_town_dir), "-o", str(out), "--strips", "1",
                                   "--images-per-strip", "2", "--image-size", "1152", "768", "--gsd", "0.25"],
                         capture_output=True, text=True, preexec_fn=cap)
    _one_line_error(res, "File too large")
    assert _temporaries(out) == []
    _all_pngs_decode(out)
    assert not list((out / "Images").glob("*.png"))
