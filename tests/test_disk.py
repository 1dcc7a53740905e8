"""The disk a run writes to (#32): estimates before any work, a run refused for want of space with nothing
written, a full disk that ends the run in one line (not every later task failing in turn), and a re-run
that resumes once there is room."""
from __future__ import annotations

import hashlib
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from whugen import WhugenError
from whugen.disk import Space, folder_bytes, free_bytes, human_bytes

WHUGEN = [sys.executable, "-m", "whugen"]
FLIGHT = ["--strips", "2", "--images-per-strip", "3", "--image-size", "1152", "768", "--gsd", "0.25"]


def _run(args, **kw):
    return subprocess.run(WHUGEN + [str(a) for a in args], capture_output=True, text=True, **kw)


def _error_line(res):
    assert res.returncode != 0, res.stderr
    errs = [ln for ln in res.stderr.splitlines() if ln.startswith("whugen: error:")]
    assert len(errs) == 1, res.stderr
    return errs[0]


@pytest.fixture
def tmpfs(tmp_path):
    """A small file system of its own (root only): (mount point, remount(size))."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    mnt = tmp_path / "disk"
    mnt.mkdir()

    def mount(size, remount=False):
        opts = f"remount,size={size}" if remount else f"size={size}"
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(mnt)], capture_output=True, text=True)
        if r.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")

    yield mnt, mount
    subprocess.run(["umount", str(mnt)], capture_output=True)


def _hashes(root):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in Path(root).rglob("*") if p.is_file() and p.suffix in (".png", ".txt")}


def test_estimates_match_what_is_written(tmp_path, small_town):
    """The estimate made before any frame exists (on a probe of the scene) against the bytes the render, the
    crop and the stereo steps then write: within 15 % each."""
    from whugen.flight import FlightConfig, plan_flight
    from whugen.recipe import estimate_flight
    from whugen.steps.crop import CropConfig, crop
    from whugen.steps.render import RenderSettings, render_flight
    from whugen.steps.stereo import StereoConfig, stereo

    plan = plan_flight(FlightConfig(strips=3, images_per_strip=4, width_px=1152, height_px=768, gsd_m=0.25),
                       small_town.bounds_xy, small_town.ground_z_m)
    ccfg, scfg = CropConfig(views=5, tile_w=256, tile_h=128), StereoConfig(tile_w=256, tile_h=128)
    est = estimate_flight(plan, RenderSettings(), small_town, ccfg, scfg)
    render_flight(small_town, plan, tmp_path / "fs")
    crop(tmp_path / "fs", tmp_path / "mvs", ccfg)
    stereo(tmp_path / "fs", tmp_path / "st", scfg)
    for step, folder in (("render", "fs"), ("crop", "mvs"), ("stereo", "st")):
        written = folder_bytes(tmp_path / folder)
        assert abs(est.steps[step] / written - 1) < 0.15, (step, est.steps[step], written)
    # a finished folder has nothing left to write
    again = estimate_flight(plan, RenderSettings(), small_town, None, None, out=tmp_path / "none")
    assert again.steps["render"] == est.steps["render"]


def test_dry_run_and_plan_write_nothing(tmp_path):
    recipe = tmp_path / "r.yaml"
    recipe.write_text(yaml.safe_dump({"seed": 3, "scene": {"synth": {"size_x_m": 300.0, "size_y_m": 300.0}},
                                      "flight": {"strips": 2, "images_per_strip": 3, "width_px": 1152,
                                                 "height_px": 768, "gsd_m": 0.25},
                                      "crop": {"views": 3, "tile_w": 256, "tile_h": 128},
                                      "stereo": {"tile_w": 256, "tile_h": 128}}))
    out = tmp_path / "out"
    res = _run(["run", recipe, "-o", out, "--dry-run"])
    assert res.returncode == 0, res.stderr
    for step in ("scene", "render", "crop", "stereo", "total"):
        assert re.search(rf"^\s+{step}\s+[\d.]+ [kMG]?B", res.stdout, re.M), res.stdout
    assert "free there" in res.stdout and "the run fits" in res.stdout
    assert not out.exists()


def test_refused_for_want_of_space_with_nothing_written(tmp_path, tmpfs, small_town_dir):
    mnt, mount = tmpfs
    mount("2m")
    res = _run(["render", "--scene", small_town_dir, "-o", mnt / "fs", *FLIGHT])
    line = _error_line(res)
    assert re.search(r"needs about [\d.]+ MB and its file system has [\d.]+ [kM]B free", line), line
    assert "--force" in line
    assert list(mnt.iterdir()) == []            # not even the folder
    recipe = tmp_path / "r.yaml"
    recipe.write_text(yaml.safe_dump({"seed": 3, "scene": {"synth": {"size_x_m": 300.0, "size_y_m": 300.0}},
                                      "flight": {"strips": 2, "images_per_strip": 3, "width_px": 1152,
                                                 "height_px": 768, "gsd_m": 0.25}}))
    line = _error_line(_run(["run", recipe, "-o", mnt / "run"]))
    assert "this recipe needs about" in line and "scene" in line, line
    assert list(mnt.iterdir()) == []            # the town was not built either
    dry = _run(["run", recipe, "-o", mnt / "run", "--dry-run"])     # says what the run would, exit 1
    assert dry.returncode == 1 and "the run would be refused:" in dry.stdout, dry.stdout + dry.stderr
    assert "this recipe needs about" in dry.stdout and list(mnt.iterdir()) == []


@pytest.mark.parametrize("where", ["--jobs 1", "--jobs 2", "--dask-local 2"])
def test_full_disk_ends_the_run_and_a_rerun_resumes(tmp_path, tmpfs, small_town_dir, where):
    """--force past the estimate into a disk that holds about two frames: the run stops at the first full
    write (no frame tried again, none started after), says so in one line; with room, a re-run finishes
    without touching the frames already there, and the set checks."""
    mnt, mount = tmpfs
    mount("5m")
    out = mnt / "fs"
    ex = where.split()
    jobs = int(ex[1])
    res = _run(["render", "--scene", small_town_dir, "-o", out, *FLIGHT, "--force", *ex])
    line = _error_line(res)
    assert "Traceback" not in res.stderr and "distributed" not in res.stderr, res.stderr   # one line, no worker logs
    assert re.search(r"render: the disk is full \(No space left on device .*\); stopped after \d of 6 frames", line), line
    assert "re-run to resume" in line and "more needed" in line or "stopped after 0" in line, line
    log = (out / "whugen.log").read_text()
    assert "attempt 2" not in log, log
    failed = re.findall(r"(\d{3}_\d) failed", log)
    assert 1 <= len(failed) <= jobs, log        # only the frames in flight when the disk filled
    done = re.search(r"(\d) of 6 frames done.*not run \(stopped\)", log)
    assert done, log
    before = _hashes(out / "Images")
    mount("64m", remount=True)
    res = _run(["render", "--scene", small_town_dir, "-o", out, *FLIGHT, *ex])
    assert res.returncode == 0, res.stderr
    after = _hashes(out / "Images")
    assert len(after) == 6
    assert all(after[k] == v for k, v in before.items())
    assert _run(["check", out]).returncode == 0


def test_space_refined_stops_a_run_that_will_not_fit(tmpfs):
    """The bytes of the first tasks against the free space of a real file system."""
    mnt, mount = tmpfs
    mount("4m")
    free = free_bytes(mnt)
    sp = Space(mnt)
    sp.refined("render", "frame", 1, 100, 10 * free)          # one task is not yet a measure
    sp.refined("render", "frame", 2, 1, 0.5 * free)           # the one left fits
    with pytest.raises(WhugenError, match=r"render: the first 2 frames wrote .* each: the other 5 need about "
                                          r".* has .* free; stopped with the 2 kept"):
        sp.refined("render", "frame", 2, 5, 0.5 * free)
    Space(mnt, force=True).refined("render", "frame", 2, 5, 0.5 * free)    # --force goes on


def test_human_bytes():
    assert human_bytes(0) == "0 B"
    assert human_bytes(999) == "999 B"
    assert human_bytes(1234567) == "1.2 MB"
    assert human_bytes(78e9) == "78.0 GB"


def test_png_level_writes_smaller_files_of_the_same_pixels(tmp_path, small_town_dir):
    """--png-level 9 in two worker processes and in this one: every PNG decodes (with OpenCV and with whugen's
    reader) to the pixels of the default fast writer's, in fewer bytes."""
    import cv2
    from whugen.formats.images import read_png_stored
    flight = ["--strips", "1", "--images-per-strip", "3", "--image-size", "768", "512", "--gsd", "0.25"]
    for name, extra in (("fast", []), ("nine", ["--png-level", 9, "--jobs", 2])):
        res = _run(["render", "--scene", small_town_dir, "-o", tmp_path / name, *flight, *extra])
        assert res.returncode == 0, res.stderr
        res = _run(["crop", tmp_path / name, "-o", tmp_path / f"{name}-mvs", "--views", 3, "--tile-size", 256, 128,
                    *(["--png-level", 9] if extra else [])])
        assert res.returncode == 0, res.stderr
    for a_root, b_root in (("fast", "nine"), ("fast-mvs", "nine-mvs")):
        pngs = sorted(p.relative_to(tmp_path / a_root) for p in (tmp_path / a_root).rglob("*.png")
                      if "check" not in p.name)
        assert len(pngs) >= 6
        smaller = 0
        for rel in pngs:
            a, b = tmp_path / a_root / rel, tmp_path / b_root / rel
            assert (cv2.imread(str(a), cv2.IMREAD_UNCHANGED) == cv2.imread(str(b), cv2.IMREAD_UNCHANGED)).all(), rel
            assert (read_png_stored(a) == read_png_stored(b)).all(), rel
            smaller += b.stat().st_size < a.stat().st_size
        assert smaller >= 0.9 * len(pngs), (a_root, smaller, len(pngs))
    assert _run(["check", tmp_path / "nine-mvs"]).returncode == 0
    res = _run(["render", "--scene", small_town_dir, "-o", tmp_path / "bad", *flight, "--png-level", 10])
    assert res.returncode == 2 and "--png-level" in res.stderr


