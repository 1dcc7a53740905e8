"""Recipes: the shipped ones parse, bad ones are refused with the key's path, and `whugen run` runs."""
import json
import re

import pytest
import yaml

from whugen import WhugenError
from whugen.recipe import PACKAGE_RECIPES, load_recipe, parse_recipe, run_recipe


def test_shipped_recipes_parse():
    demo = load_recipe(PACKAGE_RECIPES / "demo.yaml")
    assert demo.flight.strips == 3 and demo.flight.images_per_strip == 5 and demo.crop.views == 5
    whu = load_recipe(PACKAGE_RECIPES / "whu.yaml")
    f = whu.flight
    assert (f.strips, f.width_px, f.height_px, f.height_agl_m, f.gsd_m, f.forward_overlap, f.side_overlap) == \
        (11, 5376, 5376, 550.0, 0.1, 0.9, 0.8)
    assert (whu.crop.views, whu.crop.tile_w, whu.crop.tile_h, whu.crop.depth_interval_m) == (5, 768, 384, 0.1)
    assert whu.split == {"train": [1, 4, 5, 6], "test": [2, 3]}


@pytest.mark.parametrize("data,msg", [
    ({"flight": {"strip": 3}}, "flight.strip: unknown key"),
    ({"crop": {"views": "five"}}, "crop.views: expected int, got str"),
    ({"render": {"antialias": 1.5}}, "render.antialias: expected int"),
    ({"scene": {"synth": {"size_x_m": "big"}}}, "scene.synth.size_x_m: expected float"),
    ({"scene": {"mesh": "x.obj"}}, "scene.mesh: unknown key"),
    ({"sead": 1}, "sead: unknown key"),
    ({"seed": "one"}, "seed: expected int"),
    ({"split": {"train": ["a"]}}, "split.train: expected a list of region ids"),
    ({"flight": {"forward_overlap": 1.5}}, "forward overlap must be a number in"),
])
def test_bad_recipes_are_refused_with_the_key_path(data, msg):
    with pytest.raises(WhugenError, match=msg):
        parse_recipe(data, "r.yaml")


def test_run_a_small_recipe_end_to_end_and_resume(tmp_path, capsys):
    from whugen.cli import main
    recipe = {
        "seed": 7,
        "scene": {"synth": {"size_x_m": 300.0, "size_y_m": 300.0, "detail": 0.5}},
        "flight": {"strips": 3, "images_per_strip": 4, "width_px": 768, "height_px": 512, "gsd_m": 0.3},
        "crop": {"views": 5, "tile_w": 256, "tile_h": 128},
        "stereo": {"tile_w": 256, "tile_h": 128},
        "split": {"train": [1, 4, 5, 6], "test": [2, 3]},
    }
    rp = tmp_path / "r.yaml"
    rp.write_text(yaml.safe_dump(recipe))
    with pytest.raises(SystemExit) as e:
        main(["run", str(rp), "-o", str(tmp_path / "out"), "--quiet"])
    assert e.value.code == 0, capsys.readouterr().err
    summ = json.loads((tmp_path / "out" / "run_summary.json").read_text())
    assert summ["ok"] and set(summ["checks"]) == {"mvs", "stereo", "fullsize"}
    assert summ["steps"]["render"]["rendered"] == 12 and summ["steps"]["crop"]["units"] == 2
    for sub in ("mvs/check_report.json", "stereo/check_report.json", "fullsize/Images/002_2.png",
                "contact_sheet.png", "plan.png"):
        assert (tmp_path / "out" / sub).exists(), sub
    summ2 = run_recipe(load_recipe(rp), tmp_path / "out")
    assert summ2["steps"]["render"]["rendered"] == 0 and summ2["steps"]["crop"]["cropped"] == 0
    assert summ2["steps"]["stereo"]["made"] == 0 and summ2["ok"]
    # an edited recipe on the finished folder: the refusal names the recipe keys edited, not CLI options
    for section, key, value, named in (("render", "antialias", 2, "render.antialias"),
                                       ("crop", "tile_w", 384, "crop.tile_w"),
                                       ("lighting", None, {"sun_azimuth_deg": 90.0}, "lighting")):
        edited = json.loads(json.dumps(recipe))
        if key is None:
            edited[section] = value
        else:
            edited.setdefault(section, {})[key] = value
        with pytest.raises(WhugenError, match=rf"made with other settings \({re.escape(named)}\)") as e:
            run_recipe(parse_recipe(edited, "edited.yaml"), tmp_path / "out")
        assert "--" not in str(e.value).split("; ")[0]
