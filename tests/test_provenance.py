"""Nothing mixed, nothing corrupt accepted (#29, items 1 to 3): a cut knows the full-size set it was made from
by content, a folder knows what kind of output it holds, and whugen's PNG decoder verifies what it reads.

Real renders of the small town, real crops and stereo sets, real files with real flipped bytes; the command
line where the user meets it."""
from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from whugen import WhugenError
from whugen.formats.images import read_png_window, read_rgb_png, read_u16_png, write_depth_png, write_rgb_png

from conftest import SMALL_FLIGHT

WHUGEN = [sys.executable, "-m", "whugen"]
FLIGHT = ["--strips", "2", "--images-per-strip", "3", "--image-size", "768", "512", "--gsd", "0.25"]


def _run(*args):
    return subprocess.run(WHUGEN + [str(a) for a in args], capture_output=True, text=True)


def _error(res, *needles) -> str:
    """The run's one error line (exit 2), holding every needle."""
    errs = [ln for ln in res.stderr.splitlines() if ln.startswith("whugen: error:")]
    assert res.returncode == 2 and len(errs) == 1, res.stderr[-2000:]
    for n in needles:
        assert re.search(n, errs[0]), errs[0]
    return errs[0]


@pytest.fixture(scope="module")
def town(tmp_path_factory, small_town):
    d = tmp_path_factory.mktemp("prov") / "scene"
    small_town.save(d)
    return d


# ------------------------------------------------------------- 1. a cut remembers its source by content
@pytest.mark.parametrize("step", ["crop", "stereo"])
def test_a_cut_refuses_a_set_made_again_with_other_images(tmp_path, town, step):
    full, cut = tmp_path / "full", tmp_path / "cut"
    assert _run("render", "--scene", town, "-o", full, *FLIGHT, "--sun", "none").returncode == 0
    cut_args = [step, full, "-o", cut, "--tile-size", "256", "128"] + (["--views", "3"] if step == "crop" else [])
    assert _run(*cut_args).returncode == 0
    rec = json.loads((cut / f"{step}.json").read_text())
    assert {"Images/001_1.png", "Depths/001_1.png", "Cams/001_1.txt"} <= set(rec["source_files"])
    # the same cameras, other images: a sunlit render over the unlit one
    assert _run("render", "--scene", town, "-o", full, *FLIGHT, "--sun", "135,45", "--overwrite").returncode == 0
    _error(_run(*cut_args), "another full-size set", r"changed since: Images/001_1\.png")
    # a part-way cut is no different: its record is written before its first tile
    (cut / f"{step}.json").unlink()
    shutil.rmtree(cut)
    cut.mkdir()
    again = _run(*cut_args, "--overwrite")
    assert again.returncode == 0, again.stderr
    new = json.loads((cut / f"{step}.json").read_text())["source_files"]
    assert new["Images/001_1.png"] != rec["source_files"]["Images/001_1.png"]
    assert new["Depths/001_1.png"] == rec["source_files"]["Depths/001_1.png"]        # the geometry is the same


def test_an_image_changed_by_hand_is_caught(tmp_path, town):
    """A file edited after the render (same name, other bytes) is known by its content, not by the record."""
    full, cut = tmp_path / "full", tmp_path / "cut"
    assert _run("render", "--scene", town, "-o", full, *FLIGHT, "--sun", "none").returncode == 0
    args = ["crop", full, "-o", cut, "--views", "3", "--tile-size", "256", "128"]
    assert _run(*args).returncode == 0
    img = read_rgb_png(full / "Images" / "002_2.png")
    write_rgb_png(full / "Images" / "002_2.png", np.ascontiguousarray(img[:, ::-1]))
    _error(_run(*args), r"changed since: Images/002_2\.png\)")


