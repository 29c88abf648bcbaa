"""The generator's output, pinned (tests/pinned_output.py): a refactor of the anatomy, the
trajectory or the sequence writer must not change one byte of a sequence. Bytes are only
comparable on a machine stack the pins were made on (Mitsuba build and variant, CPU features,
libc): there every file's digest is checked. On every stack, the numpy-only files (poses.txt,
mesh.ply) are checked as numbers, to tolerances measured between stacks
(pinned_output.compare_numbers) that still fail a change of 1e-4 mm."""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from pinned_output import CASES, PIN_FILE, compare_numbers, made_on, pinned_digests, render_case, render_stack

PINS = json.loads(PIN_FILE.read_text())
pytestmark = pytest.mark.stack_sensitive         # also run on emulated stacks (test_other_stacks)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    root = tmp_path_factory.mktemp("pinned")
    return {scene: render_case(scene, seed, frames, root / scene) for scene, seed, frames in CASES}


@pytest.mark.parametrize("scene", [c[0] for c in CASES])
def test_numpy_files_are_unchanged(rendered, scene):
    digests, got = rendered[scene]
    any_stack = next(entry["cases"][scene] for entry in PINS["digests"].values() if scene in entry["cases"])
    assert sorted(digests) == sorted(any_stack)                            # the same set of files
    assert compare_numbers(got, PINS["numbers"][scene]) == []


@pytest.mark.parametrize("scene", [c[0] for c in CASES])
def test_rendered_files_are_unchanged(rendered, scene):
    pinned = (pinned_digests(PINS, render_stack()) or {}).get(scene)
    if pinned is None:
        stacks = [entry["stack"] for entry in PINS["digests"].values() if scene in entry["cases"]]
        pytest.skip(f"{scene}'s bytes are pinned on {stacks}; this is {render_stack()}")
    got = rendered[scene][0]
    changed = [name for name in sorted(pinned) if got.get(name) != pinned[name]]
    assert not changed, f"{scene}: {changed} changed"


@pytest.mark.parametrize("scene", ["colon", "stomach"])
def test_a_change_of_a_tenth_of_a_micrometre_fails_the_numbers(scene):
    """The tolerances still catch a real change: 1e-4 mm on one pose's position, on every vertex
    (a shifted anatomy), or on one sampled vertex, each fails."""
    pinned = PINS["numbers"][scene]
    assert compare_numbers(pinned, pinned) == []
    pose = copy.deepcopy(pinned)
    pose["poses"][2][1] += 1e-4                                  # frame 2's tx
    shifted = copy.deepcopy(pinned)
    mesh = shifted["mesh"]
    mesh["samples"] = (np.asarray(mesh["samples"]) + 1e-4).tolist()
    mesh["vertex_sum"] = (np.asarray(mesh["vertex_sum"]) + 1e-4 * mesh["vertices"]).tolist()
    one = copy.deepcopy(pinned)
    one["mesh"]["samples"][10][2] += 1e-4
    for changed in (pose, shifted, one):
        assert compare_numbers(changed, pinned), "a 1e-4 mm change passed the tolerances"


def test_a_pin_holds_on_its_own_stack_and_an_older_pin_on_any_llvm_cpu():
    native = {"cpu": ["avx512f", "avx2", "fma"], "libc": "glibc 2.36"}
    assert made_on(native, {**native, "llvm_cpu": "znver5"})                 # made before llvm_cpu
    assert made_on({**native, "llvm_cpu": "znver5"}, {**native, "llvm_cpu": "znver5"})
    assert not made_on({**native, "llvm_cpu": "znver4"}, {**native, "llvm_cpu": "znver5"})
    assert not made_on(native, {**native, "emulated": {"NPY_DISABLE_CPU_FEATURES": "X86_V4"}})
    assert not made_on({**native, "cpu": ["avx2", "fma"]}, native)
