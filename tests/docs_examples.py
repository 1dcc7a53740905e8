"""The worked examples of the docs, made by the code that makes the data, so the docs cannot drift from it.

`python tests/docs_examples.py` prints docs/layouts.md's section "A tile camera file, number by number" as
`whugen demo` writes it today; tests/test_docs.py holds the docs to it. The example is made the way the
demo makes it, with the same functions: the demo recipe's town and flight, the reference frame's depth (the
depth is the same whatever the filter and the light: rendered point-sampled and unlit, to be quick), the
unit's layout, the tile's depth range and camera file.
"""
from __future__ import annotations

import sys
from pathlib import Path

UNIT, VIEW, TILE = "002_3", 1, "001002"
BEGIN, END = "<!-- worked example: tests/docs_examples.py -->", "<!-- end of the worked example -->"


def tile_camfile_example() -> dict:
    from whugen.dataset.fullset import FullSet
    from whugen.flight import PlannedSet, plan_flight
    from whugen.formats.camfile import CamFile, format_camfile, range_from_u16_min_max, u16_min_max_count
    from whugen.formats.images import depth_m_to_u16
    from whugen.recipe import PACKAGE_RECIPES, load_recipe
    from whugen.render import render_frame
    from whugen.scene.synth import synth_town
    from whugen.steps.crop import CropConfig, Unit, _tile_camfile, find_units, layout_unit

    recipe = load_recipe(PACKAGE_RECIPES / "demo.yaml")
    town = synth_town(recipe.synth)
    plan = plan_flight(recipe.flight, town.area_xy, town.ground_z_m)
    ps = PlannedSet(plan)
    cfg: CropConfig = recipe.crop
    unit = next(u for u in find_units(ps, cfg.views) if u.name == UNIT)
    name = unit.views[VIEW]
    cam = plan.camera(name)
    depth_u16 = depth_m_to_u16(render_frame(town, cam, texture_filter="point").depth_m)
    unit = layout_unit(ps, Unit(unit.name, unit.views), cfg, ref_depth_u16=depth_u16)
    t = next(t for t in unit.tiles if t["name"] == TILE)
    wx, wy = t["windows"][VIEW]
    lo, hi, _ = u16_min_max_count(depth_u16[wy:wy + cfg.tile_h, wx:wx + cfg.tile_w])
    dmin, dmax = range_from_u16_min_max(lo, hi, cfg.depth_interval_m, cfg.margin_intervals)
    full = CamFile(cam, 0.0, 0.0, cfg.depth_interval_m, plan.image_index(name))
    tile = _tile_camfile(full, t, wx, wy, cfg, dmin, dmax)
    split = FullSet.split_of_regions(town.meta["regions"], cam, plan.ground_z_m, cfg.split)[1]
    return {"path": f"mvs/{split}/Cams/{UNIT}/{VIEW}/{TILE}.txt", "text": format_camfile(tile), "tile": tile,
            "full": full, "window": (wx, wy), "ground_z_m": plan.ground_z_m, "cfg": cfg, "t": t}


def section(ex: dict | None = None) -> str:
    """The markdown between the docs' markers."""
    ex = ex or tile_camfile_example()
    c, full, cfg, t = ex["tile"].camera, ex["full"].camera, ex["cfg"], ex["t"]
    wx, wy = ex["window"]
    tf = ex["tile"]
    above = c.C_world[2] - ex["ground_z_m"]
    return "\n".join([
        f"`{ex['path']}` of the demo:",
        "```",
        ex["text"].rstrip("\n"),
        "```",
        "| line | numbers | meaning |",
        "|---|---|---|",
        f"| 2-4 | `r11 r12 r13 Xs` ... | camera-to-world rotation `Rwc` (identity: a nadir camera) and the projection "
        f"centre (Xs, Ys, Zs) = ({c.C_world[0]:.3f}, {c.C_world[1]:.3f}, {c.C_world[2]:.3f}) m in the scene's local "
        f"frame ({c.C_world[2]:.1f} m = {above:.0f} m above the town's ground height {ex['ground_z_m']:g} m) |",
        "| 5 | `0 0 0 1` | the homogeneous row |",
        f"| 7 | `f x0 y0` | focal length {c.f_px:g} px ({above:.0f} m / {above / c.f_px:g} m GSD); principal point "
        f"relative to this tile's top-left pixel: the full image's {full.x0_px:g} and {full.y0_px:g} minus the "
        f"window's left {wx} and top {wy} |",
        f"| 9 | `DEPTH_MIN DEPTH_MAX DEPTH_INTERVAL` | {tf.depth_min_m:g} m, {tf.depth_max_m:g} m, "
        f"{tf.depth_interval_m:g} m: brackets every valid depth of this tile with at least two intervals each side |",
        f"| 10 | `IMAGE_INDEX XOFF YOFF ROW COL WIDTH HEIGHT` | full image {tf.image_index} (the 0-based position of "
        f"{UNIT} in the flight plan); XOFF + COL * WIDTH = {tf.xoff_px:g} + {t['col']} * {cfg.tile_w} = {wx} and "
        f"YOFF + ROW * HEIGHT = {tf.yoff_px:g} + {t['row']} * {cfg.tile_h} = {wy} are the window's left and top "
        f"pixel in the full image; row {t['row']}, column {t['col']}; the tile is {cfg.tile_w} x {cfg.tile_h} |",
    ])


def docs_section(text: str) -> str:
    """What docs/layouts.md holds between the markers."""
    a, b = text.index(BEGIN) + len(BEGIN), text.index(END)
    return text[a:b].strip("\n")


if __name__ == "__main__":
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    print(BEGIN, section(), END, sep="\n")
