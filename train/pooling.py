"""Metrics of a multi-sequence test set pooled over its pixels and frames, as the paper pools,
from the per-sequence entries evaluate() writes (not the mean of per-sequence metrics, which
gets max and median wrong and weighs a short sequence like a long one).

Depth: a1-a3 and rel_mean exact (from the per-group counts); rel_max exact (the max);
rel_median exact for one sequence, else read from the summed log-spaced histogram of relative
errors (train.metrics.REL_EDGES: within a factor 1.047, interpolated inside the bin).
Pose: every statistic exact from the per-frame errors; `tracked` (VO) weighted by steps.
Pose diagnostics: the mean over sequences of each value (nan-aware).
Blocks for the bootstrap: the 150-frame groups of every sequence, in order.
"""

from __future__ import annotations

import math

import numpy as np

from endosim import EndosimError
from train.diagnostics import flatten
from train.metrics import pooled_rel_median

__all__ = [
    "POSE_BLOCK_KEYS", "pooled_depth", "pooled_pose", "pooled_diagnostics", "pooled_field_angle", "pool", "has_blocks",
    "blocks",
]

DEPTH_BLOCK_KEYS = ("a1", "a2", "a3")
POSE_BLOCK_KEYS = ("rot_mean", "trans_mean", "rpe_rot_mean")


def pooled_depth(entries: list[dict]) -> dict:
    """a1 a2 a3 rel_mean rel_max rel_median over every valid pixel of the entries."""
    groups = [g for e in entries for g in e["depth_groups"]]
    valid = sum(g["valid"] for g in groups)
    if valid == 0:
        raise EndosimError("no valid depth pixel to pool")
    out = {f"a{k}": sum(g[f"a{k}"] for g in groups) / valid for k in (1, 2, 3)}
    out["rel_mean"] = sum(g["rel_sum"] for g in groups) / valid
    out["rel_max"] = max(g["rel_max"] for g in groups if g["rel_max"] is not None)
    if len(entries) == 1:
        out["rel_median"] = entries[0]["depth"]["rel_median"]
    else:
        out["rel_median"] = pooled_rel_median(np.sum([g["rel_hist"] for g in groups], axis=0))
    return out


def pooled_pose(entries: list[dict]) -> dict:
    """rot_* and trans_* (mean, max, median) over every frame of the entries, rpe_rot_* over
    every step where every entry has its per-step errors, plus frames and, where every entry has
    one, tracked (weighted by steps)."""
    poses = [e["pose"] for e in entries]
    out = {}
    for q in ("rot", "trans"):
        err = np.concatenate([p[f"{q}_errors"] for p in poses])
        out.update({f"{q}_mean": float(err.mean()), f"{q}_max": float(err.max()),
                    f"{q}_median": float(np.median(err))})
    if has_blocks(entries, "rpe_rot_mean"):     # evaluations before them have no per-step errors
        err = np.concatenate([p["rpe_rot_errors"] for p in poses])
        out.update({"rpe_rot_mean": float(err.mean()) if len(err) else float("nan"),
                    "rpe_rot_median": float(np.median(err)) if len(err) else float("nan"),
                    "rpe_rot_max": float(err.max()) if len(err) else float("nan")})
    out["frames"] = sum(p["frames"] for p in poses)
    if all("tracked" in p for p in poses):
        steps = [max(p["frames"] - 1, 0) for p in poses]
        out["tracked"] = sum(p["tracked"] * s for p, s in zip(poses, steps)) / max(sum(steps), 1)
    return out


def pooled_diagnostics(entries: list[dict]) -> dict:
    """Flat pose diagnostics (train.diagnostics.flatten), each the mean over the entries that
    have a value (nan where none has)."""
    flats = [flatten(e["pose_diagnostics"]) for e in entries]
    keys = [k for k, v in flats[0].items() if isinstance(v, (int, float)) or v is None]
    return {k: _nanmean([f.get(k) for f in flats]) for k in keys}


def _nanmean(values) -> float:
    xs = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    return sum(xs) / len(xs) if xs else float("nan")


