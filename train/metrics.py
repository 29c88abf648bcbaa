"""Depth and pose metrics of the paper (Sec. III-B and III-C).

The prediction is first scaled by one factor per sequence, the least-squares one,
s = sum(D D^) / sum(D^ D^) over valid pixels (monocular depth is only known up to scale);
`scaling="median"` instead scales each frame by median(D) / median(D^), as monodepth2 does.
Relative error |D^ - D| / D: mean, max, median; accuracy: the fraction of pixels with
max(D / D^, D^ / D) < 1.25^k for k = 1, 2, 3.
"""

from __future__ import annotations

import numpy as np

from endosim import EndosimError
from endosim.rotations import relative_pose

__all__ = [
    "depth_metrics", "depth_groups", "pooled_rel_median", "DegenerateAlignment", "umeyama", "relative_from_absolute",
    "chain_relative", "split_groups", "pose_ape", "rotation_angle", "relative_rotation_error", "pair_rotation_errors",
    "translation_direction_errors",
]

SCALINGS = ("sequence", "median")


def depth_metrics(pred, ref, scaling: str = "sequence", scale: float | None = None) -> dict:
    """pred, ref: (N, H, W) arrays (or lists of (H, W)) in the same unit; ref 0 = invalid.
    scale: a given factor in place of the fitted sequence factor (scaling "sequence" only),
    e.g. a whole sequence's factor to score a subset of its pixels.

    Returns a1 a2 a3 rel_mean rel_max rel_median, plus scale (the sequence factor, or the median
    of the per-frame factors) and scaling (which one was used)."""
    if scaling not in SCALINGS:
        raise ValueError(f"scaling must be one of {', '.join(SCALINGS)}, got '{scaling}'")
    pred = np.asarray(pred, dtype=np.float64)
    ref = np.asarray(ref, dtype=np.float64)
    if pred.shape != ref.shape:
        raise ValueError(f"pred {pred.shape} and ref {ref.shape} differ in shape")
    rel, ratio, _, factors = _depth_errors(pred, ref, scaling, scale)
    return {"a1": float(np.mean(ratio < 1.25)), "a2": float(np.mean(ratio < 1.25 ** 2)),
            "a3": float(np.mean(ratio < 1.25 ** 3)), "rel_mean": float(rel.mean()),
            "rel_max": float(rel.max()), "rel_median": float(np.median(rel)),
            "scale": float(np.median(factors)), "scaling": scaling}


def _depth_errors(pred: np.ndarray, ref: np.ndarray, scaling: str, scale: float | None = None):
    """Per valid pixel, in frame order: (rel, ratio, frame index, scale factors) after scaling
    (by the given scale instead of the fitted factor, where one is given)."""
    if scale is not None and scaling != "sequence":
        raise ValueError(f"a given scale replaces the sequence factor, not scaling '{scaling}'")
    valid = (ref > 0) & np.isfinite(pred) & (pred > 0)
    if not valid.any():
        raise ValueError("no valid pixel (reference depth > 0 and positive prediction)")
    frame_of = np.nonzero(valid)[0]
    if scaling == "sequence":
        p, r = pred[valid], ref[valid]
        factors = np.array([np.sum(r * p) / np.sum(p * p) if scale is None else scale])
        scaled = p * factors[0]
    else:
        frames = [i for i in range(len(pred)) if valid[i].any()]
        factors = np.array([np.median(ref[i][valid[i]]) / np.median(pred[i][valid[i]]) for i in frames])
        scaled = np.concatenate([pred[i][valid[i]] * f for i, f in zip(frames, factors)])
        r = np.concatenate([ref[i][valid[i]] for i in frames])
    rel = np.abs(scaled - r) / r
    ratio = np.maximum(r / scaled, scaled / r)
    return rel, ratio, frame_of, factors


# Relative-error histogram of depth_groups: 50 log-spaced bins per decade from 1e-5 to 1e2, plus
# one bin below and one above. A median read from it (pooled_rel_median) is interpolated inside
# one bin, so it is within a factor 10^(1/50) = 1.047 of the exact one (in practice far closer).
REL_BINS_PER_DECADE = 50
REL_EDGES = np.logspace(-5, 2, 7 * REL_BINS_PER_DECADE + 1)


