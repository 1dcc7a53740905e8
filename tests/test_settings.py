"""whugen.settings: the rules every config class declares its settings with, and their one message format.

Each rule against the values a careless user gives (NaN, inf, booleans for numbers, 3.0 for an integer,
numpy scalars, strings); then every config class of whugen: each of its declared settings, given a value its
rule refuses, stops validation with one line that names the setting and shows the value. Last, --split
against a real full-size set of the small town (six regions): every malformed split refused in one line,
before anything is written."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from whugen import WhugenError
from whugen.settings import (Area, Flag, Int, Ints, Num, OneOf, Split, Text, check_fields, known_keys, setting,
                             shown, split_against)


# ----------------------------------------------------------------------------------------------- the rules
@pytest.mark.parametrize("rule,good,bad,what", [
    (Num(0, 1), [0, 1, 0.5, np.float32(0.25), np.int64(1)], [-0.1, 1.1, math.nan, math.inf, True, "0.5", None],
     "a number in [0, 1]"),
    (Num(0, 1, lo_open=True, hi_open=True), [0.5], [0, 1.0], "a number in (0, 1)"),
    (Num(0, None, lo_open=True, unit="m"), [1e9], [0, -1, math.inf], "a number > 0 m"),
    (Num(), [-1e300, 0], [math.nan, -math.inf], "a number"),
    (Int(1, 8), [1, 8, np.int32(3)], [0, 9, 3.0, True, "3", np.float64(2)], "an integer in [1, 8]"),
    (Int(16, 64, multiple=16), [16, 48], [24, 0, 80], "a multiple of 16 in [16, 64]"),
    (Int(1, none=True), [None, 5], [0], "an integer >= 1"),
    (OneOf(3, 5), [3, 5, np.int64(5)], [4, "3", True, 3.5], "3 or 5"),
    (OneOf("a", "b", "c"), ["b"], ["d", 1, None], "one of 'a', 'b', 'c'"),
    (Flag(), [True, False], [0, 1, "yes", None], "true or false"),
    (Ints(3, 0, 255), [(0, 0, 0), [255, 1, 2]], [(0, 0), (0, 0, 256), (0.0, 0, 0), "abc"], "three integers in [0, 255]"),
    (Text(), ["x"], [1, None], "a string"),
    (Area(), [(0, 0, 1, 1)], [(0, 0, 0, 1), (0, 0, math.nan, 1), (0, 0, 1)],
     "finite XMIN,YMIN,XMAX,YMAX with XMAX > XMIN and YMAX > YMIN"),
])
def test_each_rule_takes_what_it_says_and_nothing_else(rule, good, bad, what):
    assert rule.what() == what
    for v in good:
        assert rule(v, "x") is v
    for v in bad:
        with pytest.raises(WhugenError) as e:
            rule(v, "the setting")
        assert str(e.value) == f"the setting must be {what}, got {shown(v)}"


def test_values_are_shown_as_a_user_typed_them():
    assert [shown(v) for v in (math.nan, np.float64(math.inf), np.int64(3), 1e-9, "x", True, [1, 2])] == \
        ["nan", "inf", "3", "1e-09", "'x'", "True", "[1, 2]"]


def test_a_declared_setting_is_checked_for_free():
    @dataclasses.dataclass
    class Tiles:
        tile_w: int = setting(768, Int(16, 4096, multiple=16))
        share: float = setting(0.25, Num(0, 1), "the least share")
        name: str = "plain"             # no rule: not checked

    check_fields(Tiles())
    with pytest.raises(WhugenError, match=r"^tile_w must be a multiple of 16 in \[16, 4096\], got 100$"):
        check_fields(Tiles(tile_w=100))
    with pytest.raises(WhugenError, match=r"^the least share must be a number in \[0, 1\], got nan$"):
        check_fields(Tiles(share=math.nan))
    with pytest.raises(WhugenError, match=r"^tiles\.tile_w must be"):
        check_fields(Tiles(tile_w=0), "tiles.")
    check_fields(Tiles(name=float("nan")))


def test_unknown_keys_are_named():
    assert known_keys({"a": 1}, "sec", ("a", "b")) == {"a": 1}
    with pytest.raises(WhugenError, match=r"^r\.yaml: sec\.c: unknown key \(known: a, b\)$"):
        known_keys({"a": 1, "c": 2}, "sec", ("b", "a"), "r.yaml")
    with pytest.raises(WhugenError, match=r"^sec must be a mapping of settings, got 3$"):
        known_keys(3, "sec", ("a",))


# ------------------------------------------------------------------------------- every config class of whugen
def _configs():
    from whugen.flight import FlightConfig
    from whugen.lens import BrownLens
    from whugen.parallel import ExecutorConfig
    from whugen.render.lighting import LightingConfig
    from whugen.render.sensor import HazeConfig, SensorConfig
    from whugen.scene.synth import SynthConfig, check_config
    from whugen.steps.crop import CropConfig
    from whugen.steps.dsm import DsmSettings
    from whugen.steps.omvs import OmvsConfig
    from whugen.steps.render import RenderSettings
    from whugen.steps.stereo import StereoConfig
    out = [
        (FlightConfig, "", lambda kw: FlightConfig(**kw).validate()),
        (RenderSettings, "", lambda kw: RenderSettings(**kw).validate()),
        (CropConfig, "", lambda kw: CropConfig(**kw).validate()),
        (StereoConfig, "", lambda kw: StereoConfig(**kw).validate()),
        (OmvsConfig, "", lambda kw: OmvsConfig(**kw).validate()),
        (DsmSettings, "", lambda kw: DsmSettings(**{"gsd_m": 0.5, **kw}).validate()),
        (LightingConfig, "lighting.", lambda kw: LightingConfig.of(kw)),
        (SensorConfig, "sensor.", lambda kw: SensorConfig.of(kw)),
        (HazeConfig, "haze.", lambda kw: HazeConfig.of(kw)),
        (ExecutorConfig, "", lambda kw: ExecutorConfig(**kw).validate()),
        (SynthConfig, "", lambda kw: check_config(SynthConfig(**kw))),
        (BrownLens, "lens coefficient ", lambda kw: BrownLens(**kw)),
    ]
    try:
        from whugen.rednet.train import TrainConfig
        out.append((TrainConfig, "", lambda kw: TrainConfig(**kw).validate()))
    except WhugenError:             # torch is an optional extra
        pass
    return out


BAD_VALUES = [math.nan, math.inf, -1e300, True, "x", object(), [], -1]


@pytest.mark.parametrize("cls,prefix,run", _configs(), ids=lambda v: getattr(v, "__name__", ""))
def test_every_setting_of_every_config_refuses_bad_values_in_one_line(cls, prefix, run):
    ruled = [f for f in dataclasses.fields(cls) if f.metadata.get("rule") is not None]
    assert ruled, f"{cls.__name__} declares no setting with a rule"
    run({})                         # the defaults pass
    for f in ruled:
        rule, label = f.metadata["rule"], f.metadata.get("label") or prefix + f.name
        for v in BAD_VALUES:
            if rule.ok(v) or (v is None and rule.none_ok):
                continue
            if isinstance(v, str) and cls.__name__ == "BrownLens":
                v = "x1"            # a camera file's word that is no number
            with pytest.raises(WhugenError) as e:
                run({f.name: v})
            msg = str(e.value)
            assert "\n" not in msg and label in msg and "must be" in msg and msg.endswith(shown(v)), \
                f"{cls.__name__}.{f.name} = {v!r}: {msg}"


def test_the_settings_of_the_issue_are_refused():
    from whugen.render.lighting import LightingConfig
    from whugen.steps.crop import CropConfig
    with pytest.raises(WhugenError, match=r"sun_azimuth_deg must be a number in \[-360, 360\]"):
        LightingConfig.of({"sun_azimuth_deg": 400.0, "sun_elevation_deg": 45.0})
    with pytest.raises(WhugenError, match="region 2 is in train and test"):
        CropConfig(split={"train": [1, 2], "test": [2, 3]}).validate()


# ------------------------------------------------------------------------------------------------ --split
@pytest.mark.parametrize("split,msg", [
    ({"train": [1, 2], "test": [2, 3]}, "region 2 is in train and test"),
    ({"train": [], "test": [2, 3]}, "non-empty lists of region ids"),
    ({}, "a mapping of split names to region ids"),
    ({"val": [1]}, "whose splits are train and test"),
    ({"train": ["one"]}, "non-empty lists of region ids"),
    ({"train": [True]}, "non-empty lists of region ids"),
])
def test_malformed_splits_are_refused(split, msg):
    with pytest.raises(WhugenError, match=msg):
        Split()(split, "--split")


def test_a_split_is_held_against_the_sets_regions():
    split_against({"train": [1, 4, 5, 6], "test": [2, 3]}, range(1, 7))
    split_against(None, range(1, 7))
    with pytest.raises(WhugenError, match=r"^--split: region 9 is not a region of the set \(its regions: 1, 2, 3"):
        split_against({"train": [1, 4, 5, 6, 9], "test": [2, 3]}, range(1, 7))
    with pytest.raises(WhugenError, match=r"^--split: region 3 is in no split \(list every region of the set"):
        split_against({"train": [1, 4, 5, 6], "test": [2]}, range(1, 7))


@pytest.mark.parametrize("split,msg", [
    ({"train": [1, 4, 5, 6], "test": [2, 3, 7]}, "region 7 is not a region of the set"),
    ({"train": [1, 4, 5], "test": [2, 3]}, "region 6 is in no split"),
    ({"train": [1, 2, 4, 5, 6], "test": [2, 3]}, "region 2 is in train and test"),
])
@pytest.mark.parametrize("step", ["crop", "stereo"])
def test_crop_and_stereo_refuse_a_bad_split_before_writing(tmp_path, small_fullsize, split, msg, step):
    from whugen.steps.crop import CropConfig, crop
    from whugen.steps.stereo import StereoConfig, stereo
    out = tmp_path / "out"
    with pytest.raises(WhugenError, match=msg):
        if step == "crop":
            crop(small_fullsize, out, CropConfig(tile_w=256, tile_h=128, split=split))
        else:
            stereo(small_fullsize, out, StereoConfig(split=split))
    assert not out.exists() or not any(out.iterdir())


def test_the_cli_says_a_bad_split_in_one_line(tmp_path, small_fullsize):
    import subprocess
    import sys
    r = subprocess.run([sys.executable, "-m", "whugen", "crop", str(small_fullsize), "-o", str(tmp_path / "m"),
                        "--split", "train=1,4,5,6;test=2,3,8"], capture_output=True, text=True)
    errs = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(errs) == 1 and "region 8 is not a region of the set" in errs[0], r.stderr