# ------------------------------------------------------------- 2. a folder knows what kind of output it holds
def test_a_step_refuses_a_folder_that_holds_another_kind(tmp_path, town, small_fullsize):
    full, mvs, st = tmp_path / "full", tmp_path / "mvs", tmp_path / "st"
    assert _run("render", "--scene", town, "-o", full, *FLIGHT).returncode == 0
    assert _run("crop", full, "-o", mvs, "--views", "3", "--tile-size", "256", "128").returncode == 0
    assert _run("stereo", full, "-o", st, "--tile-size", "256", "128").returncode == 0
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    _error(_run("stereo", full, "-o", mvs, "--tile-size", "256", "128"), r"holds a multi-view set", "--overwrite")
    _error(_run("render", "--scene", town, "-o", mvs, *FLIGHT), "holds a multi-view set")
    _error(_run("crop", small_fullsize, "-o", full, "--views", "3"), "holds a full-size set")
    _error(_run("crop", full, "-o", st, "--views", "3"), "holds a stereo set")
    _error(_run("scene", "synth", "-o", full, "--size", "150"), "holds a full-size set")
    _error(_run("scene", "synth", "-o", town, "--size", "150", "--seed", "9"), "another size x m")
    after = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*") if p.is_file())
    assert after == before                                          # nothing written anywhere
    # --overwrite replaces what the folder held: no crop file is left beside the stereo set
    res = _run("stereo", full, "-o", mvs, "--overwrite", "--tile-size", "256", "128")
    assert res.returncode == 0, res.stderr
    assert not (mvs / "crop.json").exists() and not (mvs / "crop_report.json").exists()
    assert not (mvs / "train" / "index.txt").exists() and (mvs / "stereo.json").exists()
    chk = _run("check", mvs)
    assert chk.returncode == 0 and "stereo set" in chk.stdout, chk.stdout + chk.stderr


def test_a_town_over_an_imported_scene_and_over_another_town(tmp_path):
    from whugen.scene.synth import SynthConfig, build_town
    a = tmp_path / "a"
    build_town(a, SynthConfig(size_x_m=150, size_y_m=150, seed=7, detail=0.2))
    with pytest.raises(WhugenError, match=r"a: already holds a town of another seed \(7, not 9\)"):
        build_town(a, SynthConfig(size_x_m=150, size_y_m=150, seed=9, detail=0.2))
    build_town(a, SynthConfig(size_x_m=150, size_y_m=150, seed=7, detail=0.2))          # the same town: fine
    build_town(a, SynthConfig(size_x_m=150, size_y_m=150, seed=9, detail=0.2), overwrite=True)
    assert json.loads((a / "scene.json").read_text())["seed"] == 9
    imp = tmp_path / "imp"
    imp.mkdir()
    (imp / "import.json").write_text('{"settings": {}}\n')
    (imp / "scene.json").write_text("{}\n")
    with pytest.raises(WhugenError, match=r"holds a scene imported by `whugen scene import` \(import.json\), not a built-in town;"):
        build_town(imp, SynthConfig(size_x_m=150, size_y_m=150))


# ------------------------------------------------------------- 3. the PNG decoder verifies what it reads
def _flips(data: bytes, n: int, seed: int):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        b = bytearray(data)
        pos = int(rng.integers(0, len(b)))
        b[pos] ^= 1 << int(rng.integers(0, 8))
        yield pos, bytes(b)


@pytest.mark.parametrize("kind", ["depth", "rgb", "rgb window"])
def test_no_single_flipped_byte_decodes(tmp_path, kind):
    """60 single-bit flips anywhere in whugen's own PNGs: each is an error naming the file (before the check,
    18 of 60 depth flips and 23 of 60 RGB ones decoded to wrong values)."""
    rng = np.random.default_rng(3)
    p = tmp_path / "x.png"
    if kind == "depth":
        yy, xx = np.mgrid[0:700, 0:600]
        write_depth_png(p, 540 + 0.01 * xx + 0.02 * yy + (rng.random((700, 600)) < 0.01) * 5)
        read = read_u16_png
    else:
        write_rgb_png(p, (rng.random((1300, 600, 3)) * 255).astype(np.uint8))
        read = read_rgb_png if kind == "rgb" else (lambda q: read_png_window(q, (300, 700), (10, 400)))
    good = p.read_bytes()
    read(p)
    for i, (pos, bad) in enumerate(_flips(good, 60, 10 + len(kind))):
        q = tmp_path / f"flip{i}.png"
        q.write_bytes(bad)
        with pytest.raises(WhugenError, match=re.escape(str(q))):
            read(q)


