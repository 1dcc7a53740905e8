"""A run that keeps only what it is asked for (#32, item 3): without the full-size set in ``keep:`` the run
renders a block of frames at a time, cuts it, and releases the frames no later unit or pair needs. Real
renders of a small town, real crops and stereo sets, compared file by file with a run that keeps
everything; kill -9 part-way, a damaged tile and changed options on a finished folder."""
from __future__ import annotations

import hashlib
import json
import re
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from whugen import WhugenError
from whugen.dataset.check import check
from whugen.manifest import StepRecord, content_digests, file_digest, format_verification, verify_manifest
from whugen.flight import plan_flight
from whugen.recipe import load_recipe, parse_recipe, run_recipe
from whugen.steps.stream import peak_frames

RECIPE = {
    "seed": 5,
    "scene": {"synth": {"size_x_m": 300.0, "size_y_m": 300.0, "detail": 0.5}},
    "flight": {"strips": 3, "images_per_strip": 5, "width_px": 768, "height_px": 512, "gsd_m": 0.3},
    "crop": {"views": 5, "tile_w": 256, "tile_h": 128},
    "stereo": {"tile_w": 256, "tile_h": 128},
    "split": {"train": [1, 4, 5, 6], "test": [2, 3]},
    "jobs": 2,
}
LAYERED = {**RECIPE, "render": {"layers": ["semantic", "visibility"]}}
#: what a run writes beside the data: its log, its journal (task order), the lock
BESIDE = {"whugen.log", ".journal.jsonl", ".whugen.lock"}


def _files(root: Path) -> dict[str, str]:
    out = {}
    for p in sorted(root.rglob("*")):
        if p.is_file() and p.name not in BESIDE:
            out[p.relative_to(root).as_posix()] = file_digest(p)[1]
    return out


def _write(tmp_path, name, data) -> Path:
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data))
    return p


@pytest.fixture(scope="module", params=["plain", "layers"])
def whole(request, tmp_path_factory):
    """A run that keeps everything, moved aside: (its recipe, the folder the streamed runs use, its files)."""
    base = tmp_path_factory.mktemp(f"whole-{request.param}")
    data = RECIPE if request.param == "plain" else LAYERED
    rp = _write(base, "whole.yaml", data)
    run = base / "run"
    summ = run_recipe(load_recipe(rp), run)
    assert summ["ok"]
    kept = {d: _files(run / d) for d in ("mvs", "stereo")}
    shutil.move(run, base / "whole")
    keep = ["mvs", "stereo"] + (["layers"] if request.param == "layers" else [])
    return {"base": base, "run": run, "kept": kept, "stream": _write(base, "stream.yaml", {**data, "keep": keep}),
            "whole": rp}


def _same_sets(whole):
    for d in ("mvs", "stereo"):
        got = _files(whole["run"] / d)
        assert got == whole["kept"][d], f"{d}: {sorted(k for k in set(got) | set(whole['kept'][d]) if got.get(k) != whole['kept'][d].get(k))[:5]}"


def test_a_streamed_run_keeps_the_same_bytes_and_never_the_whole_set(whole):
    """The kept sets are file for file a whole run's (their records and manifests too: they name every
    frame by content); at no time were all frames on disk; none is left but their camera files; the
    full-size set's manifest lists what went."""
    run = whole["run"]
    shutil.rmtree(run, ignore_errors=True)
    summ = run_recipe(load_recipe(whole["stream"]), run)
    assert summ["ok"] and set(summ["checks"]) == {"mvs", "stereo", "fullsize"}
    r = summ["steps"]["render"]
    rc = load_recipe(whole["stream"])
    assert r["streamed"] and r["rendered"] == 15
    assert r["peak_frames"] <= peak_frames(plan_flight(rc.flight, (-150, -150, 150, 150), 0.0), rc.crop, rc.stereo,
                                           rc.render.layers, rc.jobs) < 15
    _same_sets(whole)
    fs = run / "fullsize"
    assert not list((fs / "Images").iterdir()) and not list((fs / "Depths").iterdir())
    assert len(list((fs / "Cams").glob("*.txt"))) == 15
    man = json.loads((fs / "manifest.json").read_text())
    assert len([k for k in man["released"] if k.startswith("Images/")]) == 15
    assert all((fs / k).is_file() for k in man["files"])
    v = verify_manifest(fs)
    assert v["ok"] and v["released"] == len(man["released"]) and "released after use" in format_verification(v)
    assert (run / "contact_sheet.png").is_file() and not (run / ".contact_rows").exists()
    rep = check(fs)             # by hand afterwards: nothing left to measure, said as such
    assert not rep.ok and any("released by a run that kept no full-size set" in c["detail"] for c in rep.checks)
    # a re-run of the finished folder does no work but the check's frames, and changes nothing kept
    again = run_recipe(load_recipe(whole["stream"]), run)
    assert again["ok"] and again["steps"]["crop"]["cropped"] == 0
    assert again["steps"]["render"]["rendered"] <= 6
    _same_sets(whole)


