"""The ray caster keeps at most MAX_LIVE_CASTERS Embree scenes per process (a process holding about a
thousand crashed, which a DSM over a large tiled store reached), and rebuilds a dropped one exactly."""
import numpy as np

from whugen.render import raycast
from whugen.render.raycast import RayCaster

from conftest import plane_scene


def test_many_scenes_keep_the_live_casters_bounded_and_exact():
    scenes = []
    for i in range(raycast.MAX_LIVE_CASTERS * 4 + 100):      # more than the thousand that crashed
        s = plane_scene(z_m=float(i % 7), half_m=10.0)
        scenes.append(s)
        t, _ = RayCaster(s).cast(np.array([[1.0, 2.0, 100.0]]), np.array([[0.0, 0.0, -1.0]]))
        assert abs(t[0] - (100.0 - i % 7)) < 1e-9
    live = sum(1 for s in scenes if "raycaster" in s._cache)
    assert live <= raycast.MAX_LIVE_CASTERS and len(raycast._LIVE) <= raycast.MAX_LIVE_CASTERS
    t, _ = RayCaster(scenes[3]).cast(np.array([[0.0, 0.0, 50.0]]), np.array([[0.0, 0.0, -1.0]]))
    assert t[0] == 50.0 - 3