def pooled_field_angle(entries: list[dict]) -> dict:
    """train.field_angle.flat's keys, each region pooled over its pixels in every entry's
    `field_angle` (as pooled_depth pools the whole frame); NaN for a region no entry has."""
    from train.field_angle import METRIC_KEYS, REGIONS
    splits = [e["field_angle"] for e in entries]
    angles = {s["half_fov_deg"] for s in splits}
    if len(angles) > 1:
        raise EndosimError(f"cannot pool field-angle splits at different angles {sorted(angles)}")
    out = {"half_fov_deg": angles.pop()}
    for r in REGIONS:
        parts = [{"depth_groups": s[r]["depth_groups"], "depth": s[r]} for s in splits if s[r]["pixels"]]
        out[f"{r}_pixels"] = sum(s[r]["pixels"] for s in splits)
        pooled = pooled_depth(parts) if parts else {}
        out.update({f"{r}_{k}": pooled.get(k, float("nan")) for k in METRIC_KEYS})
    return out


def pool(entries: list[dict]) -> dict:
    """{"depth", "pose", "pose_diagnostics", "field_angle"}: each kind that every entry has, pooled."""
    out = {}
    if all("depth_groups" in e for e in entries):
        out["depth"] = pooled_depth(entries)
    if all("rot_errors" in e.get("pose", {}) for e in entries):
        out["pose"] = pooled_pose(entries)
    if all("pose_diagnostics" in e for e in entries):
        out["pose_diagnostics"] = pooled_diagnostics(entries)
    if all("field_angle" in e for e in entries):
        out["field_angle"] = pooled_field_angle(entries)
    return out


def has_blocks(entries: list[dict], metric: str) -> bool:
    """Whether every entry carries what blocks() needs for metric (an evaluation without the
    per-step rotation errors has no rpe_rot_mean blocks)."""
    if metric in DEPTH_BLOCK_KEYS:
        return all("depth_groups" in e for e in entries)
    key = metric.replace("_mean", "_errors")
    return all(key in e.get("pose", {}) for e in entries)


def _poses_per_step(pose: dict) -> int:
    """How many of the evaluated poses one frame-to-frame step spans: 1 when the trajectory was
    evaluated at the step's stride (the networks, the baselines), the stride when it was
    evaluated at every frame and the steps taken between every stride-th pose (VO)."""
    if pose["frames"] == pose["rpe_steps"] + 1:
        return 1
    stride = pose.get("rpe_stride")
    if not stride or -(-pose["frames"] // stride) != pose["rpe_steps"] + 1:
        raise EndosimError(f"{pose['rpe_steps']} frame-to-frame steps over {pose['frames']} poses at stride "
                           f"{stride}: which poses they join is not known")
    return int(stride)


def blocks(entries: list[dict], metric: str) -> tuple[np.ndarray, np.ndarray]:
    """(num, den) (B,) per 150-frame group of the entries, the metric pooled over any set of
    groups being sum(num) / sum(den): a1-a3 (pixels within 1.25^k, valid pixels), rot_mean and
    trans_mean (summed per-frame error, frames), rpe_rot_mean (summed per-step error, steps; a
    step belongs to the group of its first frame, also when the steps join every stride-th of
    the evaluated poses)."""
    if metric in DEPTH_BLOCK_KEYS:
        groups = [g for e in entries for g in e["depth_groups"]]
        return (np.array([g[metric] for g in groups], dtype=float),
                np.array([g["valid"] for g in groups], dtype=float))
    if metric in POSE_BLOCK_KEYS:
        num, den = [], []
        for e in entries:
            key = metric.replace("_mean", "_errors")
            if key not in e["pose"]:
                raise EndosimError(f"no {key} in this evaluation (it predates them): evaluate again")
            err = np.asarray(e["pose"][key])
            edges = np.cumsum([0] + e["pose"]["group_sizes"])          # in evaluated poses
            if metric == "rpe_rot_mean":
                edges = -(-edges // _poses_per_step(e["pose"]))          # the first step starting in each group
            edges = np.minimum(edges, len(err))
            num += [err[a:b].sum() for a, b in zip(edges[:-1], edges[1:])]
            den += list(np.diff(edges))
        return np.array(num, dtype=float), np.array(den, dtype=float)
    raise EndosimError(f"no block counts for metric '{metric}' (one of "
                       f"{', '.join(DEPTH_BLOCK_KEYS + POSE_BLOCK_KEYS)})")
