"""Rotations and rigid transforms: the one place for their small algebra (numpy only).

- Rotation matrices <-> unit quaternions, Hamilton convention, ``qx qy qz qw`` order (TUM's):
  the sequence format (poses.txt), the COLMAP reader/writer (which stores ``qw`` first: reorder
  at the call) and the SimCol3D adapter. Why these and not scipy's ``Rotation``: docs/design.md,
  "Rotations and rigid transforms".
- The inverse of a rigid 4 x 4 and the relative pose ``T_s_t = inv(P_s) @ P_t`` of two
  camera-to-world poses (docs/design.md, Conventions: it maps points of frame t into frame s).
"""

from __future__ import annotations

import numpy as np

__all__ = ["rotation_to_quat", "quat_to_rotation", "rigid_inverse", "relative_pose"]


def rotation_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrices (3, 3) or (N, 3, 3) -> unit quaternions (4,) or (N, 4), ``qx qy qz qw``.

    Shepperd's method: of the four algebraically equivalent formulas take, per matrix, the one
    whose square root has the largest argument, so no branch divides by a small number (the
    naive ``qw = sqrt(1 + trace) / 2`` loses all precision near 180 degrees). The result is
    normalised and has ``qw >= 0`` (q and -q are the same rotation; one sign is canonical).
    """
    R = np.asarray(R, dtype=np.float64)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"expected (..., 3, 3) rotation matrices, got shape {R.shape}")
    single = R.ndim == 2
    R = R.reshape(-1, 3, 3)
    r00, r01, r02 = R[:, 0, 0], R[:, 0, 1], R[:, 0, 2]
    r10, r11, r12 = R[:, 1, 0], R[:, 1, 1], R[:, 1, 2]
    r20, r21, r22 = R[:, 2, 0], R[:, 2, 1], R[:, 2, 2]
    # 4 * q_k^2 - 1 for k = w, x, y, z; the largest picks the branch.
    choice = np.argmax(np.stack([r00 + r11 + r22, r00, r11, r22], axis=1), axis=1)
    q = np.empty((R.shape[0], 4))
    for branch in range(4):
        m = choice == branch
        if not m.any():
            continue
        a00, a01, a02, a10, a11, a12, a20, a21, a22 = (
            x[m] for x in (r00, r01, r02, r10, r11, r12, r20, r21, r22)
        )
        if branch == 0:  # w largest
            s = 2.0 * np.sqrt(np.maximum(1.0 + a00 + a11 + a22, 0.0))  # s = 4 qw
            q[m] = np.stack([(a21 - a12) / s, (a02 - a20) / s, (a10 - a01) / s, s / 4], axis=1)
        elif branch == 1:  # x largest
            s = 2.0 * np.sqrt(np.maximum(1.0 + a00 - a11 - a22, 0.0))  # s = 4 qx
            q[m] = np.stack([s / 4, (a01 + a10) / s, (a02 + a20) / s, (a21 - a12) / s], axis=1)
        elif branch == 2:  # y largest
            s = 2.0 * np.sqrt(np.maximum(1.0 - a00 + a11 - a22, 0.0))  # s = 4 qy
            q[m] = np.stack([(a01 + a10) / s, s / 4, (a12 + a21) / s, (a02 - a20) / s], axis=1)
        else:  # z largest
            s = 2.0 * np.sqrt(np.maximum(1.0 - a00 - a11 + a22, 0.0))  # s = 4 qz
            q[m] = np.stack([(a02 + a20) / s, (a12 + a21) / s, s / 4, (a10 - a01) / s], axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1.0
    return q[0] if single else q


def quat_to_rotation(q: np.ndarray) -> np.ndarray:
    """Quaternions (4,) or (N, 4), ``qx qy qz qw`` (normalised here) -> rotations (3, 3) or (N, 3, 3)."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape[-1] != 4:
        raise ValueError(f"expected (..., 4) quaternions, got shape {q.shape}")
    single = q.ndim == 1
    q = q.reshape(-1, 4)
    norm = np.linalg.norm(q, axis=1, keepdims=True)
    if not (np.isfinite(norm).all() and (norm > 0).all()):
        raise ValueError("quaternions must be finite and non-zero")
    x, y, z, w = (q / norm).T
    R = np.empty((q.shape[0], 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - z * w)
    R[:, 0, 2] = 2 * (x * z + y * w)
    R[:, 1, 0] = 2 * (x * y + z * w)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - x * w)
    R[:, 2, 0] = 2 * (x * z - y * w)
    R[:, 2, 1] = 2 * (y * z + x * w)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R[0] if single else R


def rigid_inverse(P: np.ndarray) -> np.ndarray:
    """Inverses of rigid transforms (4, 4) or (..., 4, 4): ``[R^T, -R^T t; 0 0 0 1]``.

    Exact in the rotation (a transpose) where a general matrix inverse rounds; the bottom row
    of the input is not read, so it must be a rigid transform.

    >>> P = np.eye(4); P[:3, 3] = (1.0, 2.0, 3.0)
    >>> rigid_inverse(P)[:3, 3].tolist()
    [-1.0, -2.0, -3.0]
    """
    P = np.asarray(P, dtype=np.float64)
    if P.shape[-2:] != (4, 4):
        raise ValueError(f"expected (..., 4, 4) rigid transforms, got shape {P.shape}")
    out = np.zeros_like(P)
    Rt = np.swapaxes(P[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, P[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def relative_pose(P_s: np.ndarray, P_t: np.ndarray) -> np.ndarray:
    """``T_s_t = inv(P_s) @ P_t`` of camera-to-world poses (..., 4, 4), broadcast against each
    other: it maps points of camera t into camera s (``X_s = T_s_t @ X_t``), the transform that
    carries target pixels into a source image.

    ``inv`` is numpy's general inverse, not :func:`rigid_inverse`: the two agree to rounding on
    the format's poses (rotations orthonormal to 1e-9), and the files made from relative poses
    keep their bytes: the flow channel, and meta.json's motion summary, which
    tests/test_pinned_output.py pins byte for byte (the rigid inverse moves its last digits).

    >>> P_s, P_t = np.eye(4), np.eye(4)
    >>> P_t[:3, 3] = (0.0, 0.0, 5.0)             # camera t is 5 mm ahead of camera s
    >>> relative_pose(P_s, P_t)[:3, 3].tolist()
    [0.0, 0.0, 5.0]
    """
    return np.linalg.inv(np.asarray(P_s, dtype=np.float64)) @ np.asarray(P_t, dtype=np.float64)
