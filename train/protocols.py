"""Evaluation protocols of published work, one place each: how depth is aligned and which
numbers are reported, so that a score can be set beside a paper's (`endosim eval --protocol`).

Every protocol takes the predicted depth (N, H, W, any unit; > 0 where predicted) with the
reference depth (N, H, W, mm; 0 = no surface) and the predicted camera-to-world trajectory
(M, 4, 4, any scale and world frame) with the reference poses of the same frames (mm). Pixels
count where the reference is > 0 and the prediction finite and > 0. Each re-implements the
formulas of the file it cites (no code is copied); where endosim's data differ from the
original's (units, no-surface pixels), the comment says what was chosen.

- ``paper``       one least-squares scale per sequence, Sim(3) APE over groups of 150 frames
                  (train.metrics: depth_metrics, pose_ape). The default; its numbers are today's.
- ``monodepth2``  per-frame median scaling, reference masked and prediction clamped to
                  [1e-3, cap] (cap 150 mm); 5-frame ATE with one scale per snippet (Zhou et al.)
                  and the mean snippet rotation error of AF-SfMLearner.
- ``scale-shift`` per-frame least-squares scale and shift of the inverse depth (MiDaS), the
                  aligned inverse depth capped at 1 / cap; pose as ``paper``.
- ``simcol3d``    SimCol3D's challenge scripts: one scale per sequence fitted on per-frame mean
                  depths, mean L1 / median relative / RMSE per frame; one scale per sequence on
                  the relative translations, median ATE, RTE and rotation error.

Every protocol's pose also carries the relative rotation error of consecutive poses
(train.metrics.relative_rotation_error), which no alignment can hide.
"""

from __future__ import annotations

import numpy as np

from endosim import EndosimError
from endosim.rotations import relative_pose
from train.metrics import depth_metrics, pose_ape, relative_rotation_error, rotation_angle
from train.options import PROTOCOLS, SCALING_TO_PROTOCOL  # torch-free: the CLI's choices

__all__ = [
    "PROTOCOLS", "SCALING_TO_PROTOCOL", "CITES", "TABLE_KEYS", "HIGHER_IS_BETTER", "TITLES", "resolve",
    "compute_errors", "monodepth2_depth", "snippet_ate", "monodepth2_pose", "scale_and_shift", "scale_shift_depth",
    "simcol3d_depth", "simcol3d_pose", "score_depth", "score_pose",
]

# monodepth2 evaluate_depth.py, evaluate(): MIN_DEPTH = 1e-3, MAX_DEPTH = 80 (KITTI, metres).
# AF-SfMLearner evaluate_depth.py, evaluate() (SCARED, depth in mm): MIN_DEPTH = 1e-3,
# MAX_DEPTH = 150. endosim's depth is in mm, so the endoscopy values are taken.
MIN_DEPTH_MM = 1e-3
MAX_DEPTH_MM = 150.0
SNIPPET = 5             # evaluate_pose.py: track_length = 5
# eval_synthetic_depth.py, eval_depth(): |e| / (gt * 20 + 10e-5) with gt * 20 in cm -> 1e-3 mm.
SIMCOL_REL_EPS_MM = 1e-4 * 10.0

CITES = {
    "paper": "the paper, Sec. III-B/C (train/metrics.py: depth_metrics, pose_ape)",
    "monodepth2": "nianticlabs/monodepth2 evaluate_depth.py (evaluate, compute_errors) and "
                  "evaluate_pose.py (compute_ate, after SfMLearner); cap and rotation error from "
                  "ShuweiShao/AF-SfMLearner evaluate_depth.py (MAX_DEPTH = 150) and evaluate_pose.py "
                  "(compute_re)",
    "scale-shift": "MiDaS (Ranftl et al., TPAMI 2022) evaluation: compute_scale_and_shift on "
                   "disparity, disparity_cap = 1 / depth_cap (R. Ranftl's gist "
                   "a1c7a24ebb24ce0e2f2ace5bce917022, as used by DPT/ZoeDepth evaluations)",
    "simcol3d": "anitarau/simcol evaluation/eval_synthetic_depth.py (process_depths, eval_depth) and "
                "evaluation/eval_synthetic_pose.py (get_scale, compute_errors)",
}

