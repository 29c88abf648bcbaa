"""Motion statistics of camera paths: how a dataset moves, step by step (numpy only).

A step is the relative pose between consecutive frames, T_i_{i+1} = inv(P_i) @ P_{i+1} with
P camera-to-world (OpenCV axes): its translation and rotation are expressed in camera i's own
frame. A step is "forward" when its translation along camera i's optical axis (+z) is positive.
Rotation rates are the axis-angle vector of the step's rotation, per camera axis, in degrees
per frame. Every statistic pools the steps of all given paths (a dataset is judged as a whole).
"""

from __future__ import annotations

import numpy as np

from endosim.rotations import relative_pose

__all__ = ["rotation_vectors", "steps", "motion_statistics", "format_statistics", "flow_and_depth_shift"]


def rotation_vectors(R: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations -> (N, 3) axis-angle vectors (radians), exact also near pi."""
    R = np.asarray(R, dtype=np.float64)
    cos = np.clip((np.trace(R, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(cos)
    w = np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    sin = np.sin(angle)
    out = np.zeros((len(R), 3))
    small = angle < 1e-6
    out[small] = 0.5 * w[small]                                     # first order: R ~ I + [w]x
    big = ~small & (angle < np.pi - 1e-3)
    out[big] = w[big] * (angle[big] / (2.0 * sin[big]))[:, None]
    near_pi = ~small & ~big        # sin ~ 0: (R + R^T) / 2 = cos I + (1 - cos) a a^T gives a
    for i in np.flatnonzero(near_pi):
        B = ((R[i] + R[i].T) / 2.0 - cos[i] * np.eye(3)) / (1.0 - cos[i])
        a = B[np.argmax(np.diag(B))]
        a = a / np.linalg.norm(a)
        a = a if a @ w[i] >= 0 else -a
        out[i] = a * angle[i]
    return out


def steps(poses: np.ndarray, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """(translations (N-s, 3) mm, rotation vectors (N-s, 3) deg) of T_i_{i+s}, in camera i."""
    P = np.asarray(poses, dtype=np.float64)
    if len(P) <= stride:
        return np.zeros((0, 3)), np.zeros((0, 3))
    T = relative_pose(P[:-stride], P[stride:])
    return T[:, :3, 3], np.degrees(rotation_vectors(T[:, :3, :3]))


def motion_statistics(paths: list[np.ndarray]) -> dict:
    """Pooled step statistics of one or more (N, 4, 4) camera-to-world paths (mm).

    Keys: steps (count); forward_fraction; translation_mm {p10, p50, p90, mean, max};
    p90_over_p10; rotation_deg {p10, p50, p90, mean, max} (step angle); rate_deg_per_frame
    {x, y, z: {mean, std}} (per camera axis); mean_over_std {x, y, z} (|mean| / std)."""
    parts = [steps(p) for p in paths]
    t = np.concatenate([a for a, _ in parts]) if parts else np.zeros((0, 3))
    r = np.concatenate([b for _, b in parts]) if parts else np.zeros((0, 3))
    if len(t) == 0:
        return {"steps": 0}
    dist = np.linalg.norm(t, axis=1)
    angle = np.linalg.norm(r, axis=1)

    def spread(x):
        p10, p50, p90 = np.percentile(x, [10, 50, 90])
        return {"p10": float(p10), "p50": float(p50), "p90": float(p90), "mean": float(x.mean()),
                "max": float(x.max())}
    rates = {ax: {"mean": float(r[:, k].mean()), "std": float(r[:, k].std())} for k, ax in enumerate("xyz")}
    tr = spread(dist)
    return {"steps": int(len(t)), "forward_fraction": float(np.mean(t[:, 2] > 0)),
            "translation_mm": tr,
            "p90_over_p10": float(tr["p90"] / tr["p10"]) if tr["p10"] > 0 else float("inf"),
            "rotation_deg": spread(angle), "rate_deg_per_frame": rates,
            "mean_over_std": {ax: (abs(v["mean"]) / v["std"] if v["std"] > 0 else 0.0)
                              for ax, v in rates.items()}}


def format_statistics(s: dict) -> list[str]:
    """Human-readable lines of motion_statistics (for `endosim info`)."""
    if not s.get("steps"):
        return ["motion: fewer than 2 frames"]
    t, r = s["translation_mm"], s["rotation_deg"]
    rates = ", ".join(f"{ax} {v['mean']:+.3f} +- {v['std']:.3f}" for ax, v in s["rate_deg_per_frame"].items())
    return [f"motion over {s['steps']} steps: forward (camera +z) {s['forward_fraction']:.1%}",
            f"  translation per frame mm: p10 {t['p10']:.3f}, p50 {t['p50']:.3f}, p90 {t['p90']:.3f} "
            f"(p90/p10 {s['p90_over_p10']:.1f}), max {t['max']:.3f}",
            f"  rotation per frame deg: p10 {r['p10']:.3f}, p50 {r['p50']:.3f}, p90 {r['p90']:.3f}, "
            f"max {r['max']:.3f}",
            f"  rotation rate deg/frame (mean +- std) about camera {rates}"]


def flow_and_depth_shift(depth: np.ndarray, K: np.ndarray, T_s_t: np.ndarray,
                         depth_error: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """How far target pixels move into a source frame, and how far a depth error moves them.

    depth (H, W) z-depth of the target (0 = invalid), K (3, 3), T_s_t (4, 4) mapping target
    points into the source camera (same length unit as depth). Returns, for every valid pixel
    seen in front of the source camera, (|p_s - p_t| px, |p_s(depth * (1 + depth_error)) -
    p_s(depth)| px), both 1-D. The second is what a photometric loss can see of a depth error:
    when it is below the rendering noise, the loss cannot tell the right depth from a wrong one.
    """
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    valid = depth > 0
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)[valid]
    z = depth[valid].astype(np.float64)[:, None]

    def project(scale: float) -> tuple[np.ndarray, np.ndarray]:
        X = rays * z * scale @ T_s_t[:3, :3].T + T_s_t[:3, 3]
        front = X[:, 2] > 1e-9
        return np.stack([K[0, 0] * X[:, 0] / np.where(front, X[:, 2], 1) + K[0, 2],
                         K[1, 1] * X[:, 1] / np.where(front, X[:, 2], 1) + K[1, 2]], axis=1), front
    p, front = project(1.0)
    q, front_q = project(1.0 + depth_error)
    keep = front & front_q
    target = np.stack([u[valid], v[valid]], axis=1)
    return (np.linalg.norm(p - target, axis=1)[keep], np.linalg.norm(q - p, axis=1)[keep])
