"""How good a structure-from-motion reference is: REF (``endosim sfm``, or any sequence whose
meta.json names ``source.frames``, the input frame of each of its frames) scored against the
truth of the sequence it was made from. ``score`` returns the numbers, ``write_report`` writes
REF/sfm_report.json, .md and .png. Every metric is the project's own (train/metrics.py):

- **registration**: REF's frames over the input's, and why each missing one is missing;
- **ATE**: camera-centre error after one Sim(3) (Umeyama) of REF's centres onto the true ones,
  RMS, median and max in mm, beside the true path length; ``sim3_scale`` is the fitted
  true-per-REF scale (1 for a reference already in mm and exact);
- **RPE** per stride (1 and the training stride): over pairs of REF frames that many input frames
  apart, the rotation error of their relative pose (``pair_rotation_errors``, degrees) and the
  error of its translation, REF's scaled by ``sim3_scale``, in mm;
- **scale drift**: REF's local scale over windows of ``DRIFT_WINDOW`` registered frames (the
  Sim(3) scale of each window, as REF length per true length, over the whole sequence's), and the
  least-squares slope of its log against the input frame, as a change per 100 frames;
- **depth**: per frame, over the pixels where both REF and the truth have depth, AbsRel and a1
  (``depth_metrics`` with a given scale: a metric REF as written, a relative one times
  ``sim3_scale``, so one factor serves poses and depth); completeness, the fraction of true-depth
  pixels where REF has depth.
"""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import numpy as np

from endosim import EndosimError, format as fmt
from endosim.atomic import atomic_path, atomic_write_bytes, json_default
from endosim.rotations import relative_pose
from train.metrics import depth_metrics, pair_rotation_errors, umeyama

__all__ = [
    "REPORT_JSON", "REPORT_MD", "REPORT_PNG", "source_frames", "ate", "rpe", "scale_drift", "depth_scores", "score",
    "summary_line", "markdown", "figure", "write_report", "remove_report", "reason_runs", "reason_lines",
]

REPORT_JSON, REPORT_MD, REPORT_PNG = "sfm_report.json", "sfm_report.md", "sfm_report.png"
DRIFT_WINDOW = 10       # registered frames per local-scale window (half of it between window starts)
A1_RATIO = 1.25


def source_frames(ref: fmt.Sequence) -> list[int]:
    """The input frame of each of REF's frames (meta.json ``source.frames``)."""
    source = ref.meta.get("source", {})
    frames = source.get("frames") if isinstance(source, dict) else None
    if not isinstance(frames, list) or len(frames) != len(ref) or any(not isinstance(i, int) for i in frames):
        raise EndosimError(f"{ref.path}: meta.json has no source.frames naming the input frame of each of its "
                           f"{len(ref)} frames, so it cannot be scored against its input")
    if sorted(set(frames)) != frames:
        raise EndosimError(f"{ref.path}: source.frames must increase strictly")
    return frames


def ate(ref_centres: np.ndarray, true_centres: np.ndarray) -> tuple[dict, np.ndarray, float]:
    s, R, t = umeyama(ref_centres, true_centres, degenerate="minimal")
    err = np.linalg.norm(s * ref_centres @ R.T + t - true_centres, axis=1)
    path = float(np.sum(np.linalg.norm(np.diff(true_centres, axis=0), axis=1)))
    return ({"rmse_mm": float(np.sqrt(np.mean(err ** 2))), "median_mm": float(np.median(err)),
             "max_mm": float(err.max()), "true_path_mm": path, "sim3_scale": float(s)}, err, float(s))


def rpe(ref_poses: np.ndarray, true_poses: np.ndarray, frames: list[int], stride: int, scale: float) -> dict:
    """Pairs (a, b) of REF frames with frames[b] - frames[a] == stride."""
    where = {f: k for k, f in enumerate(frames)}
    pairs = [(k, where[f + stride]) for k, f in enumerate(frames) if f + stride in where]
    if not pairs:
        return {"stride": stride, "pairs": 0, "rot_mean_deg": None, "trans_mean_mm": None}
    a, b = np.array(pairs).T
    T_ref = relative_pose(ref_poses[a], ref_poses[b])
    T_true = relative_pose(true_poses[a], true_poses[b])
    rot = pair_rotation_errors(T_ref, T_true)
    trans = np.linalg.norm(scale * T_ref[:, :3, 3] - T_true[:, :3, 3], axis=1)
    step = np.linalg.norm(T_true[:, :3, 3], axis=1)
    return {"stride": stride, "pairs": len(pairs), "rot_mean_deg": float(rot.mean()),
            "rot_median_deg": float(np.median(rot)), "trans_mean_mm": float(trans.mean()),
            "trans_median_mm": float(np.median(trans)), "true_step_mean_mm": float(step.mean())}