# Columns of Tables I and II per protocol: (depth keys, pose keys, keys where higher is better).
MONO_DEPTH_KEYS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
TABLE_KEYS = {
    "paper": (("a1", "a2", "a3", "rel_mean", "rel_max", "rel_median"),
              ("rot_mean", "rot_max", "rot_median", "trans_mean", "trans_max", "trans_median", "rpe_rot_mean")),
    "monodepth2": (MONO_DEPTH_KEYS, ("ate5_mean", "ate5_std", "re5_mean", "re5_std", "rpe_rot_mean")),
    "scale-shift": (MONO_DEPTH_KEYS,
                    ("rot_mean", "rot_max", "rot_median", "trans_mean", "trans_max", "trans_median")),
    "simcol3d": (("l1", "rel_pct", "rmse"), ("ate_median", "rte_median", "rot_median_deg")),
}
HIGHER_IS_BETTER = {"a1", "a2", "a3"}
TITLES = {
    "paper": ("depth (scaled per sequence)",
              "pose (groups of 150 frames, Umeyama Sim(3); rotation ||R - I||_F, translation mm; "
              "rpe_rot_mean: frame-to-frame rotation error, degrees, no alignment)"),
    "monodepth2": ("depth (monodepth2: median scaling per frame, capped at 150 mm; rmse mm)",
                   "pose (5-frame snippets, one scale each, Zhou et al.; ATE mm, RE rad)"),
    "scale-shift": ("depth (scale and shift of inverse depth per frame, MiDaS; rmse mm)",
                    "pose (groups of 150 frames, Umeyama Sim(3); rotation ||R - I||_F, translation mm; "
              "rpe_rot_mean: frame-to-frame rotation error, degrees, no alignment)"),
    "simcol3d": ("depth (SimCol3D: one scale per sequence; L1 and RMSE mm, median relative %)",
                 "pose (SimCol3D: one scale per sequence; median ATE and RTE mm, rotation degrees)"),
}


def resolve(protocol: str | None, scaling: str | None) -> str:
    """The protocol meant by --protocol and/or its alias --scaling (default `paper`)."""
    if scaling is not None:
        if scaling not in SCALING_TO_PROTOCOL:
            raise EndosimError(f"--scaling must be one of {', '.join(SCALING_TO_PROTOCOL)}, got '{scaling}'")
        mapped = SCALING_TO_PROTOCOL[scaling]
        if protocol is not None and protocol != mapped:
            raise EndosimError(f"--scaling {scaling} means --protocol {mapped}, not --protocol {protocol}; "
                               "give one of them")
        protocol = mapped
    protocol = protocol or "paper"
    if protocol not in PROTOCOLS:
        raise EndosimError(f"unknown protocol '{protocol}' (choose from {', '.join(PROTOCOLS)})")
    return protocol


