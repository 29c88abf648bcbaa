"""The generator's output, pinned byte for byte (tests/pinned_output.py): a refactor of the
anatomy, the trajectory or the sequence writer must not change one byte of a stomach
sequence. poses.txt and mesh.ply come from numpy alone and are checked everywhere; the images,
depth and meta.json (exposure) also depend on the Mitsuba build, so they are checked only on
the render stack the pins were made with."""

from __future__ import annotations

import json

import pytest

from pinned_output import CASES, NUMPY_ONLY, PIN_FILE, render_case, render_stack

PINS = json.loads(PIN_FILE.read_text())


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    root = tmp_path_factory.mktemp("pinned")
    return {scene: render_case(scene, seed, frames, root / scene) for scene, seed, frames in CASES}


@pytest.mark.parametrize("scene", [c[0] for c in CASES])
def test_numpy_files_are_unchanged(rendered, scene):
    got, pinned = rendered[scene], PINS["cases"][scene]
    assert sorted(got) == sorted(pinned)                     # the same set of files
    for name in NUMPY_ONLY:
        assert got[name] == pinned[name], f"{scene}: {name} changed"


@pytest.mark.parametrize("scene", [c[0] for c in CASES])
def test_rendered_files_are_unchanged(rendered, scene):
    if render_stack() != PINS["render_stack"]:
        pytest.skip(f"pinned on {PINS['render_stack']}, this is {render_stack()}")
    got, pinned = rendered[scene], PINS["cases"][scene]
    changed = [name for name in sorted(pinned) if got.get(name) != pinned[name]]
    assert not changed, f"{scene}: {changed} changed"
