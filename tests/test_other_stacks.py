"""The tests whose numbers depend on the CPU stack (marked stack_sensitive: the pinned numbers
of tests/test_pinned_output.py, the smoke trainings) pass on another stack too: the emulated
stack of tests/stacks.py nearest this machine's that differs from it (an AVX-512 machine's AVX2
code paths, an AVX2 machine's pre-AVX2 ones) runs them in a child pytest. One stack, for the
suite's time (about 2 minutes); benchmarks/stack_drift.py measures every stack."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import stacks
from pinned_output import cpu_features

ROOT = Path(__file__).resolve().parent.parent


def other_stack() -> str:
    return "no-avx512" if "avx512f" in cpu_features() else "no-avx2"


def test_stack_sensitive_tests_pass_on_another_stack():
    stack = other_stack()
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-m", "stack_sensitive", "-p", "no:cacheprovider",
                          "-o", "addopts=", str(ROOT / "tests")], env=stacks.environment(stack), cwd=ROOT,
                         capture_output=True, text=True, timeout=1500)
    summary = out.stdout.strip().splitlines()[-1] if out.stdout.strip() else out.stderr[-2000:]
    assert out.returncode == 0, f"on {stack}: {summary}\n{out.stdout[-4000:]}"
    assert re.search(r"\b\d+ passed\b", summary) and "failed" not in summary, summary