@pytest.mark.parametrize("kind", ["float depth", "half normals"])
def test_no_single_flipped_byte_of_an_exr_decodes(tmp_path, capfd, kind):
    """60 single-bit flips anywhere in whugen's own EXRs (random floats: chunks stored raw, which zlib does not
    check): each is one error naming the file, with nothing else on stdout or stderr (before whugen's CRC,
    flips in raw chunks decoded to wrong values and OpenEXR printed its own complaints about the others)."""
    from whugen.formats.exr import read_exr, write_exr
    rng = np.random.default_rng(5)
    a = rng.random((240, 320)).astype(np.float32) if kind == "float depth" else \
        (rng.random((240, 320, 3)) * 2 - 1).astype(np.float16)
    p = tmp_path / "x.exr"
    write_exr(p, a)
    assert np.array_equal(read_exr(p), a)
    good = p.read_bytes()
    capfd.readouterr()
    decoded = 0
    for i, (pos, bad) in enumerate(_flips(good, 60, 20 + len(kind))):
        q = tmp_path / f"flip{i}.exr"
        q.write_bytes(bad)
        try:
            got = read_exr(q)
        except WhugenError as e:
            assert str(q) in str(e) and "\n" not in str(e)
            continue
        decoded += 1                 # a flip OpenEXR passes over (padding, an unused header byte)
        assert np.array_equal(got, a, equal_nan=True), pos
    out, err = capfd.readouterr()
    assert out == "" and err == "", (out, err)
    assert decoded <= 3


def test_a_window_read_checks_the_whole_file_once(tmp_path):
    """A frame read window by window is checked at its first window; a file replaced since is checked again."""
    from whugen.formats import images
    rng = np.random.default_rng(4)
    p = tmp_path / "f.png"
    img = (rng.random((1024, 512, 3)) * 255).astype(np.uint8)
    write_rgb_png(p, img)
    assert np.array_equal(read_png_window(p, (0, 64), (0, 64)), img[:64, :64])
    assert images._file_key(p) in images._CRC_PASSED
    raw = bytearray(p.read_bytes())
    raw[-40] ^= 4                               # late in the IDAT: a band the next window does not read
    (tmp_path / "g.png").write_bytes(bytes(raw))
    (tmp_path / "g.png").replace(p)             # a new file under the old name (whugen's way of replacing)
    with pytest.raises(WhugenError, match="CRC of chunk 'IDAT'"):
        read_png_window(p, (0, 64), (0, 64))