def scale_drift(ref_centres: np.ndarray, true_centres: np.ndarray, frames: list[int], scale: float) -> dict:
    """Local REF-per-true scale of windows of DRIFT_WINDOW registered frames, over the global one."""
    n, w = len(frames), min(DRIFT_WINDOW, len(frames))
    starts = sorted(set(range(0, max(n - w, 0) + 1, max(w // 2, 1))) | {max(n - w, 0)})
    centre, local = [], []
    for a in starts:
        s, _, _ = umeyama(ref_centres[a:a + w], true_centres[a:a + w], degenerate="minimal")
        if s > 0:
            centre.append(float(np.mean(frames[a:a + w])))
            local.append(float(scale / s))               # REF length per true length, over the global
    out = {"window_frames": w, "window_centres": centre, "local_scale": local}
    if len(local) >= 2:
        slope = np.polyfit(centre, np.log(local), 1)[0]
        out.update(per_100_frames=float(np.expm1(100 * slope)), max_over_min=float(max(local) / min(local)))
    else:
        out.update(per_100_frames=None, max_over_min=None)
    return out


def depth_scores(ref: fmt.Sequence, truth: fmt.Sequence, frames: list[int], scale: float) -> dict:
    if ref.depth_kind != truth.depth_kind:
        raise EndosimError(f"{ref.path}: depth_kind {ref.depth_kind!r} differs from {truth.path}'s "
                           f"{truth.depth_kind!r}; they cannot be compared pixel by pixel")
    per = []
    for k, i in enumerate(frames):
        d_ref, d_true = ref.depth(k).astype(np.float64), truth.depth(i).astype(np.float64)
        both = (d_ref > 0) & (d_true > 0)
        row = {"frame": i, "completeness": float(both.sum() / max((d_true > 0).sum(), 1)), "pixels": int(both.sum())}
        if both.any():
            m = depth_metrics(d_ref[None], d_true[None], scaling="sequence", scale=scale)
            row.update(abs_rel=m["rel_mean"], a1=m["a1"])
        else:
            row.update(abs_rel=None, a1=None)
        per.append(row)
    scored = [r for r in per if r["pixels"]]
    weights = np.array([r["pixels"] for r in scored], dtype=np.float64)

    def pooled(key):
        return float(np.average([r[key] for r in scored], weights=weights)) if scored else None
    return {"scale_applied": scale, "abs_rel": pooled("abs_rel"), "a1": pooled("a1"),
            "completeness": float(np.mean([r["completeness"] for r in per])), "per_frame": per}


def score(ref_path, truth_path, stride: int) -> dict:
    ref, truth = fmt.read_sequence(ref_path), fmt.read_sequence(truth_path)
    frames = source_frames(ref)
    if frames and frames[-1] >= len(truth):
        raise EndosimError(f"{ref.path}: source.frames reaches frame {frames[-1]}, but {truth.path} has {len(truth)}")
    unregistered = ref.meta["source"].get("unregistered", {})
    out = {"reference": str(ref.path), "truth": str(truth.path),
           "registration": {"registered": len(frames), "frames": len(truth), "rate": len(frames) / len(truth),
                            "unregistered": unregistered},
           "depth_unit": ref.depth_unit, "frames": frames}
    scale = 1.0
    if truth.has_poses and len(frames) >= 2:
        centres, true_centres = ref.poses[:, :3, 3], truth.poses[frames, :3, 3]
        out["ate"], err, scale = ate(centres, true_centres)
        out["ate"]["per_frame_mm"] = err.tolist()
        out["rpe"] = [rpe(ref.poses, truth.poses[frames], frames, s, scale) for s in sorted({1, stride})]
        out["scale_drift"] = scale_drift(centres, true_centres, frames, scale)
    depth_scale = 1.0 if ref.depth_unit == fmt.DEPTH_UNIT_MM else scale
    if truth.has_depth and ref.has_depth:
        out["depth"] = depth_scores(ref, truth, frames, depth_scale)
    out["summary"] = summary_line(out)
    return out


def summary_line(r: dict) -> str:
    g = r["registration"]
    parts = [f"{g['registered']}/{g['frames']} registered"]
    if "ate" in r:
        parts.append(f"ATE {r['ate']['rmse_mm']:.3f} mm RMS over {r['ate']['true_path_mm']:.1f} mm")
        for p in r["rpe"]:
            if p["pairs"]:
                parts.append(f"RPE@{p['stride']} {p['rot_mean_deg']:.3f} deg {p['trans_mean_mm']:.3f} mm")
        d = r["scale_drift"]["per_100_frames"]
        if d is not None:
            parts.append(f"scale drift {100 * d:+.1f} %/100 frames")
    if r.get("depth") and r["depth"]["abs_rel"] is not None:
        d = r["depth"]
        parts.append(f"depth AbsRel {d['abs_rel']:.4f} a1 {d['a1']:.3f} completeness {100 * d['completeness']:.2f} %")
    return ", ".join(parts)


def reason_runs(reasons: dict) -> list[tuple[int, int, str]]:
    """Frames left out as (first, last, reason): runs of consecutive frames with one reason, in frame
    order (keys may be ints or meta.json's strings)."""
    runs: list[tuple[int, int, str]] = []
    for i, why in sorted((int(k), v) for k, v in reasons.items()):
        if runs and runs[-1][1] == i - 1 and runs[-1][2] == why:
            runs[-1] = (runs[-1][0], i, why)
        else:
            runs.append((i, i, why))
    return runs


def reason_lines(reasons: dict) -> list[str]:
    """One line per run of reason_runs: `frame 7: why` or `frames 93-147 (55): why`."""
    return [f"frame {a}: {why}" if a == b else f"frames {a}-{b} ({b - a + 1}): {why}"
            for a, b, why in reason_runs(reasons)]


def markdown(r: dict) -> str:
    g = r["registration"]
    lines = ["# SfM reference scored against the truth", "",
             f"Reference `{r['reference']}`, truth `{r['truth']}`; depth unit {r['depth_unit']}.", "",
             f"- registration: {g['registered']} of {g['frames']} frames ({100 * g['rate']:.1f} %)"]
    lines += [f"  - {line}" for line in reason_lines(g["unregistered"])]
    if "ate" in r:
        a = r["ate"]
        lines.append(f"- camera-centre ATE after Sim(3): RMS {a['rmse_mm']:.4f} mm, median {a['median_mm']:.4f}, "
                     f"max {a['max_mm']:.4f} over a {a['true_path_mm']:.2f} mm path; "
                     f"Sim(3) scale {a['sim3_scale']:.5f}")
        for p in r["rpe"]:
            if p["pairs"]:
                lines.append(f"- RPE at stride {p['stride']} ({p['pairs']} pairs, "
                             f"true step {p['true_step_mean_mm']:.3f} mm): rotation {p['rot_mean_deg']:.4f} deg mean, "
                             f"translation {p['trans_mean_mm']:.4f} mm mean")
            else:
                lines.append(f"- RPE at stride {p['stride']}: no pair of registered frames that far apart")
        d = r["scale_drift"]
        if d["per_100_frames"] is not None:
            lines.append(f"- scale drift: {100 * d['per_100_frames']:+.2f} % per 100 frames "
                         f"(local scale over windows of {d['window_frames']} frames, max/min {d['max_over_min']:.4f})")
    if r.get("depth"):
        d = r["depth"]
        if d["abs_rel"] is None:
            lines.append("- depth: no pixel where both the reference and the truth have depth")
        else:
            lines.append(f"- depth (pixels where both have it, scale {d['scale_applied']:.5g}): "
                         f"AbsRel {d['abs_rel']:.4f}, a1 {d['a1']:.4f}; "
                         f"completeness {100 * d['completeness']:.3f} % of true-depth pixels")
    lines += ["", f"![errors along the sequence]({REPORT_PNG})", ""]
    return "\n".join(lines)


def figure(r: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    panels = [k for k in ("ate", "scale_drift", "depth") if r.get(k)]
    fig, axes = plt.subplots(len(panels), 1, figsize=(7, 2.2 * len(panels)), sharex=True, squeeze=False)
    for ax, key in zip(axes[:, 0], panels):
        if key == "ate":
            ax.plot(r["frames"], r["ate"]["per_frame_mm"], ".-", ms=3)
            ax.set_ylabel("centre error\n(mm)")
        elif key == "scale_drift":
            ax.plot(r["scale_drift"]["window_centres"], r["scale_drift"]["local_scale"], "o-", ms=3)
            ax.axhline(1.0, color="0.6", lw=0.8)
            ax.set_ylabel("local scale\n(ref / true)")
        else:
            per = [row for row in r["depth"]["per_frame"] if row["abs_rel"] is not None]
            ax.plot([row["frame"] for row in per], [row["abs_rel"] for row in per], ".-", ms=3, label="AbsRel")
            ax.plot([row["frame"] for row in r["depth"]["per_frame"]],
                    [row["completeness"] for row in r["depth"]["per_frame"]], ".-", ms=3, label="completeness")
            ax.set_ylabel("depth")
            ax.legend(fontsize=7)
    axes[-1, 0].set_xlabel("input frame")
    fig.suptitle(textwrap.fill(r["summary"], 120), fontsize=7)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def write_report(ref_path, truth_path, stride: int) -> dict:
    """Score REF against its input's truth and write sfm_report.json, .md and .png into REF."""
    r = score(ref_path, truth_path, stride)
    out = Path(ref_path)
    atomic_write_bytes(out / REPORT_JSON, json.dumps(r, indent=1, default=json_default).encode("utf-8"))
    atomic_write_bytes(out / REPORT_MD, markdown(r).encode("utf-8"))
    figure(r, out / REPORT_PNG)
    return r


def remove_report(ref_path) -> None:
    """A report left by an earlier run whose input had truth (this one's has none)."""
    for name in (REPORT_JSON, REPORT_MD, REPORT_PNG):
        (Path(ref_path) / name).unlink(missing_ok=True)