def depth_groups(pred, ref, scaling: str = "sequence", group: int = 150,
                 scale: float | None = None) -> list[dict]:
    """Additive per-block counts of depth_metrics, the blocks being groups of `group` frames
    (split_groups), with the same scaling (and given scale) as depth_metrics over the whole sequence.

    pred, ref: (N, H, W). Returns per group: frames [start, stop), valid (pixels), a1 a2 a3
    (pixels within 1.25^k), rel_sum, rel_max (nan without valid pixels) and rel_hist (counts
    over [0, REL_EDGES[0]), the REL_EDGES bins, [REL_EDGES[-1], inf))."""
    pred = np.asarray(pred, dtype=np.float64)
    ref = np.asarray(ref, dtype=np.float64)
    rel, ratio, frame_of, _ = _depth_errors(pred, ref, scaling, scale)
    bins = np.searchsorted(REL_EDGES, rel, side="right")   # 0 below the first edge
    out = []
    for g in split_groups(len(pred), group):
        sel = (frame_of >= g.start) & (frame_of < g.stop)
        r = rel[sel]
        out.append({"frames": [g.start, g.stop], "valid": int(sel.sum()),
                    **{f"a{k}": int(np.sum(ratio[sel] < 1.25 ** k)) for k in (1, 2, 3)},
                    "rel_sum": float(r.sum()), "rel_max": float(r.max()) if r.size else float("nan"),
                    "rel_hist": np.bincount(bins[sel], minlength=len(REL_EDGES) + 1).tolist()})
    return out


def pooled_rel_median(hist) -> float:
    """Median relative error from a summed rel_hist (see REL_EDGES), interpolated linearly in
    log(rel) inside the bin that holds it; nan for an empty histogram."""
    hist = np.asarray(hist, dtype=np.float64)
    n = hist.sum()
    if n == 0:
        return float("nan")
    cum = np.cumsum(hist)
    k = int(np.searchsorted(cum, n / 2))                  # bin holding the middle
    if k == 0:
        return float(REL_EDGES[0])
    if k > len(REL_EDGES) - 1:
        return float(REL_EDGES[-1])
    lo, hi = np.log(REL_EDGES[k - 1]), np.log(REL_EDGES[k])
    frac = (n / 2 - (cum[k] - hist[k])) / hist[k]           # share of the bin below the middle
    return float(np.exp(lo + frac * (hi - lo)))


# --------------------------------------------------------------------------------------------
# Pose metrics of the paper (Sec. III-C): absolute pose error over groups of 150 frames.
#
# Poses are camera-to-world P_world_cam (N, 4, 4), translations in mm (docs/design.md). Per group of
# consecutive frames the predicted camera positions are aligned to the reference ones by the
# similarity of Umeyama (1991), "Least-squares estimation of transformation parameters between
# two point patterns", IEEE TPAMI 13(4) (eqs. 34-43). With S = [[s R, t], [0, 1]] the aligned
# pose is P^' = [[R R^, s R t^ + t], [0, 1]] (the scale acts on positions only, so the
# orientation stays a rotation). Per frame E = inv(P) @ P^', and
#     rotation error    ||rot(E) - I||_F   (dimensionless; 2 sqrt(2) sin(theta / 2) for angle theta)
#     translation error ||trans(E)||_2     (mm, the reference's unit)
# mean, max and median are taken over all frames of all groups together (pooled).
#
# Decisions the paper leaves open:
# - Tail: frames are cut into groups of `group` from frame 0. A final group shorter than
#   `group` is evaluated on its own if it has at least `min_group` frames (default 3, the fewest
#   that can determine a rotation), otherwise it is merged into the previous group, which is
#   then longer than `group`. A sequence shorter than `min_group` is one group. No frame is
#   dropped and none counted twice.
# - Degenerate group (the positions span less than a plane: fewer than 3 frames, collinear or
#   coincident, so the rank of the cross-covariance is < 2 and the rotation about the line is
#   undetermined): the group is aligned by the least-squares similarity whose rotation is the one
#   closest to the identity (the shortest-arc rotation taking the predicted line direction onto
#   the reference one; identity if the covariance vanishes). Positions are fitted as well as any
#   similarity can; the rotation errors of such a group depend on this choice (a predicted roll
#   about the line is not removed). The group is evaluated, and counted in `degenerate_groups`.
# --------------------------------------------------------------------------------------------

# A singular value of the cross-covariance counts as zero below this fraction of its bound
# sigma_src * sigma_dst (Cauchy-Schwarz), which makes the rank test independent of units.
RANK_RTOL = 1e-9