def _valid(pred: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return (ref > 0) & np.isfinite(pred) & (pred > 0)


def _frames(pred, ref):
    pred = np.asarray(pred, dtype=np.float64)
    ref = np.asarray(ref, dtype=np.float64)
    if pred.shape != ref.shape or pred.ndim != 3:
        raise ValueError(f"pred {pred.shape} and ref {ref.shape} must both be (N, H, W)")
    valid = _valid(pred, ref)
    if not valid.any():
        raise ValueError("no valid pixel (reference depth > 0 and positive prediction)")
    return pred, ref, valid


def compute_errors(gt: np.ndarray, pred: np.ndarray) -> dict:
    """The seven depth errors of monodepth2 evaluate_depth.py compute_errors (Eigen et al.) over
    one frame's pixels: abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3."""
    ratio = np.maximum(gt / pred, pred / gt)
    return {"abs_rel": float(np.mean(np.abs(gt - pred) / gt)),
            "sq_rel": float(np.mean((gt - pred) ** 2 / gt)),
            "rmse": float(np.sqrt(np.mean((gt - pred) ** 2))),
            "rmse_log": float(np.sqrt(np.mean((np.log(gt) - np.log(pred)) ** 2))),
            "a1": float(np.mean(ratio < 1.25)), "a2": float(np.mean(ratio < 1.25 ** 2)),
            "a3": float(np.mean(ratio < 1.25 ** 3))}


def _mean_over_frames(per_frame: list[dict]) -> dict:
    """monodepth2 averages each error over frames (np.array(errors).mean(0)), not over pixels."""
    return {k: float(np.mean([e[k] for e in per_frame])) for k in MONO_DEPTH_KEYS}


# ---- monodepth2 -----------------------------------------------------------------------------

def monodepth2_depth(pred, ref, cap_mm: float = MAX_DEPTH_MM) -> dict:
    """monodepth2 evaluate_depth.py evaluate() (mono): per frame, reference pixels inside
    (MIN_DEPTH, cap) are kept, the prediction is scaled by median(ref) / median(pred) over them
    and clamped to [MIN_DEPTH, cap]; compute_errors per frame, averaged over frames. scale is
    the median of the ratios, scale_std their spread std(ratios / median) as the script prints.
    A frame without a kept pixel is skipped (counted in frames_skipped)."""
    pred, ref, valid = _frames(pred, ref)
    errors, ratios = [], []
    for p, r, v in zip(pred, ref, valid):
        keep = v & (r > MIN_DEPTH_MM) & (r < cap_mm)
        if not keep.any():
            continue
        g, d = r[keep], p[keep]
        ratio = np.median(g) / np.median(d)
        ratios.append(ratio)
        errors.append(compute_errors(g, np.clip(d * ratio, MIN_DEPTH_MM, cap_mm)))
    if not errors:
        raise ValueError(f"no reference pixel inside ({MIN_DEPTH_MM}, {cap_mm}) mm")
    ratios = np.array(ratios)
    med = float(np.median(ratios))
    return {**_mean_over_frames(errors), "scale": med, "scale_std": float(np.std(ratios / med)),
            "cap_mm": cap_mm, "frames_skipped": len(pred) - len(errors)}


def snippet_ate(gt_xyz: np.ndarray, pred_xyz: np.ndarray) -> float:
    """SfMLearner's compute_ate (as in monodepth2 evaluate_pose.py): move the prediction so the
    first positions coincide, scale it by the least-squares factor sum(g p) / sum(p p), and
    return sqrt(sum ||s p - g||^2) / n. Note: divided by n outside the root, as the original
    (not an RMSE). A snippet predicted without motion (sum p p = 0) gets scale 0."""
    p = pred_xyz + (gt_xyz[0] - pred_xyz[0])
    den = float(np.sum(p * p))
    s = float(np.sum(gt_xyz * p)) / den if den > 0 else 0.0
    return float(np.sqrt(np.sum((s * p - gt_xyz) ** 2)) / len(gt_xyz))


def monodepth2_pose(pred, ref, snippet: int = SNIPPET) -> dict:
    """monodepth2 evaluate_pose.py evaluate(): a snippet starts at every pose i = 0 .. M-2 and
    holds poses i .. i + snippet - 1 (shorter at the end, as the original's slices are), each
    expressed in its first camera (inv(P_i) P_k: the snippet's first frame is the origin). ATE
    per snippet as snippet_ate; RE per snippet as AF-SfMLearner evaluate_pose.py compute_re:
    the mean over the snippet's poses of the angle of R_gt R_pred^-1 (radians, arctan2 of sine
    and cosine as there; the first pose counted with its 0). Reports mean and std (numpy's, ddof 0) over snippets."""
    pred = np.asarray(pred, dtype=np.float64)
    ref = np.asarray(ref, dtype=np.float64)
    if pred.shape != ref.shape or len(ref) < 2:
        raise ValueError(f"pred {pred.shape} and ref {ref.shape} must be the same (M >= 2, 4, 4)")
    ates, res = [], []
    for i in range(len(ref) - 1):
        sl = slice(i, min(i + snippet, len(ref)))
        g = relative_pose(ref[i], ref[sl])
        p = relative_pose(pred[i], pred[sl])
        ates.append(snippet_ate(g[:, :3, 3], p[:, :3, 3]))
        res.append(float(np.mean(rotation_angle(g[:, :3, :3] @ np.swapaxes(p[:, :3, :3], 1, 2)))))
    return {"ate5_mean": float(np.mean(ates)), "ate5_std": float(np.std(ates)),
            "re5_mean": float(np.mean(res)), "re5_std": float(np.std(res)), "snippets": len(ates),
            "snippet": snippet}


# ---- scale and shift (MiDaS) ----------------------------------------------------------------

def scale_and_shift(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(s, t) minimising sum (s x + t - y)^2: the 2 x 2 normal equations of MiDaS's
    compute_scale_and_shift. A singular system (x constant) gives s = 0, t = mean(y)."""
    a00, a01, a11 = float(np.sum(x * x)), float(np.sum(x)), float(len(x))
    b0, b1 = float(np.sum(x * y)), float(np.sum(y))
    det = a00 * a11 - a01 * a01
    if det <= 0:
        return 0.0, b1 / a11
    return (a11 * b0 - a01 * b1) / det, (-a01 * b0 + a00 * b1) / det


def scale_shift_depth(pred, ref, cap_mm: float = MAX_DEPTH_MM) -> dict:
    """Per frame: the prediction's inverse depth 1 / pred is fitted to the reference's 1 / ref
    by scale and shift (least squares over valid pixels), the aligned inverse depth is raised
    to at least 1 / cap (MiDaS's disparity_cap, so no depth is beyond the cap or negative), and
    its inverse is scored with compute_errors; averaged over frames. scale and shift: medians
    over frames of the fitted s and t (inverse-depth units)."""
    pred, ref, valid = _frames(pred, ref)
    errors, scales, shifts = [], [], []
    for p, r, v in zip(pred, ref, valid):
        if not v.any():
            continue
        s, t = scale_and_shift(1.0 / p[v], 1.0 / r[v])
        aligned = np.maximum(s / p[v] + t, 1.0 / cap_mm)
        errors.append(compute_errors(r[v], 1.0 / aligned))
        scales.append(s)
        shifts.append(t)
    return {**_mean_over_frames(errors), "scale": float(np.median(scales)),
            "shift": float(np.median(shifts)), "cap_mm": cap_mm}


# ---- SimCol3D -------------------------------------------------------------------------------

def simcol3d_depth(pred, ref) -> dict:
    """eval_synthetic_depth.py process_depths(): one scale per sequence, least squares on the
    per-frame MEAN depths, s = sum(m_p m_g) / sum(m_p m_p); then per frame (eval_depth) the mean
    |s p - g| (l1), the median of |s p - g| / (g + eps) in % (rel_pct) and sqrt(mean (s p - g)^2)
    (rmse), each averaged over frames. In mm (the original prints cm, x 10 here). SimCol3D's
    reference has no empty pixel; here the means and errors are over valid pixels. Its clip of
    the prediction to [0, 20 cm] applies to its submission unit and is not reproduced."""
    pred, ref, valid = _frames(pred, ref)
    frames = [k for k in range(len(pred)) if valid[k].any()]
    m_p = np.array([pred[k][valid[k]].mean() for k in frames])
    m_g = np.array([ref[k][valid[k]].mean() for k in frames])
    s = float(np.sum(m_p * m_g) / np.sum(m_p * m_p))
    l1, rel, rmse = [], [], []
    for k in frames:
        e = s * pred[k][valid[k]] - ref[k][valid[k]]
        l1.append(np.mean(np.abs(e)))
        rel.append(np.median(np.abs(e) / (ref[k][valid[k]] + SIMCOL_REL_EPS_MM)) * 100.0)
        rmse.append(np.sqrt(np.mean(e ** 2)))
    return {"l1": float(np.mean(l1)), "rel_pct": float(np.mean(rel)), "rmse": float(np.mean(rmse)),
            "scale": s}


def simcol3d_pose(pred, ref) -> dict:
    """eval_synthetic_pose.py process_poses() and compute_errors(delta = 1): relative poses
    Q_k = inv(G_k) G_{k+1} (reference) and P_k (prediction); one scale per sequence,
    get_scale: s = sum(t_Q t_P) / sum(t_P t_P); both trajectories chained from the identity (the
    first frame is the origin) with the prediction's translations times s; ATE = median over
    frames of ||position error||, RTE = median over steps of ||trans(inv(Q) P)||, rotation =
    median over steps of the angle of inv(Q) P, degrees. mm (the original's unit is cm)."""
    pred = np.asarray(pred, dtype=np.float64)
    ref = np.asarray(ref, dtype=np.float64)
    if pred.shape != ref.shape or len(ref) < 2:
        raise ValueError(f"pred {pred.shape} and ref {ref.shape} must be the same (M >= 2, 4, 4)")
    Q = relative_pose(ref[:-1], ref[1:])
    P = relative_pose(pred[:-1], pred[1:])
    den = float(np.sum(P[:, :3, 3] ** 2))
    s = float(np.sum(Q[:, :3, 3] * P[:, :3, 3]) / den) if den > 0 else 0.0
    G = relative_pose(ref[0], ref)                     # = the chained relative poses
    H = relative_pose(pred[0], pred)
    H[:, :3, 3] *= s                                   # scaling every step scales every position
    ate = np.linalg.norm(G[:, :3, 3] - H[:, :3, 3], axis=1)
    P[:, :3, 3] *= s
    E = relative_pose(Q, P)
    rte = np.linalg.norm(E[:, :3, 3], axis=1)
    rot = np.degrees(rotation_angle(E[:, :3, :3]))    # the original's arccos((tr - 1) / 2)
    return {"ate_median": float(np.median(ate)), "rte_median": float(np.median(rte)),
            "rot_median_deg": float(np.median(rot)), "scale": s}


# ---- dispatch -------------------------------------------------------------------------------

def score_depth(protocol: str, pred, ref) -> dict:
    """The protocol's depth metrics of one sequence (paper: depth_metrics, scaled per sequence)."""
    if protocol == "paper":
        return depth_metrics(pred, ref, "sequence")
    if protocol == "monodepth2":
        return monodepth2_depth(pred, ref)
    if protocol == "scale-shift":
        return scale_shift_depth(pred, ref)
    if protocol == "simcol3d":
        return simcol3d_depth(pred, ref)
    raise ValueError(f"unknown protocol '{protocol}'")


def score_pose(protocol: str, pred, ref, group: int) -> dict:
    """The protocol's pose metrics of one trajectory, plus the relative rotation error."""
    if protocol in ("paper", "scale-shift"):
        out = pose_ape(pred, ref, group=group)
    elif protocol == "monodepth2":
        out = monodepth2_pose(pred, ref)
    elif protocol == "simcol3d":
        out = simcol3d_pose(pred, ref)
    else:
        raise ValueError(f"unknown protocol '{protocol}'")
    return {**out, **relative_rotation_error(pred, ref)}
