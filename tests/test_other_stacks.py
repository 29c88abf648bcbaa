"""The tests whose numbers depend on the CPU stack (marked stack_sensitive: the pinned numbers
of tests/test_pinned_output.py, the smoke trainings) pass on other stacks too. Each emulated
stack of tests/stacks.py (numpy's and PyTorch's AVX2 and pre-AVX2 code paths) runs them in a
child pytest. On a CPU without AVX-512, "no-avx512" is its native stack and still runs."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

import stacks

ROOT = Path(__file__).resolve().parent.parent


@pytest.mark.parametrize("stack", ["no-avx512", "no-avx2"])
def test_stack_sensitive_tests_pass_on_another_stack(stack):
    out = subprocess.run([sys.executable, "-m", "pytest", "-q", "-m", "stack_sensitive", "-p", "no:cacheprovider",
                          "-o", "addopts=", str(ROOT / "tests")], env=stacks.environment(stack), cwd=ROOT,
                         capture_output=True, text=True, timeout=1500)
    summary = out.stdout.strip().splitlines()[-1] if out.stdout.strip() else out.stderr[-2000:]
    assert out.returncode == 0, f"on {stack}: {summary}\n{out.stdout[-4000:]}"
    assert re.search(r"\b\d+ passed\b", summary) and "failed" not in summary, summary