class DegenerateAlignment(EndosimError, ValueError):
    """The point sets do not determine the rotation (fewer than 3 points, collinear or coincident)."""


def _shortest_arc(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) rotation of least angle taking unit vector a onto unit vector b."""
    axis = np.cross(a, b)
    sin, cos = np.linalg.norm(axis), float(a @ b)
    if sin < 1e-12:
        if cos > 0:
            return np.eye(3)
        # Opposite directions: a half turn about any axis normal to a; take a fixed one.
        k = np.cross(a, np.eye(3)[np.argmin(np.abs(a))])
        k /= np.linalg.norm(k)
        return 2.0 * np.outer(k, k) - np.eye(3)
    k = axis / sin
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    theta = np.arctan2(sin, cos)
    return np.eye(3) + np.sin(theta) * K + (1.0 - np.cos(theta)) * (K @ K)   # Rodrigues


def _umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool):
    """Umeyama's least-squares similarity, also for degenerate input: (s, R, t, degenerate)."""
    mu_x, mu_y = src.mean(axis=0), dst.mean(axis=0)
    x, y = src - mu_x, dst - mu_y
    var_x = np.mean(np.sum(x * x, axis=1))                 # sigma_x^2, eq. 36
    var_y = np.mean(np.sum(y * y, axis=1))
    cov = y.T @ x / len(src)                                # Sigma_xy, eq. 38
    U, d, Vt = np.linalg.svd(cov)
    rank = int(np.sum(d > RANK_RTOL * np.sqrt(var_x * var_y)))
    degenerate = rank < 2
    if not degenerate:
        # eq. 43: flip the weakest axis when U V^T would be a reflection (det = -1).
        S = np.ones(3)
        if np.linalg.det(U) * np.linalg.det(Vt) < 0:
            S[2] = -1.0
        R = (U * S) @ Vt                                    # eq. 40
        corr = float(np.sum(d * S))                         # tr(D S)
    elif rank == 1:
        # Any R with R v1 = u1 is optimal; the roll about the line is free: take the least turn.
        R = _shortest_arc(Vt[0], U[:, 0])
        corr = float(d[0])
    else:
        R, corr = np.eye(3), 0.0                            # every rotation fits equally badly
    if not with_scale:
        s = 1.0
    elif var_x > 0:
        s = corr / var_x                                    # eq. 42
    else:
        s = 1.0                                             # coincident source: any scale fits
    t = mu_y - s * R @ mu_x                                 # eq. 41
    return s, R, t, degenerate


def umeyama(src, dst, with_scale: bool = True, degenerate: str = "raise"):
    """Similarity minimising sum_i ||dst_i - (s R src_i + t)||^2 (Umeyama 1991).

    src, dst: (N, 3) corresponding points (e.g. predicted and reference camera positions, mm).
    Returns (s, R, t): scale (float; 1.0 when `with_scale` is False), rotation R (3, 3) with
    det R = +1 (never a reflection), translation t (3,) in dst units.
    `degenerate="raise"` raises DegenerateAlignment when the rotation is undetermined (N < 3,
    collinear or coincident points); `"minimal"` returns the least-squares solution whose
    rotation is closest to the identity (see the notes above)."""
    if degenerate not in ("raise", "minimal"):
        raise ValueError(f"degenerate must be 'raise' or 'minimal', got '{degenerate}'")
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.ndim != 2 or src.shape[1] != 3 or src.shape != dst.shape or len(src) == 0:
        raise ValueError(f"src {src.shape} and dst {dst.shape} must both be (N, 3), N >= 1")
    if not (np.isfinite(src).all() and np.isfinite(dst).all()):
        raise ValueError("src and dst must be finite")
    s, R, t, is_degenerate = _umeyama(src, dst, with_scale)
    if is_degenerate and degenerate == "raise":
        why = f"only {len(src)} points" if len(src) < 3 else "the points are collinear or coincident"
        raise DegenerateAlignment(f"rotation is undetermined: {why} (need 3 not on one line)")
    return s, R, t


def _check_poses(P, name: str) -> np.ndarray:
    P = np.asarray(P, dtype=np.float64)
    if P.ndim != 3 or P.shape[1:] != (4, 4):
        raise ValueError(f"{name} must be (N, 4, 4), got {P.shape}")
    if not np.isfinite(P).all():
        raise ValueError(f"{name} must be finite")
    return P


