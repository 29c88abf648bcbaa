"""Rotation matrices <-> unit quaternions, Hamilton convention, ``qx qy qz qw`` order (TUM's).

Used by the sequence format (poses.txt), the COLMAP reader/writer (which stores ``qw`` first:
reorder at the call) and the SimCol3D adapter.
"""

from __future__ import annotations

import numpy as np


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
