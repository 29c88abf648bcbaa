"""Digests of tiny rendered sequences, to pin the generator's output byte for byte across
refactors (tests/test_pinned_output.py; the pinned values are in tests/pinned/).

Bytes are only comparable on one machine stack: numpy's and libm's transcendental functions
and Mitsuba's LLVM JIT follow the CPU's instruction set, and their last bits differ between
an AVX-512 and an AVX2 machine (measured: every poses.txt and the colon's mesh.ply changed in
the last digit). So the pins also keep the numpy-only files' numbers (poses, a fingerprint of
the mesh), compared everywhere to a tolerance far below any real change, and the byte digests
are compared where the stack (render_stack: Mitsuba, variant, CPU features, libc) is the
pins' own.

Run as a script to (re)write the pins from the current code:
    PYTHONPATH=$PWD python tests/pinned_output.py
Only do that when an output change is intended, and say so in the commit message.
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path

import numpy as np

PIN_FILE = Path(__file__).resolve().parent / "pinned" / "sequence_digests.json"
# (scene, seed, frames): spot light, flat light, and randomisation with a lens (the depth-only
# renderer, the sensor chain) -- together they go through every branch of the writer -- and
# the colon, whose pins were added after the stomach's (made before anatomy kinds existed)
CASES = [("stomach", 7, 4), ("stomach_flat", 7, 4), ("stomach_random", 3, 4), ("colon", 8, 4)]
SIZE = (48, 40)
# Files whose bytes come from numpy alone; the others also depend on the renderer build
NUMPY_ONLY = ("poses.txt", "mesh.ply")
# CPU features that change floating-point results (vector math libraries, the JIT's code)
CPU_FEATURES = ("avx512f", "avx2", "fma")
MESH_SAMPLES = 64            # evenly spaced vertices kept in the mesh fingerprint


def tiny_config(scene: str):
    from endosim import config
    cfg = config.load(scene)
    cfg = config.replace(cfg, "anatomy", rings=160, segments=72)
    cfg = config.replace(cfg, "texture", width=256, height=128)
    cfg = config.replace(cfg, "camera", width=SIZE[0], height=SIZE[1])
    return config.replace(cfg, "render", spp=2)


def cpu_features() -> list[str]:
    """Those of CPU_FEATURES this machine has (Linux /proc/cpuinfo; elsewhere the machine name)."""
    import platform
    try:
        flags = next(line for line in Path("/proc/cpuinfo").read_text().splitlines()
                     if line.startswith("flags")).split()
    except (OSError, StopIteration):
        return [platform.machine()]
    return [f for f in CPU_FEATURES if f in flags]


def render_stack() -> dict:
    """What the bytes depend on besides the code: the Mitsuba build and variant, the CPU's
    instruction set and the C library (module docstring)."""
    import platform
    from sim import render
    v = render.versions()
    return {"mitsuba": v["mitsuba"], "drjit": v["drjit"], "variant": v["variant"],
            "cpu": cpu_features(), "libc": " ".join(platform.libc_ver())}


def numbers(seq: Path) -> dict:
    """The numpy-only files as numbers: every pose (timestamp and 7 values per line) and the
    mesh's counts, face digest, vertex sums and MESH_SAMPLES evenly spaced vertices."""
    from endosim.ply import read_ply
    poses = [[float(x) for x in line.split()] for line in (seq / "poses.txt").read_text().splitlines()
             if line.strip() and not line.startswith("#")]
    vertices, faces = read_ply(seq / "mesh.ply")
    picks = np.linspace(0, len(vertices) - 1, MESH_SAMPLES).round().astype(int)
    return {"poses": poses,
            "mesh": {"vertices": len(vertices), "faces": len(faces),
                     "faces_sha256": hashlib.sha256(faces.astype("<i8").tobytes()).hexdigest(),
                     "vertex_sum": vertices.sum(axis=0).tolist(),
                     "vertex_sq_sum": (vertices * vertices).sum(axis=0).tolist(),
                     "samples": vertices[picks].tolist()}}


def meta_digest(path: Path) -> str:
    """sha256 of meta.json with source.versions (the machine's package versions) blanked;
    the file must be in the writer's canonical form, so this still pins its bytes."""
    raw = path.read_bytes()
    meta = json.loads(raw)
    canonical = json.dumps(meta, indent=2, sort_keys=True) + "\n"
    if raw != canonical.encode("utf-8"):
        return "meta.json is not canonical JSON (indent 2, sorted keys, trailing newline)"
    meta["source"]["versions"] = "<blanked>"
    return hashlib.sha256((json.dumps(meta, indent=2, sort_keys=True) + "\n").encode()).hexdigest()


def digests(seq: Path) -> dict[str, str]:
    """Relative file name -> sha256 of every file of a finished sequence."""
    out = {}
    for p in sorted(seq.rglob("*")):
        if p.is_file():
            name = str(p.relative_to(seq))
            out[name] = meta_digest(p) if name == "meta.json" else hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def render_case(scene: str, seed: int, frames: int, out: Path) -> tuple[dict[str, str], dict]:
    """(digests, numbers) of a freshly rendered case."""
    from sim.generate import generate_sequence
    generate_sequence(tiny_config(scene), seed, out, frames, progress=False)
    return digests(out), numbers(out)


def main() -> None:
    import tempfile
    pins = {"render_stack": render_stack(), "cases": {}, "numbers": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for scene, seed, frames in CASES:
            pins["cases"][scene], pins["numbers"][scene] = render_case(scene, seed, frames, Path(tmp) / scene)
    PIN_FILE.parent.mkdir(exist_ok=True)
    PIN_FILE.write_text(json.dumps(pins, indent=2, sort_keys=True) + "\n")
    print(f"wrote {PIN_FILE}", file=sys.stderr)


if __name__ == "__main__":
    main()
