"""Ctrl-C always ends a render with exit 130 and the resume hint, wherever it lands: SIGINT is
sent at fixed points (ENDOSIM_TEST_SIGINT, endosim/interrupts.py), not after a delay, so the
test does not depend on how fast the machine is."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from endosim import format as fmt, interrupts
from endosim.validate import validate

ROOT = Path(__file__).resolve().parent.parent
RENDER = ["-m", "cli", "render", "--n", "10", "--size", "32x24", "--spp", "1", "--quiet"]
HINT = "endosim: interrupted; run the same command again to resume"


@pytest.fixture(autouse=True)
def sigint_raises():
    """Python's own SIGINT handler, whatever this test process inherited: a job started in the
    background of a non-interactive shell has SIGINT ignored, and then no signal would arrive."""
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)


def _default_sigint_in_child():
    signal.signal(signal.SIGINT, signal.SIG_DFL)    # so that the child's Python installs its handler


def sigint_main_thread():
    """SIGINT to the main thread itself: other threads of pytest's process (torch's, say) may
    not block it, and a process-wide signal could land on one of them."""
    signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)


def test_sigint_is_held_while_deferred_and_raised_at_the_boundary():
    with interrupts.deferred():
        sigint_main_thread()
        x = sum(range(1000))                 # Python code runs on: the signal is only pending
        assert x == 499500 and signal.SIGINT in signal.sigpending()
        with pytest.raises(KeyboardInterrupt):
            interrupts.boundary()
        assert signal.SIGINT not in signal.sigpending()
        interrupts.boundary()                # nothing pending: a no-op


def test_sigint_pending_when_the_block_ends_is_raised_there():
    with pytest.raises(KeyboardInterrupt):
        with interrupts.deferred():
            sigint_main_thread()
    assert signal.SIGINT not in signal.sigpending()


def test_stage_hook_fires_on_the_kth_pass_only(monkeypatch):
    monkeypatch.setenv("ENDOSIM_TEST_SIGINT", "here:2")
    monkeypatch.setattr(interrupts, "_counts", {})
    sent = []
    monkeypatch.setattr(interrupts.os, "kill", lambda pid, sig: sent.append((pid, sig)))
    interrupts.stage("elsewhere")
    interrupts.stage("here")
    assert sent == []
    interrupts.stage("here")
    assert sent == [(os.getpid(), signal.SIGINT)]
    interrupts.stage("here")
    assert len(sent) == 1


def _render(out: Path, stage: str | None) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    env.pop("ENDOSIM_TEST_SIGINT", None)
    if stage:
        env["ENDOSIM_TEST_SIGINT"] = stage
    return subprocess.run([sys.executable, *RENDER, "--out", str(out)], env=env, capture_output=True,
                          text=True, timeout=300, preexec_fn=_default_sigint_in_child)


# The points where a timed SIGINT went wrong in the issue: inside the mitsuba import and inside
# a Mitsuba render call (the 5th: frame 4 of 10, in the frame loop, with frames left to render). (The depth
# ray cast, stage "depth-cast", behaves as the render call; each run costs a mitsuba start.)
@pytest.mark.parametrize("stage", ["mitsuba-import", "mitsuba-render:5"])
def test_interrupted_render_exits_130_and_resumes(stage, tmp_path):
    out = tmp_path / "seq"
    r = _render(out, stage)
    assert r.returncode == 130, r.stderr
    assert r.stderr.strip().splitlines() == [HINT], r.stderr      # no traceback, no Mitsuba message
    assert fmt.is_incomplete(out)
    with pytest.raises(fmt.FormatError, match="incomplete"):
        validate(out)
    if stage != "mitsuba-import":    # the frame-loop one also resumes: the folder becomes whole
        r = _render(out, None)
        assert r.returncode == 0, r.stderr
        assert validate(out)["frames"] == 10


def _cli(stage: str, *argv: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(ROOT), "ENDOSIM_TEST_SIGINT": stage}
    return subprocess.run([sys.executable, "-m", "cli", *argv], env=env, capture_output=True, text=True,
                          timeout=120, preexec_fn=_default_sigint_in_child)


def test_sigint_while_parsing_is_exit_130_with_the_hint(tmp_path):
    """A Ctrl-C 0.1 s after the start lands in build_parser: the hint, not a traceback (issue 27, 3)."""
    r = _cli("parse", "info", str(tmp_path / "none"))
    assert (r.returncode, r.stderr.strip().splitlines()) == (130, [HINT]), r.stderr


def test_sigint_after_the_work_does_not_kill_the_command(tmp_path):
    """A Ctrl-C once the command is done (the interpreter's exit: Python has put SIGINT back to
    its default action there, and the process died by the signal) leaves its own outcome."""
    r = _cli("exit", "info", str(tmp_path / "none"))
    assert r.returncode == 1, r.stderr
    assert r.stderr.strip().splitlines() == [f"endosim: error: {tmp_path / 'none'}: does not exist"]
