"""Every renderer from the command line and from a recipe: a textured plane at a known height, rendered by
raster, raycast and the paper's points renderer (over a `whugen sample` grid), each depth map read back and
held against the plane's depth worked out by hand."""
import numpy as np
import pytest
import yaml

from whugen.cli import main
from whugen.formats.camfile import read_camfile
from whugen.formats.images import read_depth_png

from conftest import plane_scene

PLANE_Z_M = 25.0
FLIGHT = ["--strips", 1, "--images-per-strip", 2, "--image-size", 160, 128, "--gsd", 0.25, "--height", 60]


def run(args, capsys):
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in args])
    out, err = capsys.readouterr()
    return e.value.code, out, err


@pytest.fixture(scope="module")
def plane_dir(tmp_path_factory):
    rng = np.random.default_rng(3)
    d = tmp_path_factory.mktemp("plane") / "scene"
    plane_scene(PLANE_Z_M, half_m=60.0, texture=rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)).save(d)
    return d


@pytest.fixture(scope="module")
def plane_points(tmp_path_factory, plane_dir):
    out = tmp_path_factory.mktemp("points") / "pts"
    with pytest.raises(SystemExit) as e:
        main(["sample", "--scene", str(plane_dir), "--spacing", "0.1", "-o", str(out), "--quiet"])
    assert e.value.code == 0
    return out


def assert_plane_depth(fs, names):
    """Every frame's depth is the camera's height above the plane (a nadir camera: z-depth = Zs - z)."""
    for name in names:
        cam = read_camfile(fs / "Cams" / f"{name}.txt")
        depth_m = read_depth_png(fs / "Depths" / f"{name}.png")
        want = cam.camera.C_world[2] - PLANE_Z_M
        assert abs(want - 60.0) < 1e-6
        valid = depth_m > 0
        assert valid.mean() > 0.99, name
        assert np.abs(depth_m[valid] - want).max() <= 0.5 / 64 + 1e-9, name
        img = (fs / "Images" / f"{name}.png").read_bytes()
        assert img[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("renderer", ["raster", "raycast", "points"])
def test_every_renderer_runs_from_the_command_line(tmp_path, capsys, plane_dir, plane_points, renderer):
    extra = ["--points", plane_points] if renderer == "points" else []
    for sun in ([], ["--sun", "none"]):         # with and without naming the light
        out = tmp_path / f"fs{len(sun)}"
        code, _, err = run(["render", "--scene", plane_dir, "--renderer", renderer, *extra, *FLIGHT, *sun,
                            "-o", out, "--quiet"], capsys)
        assert code == 0, err
        assert_plane_depth(out, ["001_1", "001_2"])


@pytest.mark.parametrize("renderer", ["raster", "raycast", "points"])
def test_every_renderer_runs_from_a_recipe(tmp_path, capsys, plane_dir, renderer):
    recipe = {"seed": 0, "scene": {"path": str(plane_dir)},
              "flight": {"strips": 1, "images_per_strip": 2, "width_px": 160, "height_px": 128, "gsd_m": 0.25,
                         "height_agl_m": 60.0},
              "render": {"renderer": renderer}, "crop": None, "stereo": None}
    if renderer == "points":
        recipe["points"] = {"spacing_m": 0.1}
    path = tmp_path / "r.yaml"
    path.write_text(yaml.safe_dump(recipe))
    code, _, err = run(["run", path, "-o", tmp_path / "run", "--quiet"], capsys)
    assert code == 0, err
    assert_plane_depth(tmp_path / "run" / "fullsize", ["001_1", "001_2"])
    if renderer == "points":        # the grid the frames were drawn from, sampled into the run's folder
        assert (tmp_path / "run" / "points" / "points.json").is_file()
        code, _, err = run(["run", path, "-o", tmp_path / "run", "--quiet"], capsys)     # resumes, nothing new
        assert code == 0, err


def test_a_point_grid_in_a_recipe_that_draws_no_points_is_refused(tmp_path, capsys, plane_dir):
    path = tmp_path / "r.yaml"
    path.write_text(yaml.safe_dump({"scene": {"path": str(plane_dir)}, "points": {"spacing_m": 0.1}}))
    code, _, err = run(["run", path, "-o", tmp_path / "run"], capsys)
    assert code == 2 and "points" in err and "renderer" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "run").exists()
