"""How far another CPU stack moves the numbers the tests pin: the basis of the tolerances in
tests/pinned_output.py and of the margins of the smoke-training tests.

Each stack of tests/stacks.py (numpy's and PyTorch's AVX2 and pre-AVX2 code paths, one thread)
runs in a child process that prints its numbers; this prints the largest difference from this
machine's own stack:
- the pinned cases' poses.txt and mesh.ply numbers (tests/pinned_output.py), and the same for
  full-size subjects of the stomach and colon presets (seeds 0-2: poses and float64 vertices);
- with --training, the smoke-training loss ratio (after / before, tests/smoke_training.py, the
  measure of tests/test_trainer.py) of each method at seeds 0..--seeds-1.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/stack_drift.py [--training] [--seeds 3]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
import stacks  # noqa: E402

SUBJECTS = [("stomach", s) for s in range(3)] + [("colon", s) for s in range(3)]
# Measured here only, never in tests or CI (the machine's notes forbid changing OpenBLAS's core
# type there): OpenBLAS's kernel for an AVX2 CPU, which gave the AVX2 machine's C3VD bytes.
STACKS = {**stacks.EMULATED, "no-avx512+openblas": {**stacks.EMULATED["no-avx512"], "OPENBLAS_CORETYPE": "Haswell"}}
METHODS = ("self", "direct", "generalized")


def child(training: bool, seeds: int) -> None:
    """Print this process's numbers as JSON (run under a stack's environment)."""
    from endosim import config
    from pinned_output import CASES, render_case
    from sim.generate import build_subject
    out = {"cases": {}, "subjects": {}, "training": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for scene, seed, frames in CASES:
            out["cases"][scene] = render_case(scene, seed, frames, Path(tmp) / scene)[1]
        for scene, seed in SUBJECTS:
            s = build_subject(config.load(scene), seed, 60)
            out["subjects"][f"{scene}/{seed}"] = {"poses": s.poses.tolist(), "vertices": s.lumen.vertices.tolist()}
        if training:
            from smoke_training import SMOKE_DESCENT, loss_ratio, tiny_sequence
            seq = tiny_sequence(Path(tmp) / "tiny")
            for method in METHODS:
                out["training"][method] = [loss_ratio(method, seq, seed, Path(tmp) / f"{method}{seed}", **SMOKE_DESCENT)
                                           for seed in range(seeds)]
    print(json.dumps(out))


def run(stack: str | None, training: bool, seeds: int) -> dict:
    cmd = [sys.executable, __file__, "--child", "--seeds", str(seeds)] + (["--training"] if training else [])
    env = stacks.environment(None)
    env.update(STACKS[stack] if stack else {})
    r = subprocess.run(cmd, env=env, cwd=ROOT, capture_output=True, text=True)
    if r.returncode:
        sys.exit(f"stack {stack or 'native'} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def worst(a, b) -> float:
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.abs(a - b).max()) if a.shape == b.shape else float("inf")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--training", action="store_true", help="also the smoke-training loss ratios")
    p.add_argument("--seeds", type=int, default=3, help="smoke-training seeds per method")
    p.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    a = p.parse_args()
    if a.child:
        return child(a.training, a.seeds)
    from pinned_output import render_stack
    print(f"native stack: {render_stack()}")
    native = run(None, a.training, a.seeds)
    for stack in STACKS:
        other = run(stack, a.training, a.seeds)
        print(f"\n{stack}: {' '.join(f'{k}={v}' for k, v in STACKS[stack].items())}")
        print(f"  {'case':<18} {'poses':>10} {'mesh samples':>13} {'vertex sums':>12}")
        for case, mine in native["cases"].items():
            theirs = other["cases"][case]
            print(f"  {case:<18} {worst(mine['poses'], theirs['poses']):>10.2g} "
                  f"{worst(mine['mesh']['samples'], theirs['mesh']['samples']):>13.2g} "
                  f"{worst(mine['mesh']['vertex_sum'], theirs['mesh']['vertex_sum']):>12.2g}")
        print(f"  {'subject (full size)':<18} {'poses':>10} {'vertices':>13}")
        for name, mine in native["subjects"].items():
            theirs = other["subjects"][name]
            print(f"  {name:<18} {worst(mine['poses'], theirs['poses']):>10.2g} "
                  f"{worst(mine['vertices'], theirs['vertices']):>13.2g}")
        for method, ratios in native["training"].items():
            theirs = other["training"][method]
            print(f"  smoke {method:<12} ratio here {' '.join(f'{r:.4f}' for r in ratios)}   "
                  f"there {' '.join(f'{r:.4f}' for r in theirs)}")


if __name__ == "__main__":
    main()
