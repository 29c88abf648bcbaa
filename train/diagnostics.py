"""Does a pose network measure motion or remember it? Four checks on one sequence.

A predictor is any callable predict(i, j) -> (K, 4, 4): for int arrays i, j (K,) of frame
indices, the relative pose T_j_i (maps points of camera i into camera j, mm) it estimates for
each pair; the truth is T_j_i = inv(P_j) @ P_i for camera-to-world poses P. A pose network
shown (i, i+s) predicts T_{i+s}_i, so it is such a predictor (train.evaluate builds one).
Taking arrays lets the network be run in batches.

- identity pair: the motion predicted for (a, a); a network that measures predicts none.
  Shown next to the true motion of one step at the training stride (true_step_*).
- reversal: the prediction for (b, a) against the inverse of that for (a, b); a network that
  measures predicts consistent inverses.
- corr: per axis, the Pearson correlation of predicted and true relative rotation (axis-angle
  components) and translation (components) of pairs one stride apart; nan where either side
  does not vary (a constant predictor).
- stride_slope: the predicted motion magnitude of pairs 1, 2 and 3 strides apart regressed on
  the true magnitude, by least squares *with* an intercept (so a constant predictor gets slope
  0, not its mean over the truth); 1.0 is a network that measures, 0 one that predicts the
  same motion whatever the baseline. Separately for translation (mm) and rotation (degrees).

Magnitudes: translation ||t|| mm, rotation angle in degrees.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from endosim import EndosimError
from endosim.rotations import relative_pose, rigid_inverse

__all__ = ["rotation_vector", "pose_diagnostics", "flatten"]

Predictor = Callable[[np.ndarray, np.ndarray], np.ndarray]
AXES = ("x", "y", "z")
KEYS = ("true_step_mm", "true_step_deg", "identity_pair_mm", "identity_pair_deg", "reversal_mm",
        "reversal_deg")


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """(K, 3, 3) rotations -> (K, 3) axis-angle vectors (radians; angle in [0, pi])."""
    R = np.asarray(R, dtype=np.float64)
    w = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1) / 2
    cos = np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)
    sin = np.linalg.norm(w, axis=1)
    angle = np.arctan2(sin, cos)
    # sin -> 0 near the identity: angle / sin -> 1; near pi the axis comes from R + R^T
    scale = np.where(sin > 1e-12, angle / np.maximum(sin, 1e-300), 1.0)
    out = w * scale[:, None]
    near_pi = (sin < 1e-6) & (cos < 0)
    for k in np.nonzero(near_pi)[0]:
        S = (R[k] + R[k].T) / 2 - cos[k] * np.eye(3)
        axis = S[np.argmax(np.diag(S))]
        out[k] = axis / np.linalg.norm(axis) * angle[k]
    return out


def _angle_deg(R: np.ndarray) -> np.ndarray:
    cos = np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1.0, 1.0)
    return np.degrees(np.arccos(cos))


def _pearson(a: np.ndarray, b: np.ndarray) -> float:
    """Correlation of two (K,) samples; nan when either does not vary or K < 2."""
    if len(a) < 2:
        return float("nan")
    a, b = a - a.mean(), b - b.mean()
    den = np.sqrt(np.sum(a * a) * np.sum(b * b))
    # a spread far below the values' size is round-off around a constant, not signal
    return float(np.sum(a * b) / den) if den > 1e-12 * (1 + np.sum(a * a) + np.sum(b * b)) else float("nan")


def _slope(x: np.ndarray, y: np.ndarray) -> float:
    """Least-squares slope of y on x with an intercept; nan when x does not vary."""
    if len(x) < 2:
        return float("nan")
    dx = x - x.mean()
    den = np.sum(dx * dx)
    return float(np.sum(dx * (y - y.mean())) / den) if den > 0 else float("nan")


def pose_diagnostics(predict: Predictor, poses: np.ndarray, stride: int = 1, pairs: int = 64) -> dict:
    """The four checks on one sequence. poses: (N, 4, 4) reference camera-to-world poses (mm);
    stride: the frame spacing the network was trained on; pairs: at most this many evenly
    spaced start frames per check (bounds the cost: 6 * pairs predictions at most).

    Returns true_step_mm/deg, identity_pair_mm/deg, reversal_mm/deg (means over the pairs),
    corr {rot_x, rot_y, rot_z, trans_x, trans_y, trans_z}, stride_slope {trans, rot}, pairs
    (start frames used) and stride. Values that cannot be computed (too short a sequence,
    no variation) are nan."""
    P = np.asarray(poses, dtype=np.float64)
    if P.ndim != 3 or P.shape[1:] != (4, 4) or len(P) < 1:
        raise EndosimError(f"poses must be (N, 4, 4) with N >= 1, got {P.shape}")
    if stride < 1 or pairs < 1:
        raise EndosimError(f"stride and pairs must be at least 1, got {stride} and {pairs}")
    n = len(P)
    nan = float("nan")

    def truth(i, j):
        return relative_pose(P[j], P[i])                       # T_j_i

    def starts(span: int) -> np.ndarray:
        """Evenly spaced start frames a with a + span inside the sequence."""
        if n - span < 1:
            return np.zeros(0, dtype=int)
        return np.unique(np.linspace(0, n - 1 - span, min(pairs, n - span)).round().astype(int))

    out = {k: nan for k in KEYS}
    out.update(corr={f"{q}_{a}": nan for q in ("rot", "trans") for a in AXES},
               stride_slope={"trans": nan, "rot": nan}, stride=stride)

    a = starts(0)
    T = np.asarray(predict(a, a), dtype=np.float64)
    out["identity_pair_mm"] = float(np.linalg.norm(T[:, :3, 3], axis=1).mean())
    out["identity_pair_deg"] = float(_angle_deg(T[:, :3, :3]).mean())

    a = starts(stride)
    out["pairs"] = int(len(a))
    if len(a):
        b = a + stride
        true = truth(a, b)
        out["true_step_mm"] = float(np.linalg.norm(true[:, :3, 3], axis=1).mean())
        out["true_step_deg"] = float(_angle_deg(true[:, :3, :3]).mean())
        fwd = np.asarray(predict(a, b), dtype=np.float64)       # T_b_a
        back = np.asarray(predict(b, a), dtype=np.float64)      # T_a_b
        inv_fwd = rigid_inverse(fwd)
        out["reversal_mm"] = float(np.linalg.norm(back[:, :3, 3] - inv_fwd[:, :3, 3], axis=1).mean())
        out["reversal_deg"] = float(_angle_deg(np.swapaxes(back[:, :3, :3], 1, 2) @ inv_fwd[:, :3, :3]).mean())
        r_pred, r_true = rotation_vector(fwd[:, :3, :3]), rotation_vector(true[:, :3, :3])
        for k, axis in enumerate(AXES):
            out["corr"][f"rot_{axis}"] = _pearson(r_pred[:, k], r_true[:, k])
            out["corr"][f"trans_{axis}"] = _pearson(fwd[:, k, 3], true[:, k, 3])

    mags = {"trans": ([], []), "rot": ([], [])}
    for m in (1, 2, 3):
        a = starts(m * stride)
        if not len(a):
            continue
        b = a + m * stride
        pred, true = np.asarray(predict(a, b), dtype=np.float64), truth(a, b)
        mags["trans"][0].append(np.linalg.norm(true[:, :3, 3], axis=1))
        mags["trans"][1].append(np.linalg.norm(pred[:, :3, 3], axis=1))
        mags["rot"][0].append(_angle_deg(true[:, :3, :3]))
        mags["rot"][1].append(_angle_deg(pred[:, :3, :3]))
    for q, (x, y) in mags.items():
        if x:
            out["stride_slope"][q] = _slope(np.concatenate(x), np.concatenate(y))
    return out


def flatten(diag: dict) -> dict:
    """One level: corr_rot_x ..., stride_slope_trans, stride_slope_rot next to the scalars."""
    flat = {k: v for k, v in diag.items() if not isinstance(v, dict)}
    for group in ("corr", "stride_slope"):
        flat.update({f"{group}_{k}": v for k, v in diag.get(group, {}).items()})
    return flat
