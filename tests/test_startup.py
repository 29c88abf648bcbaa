"""What importing endosim sets for the whole process: numpy's huge-page advice off (slow page
faults on virtual machines; docs/benchmarks.md), unless the environment already says."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PROBE = ("import endosim, numpy; from numpy._core import multiarray as m; "
         "print(m._get_madvise_hugepage())")


def advice(env_value: str | None) -> str:
    env = {k: v for k, v in os.environ.items() if k != "NUMPY_MADVISE_HUGEPAGE"}
    if env_value is not None:
        env["NUMPY_MADVISE_HUGEPAGE"] = env_value
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, env=env,
                         cwd=ROOT, timeout=60)
    if "_get_madvise_hugepage" in out.stderr:
        pytest.skip("this numpy has no _get_madvise_hugepage to ask")
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_importing_endosim_first_turns_numpys_huge_page_advice_off():
    assert advice(None) == "False"


def test_a_users_own_setting_wins():
    assert advice("1") == "True"
