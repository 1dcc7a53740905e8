"""The spatial reference system of an imported model, in every form ContextCapture, DJI Terra and Metashape
write it, read with pyproj.

``metadata.xml``'s ``<SRS>`` (and ``whugen scene import --crs``) may be

* an EPSG code, ``EPSG:32650``, or a compound horizontal + vertical code, ``EPSG:32650+5773``;
* a WKT string (WKT 1 or 2), inline or as ``<SRS><WKT>...</WKT></SRS>``;
* a PROJ string, ``+proj=utm +zone=50 +datum=WGS84``;
* the path of a ``.prj`` file holding a WKT, relative to the production's folder (or absolute);
* ``ENU:<lat>,<lon>``: a local east-north-up frame about that tangent point (kept as it is: not
  georeferenced).

The model's coordinates must be metres on the ground: a geographic system (degrees) or one whose axes are in
feet is refused in one line that says why. scene.json records the result as ``crs`` (``EPSG:<code>``, or
``EPSG:<h>+<v>``, where pyproj identifies the system with one; its WKT 2 otherwise: either form is what
rasterio, GDAL and pyproj read), ``crs_wkt`` (WKT 2: of the EPSG's definition where one was identified)
and ``crs_epsg`` (the code, or null). Coordinates are read as easting, northing whatever axis order an EPSG
definition states (as GIS software and ContextCapture write them).
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

from .. import WhugenError

ENU_RE = re.compile(r"^ENU:\s*(-?\d+(?:\.\d+)?)\s*,\s*(-?\d+(?:\.\d+)?)$", re.I)
_WKT_START = re.compile(r"^\s*(PROJCS|GEOGCS|GEOCCS|COMPD_CS|VERT_CS|PROJCRS|GEOGCRS|GEODCRS|COMPOUNDCRS|VERTCRS|"
                        r"BOUNDCRS|PROJECTEDCRS|GEODETICCRS|ENGCRS|LOCAL_CS)\s*\[", re.I)
METRE_UNITS = {"metre", "meter", "m"}


@dataclass(frozen=True)
class Srs:
    """A model's reference system: ``crs`` as scene.json records it, ``wkt`` its WKT 2 (None for a local
    ENU frame), ``epsg`` its EPSG code where it has one, ``enu`` the tangent point (lat, lon) of a local
    frame."""

    crs: str
    wkt: str | None = None
    epsg: int | None = None
    enu: tuple[float, float] | None = None

    def meta(self) -> dict:
        """What scene.json says of it."""
        return {"crs": self.crs, "crs_wkt": self.wkt, "crs_epsg": self.epsg}

    def same_as(self, other: "Srs") -> bool:
        if self.enu is not None or other.enu is not None:
            return self.enu == other.enu
        from pyproj import CRS
        return CRS.from_wkt(self.wkt).equals(CRS.from_wkt(other.wkt), ignore_axis_order=True)


def srs_text(element, where) -> str | None:
    """The SRS definition an ``<SRS>`` element holds: its text, or its ``<WKT>`` child's."""
    if element is None:
        return None
    wkt = element.find("WKT")
    text = wkt.text if wkt is not None else element.text
    return text.strip() if text and text.strip() else None


#: a WKT parameter: its name and value (WKT 1 and 2 alike; PARAMETERFILE is not one)
_WKT_PARAMETER = re.compile(r'\bPARAMETER\[\s*"([^"]*)"\s*,\s*([-+0-9.eE]+)')


def _dropped_parameters(definition: str, crs) -> list[str]:
    """The PARAMETERs of a WKT that the system pyproj made of it does not hold (pyproj leaves a parameter it
    does not know out without a word, so a misspelled "central_meridan" falls back to 0): matched by value,
    each value of the made system used once; one whose value is its fallback's (0, or 1 for a scale) changes
    nothing and is let through (Web Mercator's WKT 1 carries a scale_factor of 1 that pyproj drops)."""
    given = [(n, float(v)) for n, v in _WKT_PARAMETER.findall(definition)]
    if not given:
        return []
    op = getattr(crs, "coordinate_operation", None)
    made = [float(p.value) for p in (op.params if op is not None else [])]
    dropped = []
    for name, value in given:
        hit = next((i for i, m in enumerate(made) if abs(m - value) <= 1e-9 * max(1.0, abs(value))), None)
        if hit is not None:
            made.pop(hit)
        elif value != (1.0 if "scale" in name.lower() else 0.0):     # not its fallback either
            dropped.append(name)
    return dropped


