"""The generator's output, pinned (tests/pinned_output.py): a refactor of the anatomy, the
trajectory or the sequence writer must not change one byte of a stomach sequence. Bytes are
only comparable on the machine stack the pins were made on (Mitsuba build and variant, CPU
features, libc): there every file's digest is checked. Everywhere, the numpy-only files
(poses.txt, mesh.ply) are checked as numbers, to a tolerance that another CPU's last bits
stay far inside and any real change of the path or the anatomy does not."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pinned_output import CASES, PIN_FILE, render_case, render_stack

PINS = json.loads(PIN_FILE.read_text())
POSE_RTOL, POSE_ATOL = 1e-9, 1e-9          # mm and quaternion units; last bits are ~1e-14
MESH_ATOL = 1e-4                           # mm: float32 vertices near 100 mm step by ~1e-5


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    root = tmp_path_factory.mktemp("pinned")
    return {scene: render_case(scene, seed, frames, root / scene) for scene, seed, frames in CASES}


@pytest.mark.parametrize("scene", [c[0] for c in CASES])
def test_numpy_files_are_unchanged(rendered, scene):
    digests, got = rendered[scene]
    pinned = PINS["numbers"][scene]
    assert sorted(digests) == sorted(PINS["cases"][scene])                # the same set of files
    np.testing.assert_allclose(got["poses"], pinned["poses"], rtol=POSE_RTOL, atol=POSE_ATOL,
                               err_msg=f"{scene}: poses.txt changed")
    mesh, ref = got["mesh"], pinned["mesh"]
    assert (mesh["vertices"], mesh["faces"], mesh["faces_sha256"]) == \
        (ref["vertices"], ref["faces"], ref["faces_sha256"]), f"{scene}: mesh.ply's faces changed"
    n = ref["vertices"]
    np.testing.assert_allclose(mesh["samples"], ref["samples"], rtol=0, atol=MESH_ATOL)
    np.testing.assert_allclose(mesh["vertex_sum"], ref["vertex_sum"], rtol=0, atol=MESH_ATOL * n)
    np.testing.assert_allclose(mesh["vertex_sq_sum"], ref["vertex_sq_sum"], rtol=1e-6)


@pytest.mark.parametrize("scene", [c[0] for c in CASES])
def test_rendered_files_are_unchanged(rendered, scene):
    if render_stack() != PINS["render_stack"]:
        pytest.skip(f"pinned on {PINS['render_stack']}, this is {render_stack()}")
    got, pinned = rendered[scene][0], PINS["cases"][scene]
    changed = [name for name in sorted(pinned) if got.get(name) != pinned[name]]
    assert not changed, f"{scene}: {changed} changed"
