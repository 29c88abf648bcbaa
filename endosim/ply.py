"""Read a PLY triangle mesh far enough to know it is whole: header, every element, nothing after.

PLY is Greg Turk's 1994 format: an ASCII header (``ply``, ``format ascii|binary_little_endian|
binary_big_endian 1.0``, ``element NAME COUNT``, ``property TYPE NAME`` or ``property list
COUNT_TYPE INDEX_TYPE NAME``, ``end_header``) followed by the elements in header order. Used by
``endosim info`` (endosim.validate.validate) so that a garbage or truncated mesh.ply is refused
instead of passed; numpy only, like endosim.format.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["PlyError", "read_ply"]

_TYPES = {"char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
          "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
          "float": "f4", "float32": "f4", "double": "f8", "float64": "f8"}
_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


class PlyError(ValueError):
    pass


def _header(data: bytes):
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise PlyError("not a PLY file (no 'ply' ... 'end_header' header)")
    body = data.index(b"\n", end) + 1 if b"\n" in data[end:] else len(data)
    try:
        lines = data[:end].decode("ascii").splitlines()[1:]
    except UnicodeDecodeError:
        raise PlyError("header is not ASCII text") from None
    fmt, elements = None, []
    for line in lines:
        words = line.split()
        if not words or words[0] in ("comment", "obj_info"):
            continue
        if words[0] == "format" and len(words) == 3 and words[1] in _FORMATS:
            fmt = words[1]
        elif words[0] == "element" and len(words) == 3 and words[2].isdigit():
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property" and elements and len(words) == 3 and words[1] in _TYPES:
            elements[-1][2].append((words[2], _TYPES[words[1]], None))
        elif (words[0] == "property" and elements and len(words) == 5 and words[1] == "list"
              and words[2] in _TYPES and words[3] in _TYPES):
            elements[-1][2].append((words[4], _TYPES[words[3]], _TYPES[words[2]]))
        else:
            raise PlyError(f"bad header line '{line.strip()}'")
    if fmt is None:
        raise PlyError("header names no known format")
    return fmt, elements, body


def _binary_element(data: bytes, pos: int, count: int, props, order: str):
    """(columns by name, new position) of one element in a binary body."""
    if all(list_type is None for _, _, list_type in props):
        dtype = np.dtype([(name, order + t) for name, t, _ in props])
        if pos + count * dtype.itemsize > len(data):
            raise PlyError("truncated (the body is shorter than the header says)")
        rows = np.frombuffer(data, dtype, count, pos)
        return {name: rows[name] for name, _, _ in props}, pos + count * dtype.itemsize
    if len(props) != 1:
        raise PlyError("an element with a list and other properties is not supported")
    name, item, list_type = props[0]
    if count == 0:
        return {name: np.zeros((0, 3), int)}, pos
    if pos + np.dtype(list_type).itemsize > len(data):
        raise PlyError("truncated (the body is shorter than the header says)")
    n = int(np.frombuffer(data, order + list_type, 1, pos)[0])
    dtype = np.dtype([("n", order + list_type), ("v", order + item, (n,))])
    if pos + count * dtype.itemsize > len(data):
        raise PlyError("truncated, or polygons of different sizes (only one size is supported)")
    rows = np.frombuffer(data, dtype, count, pos)
    if (rows["n"] != n).any():
        raise PlyError("polygons of different sizes (only one size is supported)")
    return {name: rows["v"]}, pos + count * dtype.itemsize


def _ascii_elements(text: bytes, elements):
    tokens, k, out = text.split(), 0, {}
    try:
        for elem, count, props in elements:
            columns = {name: [] for name, _, _ in props}
            for _ in range(count):
                for name, _, list_type in props:
                    if list_type is None:
                        columns[name].append(float(tokens[k]))
                        k += 1
                    else:
                        n = int(tokens[k])
                        columns[name].append([float(x) for x in tokens[k + 1:k + 1 + n]])
                        k += 1 + n
            out[elem] = {name: np.asarray(v, dtype=float) for name, v in columns.items()}
    except (IndexError, ValueError):
        raise PlyError("truncated or malformed ASCII body") from None
    if k != len(tokens):
        raise PlyError(f"{len(tokens) - k} values after the last element")
    return out


def read_ply(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (V, 3) float64, faces (F, k) int64) of a PLY file; PlyError says what is wrong."""
    data = Path(path).read_bytes()
    fmt, elements, body = _header(data)
    if fmt == "ascii":
        parsed = _ascii_elements(data[body:], elements)
    else:
        parsed, pos = {}, body
        for elem, count, props in elements:
            parsed[elem], pos = _binary_element(data, pos, count, props, _FORMATS[fmt])
        if pos != len(data):
            raise PlyError(f"{len(data) - pos} bytes after the last element")
    vertex = parsed.get("vertex", {})
    if not all(c in vertex for c in "xyz"):
        raise PlyError("no vertex element with x, y, z")
    vertices = np.column_stack([np.asarray(vertex[c], np.float64) for c in "xyz"])
    if not np.isfinite(vertices).all():
        raise PlyError("non-finite vertex coordinates")
    face = parsed.get("face", {})
    faces = next(iter(face.values()), np.zeros((0, 3))) if face else np.zeros((0, 3))
    faces = np.asarray(faces).reshape(len(faces), -1)
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices) or (faces != np.round(faces)).any()):
        raise PlyError(f"face indices outside 0..{len(vertices) - 1}")
    return vertices, faces.astype(np.int64)
