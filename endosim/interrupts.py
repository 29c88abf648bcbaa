"""Ctrl-C during a render ends in KeyboardInterrupt at a frame boundary, never inside Mitsuba.

A SIGINT that lands while mitsuba/drjit is being imported breaks the import (SystemError,
NameError: _drjit_ext, or a fatal error in the interpreter), and one that lands inside a
Mitsuba call is caught by Mitsuba's own handler ("Received interrupt signal") and turned into a
RuntimeError. So the renderer runs with SIGINT *blocked* (`deferred`): the signal stays pending
in the kernel, and `boundary()` (called between frames) unblocks it for an instant, which
delivers it and raises KeyboardInterrupt there, where every file written so far is whole.

Blocking is per thread and inherited by threads started while it is in force: `deferred` is
entered before mitsuba is imported, so drjit's worker threads, the frame writer and the
progress bar's monitor thread all keep SIGINT blocked and only the main thread receives it.

For tests, ENDOSIM_TEST_SIGINT=STAGE[:K] sends SIGINT to this process the K-th time (default 1)
the code passes `stage(STAGE)`; stages are named where they are called (mitsuba-import,
mitsuba-render, depth-cast, frame). Deterministic points instead of timed signals.
"""

from __future__ import annotations

import contextlib
import os
import signal
import threading
from typing import Iterator

__all__ = ["os", "deferred", "boundary", "stage"]

_TEST_ENV = "ENDOSIM_TEST_SIGINT"
_counts: dict[str, int] = {}


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


@contextlib.contextmanager
def deferred() -> Iterator[None]:
    """Block SIGINT in this thread (and threads it starts) for the block; a SIGINT that arrived
    meanwhile raises KeyboardInterrupt when the block is left (or earlier, at a `boundary`)."""
    if not _main_thread():      # signals go to the main thread only; nothing to defer here
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    # A process-directed SIGINT may still reach a thread that started before the block; Python
    # then runs its handler in the main thread at the next bytecode, possibly inside Mitsuba's
    # Python wrappers. While deferred, the handler only notes the interrupt for `boundary`.
    old_handler = signal.signal(signal.SIGINT, _note)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old_handler)
        signal.pthread_sigmask(signal.SIG_SETMASK, old)   # a pending SIGINT is delivered here
        if _noted.is_set():
            _noted.clear()
            raise KeyboardInterrupt


_noted = threading.Event()


def _note(signum, frame) -> None:
    _noted.set()


def boundary() -> None:
    """A point where an interrupt may act: raise KeyboardInterrupt if a SIGINT is pending."""
    if not _main_thread():
        return
    if signal.SIGINT in signal.sigpending():
        # Unblocking delivers the pending signal; pthread_sigmask runs Python's handler
        # (`_note` while deferred) before it returns.
        old = signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
        signal.pthread_sigmask(signal.SIG_SETMASK, old)
    if _noted.is_set():
        _noted.clear()
        raise KeyboardInterrupt


def stage(name: str) -> None:
    """Test hook: send SIGINT to this process where ENDOSIM_TEST_SIGINT names this stage."""
    want = os.environ.get(_TEST_ENV)
    if not want:
        return
    target, _, k = want.partition(":")
    if target != name:
        return
    _counts[name] = _counts.get(name, 0) + 1
    if _counts[name] == int(k or 1):
        os.kill(os.getpid(), signal.SIGINT)
