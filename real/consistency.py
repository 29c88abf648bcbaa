"""Depth consistency between frames: do the depth maps, the poses and K describe one surface?

For a pair (a, b): every pixel of frame a with a depth is back-projected through K, carried into
frame b's camera by the poses (P_b^-1 P_a, camera-to-world), and projected through K; where it
lands inside frame b, its z there is compared with frame b's depth at that point (bilinear, only
where all four neighbouring pixels have a depth, so an edge against "no surface" is not blended).
The result is the median absolute disagreement in mm over all valid pixels of all pairs.

With exact depth, poses and K the disagreement is the depth maps' own error (quantisation,
rendering). A wrong K (focal length, principal point) or wrong poses bend the back-projected
surface away from frame b's: the median grows. Surfaces seen in a but hidden in b disagree too;
the median ignores them while they are a minority. This is how the SimCol3D cam.txt reading was
decided (see real/simcol3d.py) and is a check any imported sequence with depth and poses can run.

Conventions: OpenCV camera axes, pixel centre of (u, v) at (u, v), poses camera-to-world in mm,
z-depth in mm with 0 = no surface (endosim.format).
"""

from __future__ import annotations

from typing import Iterable

import numpy as np

from endosim import EndosimError


def _bilinear_valid(depth: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear depth at (u, v) and whether all four neighbours are inside and > 0."""
    h, w = depth.shape
    u0, v0 = np.floor(u).astype(np.int64), np.floor(v).astype(np.int64)
    inside = (u0 >= 0) & (v0 >= 0) & (u0 + 1 < w) & (v0 + 1 < h)
    u0c, v0c = np.clip(u0, 0, w - 2), np.clip(v0, 0, h - 2)
    d00, d01 = depth[v0c, u0c], depth[v0c, u0c + 1]
    d10, d11 = depth[v0c + 1, u0c], depth[v0c + 1, u0c + 1]
    ok = inside & (d00 > 0) & (d01 > 0) & (d10 > 0) & (d11 > 0)
    fu, fv = u - u0c, v - v0c
    value = (d00 * (1 - fu) * (1 - fv) + d01 * fu * (1 - fv) + d10 * (1 - fu) * fv + d11 * fu * fv)
    return value, ok


def pair_disagreement(depth_a: np.ndarray, depth_b: np.ndarray, pose_a: np.ndarray, pose_b: np.ndarray,
                      K: np.ndarray) -> np.ndarray:
    """|z of frame a's surface in camera b - frame b's depth there| (mm) for every usable pixel of a."""
    h, w = depth_a.shape
    K = np.asarray(K, dtype=np.float64)
    v, u = np.nonzero(depth_a > 0)
    z = depth_a[v, u].astype(np.float64)
    X_a = np.stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z], axis=1)
    T = np.linalg.inv(np.asarray(pose_b, dtype=np.float64)) @ np.asarray(pose_a, dtype=np.float64)
    X_b = X_a @ T[:3, :3].T + T[:3, 3]
    front = X_b[:, 2] > 1e-6
    X_b = X_b[front]
    ub = K[0, 0] * X_b[:, 0] / X_b[:, 2] + K[0, 2]
    vb = K[1, 1] * X_b[:, 1] / X_b[:, 2] + K[1, 2]
    seen, ok = _bilinear_valid(depth_b.astype(np.float64), ub, vb)
    return np.abs(X_b[ok, 2] - seen[ok])


def depth_consistency(seq, pairs: Iterable[tuple[int, int]], K: np.ndarray | None = None,
                      min_pixels: int = 100) -> float:
    """Median depth disagreement (mm) of sequence ``seq`` (a path or an endosim.format.Sequence)
    over frame pairs ``pairs`` [(a, b), ...]; ``K`` overrides the sequence's intrinsics (to compare
    readings of a calibration on the same frames). Fewer than ``min_pixels`` usable pixels in all
    (the frames do not overlap) is an error, never a number."""
    from endosim import format as fmt
    if not isinstance(seq, fmt.Sequence):
        seq = fmt.read_sequence(seq)
    if not (seq.has_depth and seq.has_poses):
        raise EndosimError(f"{seq.path}: has no ground-truth depth or poses (meta.json); nothing to check")
    fmt.require_pinhole_z(seq, "the depth consistency check")
    K = seq.K if K is None else np.asarray(K, dtype=np.float64)
    errors = [pair_disagreement(seq.depth(a), seq.depth(b), seq.poses[a], seq.poses[b], K)
              for a, b in pairs]
    pooled = np.concatenate(errors) if errors else np.zeros(0)
    if pooled.size < min_pixels:
        raise EndosimError(f"{seq.path}: only {pooled.size} pixels of the pairs {list(pairs)} see a common "
                           f"surface (need {min_pixels}); choose closer frames")
    return float(np.median(pooled))
