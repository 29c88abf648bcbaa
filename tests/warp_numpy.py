"""A plain numpy warp, independent of the project's torch geometry, for ground-truth checks.

Conventions (docs/design.md): OpenCV axes, pixel centres at integer coordinates, z-depth, poses
camera-to-world, T_s_t = inv(P_s) @ P_t maps target-frame points into the source frame.
"""

from __future__ import annotations

import numpy as np


def bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Sample img (H, W, C) at continuous pixel coordinates (pixel centres are integers)."""
    h, w = img.shape[:2]
    u0 = np.clip(np.floor(u).astype(int), 0, w - 2)
    v0 = np.clip(np.floor(v).astype(int), 0, h - 2)
    fu, fv = (u - u0)[..., None], (v - v0)[..., None]
    top = img[v0, u0] * (1 - fu) + img[v0, u0 + 1] * fu
    bottom = img[v0 + 1, u0] * (1 - fu) + img[v0 + 1, u0 + 1] * fu
    return top * (1 - fv) + bottom * fv


def warp(src: np.ndarray, depth_t: np.ndarray, T_s_t: np.ndarray, K: np.ndarray,
         depth_s: np.ndarray | None = None, occlusion_tol: float = 0.02):
    """Sample src (H, W, C) at the projection of every target pixel -> (warped, valid).

    valid: target depth > 0, the point lands in front of the source camera and inside the
    source image, and (if depth_s is given) is not hidden in the source view: its source-frame
    z agrees with the source depth there within occlusion_tol (relative).
    """
    h, w = depth_t.shape
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    X_t = rays * depth_t[..., None]
    X_s = X_t @ T_s_t[:3, :3].T + T_s_t[:3, 3]
    z = X_s[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        us = K[0, 0] * X_s[..., 0] / z + K[0, 2]
        vs = K[1, 1] * X_s[..., 1] / z + K[1, 2]
    valid = (depth_t > 0) & (z > 1e-6) & (us >= 0) & (us <= w - 1) & (vs >= 0) & (vs <= h - 1)
    us, vs = np.where(valid, us, 0), np.where(valid, vs, 0)
    warped = bilinear(src.astype(np.float64), us, vs)
    if depth_s is not None:
        seen = bilinear(depth_s[..., None].astype(np.float64), us, vs)[..., 0]
        # next to a depth edge the interpolated depth mixes surfaces and fails this check too
        valid &= np.abs(seen - z) < occlusion_tol * np.maximum(z, 1e-6)
    return warped, valid


def rotation(axis, degrees: float) -> np.ndarray:
    """4x4 rotation about a unit axis (Rodrigues)."""
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    t = np.radians(degrees)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    T = np.eye(4)
    T[:3, :3] = np.eye(3) + np.sin(t) * k + (1 - np.cos(t)) * k @ k
    return T


def translation(vec) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = vec
    return T


def warp_rays(src: np.ndarray, range_t: np.ndarray, T_s_t: np.ndarray, rays: np.ndarray, project,
              range_s: np.ndarray | None = None, occlusion_tol: float = 0.02):
    """:func:`warp` for any camera model, with depth as range along each pixel's ray:
    rays (H, W, 3) unit camera-frame directions of the pixel centres, project(X (..., 3)) ->
    pixel coordinates (..., 2), NaN where the camera has no pixel. The same model on both frames."""
    h, w = range_t.shape
    X_s = (rays * range_t[..., None]) @ T_s_t[:3, :3].T + T_s_t[:3, 3]
    uv = project(X_s)
    us, vs = uv[..., 0], uv[..., 1]
    with np.errstate(invalid="ignore"):
        valid = (range_t > 0) & np.isfinite(uv).all(-1) & (us >= 0) & (us <= w - 1) & (vs >= 0) & (vs <= h - 1)
    us, vs = np.where(valid, us, 0), np.where(valid, vs, 0)
    warped = bilinear(src.astype(np.float64), us, vs)
    if range_s is not None:
        seen = bilinear(range_s[..., None].astype(np.float64), us, vs)[..., 0]
        dist = np.linalg.norm(X_s, axis=-1)
        valid &= np.abs(seen - dist) < occlusion_tol * np.maximum(dist, 1e-6)
    return warped, valid
