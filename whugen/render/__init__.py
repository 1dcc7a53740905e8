"""One camera + a scene -> RGB, z-depth and validity. Two renderers behind one interface.

``render_frame(scene, camera, renderer="raster" | "raycast" | "points", antialias=1, background_rgb=(0, 0, 0))``
returns a :class:`Frame` (for "points", ``scene`` is a :class:`whugen.formats.points.PointCloud`). Depth is z-depth in metres, 0 where the pixel sees nothing (those pixels get
``background_rgb``). Depth is always point-sampled at pixel centres; ``antialias=N`` supersamples RGB only
(N x N samples per pixel, box-filtered).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from .. import WhugenError
from ..settings import Int, OneOf
from .filtering import DEFAULT_FILTER, FILTERS, check_filter  # noqa: F401 - the filter names, from here

RENDERERS = ("raster", "raycast", "points")


@dataclass
class Frame:
    rgb: np.ndarray          # (H, W, 3) uint8 RGB
    depth_m: np.ndarray      # (H, W) float32 z-depth, 0 = no surface
    face_id: np.ndarray | None   # (H, W) int32, -1 = no surface (None from the rasteriser unless asked or needed)
    stats: dict = field(default_factory=dict)
    #: the requested layers (whugen.render.layers): semantic, instance, normals (arrays, or FaceLayers where
    #: render_frame was asked for them)
    layers: dict = field(default_factory=dict)
    #: the scene whose faces ``face_id`` numbers (the one given, or the near-clipped copy the camera needed)
    drawn: object = field(default=None, repr=False, compare=False)
    #: (H, W, 3) uint16 linear light (:data:`whugen.radiometry.LIGHT16_SCALE` a unit of full scale), where the
    #: frame was made in light (the area filter, ``antialias`` > 1): what ``rgb`` encodes through the camera's
    #: response; None for a point-sampled frame (sRGB bytes only)
    light16: np.ndarray | None = field(default=None, repr=False, compare=False)

    @property
    def linear(self) -> np.ndarray | None:
        """float32 linear light (0-1 full scale) of :attr:`light16` (a new array), or None."""
        if self.light16 is None:
            return None
        from ..radiometry import LIGHT16_SCALE
        return self.light16.astype(np.float32) * np.float32(1.0 / LIGHT16_SCALE)

    def encode(self, response=None) -> None:
        """``rgb`` anew from ``light16`` through ``response`` (a :class:`whugen.radiometry.Response`; None:
        sRGB)."""
        from ..radiometry import Response
        resp = response or Response()
        keep = self.rgb if (self.rgb is not None and self.rgb.shape == self.light16.shape
                            and self.rgb.flags.writeable and self.rgb.flags.c_contiguous) else None
        self.rgb = resp.encode8(self.light16, out=keep)

    @property
    def valid(self) -> np.ndarray:
        return self.depth_m > 0


def _render_once(scene, camera, renderer, background_rgb, out=None, layers=(), want_face=False, face_layers=False,
                 texture_filter="point"):
    """(rgb, depth, face, stats, layers) of one render: rgb uint8 sRGB for "point", uint16 linear light
    (:data:`whugen.radiometry.LIGHT16_SCALE`) for "area" and "point_linear" (one bilinear read of the
    texture in light at each pixel centre: what the brute-force reference samples)."""
    if renderer == "raster":
        from .raster import rasterize

        return rasterize(scene, camera, True, background_rgb, out=out, layers=layers, want_face_id=want_face,
                         face_layers=face_layers, texture_filter=texture_filter)
    if renderer == "raycast":
        from .filtering import face_footprints, point_footprints
        from .layers import layers_from_hits
        from .raycast import RayCaster

        rc = RayCaster(scene)
        stats = {}
        if texture_filter == "area":        # made once: the edge pass reads the same table
            stats["footprints"] = face_footprints(scene, camera)
        elif texture_filter == "point_linear":
            stats["footprints"] = point_footprints(scene.n_faces)
        rgb, depth, face = rc.render(camera, background_rgb, texture_filter="point" if texture_filter == "point" else
                                     "area", footprints=stats.get("footprints"))
        return rgb, depth, face, stats, layers_from_hits(scene, camera, face, rc.last_bary, layers) if layers else {}
    if renderer == "points":
        from ..formats.points import PointCloud
        from .points import render_points

        if not isinstance(scene, PointCloud):
            raise WhugenError("the points renderer draws a point folder from `whugen sample` (--points)")
        if layers:
            raise WhugenError("layers need a mesh renderer (--renderer raster or raycast): points carry no faces")
        rgb, depth, stats = render_points(scene, camera, background_rgb)
        return rgb, depth, np.where(depth > 0, 0, -1).astype(np.int32), stats, {}
    raise AssertionError(renderer)      # render_frame has checked the name


def render_frame(scene, camera, renderer: str = "raster", antialias: int = 1,
                 background_rgb=(0, 0, 0), out=None, layers=(), lighting=None, face_layers: bool = False,
                 shadow_map=None, texture_filter: str = DEFAULT_FILTER, want_face: bool = False,
                 response=None) -> Frame:
    """Render one frame, and the ``layers`` asked for (names of :data:`whugen.render.layers.FRAME_LAYERS`):
    arrays, or with ``face_layers`` (the raster renderer) the per-face ones (instance, normals) as
    :class:`whugen.render.layers.FaceLayer` s, which the render step's encoders read as they are.
    ``out`` (a :class:`whugen.render.raster.FrameBuffers`) lends the rasteriser its output arrays: the Frame
    then holds views of them, valid until the next frame rendered into them. ``lighting``: a sun, sky light
    and cast shadows (:class:`whugen.render.lighting.LightingConfig` or its mapping; None: unlit);
    ``shadow_map``: a :class:`whugen.render.lighting.ShadowMap` of this scene and sun shared with other
    frames (None: the frame's own). ``texture_filter``: "area" (the default: textures integrated over each
    pixel's footprint and edge pixels mixed from their sub-pixel coverage, :mod:`whugen.render.filtering` and
    :mod:`whugen.render.edges`) or "point" (one lookup at each pixel centre); the points renderer always
    point-samples. Depth, face ids and layers are the pixel centre's either way. ``want_face``: the face ids
    even where nothing else needs them (``Frame.drawn`` is the scene they number).

    Radiometry (docs/conventions.md, "Light"): the area filter and ``antialias`` > 1 work in linear light
    (textures decoded from sRGB, integrated, lit, their edges mixed and box-filtered as light), kept as
    ``Frame.light16`` (``Frame.linear`` as float32), and ``rgb`` is its encoding by the camera's ``response``
    (:class:`whugen.radiometry.Response`; None: sRGB); ``--filter point`` works on the sRGB bytes, as whugen
    always has."""
    OneOf(*RENDERERS)(renderer, "the renderer")
    antialias = int(Int(1, 16)(antialias, "antialias"))
    check_filter(texture_filter)
    if renderer == "points":
        texture_filter = "point"
    if lighting is not None:
        from .lighting import LightingConfig
        lighting = LightingConfig.of(lighting)
        if renderer == "points":
            raise WhugenError("lighting needs a mesh renderer (raster or raycast)")
    from .layers import FRAME_LAYERS
    layers = tuple(x for x in layers if x in FRAME_LAYERS)
    area = texture_filter == "area" and antialias == 1
    rgb, depth, face, stats, lay = _render_once(scene, camera, renderer, background_rgb,
                                                out if antialias == 1 else None, layers,
                                                want_face=want_face or lighting is not None or area,
                                                face_layers=face_layers,
                                                texture_filter="area" if area else "point")
    scene_drawn = stats.pop("scene", scene)
    footprints = stats.pop("footprints", None)
    kpix = None
    if lighting is not None:
        from .lighting import apply_lighting
        if area:        # shadow outlines mixed over the pixel; kpix: each pixel's factor, for the edges
            lit, kpix = apply_lighting(scene_drawn, camera, rgb, depth, face, lighting, shadow=shadow_map, soft=True)
        else:
            lit = apply_lighting(scene_drawn, camera, rgb, depth, face, lighting, shadow=shadow_map)
        stats["lit_share"] = float((lit == 1).mean())
    if area:
        from .edges import antialias_edges
        stats["edge_share"] = antialias_edges(scene_drawn, camera, rgb, depth, face, background_rgb, kpix,
                                              footprints=footprints) / face.size
    light = rgb if area else None
    if antialias > 1:           # the brute-force reference: N x N point samples a pixel in light, box-filtered
        big = camera.scale(antialias)
        rgb_big, d_big, f_big, st_big, _ = _render_once(scene, big, renderer, background_rgb,
                                                        want_face=lighting is not None, texture_filter="point_linear")
        if lighting is not None:
            from .lighting import apply_lighting
            apply_lighting(st_big.get("scene", scene), big, rgb_big, d_big, f_big, lighting)
        # the box of each pixel's N x N samples, in float (then rounded back to the 16-bit light)
        small = cv2.resize(rgb_big.astype(np.float32), (camera.width, camera.height), interpolation=cv2.INTER_AREA)
        light = np.clip(np.rint(small), 0, 65535).astype(np.uint16)
        del rgb_big, small
    if light is not None:
        from ..radiometry import Response
        rgb8 = (out.get("rgb", light.shape, np.uint8) if out is not None and antialias == 1
                else np.empty(light.shape, np.uint8))
        rgb = (response or Response()).encode8(light, out=rgb8)
    if "coverage" not in stats:
        stats["coverage"] = float((depth > 0).mean())
    stats["empty_share"] = 1.0 - stats["coverage"]
    return Frame(rgb, depth, face, stats, lay, scene_drawn, light)