def relative_from_absolute(P) -> np.ndarray:
    """Consecutive relative poses of a camera-to-world trajectory.

    P: (N, 4, 4) poses P_world_cam. Returns (N-1, 4, 4) T_i_{i+1} = inv(P_i) @ P_{i+1}, which
    maps points in camera i+1 to camera i (docs/design.md: T_s_t with source s = i, target t = i+1)."""
    P = _check_poses(P, "P")
    return relative_pose(P[:-1], P[1:])


def chain_relative(T_rel, first=None) -> np.ndarray:
    """Trajectory from consecutive relative poses; the inverse of `relative_from_absolute`.

    T_rel: (N-1, 4, 4), T_rel[i] = T_i_{i+1} = inv(P_i) @ P_{i+1} (maps camera i+1 points to
    camera i; a pose network run with target i+1 and source i predicts this T_s_t; one run with
    target i and source i+1 predicts its inverse). first: (4, 4) pose of frame 0, identity by
    default. Returns (N, 4, 4) camera-to-world poses with P_{i+1} = P_i @ T_rel[i]."""
    T_rel = _check_poses(T_rel, "T_rel")
    P = np.empty((len(T_rel) + 1, 4, 4))
    P[0] = np.eye(4) if first is None else np.asarray(first, dtype=np.float64)
    if P[0].shape != (4, 4):
        raise ValueError(f"first must be (4, 4), got {np.shape(first)}")
    for i, T in enumerate(T_rel):
        P[i + 1] = P[i] @ T
    return P


def split_groups(n: int, group: int = 150, min_group: int = 3) -> list[range]:
    """Frame index ranges of the groups: `group` consecutive frames each from frame 0; a tail
    shorter than `min_group` is merged into the previous group. Covers 0..n-1 exactly once."""
    if group < 1 or not 1 <= min_group <= group:
        raise ValueError(f"need group >= 1 and 1 <= min_group <= group, got {group}, {min_group}")
    starts = list(range(0, n, group))
    if len(starts) > 1 and n - starts[-1] < min_group:
        starts.pop()                                        # the short tail joins its neighbour
    return [range(a, b) for a, b in zip(starts, starts[1:] + [n])]


def pose_ape(pred, ref, group: int = 150, min_group: int = 3) -> dict:
    """Absolute pose error of the paper (Sec. III-C), Sim(3)-aligned per group of frames.

    pred, ref: (N, 4, 4) camera-to-world poses of the same frames in the same order; ref in mm,
    pred in any scale and world frame (each group is aligned on its own). group: frames per
    group (150 in the paper); min_group: a shorter final group is merged into the previous one.

    Returns rot_mean rot_max rot_median (||rot(E) - I||_F, dimensionless) and trans_mean
    trans_max trans_median (||trans(E)||_2, mm) pooled over all frames of all groups, plus
    frames (N), groups (count), group_sizes (frames per group), short_group (None, or
    {"frames": length, "merged": bool} when the last `N % group` frames form no full group),
    degenerate_groups (count aligned by the minimal-rotation fallback), scales (per group) and
    rot_errors, trans_errors (per frame, for pooling over sequences and block bootstraps)."""
    pred = _check_poses(pred, "pred")
    ref = _check_poses(ref, "ref")
    if pred.shape != ref.shape:
        raise ValueError(f"pred {pred.shape} and ref {ref.shape} differ in shape")
    n = len(ref)
    if n == 0:
        raise ValueError("no poses")
    groups = split_groups(n, group, min_group)
    rot_err, trans_err = np.empty(n), np.empty(n)
    scales, degenerate = [], 0
    for frames in groups:
        g = slice(frames.start, frames.stop)
        s, R, t, deg = _umeyama(pred[g, :3, 3], ref[g, :3, 3], with_scale=True)
        scales.append(float(s))
        degenerate += deg
        R_al = R @ pred[g, :3, :3]                          # aligned orientations
        t_al = s * pred[g, :3, 3] @ R.T + t                 # aligned positions
        R_ref_T = np.swapaxes(ref[g, :3, :3], 1, 2)
        R_E = R_ref_T @ R_al                                # rot(inv(P) @ P^')
        t_E = np.einsum("nij,nj->ni", R_ref_T, t_al - ref[g, :3, 3])
        rot_err[g] = np.linalg.norm(R_E - np.eye(3), axis=(1, 2))
        trans_err[g] = np.linalg.norm(t_E, axis=1)
    tail = n % group
    short = None if tail == 0 else {"frames": tail, "merged": n > group and tail < min_group}
    return {"rot_mean": float(rot_err.mean()), "rot_max": float(rot_err.max()),
            "rot_median": float(np.median(rot_err)), "trans_mean": float(trans_err.mean()),
            "trans_max": float(trans_err.max()), "trans_median": float(np.median(trans_err)),
            "frames": n, "groups": len(groups), "group_sizes": [len(g) for g in groups],
            "short_group": short, "degenerate_groups": int(degenerate), "scales": scales,
            "rot_errors": rot_err.tolist(), "trans_errors": trans_err.tolist()}


