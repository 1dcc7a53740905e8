"""Texture atlases: rectangles shelf-packed into atlases, and images pasted into one.

The scene's own modules sit above this one: the store (:mod:`.core`) stacks the atlases of the pieces a
camera sees into one, the mesh reader (:mod:`.mesh`) packs a file's textures, and the importer
(:mod:`.pieces`) packs the charts a store tile's faces use. Nothing here knows a Scene.
"""
from __future__ import annotations

import math

import numpy as np


def shelf_pack(sizes, max_px: int):
    """Shelf-pack (w, h) rectangles (taller first) into atlases of at most ``max_px`` a side:
    [(atlas index, x, y)] per rectangle, and each atlas's (width, height)."""
    order = sorted(range(len(sizes)), key=lambda k: (-sizes[k][1], -sizes[k][0], k))
    area = sum(w * h for w, h in sizes)
    width = min(max_px, max([w for w, _ in sizes] + [int(math.ceil(math.sqrt(area) * 1.05))]))
    place = [None] * len(sizes)
    dims = []
    atlas, x, y, row_h, used_w = 0, 0, 0, 0, 0
    for k in order:
        w, h = sizes[k]
        if x + w > width:
            x, y, row_h = 0, y + row_h, 0
        if y + h > max_px:          # (never mid-shelf: a shelf's first rectangle is its tallest)
            dims.append((used_w, y + row_h))
            atlas, x, y, row_h, used_w = atlas + 1, 0, 0, 0, 0
        place[k] = (atlas, x, y)
        x += w
        row_h = max(row_h, h)
        used_w = max(used_w, x)
    dims.append((used_w, y + row_h))
    return place, dims


def pack_images(images, min_size: tuple[int, int] = (1, 1)):
    """Shelf-pack images ((h, w, 3) uint8) into one atlas of at least ``min_size`` (w, h): (atlas, [(x, y, w, h)]
    per image, in the order given)."""
    place, dims = shelf_pack([(im.shape[1], im.shape[0]) for im in images], 1 << 30)
    (width, height), = dims
    atlas = np.zeros((max(min_size[1], height), max(min_size[0], width), 3), np.uint8)
    rects = []
    for im, (_, x, y) in zip(images, place):
        h, w = im.shape[:2]
        atlas[y:y + h, x:x + w] = im
        rects.append((x, y, w, h))
    return atlas, rects
