"""endosim.ply reads what endosim.format.write_mesh writes, ASCII PLY too, and refuses damage."""

from __future__ import annotations

import numpy as np
import pytest

from endosim import format as fmt
from endosim.ply import PlyError, read_ply

V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 2]], float)
F = np.array([[0, 1, 2], [1, 3, 2]])


def test_reads_back_what_write_mesh_writes(tmp_path):
    for uv in (None, np.zeros((4, 2))):
        path = fmt.write_mesh(tmp_path, V, F, uv)
        vertices, faces = read_ply(path)
        assert np.array_equal(vertices, V) and np.array_equal(faces, F)


def test_reads_ascii(tmp_path):
    text = ("ply\nformat ascii 1.0\ncomment x\nelement vertex 4\nproperty float x\nproperty float y\n"
            "property float z\nelement face 2\nproperty list uchar int vertex_indices\nend_header\n"
            + "".join(" ".join(map(str, v)) + "\n" for v in V) + "3 0 1 2\n3 1 3 2\n")
    (tmp_path / "a.ply").write_text(text)
    vertices, faces = read_ply(tmp_path / "a.ply")
    assert np.array_equal(vertices, V) and np.array_equal(faces, F)
    (tmp_path / "b.ply").write_text(text + "7\n")
    with pytest.raises(PlyError, match="values after the last element"):
        read_ply(tmp_path / "b.ply")


@pytest.mark.parametrize("damage, message", [
    (lambda b: b[:-1], "truncated"),
    (lambda b: b + b"\x00", "1 bytes after the last element"),
    (lambda b: b"garbage" + b, "not a PLY file"),
    (lambda b: b.replace(b"element face 2", b"element face x"), "bad header line"),
])
def test_refuses_damage(tmp_path, damage, message):
    path = fmt.write_mesh(tmp_path, V, F)
    path.write_bytes(damage(path.read_bytes()))
    with pytest.raises(PlyError, match=message):
        read_ply(path)


def test_refuses_indices_out_of_range(tmp_path):
    path = fmt.write_mesh(tmp_path, V, F)
    data = bytearray(path.read_bytes())
    data[-4:] = np.array([9], "<i4").tobytes()      # the last index of the last face
    path.write_bytes(bytes(data))
    with pytest.raises(PlyError, match="face indices outside 0..3"):
        read_ply(path)
