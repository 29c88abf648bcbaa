"""Depth consistency between frames: do the depth maps, the poses and K describe one surface?

For a pair (a, b): every pixel of frame a with a depth is back-projected through the camera (K
and the lens model of meta.json's "camera", pinhole without one), carried into frame b's camera
by the poses (P_b^-1 P_a, camera-to-world), and projected through the camera; where it lands
inside frame b, its depth there (z, or range along the ray for a "range" sequence) is compared
with frame b's depth at that point (bilinear, only where all four neighbouring pixels have a
depth, so an edge against "no surface" is not blended).
The result is the median absolute disagreement in mm over all valid pixels of all pairs.

With exact depth, poses and K the disagreement is the depth maps' own error (quantisation,
rendering). A wrong K (focal length, principal point) or wrong poses bend the back-projected
surface away from frame b's: the median grows. Surfaces seen in a but hidden in b disagree too;
the median ignores them while they are a minority. This is how the SimCol3D cam.txt reading was
decided (see real/simcol3d.py) and is a check any sequence with depth and poses can run.

Conventions: OpenCV camera axes, pixel centre of (u, v) at (u, v), poses camera-to-world in mm,
depth in mm with 0 = no surface, z-depth or range as meta.json's "depth_kind" says (endosim.format).
"""

from __future__ import annotations

import dataclasses
from typing import Iterable

import numpy as np

from endosim import EndosimError, channels, format as fmt
from endosim.rotations import relative_pose

__all__ = ["pair_disagreement", "depth_consistency"]


def _bilinear_valid(depth: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear depth at (u, v) and whether all four neighbours are inside and > 0."""
    h, w = depth.shape
    inside = (u >= 0) & (v >= 0) & (u < w - 1) & (v < h - 1)
    value, corners = channels.bilinear(depth, u, v)
    return value, inside & np.logical_and.reduce([c > 0 for c in corners])


def pair_disagreement(depth_a: np.ndarray, depth_b: np.ndarray, pose_a: np.ndarray, pose_b: np.ndarray,
                      camera: channels.Camera) -> np.ndarray:
    """|depth of frame a's surface in camera b - frame b's depth there| (mm) for every usable pixel
    of a, through the camera (K, lens, and depth of its kind: z or range) of both frames."""
    X_a = camera.points(depth_a)
    X_a = X_a[np.isfinite(X_a).all(axis=-1)]
    T = relative_pose(pose_b, pose_a)
    X_b = X_a @ T[:3, :3].T + T[:3, 3]
    uv = camera.project(X_b)                               # NaN where camera b has no pixel for it
    seen_by_b = np.isfinite(uv).all(axis=-1)
    X_b, uv = X_b[seen_by_b], uv[seen_by_b]
    seen, ok = _bilinear_valid(depth_b.astype(np.float64), uv[:, 0], uv[:, 1])
    return np.abs(camera.depth_of(X_b[ok]) - seen[ok])


def depth_consistency(seq, pairs: Iterable[tuple[int, int]], K: np.ndarray | None = None,
                      min_pixels: int = 100) -> float:
    """Median depth disagreement (mm) of sequence ``seq`` (a path or an endosim.format.Sequence)
    over frame pairs ``pairs`` [(a, b), ...]; ``K`` overrides the sequence's intrinsics (to compare
    readings of a calibration on the same frames). Fewer than ``min_pixels`` usable pixels in all
    (the frames do not overlap) is an error, never a number."""
    if not isinstance(seq, fmt.Sequence):
        seq = fmt.read_sequence(seq)
    if not (seq.has_depth and seq.has_poses):
        raise EndosimError(f"{seq.path}: has no ground-truth depth or poses (meta.json); nothing to check")
    camera = channels.Camera.of(seq)
    if K is not None:
        camera = dataclasses.replace(camera, K=np.asarray(K, dtype=np.float64))
    errors = [pair_disagreement(seq.depth(a), seq.depth(b), seq.poses[a], seq.poses[b], camera) for a, b in pairs]
    pooled = np.concatenate(errors) if errors else np.zeros(0)
    if pooled.size < min_pixels:
        raise EndosimError(f"{seq.path}: only {pooled.size} pixels of the pairs {list(pairs)} see a common "
                           f"surface (need {min_pixels}); choose closer frames")
    return float(np.median(pooled))