def _copy_with_a_flip(src, dst, rel: str, part: int, bit: int):
    """A copy of the set ``src`` at ``dst`` with one bit of file ``rel`` flipped, a ``part``-th into it."""
    shutil.copytree(src, dst)
    victim = dst / rel
    raw = bytearray(victim.read_bytes())
    raw[len(raw) // part] ^= bit
    victim.write_bytes(bytes(raw))
    return victim


def test_a_crop_of_a_set_with_a_flipped_depth_byte_fails_naming_it(tmp_path, small_fullsize):
    fs = tmp_path / "fs"
    victim = _copy_with_a_flip(small_fullsize, fs, "Depths/002_3.png", 2, 0x10)
    res = _run("crop", fs, "-o", tmp_path / "mvs", "--tile-size", "256", "128")
    assert res.returncode != 0
    assert str(victim) in res.stderr and "damaged" in res.stderr, res.stderr[-1500:]


def test_check_fails_a_set_with_a_flipped_byte(tmp_path, small_fullsize):
    fs = tmp_path / "fs"
    _copy_with_a_flip(small_fullsize, fs, "Depths/001_2.png", 3, 0x01)
    res = _run("check", fs)
    assert res.returncode != 0 and "001_2.png" in res.stdout + res.stderr


assert SMALL_FLIGHT["gsd_m"] == 0.25         # FLIGHT above flies the small town at the fixture's GSD


# ------------------------------------------------------------- 4. check reads orientations.txt and viewpair.txt
def _drop_line(p, i):
    lines = p.read_text().splitlines(keepends=True)
    del lines[i]
    p.write_text("".join(lines))


def _raise_height(p, i, dz=10.0):
    lines = p.read_text().splitlines(keepends=True)
    tok = lines[i].split()
    tok[3] = repr(float(tok[3]) + dz)
    lines[i] = " ".join(tok) + "\n"
    p.write_text("".join(lines))


def _swap_source(p, i):
    lines = p.read_text().splitlines(keepends=True)
    tok = lines[i].split()
    tok[2], tok[4] = tok[4], tok[2]
    lines[i] = " ".join(tok) + "\n"
    p.write_text("".join(lines))


@pytest.mark.parametrize("edit,file,needle", [
    (_drop_line, "orientations.txt", r"orientations\.txt agrees"),
    (_raise_height, "orientations.txt", r"orientations\.txt agrees"),
    (_swap_source, "viewpair.txt", r"viewpair\.txt: the sources are the plan's"),
])
def test_check_reads_orientations_and_view_pairs(tmp_path, small_fullsize, edit, file, needle):
    from whugen.dataset.check import check
    fs = tmp_path / "fs"
    shutil.copytree(small_fullsize, fs)
    assert check(fs).ok
    edit(fs / file, 4)
    rep = check(fs)
    assert not rep.ok and [f["check"] for f in rep.failures() if re.search(needle, f["check"])], rep.failures()


# ------------------------------------------------------------- 5. one line, not a traceback
BLOCK = """<?xml version="1.0"?><BlocksExchange version="2.1"><Block><Photogroups>
  <Photogroup><ImageDimensions><Width>{w}</Width><Height>80</Height></ImageDimensions>
  <FocalLength>10</FocalLength><SensorSize>{sensor}</SensorSize><AspectRatio>{aspect}</AspectRatio>
  <Photo><Id>0</Id><ImagePath>p0.jpg</ImagePath><Pose><Rotation>
    <M_00>1</M_00><M_01>0</M_01><M_02>0</M_02><M_10>0</M_10><M_11>-1</M_11><M_12>0</M_12>
    <M_20>0</M_20><M_21>0</M_21><M_22>-1</M_22></Rotation><Center><x>10</x><y>20</y><z>120</z></Center></Pose></Photo>
  </Photogroup></Photogroups></Block></BlocksExchange>"""


@pytest.mark.parametrize("values,needle", [
    (dict(w=100, sensor=5, aspect=0), r"<AspectRatio> must be > 0, got 0"),
    (dict(w=100, sensor=5, aspect=-1), r"<AspectRatio> must be > 0, got -1"),
    (dict(w=100, sensor=0, aspect=1), r"<SensorSize> must be > 0, got 0"),
    (dict(w=1024.7, sensor=5, aspect=1), r"<ImageDimensions/Width> must be a whole number of pixels, got 1024.7"),
])
def test_impossible_blocks_exchange_values_are_one_line(tmp_path, values, needle):
    from whugen.formats.blocks import read_blocks
    (tmp_path / "b.xml").write_text(BLOCK.format(**values))
    with pytest.raises(WhugenError, match=needle):
        read_blocks(tmp_path / "b.xml", (0.0, 0.0, 20.0))


def _binary(p, keep: bytes = b""):
    p.write_bytes(keep + b"\xff\xfe\x00\x81 binary \x9c\n")


def test_text_files_that_are_not_text_are_one_line(tmp_path, town, small_fullsize):
    cams = tmp_path / "cams"
    shutil.copytree(small_fullsize / "Cams", cams)
    _binary(cams / "001_2.txt")
    _error(_run("render", "--scene", town, "--cameras", cams, "-o", tmp_path / "r1"),
           r"001_2\.txt: not a camera file: byte 0xff at offset 0 is not UTF-8 text")
    model = tmp_path / "model"
    model.mkdir()
    (model / "cameras.txt").write_text("1 PINHOLE 10 10 9 9 5 5\n")
    _binary(model / "images.txt", b"# a comment\n")
    _error(_run("render", "--scene", town, "--cameras", model, "-o", tmp_path / "r2"),
           r"images\.txt: not a COLMAP images\.txt: byte 0xff")
    (model / "images.txt").write_text("# nothing but a comment\n")
    _error(_run("render", "--scene", town, "--cameras", model, "-o", tmp_path / "r3"), "no cameras in it")
    rec = tmp_path / "r.yaml"
    _binary(rec)
    _error(_run("run", rec, "-o", tmp_path / "r4"), r"r\.yaml: not a recipe: byte 0xff")
    rec.write_text("")
    _error(_run("run", rec, "-o", tmp_path / "r5"), r"r\.yaml: the recipe is empty")
    plan = tmp_path / "plan.yaml"
    _binary(plan)
    _error(_run("render", "--scene", town, "--plan", plan, "-o", tmp_path / "r6"), r"plan\.yaml: not a flight plan")
    assert not any((tmp_path / f"r{i}").exists() and any((tmp_path / f"r{i}").rglob("*.png")) for i in range(1, 7))


def test_a_damaged_journal_does_not_stop_a_resume(tmp_path, town):
    full = tmp_path / "full"
    assert _run("render", "--scene", town, "-o", full, *FLIGHT).returncode == 0
    with open(full / ".journal.jsonl", "ab") as fh:
        fh.write(b"\xff\xfe{\"task\": \x9c\n")
    (full / "Images" / "001_2.png").unlink()
    res = _run("render", "--scene", town, "-o", full, *FLIGHT)
    assert res.returncode == 0, res.stderr[-1500:]
    assert (full / "Images" / "001_2.png").is_file()


def test_a_frame_whose_journal_line_is_unreadable_is_rendered_again(tmp_path, town):
    """#40 item 3: the line damaged, then the frame's image: the resume cannot vouch for the frame by its
    journal, so it renders it again, and the manifest carries the good bytes."""
    full = tmp_path / "full"
    assert _run("render", "--scene", town, "-o", full, *FLIGHT, "--sun", "none").returncode == 0
    good = (full / "Images" / "002_3.png").read_bytes()
    journal = full / ".journal.jsonl"
    lines = journal.read_bytes().split(b"\n")
    hit = [i for i, ln in enumerate(lines) if b'"Images/002_3.png"' in ln]
    assert len(hit) == 1
    lines[hit[0]] = b"\xff\xfe" + lines[hit[0]][2:]
    journal.write_bytes(b"\n".join(lines))
    raw = bytearray(good)
    raw[len(raw) // 2] ^= 0x21
    (full / "Images" / "002_3.png").write_bytes(bytes(raw))
    res = _run("render", "--scene", town, "-o", full, *FLIGHT, "--sun", "none")
    assert res.returncode == 0, res.stderr[-1500:]
    assert "1 frames rendered, 5 already complete" in res.stderr + res.stdout
    assert (full / "Images" / "002_3.png").read_bytes() == good
    check = _run("check", "--manifest", full)
    assert check.returncode == 0, check.stdout[-1500:] + check.stderr[-1500:]


@pytest.mark.parametrize("size", [("0", "0"), ("100000", "100000"), ("800", "-5")])
def test_a_view_of_an_impossible_size_is_one_line(tmp_path, town, size):
    _error(_run("view", town, "--screenshot", tmp_path / "v.png", "--size", *size), r"--size must be an integer in \[16, 8192\]")
    assert not (tmp_path / "v.png").exists()


def test_a_mesh_with_absurd_coordinates_is_refused(tmp_path):
    obj = tmp_path / "far.obj"
    obj.write_text("v 0 0 0\nv 1e30 0 0\nv 0 1e30 0\nf 1 2 3\n")
    _error(_run("scene", "import", obj, "-o", tmp_path / "s"), r"far\.obj: vertex coordinates reach 1e\+30 m")
    assert not (tmp_path / "s" / "tiles").exists()


def test_an_omvs_cut_without_view_pairs_is_refused(tmp_path, town):
    """One exposure of the rig, and a share no crop reaches: no area has a view pair, which is said in one line
    (it wrote a set of empty viewpair.txt files and exited 0)."""
    full = tmp_path / "obl"
    res = _run("render", "--scene", town, "-o", full, "--rig", "oblique5", "--strips", "1", "--images-per-strip", "1",
               "--image-size", "384", "256", "--height", "200")
    assert res.returncode == 0, res.stderr[-1500:]
    _error(_run("crop", full, "-o", tmp_path / "o", "--layout", "omvs", "--min-share", "1.0", "--tile-size", "128", "64"),
           "no crop is seen by another one over --min-share 1")


def test_a_stereo_set_without_a_tile_is_refused(tmp_path, town):
    full = tmp_path / "full"
    assert _run("render", "--scene", town, "-o", full, *FLIGHT).returncode == 0
    _error(_run("stereo", full, "-o", tmp_path / "st", "--tile-size", "768", "512"), "none of the 4 pairs gave a")
    assert not (tmp_path / "st" / "manifest.json").exists()


# ------------------------------------------------------------- 13. the small things
def test_check_of_a_read_only_set_reports_without_writing(tmp_path, small_fullsize):
    import os
    ro = tmp_path / "ro"
    ro.mkdir()
    if os.geteuid() != 0:
        pytest.skip("a read-only mount needs root (root writes through file modes)")
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=64m", "tmpfs", str(ro)], capture_output=True)
    if r.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {r.stderr.decode().strip()}")
    try:
        shutil.copytree(small_fullsize, ro / "fs")
        (ro / "fs" / "check_report.json").unlink(missing_ok=True)
        subprocess.run(["mount", "-o", "remount,ro", str(ro)], check=True)
        res = _run("check", ro / "fs")
        assert res.returncode == 0 and "PASS" in res.stdout and "the report was not written" in res.stdout, \
            res.stdout + res.stderr
        res = _run("check", ro / "fs", "--report", tmp_path / "r.json", "--png", tmp_path / "r.png")
        assert res.returncode == 0 and json.loads((tmp_path / "r.json").read_text())["ok"]
    finally:
        subprocess.run(["umount", str(ro)])


def test_a_refusal_names_the_options_that_changed(tmp_path, town):
    full = tmp_path / "full"
    assert _run("render", "--scene", town, "-o", full, *FLIGHT, "--sun", "none").returncode == 0
    _error(_run("render", "--scene", town, "-o", full, *FLIGHT, "--filter", "point"), r"made with other settings \(--sun, --filter\)")
    assert _run("crop", full, "-o", tmp_path / "m", "--views", "3", "--tile-size", "256", "128").returncode == 0
    _error(_run("crop", full, "-o", tmp_path / "m", "--views", "3", "--tile-size", "128", "128", "--pairs", "all"),
           r"made with other settings \(--pairs, --tile-size\)")


def test_the_log_says_what_was_done_when_stopped(tmp_path, town):
    """SIGTERM part-way: the log's last count is of the frames done, not of the frames asked for."""
    import signal
    import time
    full = tmp_path / "full"
    p = subprocess.Popen(WHUGEN + ["render", "--scene", str(town), "-o", str(full), "--strips", "4",
                                   "--images-per-strip", "10", "--image-size", "1536", "1024", "--gsd", "0.25"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    t0 = time.time()
    while time.time() - t0 < 120 and len(list((full / "Images").glob("*.png"))) < 2:
        time.sleep(0.05)
    p.send_signal(signal.SIGTERM)
    p.wait(60)
    done = len([q for q in (full / "Images").glob("*.png") if not q.name.startswith(".")])
    log = (full / "whugen.log").read_text().splitlines()
    counts = [ln for ln in log if " of 40 frames done" in ln]       # 40 frames: a loaded machine stops it in time
    assert counts and done < 40, log[-5:]
    n = int(counts[-1].split(": ")[1].split(" of ")[0])
    assert n <= done and "not run (stopped)" in counts[-1], counts[-1]


def test_a_render_without_a_scene_is_refused_before_it_builds_the_town(tmp_path, town):
    full = tmp_path / "full"
    assert _run("render", "--scene", town, "-o", full, *FLIGHT).returncode == 0
    _error(_run("render", "-o", full, *FLIGHT), "already holds a render of another scene", "--scene")
    assert not (full / "scene").exists()
    mvs = tmp_path / "mvs"
    assert _run("crop", full, "-o", mvs, "--views", "3", "--tile-size", "256", "128").returncode == 0
    _error(_run("render", "-o", mvs, *FLIGHT), "holds a multi-view set")
    assert not (mvs / "scene").exists()


def test_a_colmap_export_renders_again_to_the_same_set(tmp_path, town):
    """export --format colmap, then render --cameras of it: the same cameras, so the same camera files."""
    full = tmp_path / "full"
    assert _run("render", "--scene", town, "-o", full, *FLIGHT).returncode == 0
    assert _run("export", full, "-o", tmp_path / "c", "--format", "colmap").returncode == 0
    res = _run("render", "--scene", town, "--cameras", tmp_path / "c" / "sparse", "-o", tmp_path / "again")
    assert res.returncode == 0, res.stderr[-1500:]
    from whugen.formats.camfile import read_camfile
    for p in sorted((full / "Cams").glob("*.txt")):
        a, b = read_camfile(p).camera, read_camfile(tmp_path / "again" / "Cams" / p.name).camera
        assert np.abs(a.C_world - b.C_world).max() < 1e-6 and np.abs(a.Rwc - b.Rwc).max() < 1e-9
        assert (a.f_px, a.x0_px, a.y0_px) == pytest.approx((b.f_px, b.x0_px, b.y0_px), abs=1e-9)


# ------------------------------------------------------------- 12. a distorted set, exact on both sides
def _wide_colmap(tmp_path, small_town, lens, f_px=460.0):
    """A COLMAP model of a 2 x 3 flight of wide-angle cameras (f 460 px on 576 px, about 64 degrees) with
    ``lens``, 250 m above the small town: a lens that moves the frame's corners by tens of pixels."""
    from whugen.camera import Camera
    from whugen.flight import FlightConfig, plan_flight
    from whugen.formats.colmap import from_lens_camera, write_model
    from whugen.lens import LensCamera
    origin = np.asarray(small_town.meta["origin"], np.float64)
    plan = plan_flight(FlightConfig(strips=2, images_per_strip=3, width_px=576, height_px=384, gsd_m=0.25),
                       small_town.bounds_xy, small_town.ground_z_m)
    cams, imgs = [], []
    for k, im in enumerate(plan.images, 1):
        c = plan.camera(im)
        lc = LensCamera(Camera(c.Rwc, c.C_world - np.array([0, 0, 300.0]), f_px, c.x0_px, c.y0_px, c.width,
                               c.height, c.name), lens)
        cc, ci = from_lens_camera(lc, k, k, origin, name=f"IMG_{k:04d}.jpg")
        cams.append(cc)
        imgs.append(ci)
    write_model(tmp_path / "model", cams, imgs)
    return tmp_path / "model", origin


def test_a_distorted_frame_has_each_pixels_own_depth_and_its_check_agrees(tmp_path, small_town):
    """k1 -0.3, k2 0.1, p1 0.001, p2 -0.001 (the issue's lens) on a wide-angle flight: every photo pixel's depth
    is its own ray's, against Embree (the render took the nearest pinhole pixel's: 71 % within the PNG's
    1/128 m rounding); whugen check measures the frames in their own grids (it resampled them onto
    pinholes) and every disagreement it finds lies on a depth edge."""
    from scipy import ndimage
    from whugen.camsource import plan_from_cameras
    from whugen.dataset.check import check
    from whugen.depthgeom import AGREE, DISAGREE, reproject_lens
    from whugen.formats.camfile import read_camfile
    from whugen.formats.images import read_depth_png
    from whugen.lens import BrownLens, read_lens_file
    from whugen.render.raycast import RayCaster
    from whugen.steps.render import RenderSettings, render_flight
    model, origin = _wide_colmap(tmp_path, small_town, BrownLens(k1=-0.3, k2=0.1, p1=0.001, p2=-0.001))
    p = plan_from_cameras(model, small_town.bounds_xy, small_town.ground_z_m, origin)
    out = tmp_path / "dist"
    render_flight(small_town, p, out, RenderSettings(lens="distorted"))
    rc = RayCaster(small_town)
    lcs, deps = {}, {}
    for n in ("001_1", "001_2", "002_2"):
        lcs[n] = read_lens_file(out / "Cams" / f"{n}.lens.json", read_camfile(out / "Cams" / f"{n}.txt").camera)
        deps[n] = read_depth_png(out / "Depths" / f"{n}.png")
        vv, uu = np.mgrid[0:384:3, 0:576:3]
        x, y = lcs[n].pixel_to_normalised(uu.ravel().astype(float), vv.ravel().astype(float))
        cam = lcs[n].camera
        dirs = (cam.Rwc @ np.stack([x, -y, -np.ones_like(x)])).T
        t, _ = rc.cast(np.broadcast_to(cam.C_world, dirs.shape), dirs)
        got = deps[n][vv.ravel(), uu.ravel()]
        ok = np.isfinite(t) & (got > 0)
        assert (np.abs(got[ok] - t[ok]) <= 1 / 128 + 1e-4).mean() > 0.98
    for a, b in (("001_1", "001_2"), ("001_2", "002_2")):
        st = reproject_lens(lcs[a], deps[a], lcs[b], deps[b], 0.2)[6]
        edge = ndimage.maximum_filter(deps[a], 3) - ndimage.minimum_filter(deps[a], 3) > 0.5
        seen = (st == AGREE) | (st == DISAGREE)
        assert ((st == AGREE) & ~edge).sum() / (seen & ~edge).sum() > 0.999
    rep = check(out)
    assert rep.metrics["fullsize"]["agreement"] > 0.94, rep.metrics["fullsize"]


def test_a_lens_that_cannot_be_inverted_is_refused_before_rendering(tmp_path, small_town, small_town_dir):
    from whugen.lens import BrownLens
    model, _ = _wide_colmap(tmp_path, small_town, BrownLens(p1=0.3))
    _error(_run("render", "--scene", small_town_dir, "--cameras", model, "-o", tmp_path / "r", "--lens", "distorted"),
           r"model: camera .*lens")
    assert not (tmp_path / "r" / "Images").exists() or not any((tmp_path / "r" / "Images").iterdir())


# ------------------------------------------------------------- 11. stereo tiles inside the pair's overlap
@pytest.mark.parametrize("crab", [None, "3"])
def test_stereo_tiles_lie_inside_each_pairs_overlap(tmp_path, town, crab):
    """1536 px frames at 0.2 m: the in-strip overlap is 1382 px wide and starts at the pair's disparity. A tile
    grid fixed at x = 0 put no 768 px tile there (0 tiles for all 6 pairs, exit 0, with the crab); laid in
    the overlap, every pair has tiles, and they pass the independent photometric check."""
    full, st = tmp_path / "full", tmp_path / "st"
    args = ["render", "--scene", town, "-o", full, "--image-size", "1536", "1536", "--gsd", "0.2", "--strips", "2",
            "--images-per-strip", "4"] + (["--crab", crab] if crab else [])
    assert _run(*args).returncode == 0
    res = _run("stereo", full, "-o", st)
    assert res.returncode == 0, res.stderr[-1500:]
    rep = json.loads((st / "stereo_report.json").read_text())
    assert rep["pairs"] == 6 and all(p["tiles"] >= 2 for p in rep["per_pair"].values()), rep["per_pair"]
    chk = _run("check", st)
    assert chk.returncode == 0, chk.stdout


def test_the_records_do_not_depend_on_jobs(tmp_path, town):
    """render.json (and so the manifest) named the scene "<memory>" with --jobs 1 and by its path with
    --jobs 2: a repair with other --jobs rewrote them."""
    for j in ("1", "2"):
        assert _run("render", "--scene", town, "-o", tmp_path / f"j{j}", *FLIGHT, "--jobs", j).returncode == 0
    a, b = (json.loads((tmp_path / f"j{j}" / "render.json").read_text()) for j in ("1", "2"))
    assert a == b and a["scene"] == str(town)
    ma, mb = (json.loads((tmp_path / f"j{j}" / "manifest.json").read_text()) for j in ("1", "2"))
    assert ma["files"] == mb["files"]
