"""Checks of settings: one rule per setting, one message format, for every config class of whugen.

A config is a dataclass whose fields are declared with :func:`setting`: the default, the rule the value must
follow and the label its error names (the option as users see it: ``--gsd``, ``lighting.ambient``,
``tile_w``)::

    @dataclass
    class TileConfig:
        tile_w: int = setting(768, Int(16, 32768))
        share: float = setting(0.25, Num(0, 1), "the least share")

        def validate(self):
            check_fields(self)          # every declared field, in order; then the checks across fields

A value that breaks its rule stops the run with one line, ``<label> must be <what the rule takes>, got
<value>``: ``tile_w must be an integer in [16, 32768], got 0``. Numbers are finite (NaN and inf never pass
a range), integers are integers (not booleans, not 3.0), flags are ``true`` or ``false``. A new setting gets
its checks and its error by naming a rule; only checks across several settings are written by hand.

This module sits on the ground floor of the package: it imports nothing of whugen but its error.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import MISSING, field, fields

from . import WhugenError


def shown(value) -> str:
    """A value as an error message shows it: numbers plainly (``nan``, ``1e-09``, ``3``), anything else by repr."""
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        return str(value.item() if hasattr(value, "item") else value)
    return repr(value)


def _g(x) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def is_number(value) -> bool:
    """A real number that is finite (no bool, no NaN, no inf)."""
    return (isinstance(value, numbers.Real) and not isinstance(value, bool)
            and math.isfinite(float(value)))


def is_integer(value) -> bool:
    """An int (Python's or numpy's), not a bool."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool)


class Rule:
    """What a setting's value must be. ``rule(value, label)`` returns the value, or raises the one-line
    :class:`WhugenError` ``<label> must be <what>, got <value>``."""

    none_ok = False

    def what(self) -> str:
        raise NotImplementedError

    def ok(self, value) -> bool:
        raise NotImplementedError

    def __call__(self, value, label: str):
        if value is None and self.none_ok:
            return value
        if not self.ok(value):
            fail(label, self.what(), value)
        return value


def fail(label: str, what: str, value) -> None:
    """Raise the one-line error of a setting: ``<label> must be <what>, got <value>``."""
    raise WhugenError(f"{label} must be {what}, got {shown(value)}")


def _span(lo, hi, lo_open: bool, hi_open: bool) -> str:
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{_g(lo)}, {_g(hi)}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {_g(lo)}"
    if hi is not None:
        return f"{'<' if hi_open else '<='} {_g(hi)}"
    return ""


class Num(Rule):
    """A finite number in a range (ends closed unless ``lo_open`` / ``hi_open``; None: no end), with its
    unit in the message (``m``, ``px``); ``none``: None passes too."""

    def __init__(self, lo=None, hi=None, *, lo_open=False, hi_open=False, unit="", none=False, noun="a number"):
        self.lo, self.hi, self.lo_open, self.hi_open = lo, hi, lo_open, hi_open
        self.unit, self.none_ok, self.noun = unit, none, noun

    def ok(self, v) -> bool:
        if not is_number(v):
            return False
        v = float(v)
        return ((self.lo is None or (v > self.lo if self.lo_open else v >= self.lo))
                and (self.hi is None or (v < self.hi if self.hi_open else v <= self.hi)))

    def what(self) -> str:
        span = _span(self.lo, self.hi, self.lo_open, self.hi_open)
        return " ".join(t for t in (self.noun, span, self.unit) if t)


class Int(Num):
    """An integer in a range (both ends closed unless told), a multiple of ``multiple``."""

    def __init__(self, lo=None, hi=None, *, multiple=1, unit="", none=False, lo_open=False, hi_open=False):
        super().__init__(lo, hi, lo_open=lo_open, hi_open=hi_open, unit=unit, none=none,
                         noun="an integer" if multiple == 1 else f"a multiple of {multiple}")
        self.multiple = multiple

    def ok(self, v) -> bool:
        return is_integer(v) and super().ok(v) and int(v) % self.multiple == 0


class OneOf(Rule):
    """One of a few values (names, or numbers such as a view count)."""

    def __init__(self, *choices, none=False):
        self.choices, self.none_ok = choices, none

    def ok(self, v) -> bool:
        if isinstance(v, bool):
            return False
        return any(v == c for c in self.choices if type(v) is type(c) or (is_integer(v) and is_integer(c)))

    def what(self) -> str:
        names = [repr(c) if isinstance(c, str) else str(c) for c in self.choices]
        return ("one of " + ", ".join(names)) if len(names) > 2 else " or ".join(names)


class Flag(Rule):
    """``true`` or ``false`` (a bool, not 0 or "yes")."""

    def __init__(self, none=False):
        self.none_ok = none

    def ok(self, v) -> bool:
        return isinstance(v, bool)

    def what(self) -> str:
        return "true or false"


