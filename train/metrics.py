"""Depth metrics of the paper (Sec. III-B), over all valid pixels of all frames of a sequence.

The prediction is first scaled by one factor per sequence, the least-squares one,
s = sum(D D^) / sum(D^ D^) over valid pixels (monocular depth is only known up to scale);
`scaling="median"` instead scales each frame by median(D) / median(D^), as monodepth2 does.
Relative error |D^ - D| / D: mean, max, median; accuracy: the fraction of pixels with
max(D / D^, D^ / D) < 1.25^k for k = 1, 2, 3.
"""

from __future__ import annotations

import numpy as np

SCALINGS = ("sequence", "median")


def depth_metrics(pred, ref, scaling: str = "sequence") -> dict:
    """pred, ref: (N, H, W) arrays (or lists of (H, W)) in the same unit; ref 0 = invalid.

    Returns a1 a2 a3 rel_mean rel_max rel_median, plus scale (the sequence factor, or the median
    of the per-frame factors) and scaling (which one was used)."""
    if scaling not in SCALINGS:
        raise ValueError(f"scaling must be one of {', '.join(SCALINGS)}, got '{scaling}'")
    pred = np.asarray(pred, dtype=np.float64)
    ref = np.asarray(ref, dtype=np.float64)
    if pred.shape != ref.shape:
        raise ValueError(f"pred {pred.shape} and ref {ref.shape} differ in shape")
    valid = (ref > 0) & np.isfinite(pred) & (pred > 0)
    if not valid.any():
        raise ValueError("no valid pixel (reference depth > 0 and positive prediction)")
    if scaling == "sequence":
        p, r = pred[valid], ref[valid]
        factors = np.array([np.sum(r * p) / np.sum(p * p)])
        scaled = p * factors[0]
    else:
        frames = [i for i in range(len(pred)) if valid[i].any()]
        factors = np.array([np.median(ref[i][valid[i]]) / np.median(pred[i][valid[i]]) for i in frames])
        scaled = np.concatenate([pred[i][valid[i]] * f for i, f in zip(frames, factors)])
        r = np.concatenate([ref[i][valid[i]] for i in frames])
    rel = np.abs(scaled - r) / r
    ratio = np.maximum(r / scaled, scaled / r)
    return {"a1": float(np.mean(ratio < 1.25)), "a2": float(np.mean(ratio < 1.25 ** 2)),
            "a3": float(np.mean(ratio < 1.25 ** 3)), "rel_mean": float(rel.mean()),
            "rel_max": float(rel.max()), "rel_median": float(np.median(rel)),
            "scale": float(np.median(factors)), "scaling": scaling}
