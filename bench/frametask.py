"""The `whugen render` frame task as the layers and lighting benchmarks time it: the demo town's centre frame
(or the whole demo flight, frame after frame as one worker renders it) rendered and written with given
settings, each variant into a folder of its own, interleaved run by run."""
from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from whugen.flight import FlightConfig, plan_flight  # noqa: E402
from whugen.formats.atomic import recording  # noqa: E402
from whugen.render.layers import layer_folders  # noqa: E402
from whugen.render.lighting import ShadowMapCache  # noqa: E402
from whugen.render.raster import FrameBuffers  # noqa: E402
from whugen.scene.synth import SynthConfig, synth_town  # noqa: E402
from whugen.steps.render import RenderSettings, _render_one, shadow_run_order  # noqa: E402

FRAME = "002_3"     # the centre image of the demo flight


def demo_town_and_plan():
    sc = synth_town(SynthConfig(seed=0))
    return sc, plan_flight(FlightConfig(strips=3, images_per_strip=5), sc.bounds_xy, sc.ground_z_m)


def _contexts(sc, plan, variants: dict, tmp: Path) -> dict:
    ctxs = {}
    for key, kw in variants.items():
        st = RenderSettings(**kw)
        st.validate()
        out = tmp / key
        for sub in ("Images", "Depths", "Cams") + layer_folders(st.layers):
            (out / sub).mkdir(parents=True)
        ctxs[key] = {"scene": sc, "plan": plan, "out": out, "settings": st, "buffers": FrameBuffers(),
                     "shadow_maps": ShadowMapCache(keep=1)}
    return ctxs


def interleaved_flight(sc, plan, variants: dict, tmp: Path, runs: int) -> dict:
    """{name: [seconds per run]} of the whole flight rendered frame after frame in the render step's order,
    as one worker renders it (its step context kept from frame to frame, the shadow maps made anew each run),
    every variant once per run, after a warm-up flight of each."""
    ctxs = _contexts(sc, plan, variants, tmp)
    times = {k: [] for k in ctxs}
    for run in range(runs + 1):
        for k, ctx in ctxs.items():
            names = shadow_run_order(plan, [im.name for im in plan.images], ctx["settings"].lighting)
            ctx["shadow_maps"] = ShadowMapCache(keep=1)
            t = time.perf_counter()
            for name in names:
                with recording():
                    _render_one(ctx, name)
            if run:
                times[k].append(time.perf_counter() - t)
    return times


def interleaved(sc, plan, variants: dict, tmp: Path, runs: int) -> dict:
    """{name: [seconds per run]} of the frame task for every variant (name -> RenderSettings keyword
    arguments), after a warm-up of each (compilation, caches, buffers); each run makes its writes durable
    before it ends, as a render task does."""
    ctxs = _contexts(sc, plan, variants, tmp)
    for ctx in ctxs.values():
        ctx.pop("shadow_maps")          # the frame alone: its own shadow map each time
        _render_one(ctx, FRAME)
    times = {k: [] for k in ctxs}
    for _ in range(runs):
        for k, ctx in ctxs.items():
            t = time.perf_counter()
            with recording():
                _render_one(ctx, FRAME)
            times[k].append(time.perf_counter() - t)
    return times


def medians(times: dict) -> dict:
    return {k: statistics.median(v) for k, v in times.items()}
