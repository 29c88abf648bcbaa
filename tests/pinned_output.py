"""Digests of tiny rendered sequences, to pin the generator's output byte for byte across
refactors (tests/test_pinned_output.py; the pinned values are in tests/pinned/).

Bytes are only comparable on one machine stack: numpy's and libm's transcendental functions
and Mitsuba's LLVM JIT follow the CPU's instruction set, and their last bits differ between
an AVX-512 and an AVX2 machine. So the pins keep
- the numpy-only files' numbers (poses, a fingerprint of the mesh), compared on every stack to
  the tolerances of `compare_numbers`, which are set from the drift measured between stacks
  (benchmarks/stack_drift.py) and still fail a change of 1e-4 mm;
- the byte digests of every file per stack (render_stack: Mitsuba, variant, CPU features,
  libc, LLVM's name for the CPU its JIT targets, and the emulation knobs of tests/stacks.py when
  set), compared where the stack is one that made them. Two AVX-512 EPYCs (Zen 4 and Zen 5) with
  the same features gave other reference-import bytes: hence llvm_cpu. Pins made before it was
  recorded hold on any llvm_cpu (made_on).

Run as a script to (re)write the pins from the current code, on this machine's stack:
    PYTHONPATH=$PWD python tests/pinned_output.py [CASE ...]          # the output changed
    PYTHONPATH=$PWD python tests/pinned_output.py --add-stack [CASE ...]
The first sets the cases' numbers and this stack's digests, and drops their digests on other
stacks (which can no longer be known). --add-stack only adds this stack's digests, for code
whose output did not change: it refuses when the numbers differ from the pins. Only re-pin when
an output change is intended, and say so in the commit message.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np

import stacks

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
# Tolerances, from the drift between this stack and the emulated ones (benchmarks/stack_drift.py,
# 2026-12-21 on an AVX-512 EPYC: poses <= 9.3e-13, float64 vertices <= 2.4e-11 mm, both in the
# colon). Poses: 1000x the largest drift, and 1e5 below a 1e-4 mm change. mesh.ply is float32:
# a drift can round a coordinate to the neighbouring float32, so each sampled coordinate may
# move by one float32 step (2^-16 mm at 128-256 mm) and the sums by MESH_FLIPS such steps
# (at the measured drift the expected number of rounding flips in a mesh is ~0.02).
POSE_RTOL, POSE_ATOL = 0.0, 1e-9            # mm and quaternion units
MESH_FLIPS = 64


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
    instruction set, the C library and any emulation knob (module docstring)."""
    import platform

    from sim import llvm, render
    v = render.versions()
    stack = {"mitsuba": v["mitsuba"], "drjit": v["drjit"], "variant": v["variant"],
             "cpu": cpu_features(), "libc": " ".join(platform.libc_ver())}
    if v["variant"].startswith("llvm"):
        stack["llvm_cpu"] = llvm.host_cpu()
    if stacks.emulated():
        stack["emulated"] = stacks.emulated()
    return stack


def stack_id(stack: dict) -> str:
    """A stable name for a stack, the key of its digests in the pin file."""
    return json.dumps(stack, sort_keys=True)


# Keys render_stack gained after pins were made: a pin without one holds on any value of it
LATER_KEYS = ("llvm_cpu",)


def made_on(pinned_stack: dict, stack: dict) -> bool:
    """Whether pins made on `pinned_stack` hold on `stack`: the same keys with the same values,
    except that pins made before a key of LATER_KEYS existed hold on any value of it (an emulated
    stack's "emulated" key, say, never matches a native pin)."""
    return (all(stack.get(k) == v for k, v in pinned_stack.items())
            and all(k in pinned_stack or k in LATER_KEYS for k in stack))


def pinned_digests(pins: dict, stack: dict) -> dict[str, dict[str, str]] | None:
    """{case: {file: sha256}} pinned on `stack`, or None where no pins were made on it."""
    entry = next((e for e in pins["digests"].values() if made_on(e["stack"], stack)), None)
    return None if entry is None else entry["cases"]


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


