"""Has a run stopped learning? The convergence rule, read from its learning curve (train.curves).

A run is `converged` when, over the last quarter of its steps, its smoothed validation a1
rose by less than A1_RISE and its smoothed rotation error fell by less than ROT_FALL degrees;
else `still improving at N steps`. A run without a curve is `no curve` (nothing is recomputed).

The rule cannot tell "no longer changing" from "never started": a pose network that stays at
identity is as flat as one that has learnt. So each run also records its last evaluation's
rotation error over identity's on the same pairs; above POSE_RATIO (issue 29's gate) its pose
network has not learnt, and claims about pose read that (train.verdicts).

Smoothing: the change over the window is the Theil-Sen slope (the median of the slopes of all
pairs of evaluations in the window) times the window's length in steps. A straight line has no
lag, so a curve still rising at its end shows its whole rise (an exponential moving average
trails a rising curve and reports less of it, which would call it converged too early), and
the median of pairwise slopes ignores one outlying evaluation (a running median of 3 does too,
but at the curve's end it is one-sided: it uses 2 of the last 3 values). docs/ablation.md
shows it on the measured curves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from train.curves import Curve

__all__ = [
    "A1_RISE", "ROT_FALL", "POSE_RATIO", "CONVERGED", "IMPROVING", "NO_CURVE", "TOO_SHORT", "Convergence",
    "window_change", "judge", "row_mark", "pose_mark",
]

A1_RISE = 0.01          # depth a1 (a fraction of pixels)
ROT_FALL = 0.2          # frame-to-frame rotation error, degrees
WINDOW = 0.25           # the last quarter of the steps
POSE_RATIO = 0.7        # a learnt pose network's rotation error is at most this share of identity's
CONVERGED, IMPROVING, NO_CURVE, TOO_SHORT = "converged", "still improving", "no curve", "too few evaluations"


@dataclass(frozen=True)
class Convergence:
    status: str                  # CONVERGED, IMPROVING, NO_CURVE or TOO_SHORT
    steps: int = 0               # the curve's last step
    a1_rise: float = float("nan")
    rot_fall: float = float("nan")
    rot_ratio: float = float("nan")   # last evaluation's rotation error / identity's

    @property
    def pose_at_identity(self) -> bool:
        """The pose network ended no better than POSE_RATIO x identity (False when unknown)."""
        return self.rot_ratio > POSE_RATIO

    @property
    def text(self) -> str:
        if self.status == IMPROVING:
            return f"still improving at {self.steps} steps"
        if self.status == TOO_SHORT:
            return f"{TOO_SHORT} in the last quarter of {self.steps} steps"
        return self.status


def window_change(steps, values, window: float = WINDOW) -> float:
    """The smoothed change of values over the last `window` of the steps (steps[-1] being the
    end): Theil-Sen slope of the evaluations in it times its length; nan with fewer than 2
    finite evaluations there."""
    steps, values = np.asarray(steps, dtype=np.float64), np.asarray(values, dtype=np.float64)
    if len(steps) == 0:
        return float("nan")
    start = steps[-1] * (1 - window)
    keep = (steps >= start) & np.isfinite(values)
    x, y = steps[keep], values[keep]
    if len(x) < 2:
        return float("nan")
    i, j = np.triu_indices(len(x), k=1)
    slope = float(np.median((y[j] - y[i]) / (x[j] - x[i])))
    return slope * (steps[-1] - start)


def judge(curve: Curve | None) -> Convergence:
    """The rule above on one run's curve (None: no curve)."""
    if curve is None or len(curve) == 0:
        return Convergence(NO_CURVE)
    end = int(curve.steps[-1])
    rise = window_change(curve.steps, curve["a1"])
    fall = 0.0 - window_change(curve.steps, curve["rot_deg"])    # 0.0 - : no "-0.000"
    identity = curve.reference("identity_rot_deg")
    ratio = float(curve["rot_deg"][-1]) / identity if identity > 0 else float("nan")
    if math.isnan(rise) or math.isnan(fall):
        return Convergence(TOO_SHORT, end, rise, fall, ratio)
    return Convergence(CONVERGED if rise < A1_RISE and fall < ROT_FALL else IMPROVING, end, rise, fall, ratio)


def row_mark(runs: list[Convergence]) -> str:
    """One row's mark over its seeds: `converged` when every seed is, `still improving at N
    steps` when any seed is (with how many), else the first other status (e.g. `no curve`);
    followed by `, pose at identity (R x identity's rotation error)` when a seed's pose network
    did not learn (R: the worst seed's ratio)."""
    return _status_mark(runs) + pose_mark(runs)


def _status_mark(runs: list[Convergence]) -> str:
    improving = [c for c in runs if c.status == IMPROVING]
    if improving:
        seeds = "" if len(runs) == 1 else f" ({len(improving)} of {len(runs)} seeds)"
        return f"still improving at {max(c.steps for c in improving)} steps{seeds}"
    if runs and all(c.status == CONVERGED for c in runs):
        return CONVERGED
    return next((c.text for c in runs if c.status != CONVERGED), NO_CURVE)


def pose_mark(runs: list[Convergence]) -> str:
    """`, pose at identity (R x identity's rotation error)` when a seed's pose did not learn, else ""."""
    stuck = [c.rot_ratio for c in runs if c.pose_at_identity]
    if not stuck:
        return ""
    seeds = "" if len(runs) == 1 else f", {len(stuck)} of {len(runs)} seeds"
    return f", pose at identity ({max(stuck):.2f}x identity's rotation error{seeds})"
