"""The `whugen render` frame task as the layers and lighting benchmarks time it: the demo town's centre frame
rendered and written with given settings, each variant into a folder of its own, interleaved run by run."""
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
from whugen.render.raster import FrameBuffers  # noqa: E402
from whugen.scene.synth import SynthConfig, synth_town  # noqa: E402
from whugen.steps.render import RenderSettings, _render_one  # noqa: E402

FRAME = "002_3"     # the centre image of the demo flight


def demo_town_and_plan():
    sc = synth_town(SynthConfig(seed=0))
    return sc, plan_flight(FlightConfig(strips=3, images_per_strip=5), sc.bounds_xy, sc.ground_z_m)


def interleaved(sc, plan, variants: dict, tmp: Path, runs: int) -> dict:
    """{name: [seconds per run]} of the frame task for every variant (name -> RenderSettings keyword
    arguments), after a warm-up of each (compilation, caches, buffers); each run makes its writes durable
    before it ends, as a render task does."""
    ctxs = {}
    for key, kw in variants.items():
        st = RenderSettings(**kw)
        st.validate()
        out = tmp / key
        for sub in ("Images", "Depths", "Cams") + layer_folders(st.layers):
            (out / sub).mkdir(parents=True)
        ctxs[key] = {"scene": sc, "plan": plan, "out": out, "settings": st, "buffers": FrameBuffers()}
        _render_one(ctxs[key], FRAME)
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
