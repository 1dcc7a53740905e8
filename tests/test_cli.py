"""The command line end to end: real commands, real files, and one-line errors with exit code 2."""
import json
import subprocess
import sys

import pytest

from whugen.cli import main


def run(args, capsys):
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in args])
    out, err = capsys.readouterr()
    return e.value.code, out, err


def test_help_lists_every_command(capsys):
    code, out, _ = run(["--help"], capsys)
    assert code == 0
    for cmd in ("demo", "plan", "render", "scene"):
        assert cmd in out


def test_python_dash_m_entry_point():
    r = subprocess.run([sys.executable, "-m", "whugen", "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and "whugen" in r.stdout


def test_scene_plan_render_chain(tmp_path, capsys, small_town_dir):
    code, _, err = run(["plan", "--scene", small_town_dir, "-o", tmp_path / "p" / "plan.yaml", "--strips", 2,
                        "--images-per-strip", 2, "--image-size", 200, 160, "--gsd", 0.5], capsys)
    assert code == 0, err
    assert (tmp_path / "p" / "plan.yaml").exists() and (tmp_path / "p" / "plan.png").stat().st_size > 10000
    code, _, err = run(["render", "--scene", small_town_dir, "--plan", tmp_path / "p" / "plan.yaml",
                        "-o", tmp_path / "fs", "--quiet"], capsys)
    assert code == 0, err
    assert sorted(p.name for p in (tmp_path / "fs" / "Images").iterdir()) == \
        ["001_1.png", "001_2.png", "002_1.png", "002_2.png"]
    code, _, _ = run(["render", "--scene", small_town_dir, "--plan", tmp_path / "p" / "plan.yaml",
                      "-o", tmp_path / "fs"], capsys)
    assert code == 0
    code, out, _ = run(["scene", "info", small_town_dir], capsys)
    assert code == 0 and json.loads(out)["crs"] == "EPSG:32648"


def test_scene_synth_command(tmp_path, capsys):
    code, _, err = run(["scene", "synth", "-o", tmp_path / "s", "--size", 150, "--seed", 2, "--detail", 0.3], capsys)
    assert code == 0, err
    meta = json.loads((tmp_path / "s" / "scene.json").read_text())
    assert meta["seed"] == 2 and meta["n_faces"] > 1000


def _assert_one_line_error(code, err, *needles):
    assert code == 2
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("whugen: error: ")
    for n in needles:
        assert n in lines[0], lines[0]


@pytest.mark.parametrize("extra,needle", [
    (["--renderer", "foo"], "'foo' is not one of"),
    (["--forward-overlap", "1.5"], "forward overlap must be a number in (0, 1)"),
    (["--side-overlap", "0"], "side overlap must be a number in (0, 1)"),
    (["--gsd", "0"], "GSD must be a number in"),
    (["--height", "-10"], "flying height must be a number in"),
    (["--area", "5000,5000,5100,5100"], "sees none of the scene"),
    (["--height", "2000"], "beyond the 16-bit depth PNG range"),
    (["--area", "1,2,3"], "expected 4 numbers"),
])
def test_bad_render_input_is_one_line_exit_2_and_writes_nothing(tmp_path, capsys, small_town_dir, extra, needle):
    out = tmp_path / "out"
    code, _, err = run(["render", "--scene", small_town_dir, "-o", out, "--image-size", 100, 100] + extra, capsys)
    _assert_one_line_error(code, err, needle)
    assert not out.exists() or not any(out.rglob("*"))


def test_unwritable_output_is_refused(tmp_path, capsys, small_town_dir):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    code, _, err = run(["render", "--scene", small_town_dir, "-o", blocker / "out", "--image-size", 100, 100], capsys)
    _assert_one_line_error(code, err, str(blocker / "out"), "cannot write output")
    code, _, err = run(["plan", "--scene", small_town_dir, "-o", blocker / "plan.yaml"], capsys)
    _assert_one_line_error(code, err, "cannot write output")
    assert blocker.read_text() == "not a folder"


def test_missing_scene_and_bad_plan_file(tmp_path, capsys):
    code, _, err = run(["render", "--scene", tmp_path / "nope", "-o", tmp_path / "o"], capsys)
    _assert_one_line_error(code, err, "does not exist")
    (tmp_path / "s").mkdir()
    code, _, err = run(["render", "--scene", tmp_path / "s", "-o", tmp_path / "o"], capsys)
    _assert_one_line_error(code, err, "not a whugen scene")
    bad = tmp_path / "plan.yaml"
    bad.write_text("just: [a, list\n")
    code, _, err = run(["plan", "--area", "0,0,100,100", "--ground-z", 0, "-o", tmp_path / "p.yaml"], capsys)
    assert code == 0
    from whugen.scene.synth import synth_town
    synth_town(size_x_m=150, size_y_m=150, seed=1, detail=0.2).save(tmp_path / "s2")
    code, _, err = run(["render", "--scene", tmp_path / "s2", "--plan", bad, "-o", tmp_path / "o"], capsys)
    _assert_one_line_error(code, err, str(bad), "cannot read flight plan")


def test_export_and_preview_errors_are_one_line(tmp_path, capsys, small_fullsize):
    code, _, err = run(["export", small_fullsize, "--format", "openmvs", "-o", tmp_path / "x"], capsys)
    _assert_one_line_error(code, err, "'openmvs' is not one of")
    (tmp_path / "empty").mkdir()
    code, _, err = run(["export", tmp_path / "empty", "--format", "mvsnet", "-o", tmp_path / "x"], capsys)
    _assert_one_line_error(code, err, "not a whugen full-size or multi-view set")
    code, _, err = run(["preview", tmp_path / "empty", "-o", tmp_path / "p.png"], capsys)
    _assert_one_line_error(code, err, "not a whugen scene, plan or dataset")
    code, _, err = run(["check", tmp_path / "empty"], capsys)
    _assert_one_line_error(code, err, "not a whugen dataset")
    code, _, err = run(["export", small_fullsize, "--format", "colmap", "-o", tmp_path / "c", "--quiet"], capsys)
    assert code == 0 and (tmp_path / "c" / "sparse" / "images.txt").exists()


@pytest.mark.parametrize("args,needle", [(["render", "--png-level", "abc"], "'abc' is not a whole number"),
                                         (["render", "--jobs", "1.5"], "'1.5' is not a whole number"),
                                         (["render", "--png-level", "12"], "12 is not in the range 1<=x<=9")])
def test_a_word_for_a_whole_number_is_said_so(tmp_path, capsys, args, needle):
    """#40 item 9: click's "not a valid integer range" read as if a range were asked for."""
    code, _, err = run([*args, "-o", tmp_path / "o"], capsys)
    assert code == 2 and needle in err and "integer range" not in err
    assert not (tmp_path / "o").exists()