def _float32_step(x) -> np.ndarray:
    """The spacing of float32 numbers at |x|: how far one rounding flip moves a coordinate."""
    return np.spacing(np.abs(np.asarray(x, dtype=np.float32)))


def compare_numbers(got: dict, pinned: dict) -> list[str]:
    """What differs between two `numbers()` beyond the measured tolerances (empty: the same)."""
    bad = []
    poses, ref = np.asarray(got["poses"]), np.asarray(pinned["poses"])
    if poses.shape != ref.shape:
        return [f"poses.txt: {poses.shape} values, pinned {ref.shape}"]
    worst = np.abs(poses - ref).max(initial=0.0)
    if not np.allclose(poses, ref, rtol=POSE_RTOL, atol=POSE_ATOL):
        bad.append(f"poses.txt: moved by up to {worst:.3g} (tolerance {POSE_ATOL:g})")
    mesh, mref = got["mesh"], pinned["mesh"]
    for key in ("vertices", "faces", "faces_sha256"):
        if mesh[key] != mref[key]:
            bad.append(f"mesh.ply: {key} changed ({mref[key]} -> {mesh[key]})")
    if bad:
        return bad
    samples, sref = np.asarray(mesh["samples"]), np.asarray(mref["samples"])
    step = _float32_step(sref)
    if (np.abs(samples - sref) > step).any():
        bad.append(f"mesh.ply: a sampled vertex moved by {np.abs(samples - sref).max():.3g} mm, more "
                   "than one float32 step")
    largest = _float32_step(np.abs(sref).max())
    for key, unit in (("vertex_sum", largest), ("vertex_sq_sum", 2 * np.abs(sref).max() * largest)):
        diff = np.abs(np.asarray(mesh[key]) - mref[key]).max()
        if diff > MESH_FLIPS * unit:
            bad.append(f"mesh.ply: {key} moved by {diff:.3g}, more than {MESH_FLIPS} float32 steps")
    return bad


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


def main(argv: list[str] | None = None) -> None:
    import tempfile
    parser = argparse.ArgumentParser(description="(re)write the pins of tests/pinned_output.py")
    parser.add_argument("cases", nargs="*", metavar="CASE", help="the cases to re-pin (default: all)")
    parser.add_argument("--add-stack", action="store_true",
                        help="only add this stack's digests (the output did not change)")
    a = parser.parse_args(argv)
    names = [c[0] for c in CASES]
    for name in a.cases:
        if name not in names:
            parser.error(f"unknown case {name!r}; the cases are {', '.join(names)}")
    pins = json.loads(PIN_FILE.read_text()) if PIN_FILE.exists() else {"numbers": {}, "digests": {}}
    here = render_stack()
    mine = pins["digests"].setdefault(stack_id(here), {"stack": here, "cases": {}})["cases"]
    with tempfile.TemporaryDirectory() as tmp:
        for scene, seed, frames in CASES:
            if a.cases and scene not in a.cases:
                continue
            digest, numbers_ = render_case(scene, seed, frames, Path(tmp) / scene)
            if a.add_stack:
                if scene not in pins["numbers"] or compare_numbers(numbers_, pins["numbers"][scene]):
                    sys.exit(f"{scene}: its numbers differ from the pins, so its output changed; "
                             "re-pin it without --add-stack")
            else:
                pins["numbers"][scene] = numbers_
                for entry in pins["digests"].values():
                    entry["cases"].pop(scene, None)
            mine[scene] = digest
            print(f"{scene}: pinned", file=sys.stderr)
    pins["digests"] = {k: v for k, v in pins["digests"].items() if v["cases"]}
    PIN_FILE.parent.mkdir(exist_ok=True)
    PIN_FILE.write_text(json.dumps(pins, indent=2, sort_keys=True) + "\n")
    print(f"wrote {PIN_FILE}", file=sys.stderr)


if __name__ == "__main__":
    main()
