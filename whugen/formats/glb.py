"""The binary glTF 2.0 container (GLB): its header, its JSON and BIN chunks, and the one buffer the BIN chunk
holds, checked against each other as the glTF 2.0 specification states them: the header's length is the
file's, chunks lie inside it, and a buffer without a uri (the BIN chunk's) has a byteLength of the chunk's
length less at most 3 bytes of padding."""
from __future__ import annotations

import json
import struct
from pathlib import Path

from .. import WhugenError


def read_glb(data: bytes, where) -> tuple[dict, bytes | None]:
    """(the JSON document, the BIN chunk's bytes or None) of a GLB; one-line errors naming ``where``."""
    if len(data) < 20 or data[:4] != b"glTF":
        raise WhugenError(f"{where}: not a binary glTF (magic {data[:4]!r})")
    _magic, version, length = struct.unpack_from("<4sII", data)
    if version != 2:
        raise WhugenError(f"{where}: glTF version {version} (whugen reads glTF 2.0)")
    if length > len(data):
        raise WhugenError(f"{where}: the glTF says it is {length} bytes long, it has {len(data)}")
    doc, binary, pos = None, None, 12
    while pos + 8 <= length:
        n, kind = struct.unpack_from("<I4s", data, pos)
        if pos + 8 + n > length:
            raise WhugenError(f"{where}: a glTF chunk runs past the end of the file")
        chunk = data[pos + 8:pos + 8 + n]
        if kind == b"JSON":
            try:
                doc = json.loads(chunk.decode("utf-8"))
            except (ValueError, UnicodeDecodeError):
                raise WhugenError(f"{where}: the glTF's JSON chunk is not JSON") from None
        elif kind == b"BIN\x00":
            binary = chunk
        pos += 8 + n
    if not isinstance(doc, dict):
        raise WhugenError(f"{where}: the glTF has no JSON chunk")
    _check_bin_buffer(doc, binary, where)
    return doc, binary


#: the extensions that compress bufferViews with meshoptimizer (their fallback buffers hold no data)
MESHOPT_EXTENSIONS = ("EXT_meshopt_compression", "KHR_meshopt_compression")


def _check_bin_buffer(doc: dict, binary: bytes | None, where) -> None:
    """The buffer that refers to the BIN chunk (the first, without a uri) has the chunk's length, padded."""
    buffers = doc.get("buffers", [])
    if not isinstance(buffers, list):
        raise WhugenError(f"{where}: the glTF's buffers are not a list")
    for i, b in enumerate(buffers):
        if not isinstance(b, dict) or "uri" in b:
            continue
        ext = b.get("extensions") or {}
        if any(isinstance(ext.get(m), dict) and ext[m].get("fallback") for m in MESHOPT_EXTENSIONS):
            continue            # a meshopt fallback buffer: no data, its views are decoded from another buffer
        n = b.get("byteLength")
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise WhugenError(f"{where}: buffer {i}'s byteLength is {n!r}, not a whole number of bytes")
        if i != 0:
            raise WhugenError(f"{where}: buffer {i} has no uri, and only the first buffer may be the BIN chunk")
        if binary is None:
            raise WhugenError(f"{where}: buffer 0 has no uri and the file no BIN chunk")
        if not len(binary) - 3 <= n <= len(binary):
            raise WhugenError(f"{where}: buffer 0's byteLength is {n}, its BIN chunk {len(binary)} bytes (the "
                              "glTF is damaged or was written wrongly)")


def check_glb_file(path) -> None:
    """A one-line error where the GLB file at ``path`` is not a sound container (what trimesh does not check)."""
    from pathlib import Path
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise WhugenError(f"{path}: cannot read: {e.strerror or e}") from None
    read_glb(data, path)


def _pad4(b: bytes, fill: bytes) -> bytes:
    return b + fill * ((4 - len(b) % 4) % 4)


def write_glb_bytes(doc: dict, binary: bytes) -> bytes:
    """A GLB of a glTF document and its BIN chunk (buffer 0, its byteLength set to the chunk's unpadded length):
    the JSON padded with spaces and the chunk with zeros to 4 bytes, as the container's spec asks."""
    doc = dict(doc)
    doc["buffers"] = [{"byteLength": len(binary)}] + list(doc.get("buffers", [])[1:])
    js = _pad4(json.dumps(doc, separators=(",", ":")).encode("utf-8"), b" ")
    bn = _pad4(bytes(binary), b"\x00")
    body = struct.pack("<I4s", len(js), b"JSON") + js + struct.pack("<I4s", len(bn), b"BIN\x00") + bn
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def gltf_json_head(path: Path):
    """The glTF JSON of a content file, read from its head only (the b3dm header, the GLB header and JSON
    chunk), or None for what is not glTF (point clouds and the like, named when they are read)."""
    try:
        with open(path, "rb") as f:
            head = f.read(28)
            base = 0
            if head[:4] == b"b3dm" and len(head) == 28:
                _m, _v, _n, ftj, ftb, btj, btb = struct.unpack_from("<4s6I", head)
                base = 28 + ftj + ftb + btj + btb
                f.seek(base)
                head = f.read(20)
            if head[:4] == b"glTF" and len(head) >= 20:
                n, kind = struct.unpack_from("<I4s", head, 12)
                if kind != b"JSON":
                    return None
                f.seek(base + 20)
                return json.loads(f.read(n).decode("utf-8"))
            if path.suffix.lower() == ".gltf":
                f.seek(0)
                return json.loads(f.read().decode("utf-8"))
    except (OSError, ValueError, UnicodeDecodeError, struct.error):
        return None             # unreadable or damaged: named when the content is read
    return None
