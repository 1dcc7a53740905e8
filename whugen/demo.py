"""`whugen demo`: the whole chain on the built-in town, in a few minutes on two cores.

OUT/scene (the town), OUT/plan.yaml + plan.png (3 strips x 5 images), OUT/fullsize (the full-size set),
OUT/contact_sheet.png. Re-running resumes: the scene is reused when its config matches and finished
frames are kept.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

from .flight import FlightConfig, plan_flight, plot_plan
from .renderset import RenderSettings, ensure_writable_dir, render_flight
from .report import contact_sheet


def run_demo(output="whugen-demo", seed: int = 0, size_m: float = 800.0, jobs: int = 1, quiet: bool = False,
             log=lambda m: None) -> dict:
    from .scene.core import Scene
    from .scene.synth import SynthConfig, synth_town

    t0 = time.perf_counter()
    out = ensure_writable_dir(output)
    scene_dir = out / "scene"
    cfg = SynthConfig(size_x_m=size_m, size_y_m=size_m, seed=seed)
    meta_file = scene_dir / "scene.json"
    reuse = False
    if meta_file.exists():
        old = json.loads(meta_file.read_text()).get("synth_config", {})
        reuse = old.get("seed") == seed and old.get("size_x_m") == size_m and old.get("size_y_m") == size_m
    if reuse:
        sc = Scene.load(scene_dir)
        log(f"scene: reusing {scene_dir}")
    else:
        log(f"scene: building the {size_m:g} m town (seed {seed})")
        sc = synth_town(cfg)
        sc.save(scene_dir)
    plan = plan_flight(FlightConfig(strips=3, images_per_strip=5), sc.bounds_xy, sc.ground_z_m)
    plan.save(out / "plan.yaml")
    hm, ext = sc.height_map(2.0)
    plot_plan(plan, out / "plan.png", hm, ext)
    log(f"plan: {len(plan.images)} images of {plan.config.width_px} x {plan.config.height_px} px")
    res = render_flight(scene_dir if jobs > 1 else sc, plan, out / "fullsize", RenderSettings(), jobs=jobs,
                        quiet=quiet, scene_zmin_m=float(sc.bounds[0, 2]))
    names = [n for n in ("001_1", "002_3", "003_5") if any(im.name == n for im in plan.images)]
    sheet = contact_sheet(out / "fullsize", names, out / "contact_sheet.png")
    return {"out": str(out), "render": res, "contact_sheet": str(sheet), "seconds": time.perf_counter() - t0}
