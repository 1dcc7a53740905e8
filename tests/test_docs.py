"""The repository's docs stand alone: every document they name exists, and nothing points outside the clone."""
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _texts():
    for p in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md")), *sorted((ROOT / "whugen").rglob("*.py"))]:
        yield p, p.read_text()


def test_no_reference_outside_the_repository():
    for p, text in _texts():
        assert "../shared" not in text and "shared/spec" not in text, p


def test_every_named_doc_exists():
    named = set()
    for p, text in _texts():
        named |= set(re.findall(r"docs/[A-Za-z0-9_-]+\.md", text))
    assert named, "the README names its docs"
    missing = sorted(n for n in named if not (ROOT / n).is_file())
    assert not missing, missing


def test_the_worked_tile_camera_file_is_what_the_demo_writes():
    """docs/layouts.md's tile camera file, number by number, made by the code that makes the demo's (run
    `python tests/docs_examples.py` to print the section anew)."""
    from docs_examples import docs_section, section
    assert docs_section((ROOT / "docs" / "layouts.md").read_text()) == section()