class Ints(Rule):
    """``n`` integers, each in [lo, hi] (an RGB colour: ``Ints(3, 0, 255)``)."""

    def __init__(self, n: int, lo: int, hi: int, none=False):
        self.n, self.lo, self.hi, self.none_ok = n, lo, hi, none

    def ok(self, v) -> bool:
        return (isinstance(v, (list, tuple)) and len(v) == self.n
                and all(is_integer(c) and self.lo <= c <= self.hi for c in v))

    def what(self) -> str:
        return f"{self.n} integers in [{self.lo}, {self.hi}]".replace("3 integers", "three integers")


class Text(Rule):
    """A string (a name, a time, a path)."""

    def __init__(self, none=False, what="a string"):
        self.none_ok, self._what = none, what

    def ok(self, v) -> bool:
        return isinstance(v, str)

    def what(self) -> str:
        return self._what


class Area(Rule):
    """An area (xmin, ymin, xmax, ymax): four finite numbers with xmax > xmin and ymax > ymin."""

    def __init__(self, none=False):
        self.none_ok = none

    def ok(self, v) -> bool:
        return (isinstance(v, (list, tuple)) and len(v) == 4 and all(is_number(a) for a in v)
                and v[2] > v[0] and v[3] > v[1])

    def what(self) -> str:
        return "finite XMIN,YMIN,XMAX,YMAX with XMAX > XMIN and YMAX > YMIN"


def setting(default=MISSING, rule: Rule | None = None, label: str | None = None, *, factory=MISSING):
    """A dataclass field with its rule and the label its error names (default: the field's name)."""
    return field(default=default, default_factory=factory, metadata={"rule": rule, "label": label})


def check_fields(obj, prefix: str = ""):
    """Check every field of the dataclass ``obj`` declared with a rule (:func:`setting`), in their order;
    ``prefix`` goes before the field names that have no label of their own (``lighting.``). Returns ``obj``."""
    for f in fields(obj):
        rule = f.metadata.get("rule")
        if rule is not None:
            rule(getattr(obj, f.name), f.metadata.get("label") or prefix + f.name)
    return obj


def known_keys(mapping, label: str, known, source: str | None = None) -> dict:
    """``mapping`` when it is a mapping whose keys are all among ``known``; else the one-line error naming the
    first unknown key: ``<source>: <label>.<key>: unknown key (known: ...)`` (a top-level key of a file:
    ``label`` empty)."""
    at = f"{source}: " if source else ""
    if not isinstance(mapping, dict):
        raise WhugenError(f"{at}{label or 'the file'} must be a mapping of settings, got {shown(mapping)}")
    known = list(known)
    bad = sorted(set(mapping) - set(known), key=str)
    if bad:
        raise WhugenError(f"{at}{label + '.' if label else ''}{bad[0]}: unknown key (known: {', '.join(sorted(known))})")
    return mapping


class Split(Rule):
    """Region ids per split (``{"train": [1, 4], "test": [2, 3]}``): split names among ``names``, each a
    non-empty list of integer ids, no id in two splits; None passes (the regions' own splits)."""

    def __init__(self, names=("train", "test")):
        self.names, self.none_ok = tuple(names), True

    def ok(self, v) -> bool:
        return self.problem(v) is None

    def problem(self, v) -> str | None:
        if not isinstance(v, dict) or not v:
            return "a mapping of split names to region ids"
        seen = {}
        for name, ids in v.items():
            if name not in self.names:
                return f"a mapping whose splits are {' and '.join(self.names)} (not {name!r})"
            if not isinstance(ids, (list, tuple)) or not ids or not all(is_integer(i) for i in ids):
                return f"a mapping of splits to non-empty lists of region ids ({name} has {shown(ids)})"
            for i in ids:
                if i in seen and seen[i] != name:
                    return f"a mapping with each region in one split (region {i} is in {seen[i]} and {name})"
                seen[i] = name
        return None

    def __call__(self, value, label: str):
        if value is not None and self.problem(value) is not None:
            raise WhugenError(f"{label} must be {self.problem(value)}, got {shown(value)}")
        return value


def split_against(split: dict | None, region_ids, label: str = "--split") -> None:
    """Refuse a split (:class:`Split`) that names a region the set does not have, or leaves one of its
    regions out (it would go to train without a word)."""
    if not split:
        return
    have = sorted(set(int(i) for i in region_ids))
    listed = {int(i) for ids in split.values() for i in ids}
    unknown = sorted(listed - set(have))
    if unknown:
        raise WhugenError(f"{label}: region {unknown[0]} is not a region of the set (its regions: "
                          f"{', '.join(map(str, have)) or 'none'})")
    left = [i for i in have if i not in listed]
    if left:
        raise WhugenError(f"{label}: region {left[0]} is in no split (list every region of the set: "
                          f"{', '.join(map(str, have))})")