def test_recipe_png_level_is_checked(tmp_path):
    from whugen.recipe import parse_recipe
    assert parse_recipe({"png_level": 6}).png_level == 6
    for bad in (0, 10, "9"):
        with pytest.raises(WhugenError, match="png_level"):
            parse_recipe({"png_level": bad}, "r.yaml")


def test_a_rig_flight_and_its_omvs_crop_are_estimated(tmp_path, small_town):
    """The render of an oblique5 flight (float depth, normals) within 15 % of what it writes; the OMVS crop
    at most a quarter above (it counts the sky crops it will not write) and never below."""
    from whugen.flight import FlightConfig, plan_flight
    from whugen.recipe import estimate_flight
    from whugen.steps.crop import CropConfig
    from whugen.steps.omvs import OmvsConfig, crop_omvs
    from whugen.steps.render import RenderSettings, render_flight
    plan = plan_flight(FlightConfig(strips=2, images_per_strip=2, width_px=1536, height_px=1024, gsd_m=0.1,
                                    height_agl_m=150.0, rig="oblique5"), small_town.bounds_xy, small_town.ground_z_m)
    est = estimate_flight(plan, RenderSettings(), small_town, CropConfig(), None)
    render_flight(small_town, plan, tmp_path / "rig")
    crop_omvs(tmp_path / "rig", tmp_path / "omvs", OmvsConfig())
    written = {k: folder_bytes(tmp_path / d) for k, d in (("render", "rig"), ("crop", "omvs"))}
    assert abs(est.steps["render"] / written["render"] - 1) < 0.15, (est.steps, written)
    assert 1.0 <= est.steps["crop"] / written["crop"] < 1.25, (est.steps, written)


def test_a_folder_of_another_kind_is_refused_before_the_estimate(tmp_path, small_fullsize, small_town_dir):
    """Render into a multi-view set, crop into a full-size set: the one line is the refusal, with no
    estimate said before it."""
    mvs = tmp_path / "mvs"
    assert _run(["crop", small_fullsize, "-o", mvs, "--views", 3, "--tile-size", 256, 128]).returncode == 0
    for args in (["render", "--scene", small_town_dir, "-o", mvs, *FLIGHT],
                 ["stereo", small_fullsize, "-o", mvs]):
        res = _run(args)
        assert res.returncode == 2 and "holds a multi-view set" in res.stderr, res.stderr
        assert "to write into" not in res.stderr, res.stderr