def rotation_angle(R) -> np.ndarray:
    """Angle (radians, in [0, pi]) of rotation matrices (..., 3, 3): arctan2 of the skew part's
    norm and trace - 1 (both twice sin and cos), accurate near 0 where arccos of the trace is not."""
    R = np.asarray(R, dtype=np.float64)
    s = np.linalg.norm(np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                                 R[..., 1, 0] - R[..., 0, 1]], axis=-1), axis=-1)
    return np.arctan2(s, np.trace(R, axis1=-2, axis2=-1) - 1.0)


def relative_rotation_error(pred, ref) -> dict:
    """Rotation part of the relative pose error (Sturm et al. 2012, RPE at delta = 1) in degrees:
    per consecutive pair, the angle of inv(Q) @ P with Q = inv(ref_k) ref_{k+1} and
    P = inv(pred_k) pred_{k+1}. Frame-to-frame motion needs no alignment (neither world frame nor
    scale changes a relative rotation), so unlike the Sim(3)-aligned rotation APE it judges the
    network, not how well one similarity fits a back-and-forth clip.

    pred, ref: (N, 4, 4) camera-to-world poses of the same frames. Returns rpe_rot_mean,
    rpe_rot_median, rpe_rot_max (degrees; nan when N < 2), rpe_steps (N - 1) and
    rpe_rot_errors (per step, for pooling over sequences and block bootstraps)."""
    pred = _check_poses(pred, "pred")
    ref = _check_poses(ref, "ref")
    if pred.shape != ref.shape:
        raise ValueError(f"pred {pred.shape} and ref {ref.shape} differ in shape")
    if len(ref) < 2:                          # no step: nothing to compare (nan, as JSON null)
        return {"rpe_rot_mean": float("nan"), "rpe_rot_median": float("nan"),
                "rpe_rot_max": float("nan"), "rpe_steps": 0, "rpe_rot_errors": []}
    err = pair_rotation_errors(relative_pose(pred[:-1], pred[1:]), relative_pose(ref[:-1], ref[1:]))
    return {"rpe_rot_mean": float(err.mean()), "rpe_rot_median": float(np.median(err)),
            "rpe_rot_max": float(err.max()), "rpe_steps": int(len(err)), "rpe_rot_errors": err.tolist()}


def pair_rotation_errors(T_pred, T_ref) -> np.ndarray:
    """(K,) degrees: per pair, the angle of inv(R_ref) @ R_pred of relative poses (K, 4, 4) given
    in one convention (both T_j_i, or both T_i_j: the angle is the same either way). The
    per-step error of relative_rotation_error, for pairs that need not form a chain."""
    R_p, R_q = np.asarray(T_pred, dtype=np.float64)[:, :3, :3], np.asarray(T_ref, dtype=np.float64)[:, :3, :3]
    return np.degrees(rotation_angle(np.swapaxes(R_q, 1, 2) @ R_p))


def translation_direction_errors(T_pred, T_ref) -> np.ndarray:
    """(K,) degrees: per pair, the angle between the predicted and the true translation of
    relative poses (K, 4, 4) in one convention. Free of the unknown monocular scale, so it needs
    no alignment; nan where either translation is zero (no direction: the identity's)."""
    a, b = np.asarray(T_pred, dtype=np.float64)[:, :3, 3], np.asarray(T_ref, dtype=np.float64)[:, :3, 3]
    na, nb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
    # arctan2 of |a x b| and a . b: accurate for small and for near-opposite angles alike
    angle = np.degrees(np.arctan2(np.linalg.norm(np.cross(a, b), axis=1), np.sum(a * b, axis=1)))
    return np.where((na > 0) & (nb > 0), angle, np.nan)
