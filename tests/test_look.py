"""The built-in town's looks: "aerial" (the default: varied materials, crowns of several shapes, hip roofs
textured along their slopes, and lit by `whugen render` and the recipes) and "flat" (the town as it was
before, unlit); imported scenes stay unlit unless asked."""
import json

import numpy as np
import pytest

from whugen import WhugenError
from whugen.cli import main
from whugen.recipe import PACKAGE_RECIPES, load_recipe
from whugen.render.lighting import DEFAULT_SUN, LightingConfig
from whugen.scene.synth import SynthConfig, synth_town

TOWN = dict(size_x_m=240.0, size_y_m=240.0, seed=5, detail=1.0)


@pytest.fixture(scope="module")
def towns():
    return {look: synth_town(SynthConfig(look=look, **TOWN)) for look in ("aerial", "flat")}


def _crown_profiles(sc):
    """Per tree crown: (radius of its upper third / radius of its lower third, height / radius)."""
    names = sc.meta["materials"]
    crown = np.isin(sc.face_material, [names.index("crown_a"), names.index("crown_b")])
    out = []
    for inst in np.unique(sc.face_instance[crown]):
        V = sc.vertices[np.unique(sc.faces[crown & (sc.face_instance == inst)])].astype(np.float64)
        z0, z1 = V[:, 2].min(), V[:, 2].max()
        c = V[:, :2].mean(0)
        r = np.hypot(*(V[:, :2] - c).T)
        share = (V[:, 2] - z0) / (z1 - z0)
        out.append((r[share > 0.66].max() / r[share < 0.5].max(), (z1 - z0) / 2 / r.max()))
    return np.array(out)


def test_the_default_look_is_aerial_with_varied_materials():
    cfg = SynthConfig()
    assert cfg.look == "aerial" and cfg.materials == "varied"
    assert SynthConfig(look="flat").materials == "repeating"
    assert SynthConfig(look="flat", materials="varied").materials == "varied"      # an explicit choice stays
    with pytest.raises(WhugenError, match="the look must be 'aerial' or 'flat', got 'glossy'"):
        synth_town(SynthConfig(look="glossy", **TOWN))


def test_aerial_crowns_come_in_several_shapes_and_the_flat_ones_in_one(towns):
    aer, flat = _crown_profiles(towns["aerial"]), _crown_profiles(towns["flat"])
    assert len(aer) > 30 and len(flat) > 30
    # conifers: narrow tops and tall crowns; the flat look's lumpy ellipsoids have neither
    conifer = (aer[:, 0] < 0.55) & (aer[:, 1] > 1.6)
    assert 0.1 < conifer.mean() < 0.45
    assert not ((flat[:, 0] < 0.55) & (flat[:, 1] > 1.6)).any()
    # spreading crowns, flatter than any of the flat look's
    assert (aer[:, 1] < 0.62).mean() > 0.1
    assert flat[:, 1].min() > 0.6
    assert aer[:, 1].std() > 2 * flat[:, 1].std()


def test_aerial_hip_ends_are_textured_along_their_own_slope(towns):
    """Every roof face maps the same texels per square metre (the tile's 6.4 m a side); the flat look's hip
    ends squeeze a whole edge onto one texel column (kept: they are the images it always gave)."""
    def texels_per_m2(sc):
        names = sc.meta["materials"]
        roof = np.isin(sc.face_material, [names.index("roof_red"), names.index("roof_grey")])
        F = sc.faces[roof]
        V = sc.vertices.astype(np.float64)
        UV = sc.uvs.astype(np.float64)
        world = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1)
        d1, d2 = UV[F[:, 1]] - UV[F[:, 0]], UV[F[:, 2]] - UV[F[:, 0]]
        uv = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
        return uv / world * 6.4 * 6.4           # 1 where a square metre holds its share of the tile
    a, f = texels_per_m2(towns["aerial"]), texels_per_m2(towns["flat"])
    assert len(a) > 50
    assert np.allclose(a, 1.0, atol=1e-3)
    assert (f < 0.01).sum() > 10


