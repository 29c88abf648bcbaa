"""Where a training step's time goes: wall-clock seconds per phase, for benchmarks/train_speed.py.

``train.trainer.train(..., timer=PhaseTimer())`` times each phase of every step as the command
runs it: data (batch assembly), forward (of which depth and pose are the two networks, timed by
forward hooks), loss, backward, optimiser, log (the log line and the progress bar), and once per
epoch checkpoint (and validate, with --val: its network passes then count in depth and pose
too, so benchmark without it). On the CPU every operation has finished when its Python call
returns, so wall time is the phase's cost; on CUDA the phases would need a synchronise and are not meaningful.
"""

from __future__ import annotations

import time
from collections import defaultdict
from contextlib import contextmanager, nullcontext

__all__ = ["STEP_PHASES", "PhaseTimer", "no_timer"]

STEP_PHASES = ("data", "depth", "pose", "forward", "loss", "backward", "optimiser", "log")


class PhaseTimer:
    """seconds[phase] summed over the steps; ``forward`` includes ``depth`` and ``pose``."""

    def __init__(self):
        self.seconds: dict[str, float] = defaultdict(float)

    @contextmanager
    def __call__(self, phase: str):
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[phase] += time.perf_counter() - t0

    def attach(self, model) -> None:
        """Time the forward passes of model.depth and model.pose (a DepthPoseModel)."""
        for name in ("depth", "pose"):
            started = []
            net = getattr(model, name)
            net.register_forward_pre_hook(lambda *_, s=started: s.append(time.perf_counter()))
            net.register_forward_hook(
                lambda *_, s=started, n=name: self.seconds.__setitem__(
                    n, self.seconds[n] + time.perf_counter() - s.pop()))

    def shares(self) -> dict[str, float]:
        """Each phase's share of the steps' time, with forward's remainder (input normalisation,
        pose matrices) as ``forward``; the shares sum to 1. The checkpoint, once per epoch, is
        left out (seconds["checkpoint"])."""
        s = {p: self.seconds.get(p, 0.0) for p in STEP_PHASES}
        s["forward"] -= s["depth"] + s["pose"]
        total = sum(s.values()) or 1.0
        return {p: v / total for p, v in s.items()}


def no_timer(phase: str) -> nullcontext:
    """A PhaseTimer's call that times nothing (training without a benchmark)."""
    return nullcontext()
