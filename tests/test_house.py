"""The package's layering (docs/architecture.md), from its own imports: every import statement of whugen/,
at module level or inside a function, read with ast. No module may import another that imports it back
(directly or round a longer circle), and an import between two packages goes down the floors only."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1] / "whugen"

#: the floors, from the ground up: a module may import its own package and the floors below its own
FLOORS = [
    {"whugen"},                                     # whugen/__init__.py: the error every module raises
    {"camera", "depthgeom", "buffers", "settings", "radiometry"},
    {"lens", "rig", "rectify"},
    {"formats"},
    {"disk"},
    {"flight", "manifest", "parallel", "report", "scene"},
    {"render"},
    {"dataset"},
    {"rednet", "camsource", "view", "preview"},
    {"steps"},
    {"recipe"},
    {"demo"},
    {"cli"},
    {"__main__"},
]
FLOOR = {name: i for i, names in enumerate(FLOORS) for name in names}


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT.parent).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports() -> dict[str, dict[str, int]]:
    """module -> {imported whugen module: line} for every import in the package."""
    mods = {_module_name(p): p for p in ROOT.rglob("*.py")}
    out = {}
    for mod, path in mods.items():
        pkg = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
        seen = {}
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom):
                if node.level:
                    base = pkg.split(".")
                    base = base[:len(base) - (node.level - 1)]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                names = [f"{target}.{a.name}" for a in node.names] + [target]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            # "from . import x" names the submodule x where there is one, else the package
            hit = next((n for n in names if n in mods and n != mod), None)
            if hit is not None:
                seen.setdefault(hit, node.lineno)
        out[mod] = seen
    return out


def _package(mod: str) -> str:
    parts = mod.split(".")
    return parts[1] if len(parts) > 1 else "whugen"


def _circle(graph: dict[str, dict[str, int]]) -> list[str] | None:
    """One circle of the graph (its modules in order), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(m):
        state[m] = 1
        stack.append(m)
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                return stack[stack.index(n):] + [n]
            if n not in state:
                found = visit(n)
                if found:
                    return found
        stack.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state:
            found = visit(m)
            if found:
                return found
    return None


def test_the_walker_finds_what_it_is_shown():
    """The walker itself: a known import and a circle made by hand are found (so a pass means something)."""
    graph = _imports()
    assert "whugen.dataset.measures" in graph["whugen.dataset.omvscheck"]
    assert "whugen.formats.facelayer" in graph["whugen.formats.png"]
    assert "whugen.settings" in graph["whugen.steps.crop"]
    assert _circle({"a": {"b": 1}, "b": {"c": 1}, "c": {"a": 1}}) == ["a", "b", "c", "a"]
    assert _circle({"a": {"b": 1}, "b": {}}) is None


def test_no_module_imports_one_that_imports_it_back():
    circle = _circle(_imports())
    assert circle is None, "an import circle: " + " -> ".join(circle)


def test_every_package_has_its_floor():
    assert {_package(m) for m in _imports()} <= set(FLOOR), "a package without a floor in FLOORS (and the docs)"


def test_imports_between_packages_go_down_the_floors():
    bad = []
    for mod, targets in _imports().items():
        for target, line in targets.items():
            a, b = _package(mod), _package(target)
            if a != b and FLOOR[b] >= FLOOR[a]:
                bad.append(f"{mod} (floor {FLOOR[a]}) line {line} imports {target} (floor {FLOOR[b]})")
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("above", ["render", "steps", "dataset", "scene", "cli"])
def test_the_codecs_know_no_renderer(above):
    """formats/ (the on-disk contracts) imports nothing of the packages that use it."""
    bad = [f"{m} imports {t}" for m, ts in _imports().items() if _package(m) == "formats"
           for t in ts if _package(t) == above]
    assert not bad, bad
