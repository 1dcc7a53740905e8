"""`whugen demo`: recipes/demo.yaml on the built-in town, in a few minutes on two cores.

OUT/scene (the town), OUT/plan.yaml + plan.png (3 strips x 5 images), OUT/fullsize (the full-size set),
OUT/mvs (five-view units), OUT/stereo (stereo tiles), OUT/contact_sheet.png, and `whugen check` reports
in each set; then `whugen validate` runs the bundled RED-Net on a few tiles of OUT/mvs (when PyTorch is
installed). Re-running resumes: the scene is reused when its config matches and finished work is kept.
"""
from __future__ import annotations

import dataclasses
import time

from .recipe import LOG, PACKAGE_RECIPES, load_recipe, run_recipe

#: tiles `whugen validate` runs on at the end of the demo (about half a minute each on two CPU cores)
DEMO_VALIDATE_TILES = 3


def run_demo(output="whugen-demo", seed: int | None = None, jobs: int = 1, progress=None, executor=None,
             validate: bool = True, look: str = "aerial") -> dict:
    """The demo recipe, then `whugen validate` on a few tiles; messages go to the ``whugen.recipe`` logger.
    ``look`` "flat": the town unlit, with repeating materials (the recipe's town and sun otherwise)."""
    log = LOG.info
    t0 = time.perf_counter()
    recipe = load_recipe(PACKAGE_RECIPES / "demo.yaml")
    if look == "flat":          # the flat look's own materials (SynthConfig's rule), unlit
        recipe.synth = dataclasses.replace(recipe.synth, look="flat", materials=None)
        recipe.render.lighting = None
        recipe.data.setdefault("scene", {}).setdefault("synth", {}).update(look="flat")
        recipe.data.pop("lighting", None)
    elif look != "aerial":
        from . import WhugenError
        raise WhugenError(f"unknown look {look!r} (choose from aerial, flat)")
    if seed is not None:
        recipe.seed = seed
        recipe.synth.seed = seed
        recipe.data["seed"] = seed
    res = run_recipe(recipe, output, jobs=jobs, progress=progress, executor=executor)
    res["contact_sheet"] = f"{output}/contact_sheet.png"
    if validate:
        try:
            from .rednet.infer import validate as run_validate
        except Exception as e:  # noqa: BLE001 - torch missing: the dataset is still complete
            log(f"validate: skipped ({e})")
            return res
        v = run_validate(f"{output}/mvs", max_tiles=DEMO_VALIDATE_TILES, progress=progress)
        log(v["table"])
        a = v["rows"]["all"]
        log(f"validate: {'pass' if v['ok'] else 'FAIL'} ({100 * a['acc_0.6m']:.1f} % below 0.6 m, MAE "
            f"{a['mae_m']:.3f} m; error maps {v['error_map_png']})")
        res["checks"]["validate"] = v["ok"]
        res["ok"] = res["ok"] and v["ok"]
        res["seconds"] = time.perf_counter() - t0
    return res
