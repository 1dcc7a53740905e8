"""`whugen demo`: recipes/demo.yaml on the built-in town, in a few minutes on two cores.

OUT/scene (the town), OUT/plan.yaml + plan.png (3 strips x 5 images), OUT/fullsize (the full-size set),
OUT/mvs (five-view units), OUT/stereo (stereo tiles), OUT/contact_sheet.png, and `whugen check` reports
in each set. Re-running resumes: the scene is reused when its config matches and finished work is kept.
"""
from __future__ import annotations

from .recipe import PACKAGE_RECIPES, load_recipe, run_recipe


def run_demo(output="whugen-demo", seed: int | None = None, jobs: int = 1, quiet: bool = False,
             log=lambda m: None) -> dict:
    recipe = load_recipe(PACKAGE_RECIPES / "demo.yaml")
    if seed is not None:
        recipe.seed = seed
        recipe.synth.seed = seed
    res = run_recipe(recipe, output, jobs=jobs, quiet=quiet, log=log)
    res["contact_sheet"] = f"{output}/contact_sheet.png"
    return res
