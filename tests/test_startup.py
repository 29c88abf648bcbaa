"""What the command line sets for its whole process, and importing endosim does not: numpy's
huge-page advice off (slow page faults on virtual machines; docs/benchmarks.md), unless the
environment already says."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
VARIABLE = "NUMPY_MADVISE_HUGEPAGE"
# `import cli` is how both `endosim` (the script calls cli:main) and `python -m cli` start
PROBE = ("import cli, numpy; from numpy._core import multiarray as m; "
         "print(m._get_madvise_hugepage())")


def run(code: str, env_value: str | None = None) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != VARIABLE}
    if env_value is not None:
        env[VARIABLE] = env_value
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                          cwd=ROOT, timeout=60)


def advice(env_value: str | None) -> str:
    out = run(PROBE, env_value)
    if "_get_madvise_hugepage" in out.stderr:
        pytest.skip("this numpy has no _get_madvise_hugepage to ask")
    assert out.returncode == 0, out.stderr
    return out.stdout.strip()


def test_the_command_line_turns_numpys_huge_page_advice_off():
    assert advice(None) == "False"


def test_a_users_own_setting_wins():
    assert advice("1") == "True"


def test_importing_endosim_as_a_library_changes_no_process_setting():
    out = run(f"import os, endosim, endosim.format, endosim.config, endosim.writer; print({VARIABLE!r} in os.environ)")
    assert (out.returncode, out.stdout.strip()) == (0, "False"), out.stderr