def parse_srs(text: str, where, base: Path | None = None) -> Srs:
    """The :class:`Srs` of a definition in any of the forms above; ``where`` (a file, or ``--crs``) names the
    source in the one-line errors; ``base``: the folder a .prj path is relative to."""
    from pyproj import CRS
    from pyproj.exceptions import CRSError

    text = (text or "").strip()
    if not text:
        raise WhugenError(f"{where}: an empty SRS")
    m = ENU_RE.match(text)
    if m:
        lat, lon = float(m.group(1)), float(m.group(2))
        if not (-90 <= lat <= 90 and -180 <= lon <= 180):
            raise WhugenError(f"{where}: ENU tangent point {lat}, {lon} is not a latitude and longitude")
        return Srs(f"ENU:{m.group(1)},{m.group(2)}", enu=(lat, lon))
    definition, shown = text, text if len(text) <= 60 else text[:57] + "..."
    if text.lower().endswith(".prj") and not _WKT_START.match(text):
        prj = Path(text) if Path(text).is_absolute() or base is None else Path(base) / text
        try:
            definition = prj.read_text(encoding="utf-8", errors="strict").strip()
        except (OSError, UnicodeDecodeError) as e:
            raise WhugenError(f"{where}: the SRS names {prj}, which cannot be read "
                              f"({getattr(e, 'strerror', None) or e})") from None
        shown = str(prj)
        if not definition:
            raise WhugenError(f"{prj}: empty (a .prj file holds the WKT of a reference system)")
    try:
        crs = CRS.from_user_input(definition)
    except CRSError as e:
        raise WhugenError(f"{where}: unknown SRS {shown!r}: pyproj cannot read it "
                          f"({str(e).splitlines()[0][:160]})") from None
    horizontal = crs.sub_crs_list[0] if crs.is_compound and crs.sub_crs_list else crs
    if _WKT_START.match(definition):
        dropped = _dropped_parameters(definition, horizontal)
        if dropped:
            raise WhugenError(f"{where}: the SRS's PARAMETER[\"{dropped[0]}\"] is not a parameter of its projection "
                              "that pyproj knows (misspelled?); the system would silently fall back to its default "
                              "value: correct the WKT")
    if horizontal.is_geographic:
        raise WhugenError(f"{where}: the SRS {horizontal.name!r} is geographic (latitude and longitude in "
                          "degrees), which cannot be rendered as metres: export the model in a projected "
                          "system (e.g. its UTM zone) or a local ENU frame")
    units = {(a.unit_name or "").lower() for a in horizontal.axis_info[:2]}
    if not horizontal.is_projected or not units <= METRE_UNITS:
        what = "not a projected system" if not horizontal.is_projected else f"its axes are in {', '.join(sorted(units))}"
        raise WhugenError(f"{where}: the SRS {horizontal.name!r} is {what}: whugen renders metres on a "
                          "projected ground (export the model in a metric projected system)")
    epsg = crs.to_epsg()
    if epsg is not None:
        recorded = f"EPSG:{epsg}"
    elif crs.is_compound and len(crs.sub_crs_list) == 2 and all(c.to_epsg() for c in crs.sub_crs_list):
        recorded = "EPSG:" + "+".join(str(c.to_epsg()) for c in crs.sub_crs_list)
    else:
        return Srs(crs.to_wkt(), crs.to_wkt(), None)
    # a system pyproj identified (an ESRI WKT without codes, a PROJ string): recorded as the EPSG defines it
    return Srs(recorded, CRS.from_user_input(recorded).to_wkt(), epsg)
