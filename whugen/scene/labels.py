"""Semantic classes and instance ids: the table every scene, layer and check uses.

Every face of a scene has a class (``Scene.face_class``, uint8) and an instance id (``Scene.face_instance``,
uint32, 0 = not an object). A material may also label its own texels (``Scene.label_atlas``: the class of
each texel, 0 = the face's class), which is how the painted markings of a road texture become
``road marking`` pixels. The built-in town labels everything it builds; imported scenes map material names
to classes through an optional table (``import_scene(class_table=...)``), else ``unknown``.

Instance ids are stable across views (they belong to the object, not the image): the town numbers its
buildings, trees and cars per region, ``id = region << 24 | n`` (so a region can be built alone, in any
order, with the same ids). An object is the pair (class, id).
"""
from __future__ import annotations

import fnmatch
from pathlib import Path

from .. import WhugenError

#: class id -> name; the ids are what Semantic/ holds (16-bit PNG) and the order is part of the format
CLASSES = ("unknown", "ground", "road", "road marking", "pavement", "building roof", "facade", "tree",
           "low vegetation", "field", "car", "water")
CLASS_ID = {name: i for i, name in enumerate(CLASSES)}

UNKNOWN = 0
#: instances of these classes have ids (the rest are 0)
INSTANCE_CLASSES = ("building roof", "facade", "tree", "car")


def class_id(name: str, source: str = "class table") -> int:
    """The id of a class name; a one-line error for a name not in the table."""
    key = str(name).strip().lower()
    if key not in CLASS_ID:
        raise WhugenError(f"{source}: unknown class {name!r} (known: {', '.join(CLASSES)})")
    return CLASS_ID[key]


def instance_id(region: int, n: int) -> int:
    """The id of the n-th object (from 1) of a region (a region's id space holds 16,777,215 objects)."""
    if not 0 < n < 1 << 24:
        raise WhugenError(f"region {region} has more objects than instance ids can number ({n})")
    return (int(region) << 24) | int(n)


def load_class_table(path) -> list[tuple[str, int]]:
    """A material -> class table (YAML mapping of material names or glob patterns to class names), in its
    order; the first pattern that matches a material name wins."""
    import yaml
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise WhugenError(f"{path}: cannot read the class table: {str(e).splitlines()[0]}") from None
    if not isinstance(doc, dict) or not doc:
        raise WhugenError(f"{path}: a class table is a mapping of material names (or patterns) to class names")
    return [(str(pat), class_id(cls, f"{path}: {pat}")) for pat, cls in doc.items()]


def class_of_material(table, material_name: str | None) -> int:
    if not table or not material_name:
        return UNKNOWN
    for pat, cid in table:
        if fnmatch.fnmatchcase(material_name.lower(), pat.lower()):
            return cid
    return UNKNOWN


def class_of_names(table, names) -> int:
    """The class of the first of ``names`` (material, geometry, file) that a table pattern matches."""
    for n in names:
        cid = class_of_material(table, n)
        if cid != UNKNOWN:
            return cid
    return UNKNOWN
