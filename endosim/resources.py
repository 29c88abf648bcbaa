"""Memory estimates for a job, checked against the machine before any work starts.

The figures are upper-bound estimates of the largest arrays a job holds at once (measured
roughly on the default scene, rounded up), not exact accounting: their job is to refuse a
size that cannot fit (``--size 100000x100000`` wants tens of GiB) with a figure, instead of
dying half-way with a MemoryError after files were written.
"""

from __future__ import annotations

import os

from endosim import EndosimError

__all__ = [
    "BYTES_PER_PIXEL", "BYTES_PER_SAMPLE", "BYTES_PER_VERTEX", "BYTES_PER_TEXEL", "BYTES_PER_TRAIN_PIXEL",
    "BYTES_PER_PREDICT_PIXEL", "BYTES_PER_FRAME", "physical_memory", "gib", "require_memory",
]

GIB = 1024 ** 3
# Bytes per image pixel while rendering: pixel-centre rays (float64, three copies), the drjit
# directions, a chunk of RGB images (sim/generate.CHUNK = 8, float32 x 3), its depth and the film.
BYTES_PER_PIXEL = 400
# Bytes per Mitsuba sample of one render call (the wavefront holds every sample of the image).
BYTES_PER_SAMPLE = 32
# Bytes per mesh vertex while building the stomach (float64 positions, normals, uv, the
# per-ring frames and the faces, two triangles per vertex) and in Mitsuba's copy.
BYTES_PER_VERTEX = 600
# Bytes per texel of the albedo while it is synthesised (float32 RGB and ~10 float64 fields).
BYTES_PER_TEXEL = 120
# Bytes per training-image pixel and batch item: the depth and pose networks' activations and
# their gradients for a target and two source frames (Monodepth2-like networks take ~7 kB; this
# errs low, so only a size that surely cannot fit is refused).
BYTES_PER_TRAIN_PIXEL = 4096
# Bytes per pixel and frame of a batch in `predict` (no gradients): the depth and pose networks'
# activations, measured at ~460 on CPU (1024x1024, batch 2, peak RSS), rounded up.
BYTES_PER_PREDICT_PIXEL = 512
# Bytes per frame of the trajectory (poses, timestamps and the planner's per-frame arrays).
BYTES_PER_FRAME = 4096


def physical_memory() -> int | None:
    """Bytes of physical memory of this machine (os.sysconf), or None where it cannot tell."""
    try:
        return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (AttributeError, ValueError, OSError):
        return None


def gib(n: float) -> str:
    return f"{n / GIB:.1f} GiB"


def require_memory(needed: int, what: str, available: int | None = None) -> None:
    """Refuse a job whose estimate exceeds the machine's physical memory, naming both figures."""
    available = physical_memory() if available is None else available
    if available is not None and needed > available:
        raise EndosimError(f"{what} needs about {gib(needed)} of memory; this machine has {gib(available)}")