def _render(args, capsys):
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in args])
    capsys.readouterr()
    return e.value.code


@pytest.mark.parametrize("look, sun, lit", [("aerial", None, True), ("aerial", "none", False),
                                            ("flat", None, False), ("aerial", "120,30", True)])
def test_render_lights_the_aerial_town_by_default(tmp_path, capsys, look, sun, lit):
    scene = tmp_path / "scene"
    assert _render(["scene", "synth", "-o", scene, "--size", 240, "--detail", 0.1, "--look", look, "-q"],
                   capsys) == 0
    out = tmp_path / "out"
    args = ["render", "--scene", scene, "-o", out, "--image-size", 96, 96, "--gsd", 1.0, "--strips", 1,
            "--images-per-strip", 1, "-q"] + (["--sun", sun] if sun else [])
    assert _render(args, capsys) == 0
    light = json.loads((out / "render.json").read_text())["settings"].get("lighting")
    if not lit:
        assert light is None
    elif sun is None:
        assert light == LightingConfig.of(DEFAULT_SUN).to_dict()
    else:
        assert (light["sun_azimuth_deg"], light["sun_elevation_deg"]) == (120.0, 30.0)


def test_an_imported_mesh_renders_unlit_unless_asked(tmp_path, capsys):
    import trimesh
    mesh = trimesh.creation.box((40.0, 40.0, 4.0))
    mesh.export(tmp_path / "box.ply")
    assert _render(["scene", "import", tmp_path / "box.ply", "-o", tmp_path / "scene", "-q"], capsys) == 0
    out = tmp_path / "out"
    assert _render(["render", "--scene", tmp_path / "scene", "-o", out, "--image-size", 64, 64, "--gsd", 1.0,
                    "--strips", 1, "--images-per-strip", 1, "-q"], capsys) == 0
    assert "lighting" not in json.loads((out / "render.json").read_text())["settings"]


def test_the_recipes_state_the_default_sun_and_the_aerial_town():
    for name in ("demo", "whu", "rednet-train", "rednet-heldout"):
        r = load_recipe(PACKAGE_RECIPES / f"{name}.yaml")
        assert r.synth.look == "aerial" and r.synth.materials == "varied", name
        assert r.render.lighting == LightingConfig.of(DEFAULT_SUN).to_dict(), name
        assert r.render.texture_filter == "area", name


def test_the_two_looks_of_one_seed_plan_the_same_flight(towns, tmp_path):
    """#42 item 3: the plan's area is the town's layout, not its mesh bounds (which the looks' trees
    change), so both looks fly the same cameras, tile for tile: through the planner and a recipe's plan."""
    from whugen.flight import FlightConfig, FlightPlan, plan_flight
    from whugen.recipe import parse_recipe, run_recipe
    a, f = towns["aerial"], towns["flat"]
    assert a.bounds_xy != f.bounds_xy                   # what the plan followed before
    assert a.area_xy == f.area_xy == (-120.0, -120.0, 120.0, 120.0)
    cfg = FlightConfig(strips=3, images_per_strip=4, width_px=256, height_px=192, gsd_m=0.5)
    pa, pf = (plan_flight(cfg, sc.area_xy, sc.ground_z_m) for sc in (a, f))
    for ca, cf in zip(pa.cameras(), pf.cameras()):
        assert np.array_equal(ca.C_world, cf.C_world) and np.array_equal(ca.Rwc, cf.Rwc)
    plans = []
    for look in ("aerial", "flat"):
        recipe = {"seed": 5, "scene": {"synth": {**{k: v for k, v in TOWN.items() if k != "seed"}, "detail": 0.1,
                                                 "look": look}},
                  "flight": {"strips": 2, "images_per_strip": 2, "width_px": 128, "height_px": 96, "gsd_m": 1.0},
                  "crop": None, "stereo": None, "check": False}
        run_recipe(parse_recipe(recipe, f"{look}.yaml"), tmp_path / look)
        plans.append(FlightPlan.load(tmp_path / look / "plan.yaml"))
    assert plans[0].sha256() == plans[1].sha256()
