"""pair.txt and index.txt of the multi-view set (docs/format.md, "The multi-view set"), with both parsers public code uses.

pair.txt: the record count N, then per record a line with the reference view alone and a line
``M s1 ... sM`` (no scores, no blank lines). Two grammars read it: a token stream (RED-Net's TensorFlow
loader indexes tokens by position) and line by line (the PyTorch loaders); whugen writes files both read
identically, and ``parse_pair_tokens`` / ``parse_pair_lines`` are those two readers.
"""
from __future__ import annotations

from pathlib import Path

from .. import WhugenError
from .atomic import atomic_write_text, read_text


def default_pairs(n_views: int) -> list[tuple[int, list[int]]]:
    """The single default record: reference view 1, sources 0, 2 (and 3, 4 for five views)."""
    if n_views == 5:
        return [(1, [0, 2, 3, 4])]
    if n_views == 3:
        return [(1, [0, 2])]
    raise WhugenError(f"views must be 3 or 5, got {n_views}")


def format_pairs(records: list[tuple[int, list[int]]]) -> str:
    n = len(records)
    lines = [str(n)]
    for ref, srcs in records:
        if n > 1 and len(srcs) != n - 1:
            raise WhugenError(f"pair.txt with {n} records needs {n - 1} sources per record, got {len(srcs)}")
        lines.append(str(ref))
        lines.append(" ".join([str(len(srcs))] + [str(s) for s in srcs]))
    return "\n".join(lines) + "\n"


def write_pairs(path, records) -> Path:
    return atomic_write_text(path, format_pairs(records))


def parse_pair_tokens(text: str, source: str = "pair.txt") -> list[tuple[int, list[int]]]:
    """Token-position grammar: N, then per record ref, M and M source ids, anywhere on any line."""
    try:
        tok = [int(t) for t in text.split()]
    except ValueError as e:
        raise WhugenError(f"{source}: non-integer token ({e})") from None
    if not tok:
        raise WhugenError(f"{source}: empty")
    n, i, out = tok[0], 1, []
    for r in range(n):
        if i + 1 >= len(tok):
            raise WhugenError(f"{source}: record {r + 1} of {n} is missing")
        ref, m = tok[i], tok[i + 1]
        srcs = tok[i + 2:i + 2 + m]
        if len(srcs) != m:
            raise WhugenError(f"{source}: record {r + 1} announces {m} sources, has {len(srcs)}")
        out.append((ref, srcs))
        i += 2 + m
    if i != len(tok):
        raise WhugenError(f"{source}: {len(tok) - i} tokens after the last record")
    return out


def parse_pair_lines(text: str, source: str = "pair.txt") -> list[tuple[int, list[int]]]:
    """Line grammar: line 1 N; then per record a reference line and a 'M s1 .. sM' line."""
    lines = text.splitlines()
    if not lines:
        raise WhugenError(f"{source}: empty")
    try:
        n = int(lines[0].strip())
        out = []
        for r in range(n):
            ref_line, src_line = lines[1 + 2 * r], lines[2 + 2 * r]
            ref_tok = ref_line.split()
            if len(ref_tok) != 1:
                raise WhugenError(f"{source}: line {2 + 2 * r} must hold the reference view alone")
            vals = [int(t) for t in src_line.split()]
            if not vals or vals[0] != len(vals) - 1:
                raise WhugenError(f"{source}: line {3 + 2 * r} announces {vals[0] if vals else '?'} sources, "
                                  f"has {max(0, len(vals) - 1)}")
            out.append((int(ref_tok[0]), vals[1:]))
    except IndexError:
        raise WhugenError(f"{source}: fewer lines than {n} records need") from None
    except ValueError as e:
        raise WhugenError(f"{source}: non-integer token ({e})") from None
    rest = [ln for ln in lines[1 + 2 * n:] if ln.strip()]
    if rest:
        raise WhugenError(f"{source}: {len(rest)} lines after the last record")
    if any(not ln.strip() for ln in lines[:1 + 2 * n]):
        raise WhugenError(f"{source}: blank line inside the records")
    return out


def read_pairs(path, n_views: int | None = None) -> list[tuple[int, list[int]]]:
    """Read pair.txt with both grammars, require them to agree and every record to be well-formed."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise WhugenError(f"{path}: cannot read: {e.strerror or e}") from None
    a = parse_pair_tokens(text, str(path))
    b = parse_pair_lines(text, str(path))
    if a != b:
        raise WhugenError(f"{path}: the token and line grammars read different records")
    n = len(a)
    for ref, srcs in a:
        if n > 1 and len(srcs) != n - 1:
            raise WhugenError(f"{path}: record of reference {ref} has {len(srcs)} sources; "
                              f"with {n} records each needs {n - 1}")
        if n_views is not None:
            bad = [v for v in [ref] + srcs if not 0 <= v < n_views]
            if bad:
                raise WhugenError(f"{path}: views {bad} do not exist (units have {n_views} views)")
            if ref in srcs or len(set(srcs)) != len(srcs):
                raise WhugenError(f"{path}: record of reference {ref} repeats a view")
    return a


def write_index(path, units) -> Path:
    return atomic_write_text(path, "".join(f"{u}\n" for u in units))


def read_index(path) -> list[str]:
    path = Path(path)
    try:
        return Path(path).read_text().split()
    except OSError as e:
        raise WhugenError(f"{path}: cannot read: {e.strerror or e}") from None


def read_viewpair(path) -> tuple[int, dict[str, list[str]]]:
    """A full-size set's viewpair.txt (the RED-Net predict layout: the number of references, the views K,
    then per reference a line of K ``name score`` pairs, the reference first): (K, {reference: [sources in
    order]}); a one-line error naming the file for one that is missing, empty or malformed."""
    path = Path(path)
    text = read_text(path, "view pair list")
    if not text.strip():
        raise WhugenError(f"{path}: empty (a view pair list holds the references and their source views)")
    lines = text.split("\n")
    try:
        n, k = int(lines[0]), int(lines[1])
        if n < 1 or k < 1:
            raise ValueError(f"{n} references of {k} views")
        pairs = {}
        for ln in lines[2:2 + n]:
            tok = ln.split()
            if len(tok) != 2 * k:
                raise ValueError(f"a line has {len(tok)} tokens, expected {2 * k}")
            pairs[tok[0]] = [tok[2 * j] for j in range(1, k)]
        if len(pairs) != n:
            raise ValueError(f"{len(pairs)} references, the header says {n}")
    except (ValueError, IndexError) as e:
        raise WhugenError(f"{path}: not a view pair list ({e})") from None
    return k, pairs