def test_kill_9_in_a_block_then_a_rerun_gives_the_same_bytes(whole):
    """kill -9 of the whole process group once the first frames are released (the sweep part-way through
    its blocks), then a re-run: the same bytes as the whole run."""
    run = whole["run"]
    shutil.rmtree(run, ignore_errors=True)
    proc = subprocess.Popen([sys.executable, "-m", "whugen", "run", str(whole["stream"]), "-o", str(run), "--quiet"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    log = run / "fullsize" / "whugen.log"
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        if log.is_file() and "released" in log.read_text():
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before any frame was released"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert not (run / "run_summary.json").exists()
    summ = run_recipe(load_recipe(whole["stream"]), run)
    assert summ["ok"]
    _same_sets(whole)


def test_a_damaged_tile_is_cut_again_from_its_frame_rendered_again(whole):
    """A tile damaged after the run: the re-run renders its released frame again (to the bytes it had) and
    cuts it again; nothing else is redone."""
    run = whole["run"]
    if not (run / "run_summary.json").is_file():
        shutil.rmtree(run, ignore_errors=True)
        run_recipe(load_recipe(whole["stream"]), run)
    tile = sorted((run / "mvs").glob("*/Images/*/0/*.png"))[0]
    unit = tile.parent.parent.name
    frame = json.loads((run / "mvs" / "reports" / "units" / f"{unit}.json").read_text())["views"][0]
    b = bytearray(tile.read_bytes())
    b[len(b) // 2] ^= 0x40
    tile.write_bytes(bytes(b))
    log = run / "fullsize" / "whugen.log"

    def renders():
        return log.read_text().count(f"render: {frame} done")

    before = renders()
    summ = run_recipe(load_recipe(whole["stream"]), run)
    assert summ["ok"]
    assert renders() == before + 1          # its frame rendered again (once), to the bytes it was released with
    _same_sets(whole)


def test_a_run_that_keeps_the_set_renders_the_released_frames_again(whole):
    """keep everything on a folder a streamed run made: the released frames come back, byte for byte."""
    run = whole["run"]
    if not (run / "run_summary.json").is_file():
        shutil.rmtree(run, ignore_errors=True)
        run_recipe(load_recipe(whole["stream"]), run)
    summ = run_recipe(load_recipe(whole["whole"]), run)
    assert summ["ok"] and summ["steps"]["render"]["rendered"] >= 9
    assert len(list((run / "fullsize" / "Images").glob("*.png"))) == 15
    _same_sets(whole)


def test_changed_options_on_a_streamed_folder_are_refused(whole, tmp_path):
    run = whole["run"]
    if not (run / "run_summary.json").is_file():
        shutil.rmtree(run, ignore_errors=True)
        run_recipe(load_recipe(whole["stream"]), run)
    data = yaml.safe_load(whole["stream"].read_text())
    data["lighting"] = {"sun_azimuth_deg": 100.0, "sun_elevation_deg": 30.0}
    with pytest.raises(WhugenError, match=r"render made with other settings \(lighting\)"):
        run_recipe(parse_recipe(data, "changed.yaml"), run)
    _same_sets(whole)


@pytest.mark.parametrize("keep, message", [
    (["mvs", "nope"], "'nope' is not something a run keeps"),
    ([], "expected a list of fullsize, mvs, stereo, layers"),
    (["layers"], "keeps none of the sets"),
    (5, "expected list or str"),
])
def test_bad_keep_lists_are_one_line(keep, message):
    with pytest.raises(WhugenError, match=message) as e:
        parse_recipe({**RECIPE, "keep": keep}, "r.yaml")
    assert "\n" not in str(e.value) and str(e.value).startswith("r.yaml: keep")


def test_keep_must_agree_with_what_the_recipe_makes():
    with pytest.raises(WhugenError, match="keeps stereo, but the recipe makes none"):
        parse_recipe({**RECIPE, "stereo": None, "keep": ["mvs", "stereo"]}, "r.yaml")
    with pytest.raises(WhugenError, match="render.layers asks for semantic, visibility, which keep leaves out"):
        parse_recipe({**LAYERED, "keep": ["mvs", "stereo"]}, "r.yaml")
    with pytest.raises(WhugenError, match="a camera rig's run keeps its full-size set"):
        parse_recipe({**RECIPE, "rig": "oblique5", "keep": ["mvs"]}, "r.yaml")
    r = parse_recipe({**RECIPE, "keep": "mvs"}, "r.yaml")           # a step whose output is not kept: not run
    assert r.stereo is None and r.crop is not None and r.keep == ("mvs",)
    assert "keep" not in r.data                                     # the manifests' provenance: a whole run's


def test_whugen_run_keep_overrides_the_recipe_and_estimates_the_peak(tmp_path):
    rp = _write(tmp_path, "r.yaml", {**RECIPE, "keep": ["mvs", "stereo", "fullsize"]})
    res = subprocess.run([sys.executable, "-m", "whugen", "run", str(rp), "-o", str(tmp_path / "o"),
                          "--keep", "mvs,stereo", "--dry-run"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "frames at once (keep: no fullsize)" in res.stdout
    res = subprocess.run([sys.executable, "-m", "whugen", "run", str(rp), "-o", str(tmp_path / "o"),
                          "--keep", "mvs,bogus", "--dry-run"], capture_output=True, text=True)
    errs = [ln for ln in res.stderr.splitlines() if ln.startswith("whugen: error:")]
    assert res.returncode != 0 and len(errs) == 1 and "'bogus'" in errs[0]
    assert not (tmp_path / "o").exists()


def test_a_released_task_keeps_its_files_by_content(tmp_path):
    """StepRecord.release: the files go, the journal keeps their sizes and SHA-256, the task stays done and
    undamaged; content_digests still names them; a task done again after its release holds its files."""
    out = tmp_path / "f"
    (out / "Images").mkdir(parents=True)
    (out / "Cams").mkdir()
    img, cam = out / "Images" / "a.png", out / "Cams" / "a.txt"
    img.write_bytes(b"pixels" * 100)
    cam.write_text("camera\n")
    rec = StepRecord(out, "render")
    rec.done("a", [(str(img),) + file_digest(img), (str(cam),) + file_digest(cam)])
    sha = hashlib.sha256(b"pixels" * 100).hexdigest()
    assert rec.release("a", ["Images/a.png"]) == 600
    rec.close()
    assert not img.exists() and cam.exists()
    rec = StepRecord(out, "render")
    assert rec.released() == {"a": {"Images/a.png": [600, sha]}}
    assert rec.damaged() == set() and set(rec.entries()["a"]) == {"Cams/a.txt"}
    assert content_digests(out, ["Images/a.png", "Cams/a.txt"])["Images/a.png"] == sha
    img.write_bytes(b"pixels" * 100)
    rec.done("a", [(str(img),) + file_digest(img), (str(cam),) + file_digest(cam)])
    rec.close()
    assert StepRecord(out, "render").released() == {}
    with pytest.raises(WhugenError, match="task b is not done"):
        StepRecord(out, "render").release("b", ["Images/b.png"])


def test_a_streamed_run_on_a_dask_cluster_gives_the_same_bytes(whole):
    """The sweep on a Dask LocalCluster of two workers (one cluster kept for every block, each step's
    context kept on the workers): the same sets."""
    pytest.importorskip("distributed")
    from whugen.parallel import ExecutorConfig
    run = whole["run"]
    shutil.rmtree(run, ignore_errors=True)
    summ = run_recipe(load_recipe(whole["stream"]), run, executor=ExecutorConfig(dask_local=2))
    assert summ["ok"] and summ["steps"]["render"]["streamed"]
    _same_sets(whole)


def test_a_full_disk_ends_a_streamed_run_in_one_line_and_a_rerun_finishes(whole):
    """A file system that holds about half the kept sets: the sweep stops in one line at the first full
    write; with room, a re-run finishes with the same bytes (the folder mounted where the whole run's was,
    so the records name the same paths)."""
    if os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    run = whole["run"]
    shutil.rmtree(run, ignore_errors=True)
    run.mkdir()

    def mount(opts):
        r = subprocess.run(["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(run)], capture_output=True, text=True)
        if r.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {r.stderr.strip()}")

    mount("size=12m")
    try:
        res = subprocess.run([sys.executable, "-m", "whugen", "run", str(whole["stream"]), "-o", str(run), "--force",
                              "--quiet"], capture_output=True, text=True)
        errs = [ln for ln in res.stderr.splitlines() if ln.startswith("whugen: error:")]
        assert res.returncode != 0 and len(errs) == 1 and "the disk is full" in errs[0], res.stderr
        assert "re-run to resume" in errs[0] and "Traceback" not in res.stderr
        # said for the whole run, not its block: frames of the plan's 15, and about how much more it needs
        assert re.search(r"stream \(block \d+ of \d+\): the disk is full .*stopped after \d+ of 15 frames;", errs[0])
        assert re.search(r"about [\d.]+ [kMG]?B more needed for the other \d+", errs[0]), errs[0]
        mount("remount,size=200m")
        summ = run_recipe(load_recipe(whole["stream"]), run)
        assert summ["ok"]
        _same_sets(whole)
    finally:
        subprocess.run(["umount", str(run)], capture_output=True)
    shutil.rmtree(run, ignore_errors=True)


def test_frames_on_disk_the_journal_does_not_know_are_verified_journalled_then_released(whole):
    """A frame whose files are complete but whose journal line is missing (what a Dask worker leaves when it
    finishes after its run was killed: the kill does not reach the cluster; or a line damaged) is verified
    whole by the next streamed run (every PNG's checksums, its camera file made again from the plan and the
    depth), journalled and released like any other; the sets come out the same."""
    run = whole["run"]
    shutil.rmtree(run, ignore_errors=True)
    run_recipe(load_recipe(whole["whole"]), run)        # every frame on disk
    jp = run / "fullsize" / ".journal.jsonl"
    lines = jp.read_text().splitlines()
    orphan = json.loads(lines[0])["task"]
    jp.write_text("".join(ln + "\n" for ln in lines if json.loads(ln)["task"] != orphan))
    assert orphan not in StepRecord(run / "fullsize", "render").entries()
    summ = run_recipe(load_recipe(whole["stream"]), run)
    assert summ["ok"] and summ["steps"]["render"]["rendered"] <= 6       # only the check's frames again
    assert orphan in StepRecord(run / "fullsize", "render").released()
    log = (run / "fullsize" / "whugen.log").read_text()
    assert f"render: {orphan} done (found complete, not journalled: every file verified)" in log
    assert not (run / "fullsize" / "Images" / f"{orphan}.png").exists()
    _same_sets(whole)


def test_a_streamed_set_made_at_one_png_level_is_repaired_at_another(whole, tmp_path):
    """#40 item 5: a set streamed with png_level 1, a kept tile deleted, then a run without the level (and
    one at level 9): the released frame is rendered again at the level it was released with, so it is the
    frame the units were cut from, and the tile comes back with the same pixels."""
    from whugen.formats.images import read_png_stored
    if "layers" in whole["base"].name:
        pytest.skip("the PNG level of released frames is the same mechanism with layers; once is enough")
    run = tmp_path / "run"
    at1 = _write(tmp_path, "at1.yaml", {**yaml.safe_load(whole["stream"].read_text()), "png_level": 1})
    assert run_recipe(load_recipe(at1), run)["ok"]
    lines = StepRecord(run / "fullsize", "render").last_lines()
    assert {ln.get("png_level") for ln in lines.values()} == {1}
    for recipe in (whole["stream"], _write(tmp_path, "at9.yaml", {**yaml.safe_load(at1.read_text()), "png_level": 9})):
        tile = sorted((run / "mvs").glob("*/Images/*/0/*.png"))[0]
        pixels = read_png_stored(tile)
        tile.unlink()
        summ = run_recipe(load_recipe(recipe), run)
        assert summ["ok"]
        assert (read_png_stored(tile) == pixels).all()
    assert verify_manifest(run / "mvs")["ok"] and verify_manifest(run / "fullsize")["ok"]
