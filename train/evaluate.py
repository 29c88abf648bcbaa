"""Score a checkpoint the way the paper does (Sec. III-B/C) and draw its figures.

evaluate(ckpt, [seq, ...], out) writes out/metrics.json, out/metrics.md (Tables I and II
layout), out/depth_<seq>.png (input | reference | prediction | error, like Fig. 4),
out/trajectory_<seq>.png (one 150-frame group, like Fig. 6) and out/cloud_<seq>_{pred,ref}.ply
(one frame as a coloured point cloud, like Fig. 5), and measures the inference rate. Per
sequence metrics.json also holds what pooling over sequences and the block bootstrap need
(depth_groups, the pose's per-frame errors) and the pose_diagnostics (train.diagnostics).
evaluate_vo(...) scores the classical visual-odometry baseline the same way.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import torch

from endosim import EndosimError
from endosim import format as fmt
from endosim.atomic import atomic_path, atomic_write_bytes
from endosim import lens as lenses
from train.baselines import IDENTITY_NAME, MEAN_MOTION_NAME
from train.cells import cell_text, mean_std
from train.data import load_image, require_references, resize_intrinsics, sequence_folders
from train.diagnostics import flatten, pose_diagnostics
from train.field_angle import DEFAULT_HALF_FOV_DEG, field_angle_markdown, ray_angles, split_by_field_angle
from train.geometry import pose_vec_to_mat
from train.inference import load_checkpoint, predict_depths
from train.metrics import depth_groups, depth_metrics, pose_ape, relative_rotation_error
from train.networks import normalise_input
from train.pooling import has_blocks
from train.protocols import CITES, HIGHER_IS_BETTER, TABLE_KEYS, TITLES, resolve, score_depth, score_pose

DEPTH_KEYS, POSE_KEYS = TABLE_KEYS["paper"]
VO_NAME = "VO (OpenCV)"
# Rows that learn nothing from images; every other row of Table II is checked against mean motion.
NOT_LEARNED = (VO_NAME, IDENTITY_NAME, MEAN_MOTION_NAME)
DAGGER = "\u2020"


def json_text(obj) -> str:
    """JSON with nan and inf written as null (json.dumps would write NaN, which is not JSON)."""
    def clean(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        return x
    return json.dumps(clean(obj), indent=2)


def network_predictor(model, cfg, depth_scale: float, seq, batch: int = 8, device=None):
    """predict(i, j) -> (K, 4, 4) T_j_i in mm for frame index arrays i, j (K,): the pose
    network shown (i, j), run in batches (the predictor of train.diagnostics). Frames are read
    once and kept; on `device` (default: the CPU) when given."""
    size = (cfg.width, cfg.height)
    frames: dict[int, torch.Tensor] = {}

    def frame(k: int) -> torch.Tensor:
        if k not in frames:
            frames[k] = normalise_input(load_image(seq, k, cfg.channels, size)[None], cfg.channels).to(device)
        return frames[k]

    @torch.no_grad()
    def predict(i: np.ndarray, j: np.ndarray) -> np.ndarray:
        out = []
        for start in range(0, len(i), batch):
            a = torch.cat([frame(int(k)) for k in i[start:start + batch]])
            b = torch.cat([frame(int(k)) for k in j[start:start + batch]])
            out.append(pose_vec_to_mat(*model.pose(a, b)).double().cpu().numpy())   # T_b_a
        T = np.concatenate(out) if out else np.zeros((0, 4, 4))
        T[:, :3, 3] *= depth_scale                       # normalised unit -> mm
        return T
    return predict


@torch.no_grad()
def predict_trajectory(model, cfg, depth_scale: float, seq_path, batch: int = 8,
                       stride: int = 1) -> np.ndarray:
    """(M, 4, 4) camera-to-world poses (mm) of frames 0, s, 2s, ... (s = stride, M = ceil(N / s)),
    chained from the pose network's relative poses, starting at the identity. The network sees
    (i, i+s) and predicts T_{i+s}_i; the chain needs T_i_{i+s} = inv(T_{i+s}_i):
    P_{i+s} = P_i @ T_i_{i+s}."""
    seq = fmt.read_sequence(seq_path)
    size = (cfg.width, cfg.height)
    frames = [normalise_input(load_image(seq, i, cfg.channels, size)[None], cfg.channels)
              for i in range(0, len(seq), stride)]
    poses = [np.eye(4)]
    for start in range(0, len(frames) - 1, batch):
        idx = range(start, min(start + batch, len(frames) - 1))
        a = torch.cat([frames[i] for i in idx])
        b = torch.cat([frames[i + 1] for i in idx])
        T_i_next = pose_vec_to_mat(*model.pose(a, b), invert=True).double().numpy()
        for T in T_i_next:
            T = T.copy()
            T[:3, 3] *= depth_scale                      # normalised unit -> mm
            poses.append(poses[-1] @ T)
    return np.stack(poses)


def inference_rate(model, cfg, frames: int = 20) -> float:
    """Frames per second of depth + pose inference at the training size, batch 1."""
    x = torch.rand(1, 1 if cfg.channels != "rgb" else 3, cfg.height, cfg.width)
    with torch.no_grad():
        model.depth(x), model.pose(x, x)                 # warm-up
        t0 = time.perf_counter()
        for _ in range(frames):
            model.depth(x)
            model.pose(x, x)
    return frames / (time.perf_counter() - t0)


def trained_camera(ckpt: str | Path, cfg) -> str:
    """The camera model the checkpoint was trained on: as the trainer recorded it, else read from
    its training data's meta.json where that is still there, else "unknown"."""
    # mmap: the tensors (hundreds of MB with the optimiser's state) are not read for one key
    saved = torch.load(ckpt, map_location="cpu", weights_only=False, mmap=True).get("camera")
    if saved:
        return saved
    try:
        metas = [fmt.read_meta(p) for p in sequence_folders(list(cfg.data))]
    except (EndosimError, OSError):
        return "unknown"
    models = {lenses.lens_from_camera_meta(m.get("camera")).model for m in metas}
    return models.pop() if len(models) == 1 else "unknown"


def camera_note(trained: str, tested: dict[str, str]) -> str:
    """One sentence on how depth was read when a checkpoint meets another kind of camera
    ("" when every test sequence has the training camera)."""
    other = {n: m for n, m in tested.items() if m != trained}
    if not other:
        return ""
    return (f"Trained on {trained} frames, evaluated on {', '.join(sorted(set(other.values())))} "
            f"({', '.join(sorted(other))}): the predicted depth is scored as the test data stores "
            "depth (range along each pixel's ray for a wide-angle lens, z-depth for a pinhole), one "
            "least-squares scale per sequence; a wide-angle sequence is also scored by field angle, "
            "with the prediction read as z-depth too (docs/optics.md).")


def evaluate(ckpt: str | Path, data: list[str | Path], out: str | Path, scaling: str | None = None,
             group: int = 150, figures: bool = True, protocol: str | None = None,
             half_fov_deg: float = DEFAULT_HALF_FOV_DEG) -> dict:
    """Score ckpt on every sequence of data into out/ (metrics.json, metrics.md); with figures
    also the depth grid, trajectory plot and point clouds per sequence (the slow part: an
    ablation draws them for one seed only). protocol: one of train.protocols.PROTOCOLS
    (default `paper`); scaling is an alias (`sequence` -> paper, `median` ->
    monodepth2). Only `paper` writes depth_groups (what pooling and the bootstrap read) and, on a
    wide-angle sequence, `field_angle`: depth inside and outside half_fov_deg off the axis
    (train.field_angle). Any checkpoint scores on any camera: metrics.json records the training
    camera, each sequence's camera and depth kind, and camera_note says how depth was read."""
    protocol = resolve(protocol, scaling)
    out = Path(out)
    if not 0 < half_fov_deg < 180:
        raise EndosimError(f"half_fov_deg must be in (0, 180) degrees, got {half_fov_deg:g}")
    require_references(data, ("depth", "poses"), "eval scores against both", pose_frames=2)
    model, cfg, depth_scale = load_checkpoint(ckpt)
    for path in sequence_folders(data):      # poses are scored at the run's stride: 2 of them at least
        if fmt.read_sequence(path).meta["frames"] <= cfg.stride:
            raise EndosimError(f"{path}: has {fmt.read_sequence(path).meta['frames']} frame(s); {ckpt} predicts "
                               f"poses {cfg.stride} frames apart, so pose errors need more than {cfg.stride}")
    out.mkdir(parents=True, exist_ok=True)
    results = {"checkpoint": str(ckpt), "method": cfg.method, "protocol": protocol,
               "protocol_source": CITES[protocol],
               "scaling": {"paper": "sequence", "monodepth2": "median"}.get(protocol, protocol),
               "trained_on": list(cfg.data), "trained_camera": trained_camera(ckpt, cfg),
               "half_fov_deg": float(half_fov_deg), "sequences": {}}
    for path in sequence_folders(data):
        name = path.name
        pred, ref = predict_depths(model, cfg, depth_scale, path)
        seq = fmt.read_sequence(path)
        # The pose network is run at the frame spacing it was trained on: at another one it
        # sees baselines it never learnt (a small-preset network trained at stride 2 predicted
        # about the same motion for pairs 1, 2 or 3 frames apart). Groups still span `group`
        # frames of video, so they hold group / stride poses.
        s = cfg.stride
        traj = predict_trajectory(model, cfg, depth_scale, path, stride=s)
        pose_group = max(3, group // s)
        pose = {**score_pose(protocol, traj, seq.poses[::s], pose_group), "stride": s}
        entry = {"frames": len(seq), "camera": seq.lens.model,
                 "depth_kind": seq.depth_kind, "depth": score_depth(protocol, pred, ref)}
        if protocol == "paper":
            entry["depth_groups"] = depth_groups(pred, ref, "sequence", group)
            theta = ray_angles(seq, (cfg.width, cfg.height))
            if theta is not None:
                entry["field_angle"] = split_by_field_angle(pred, ref, theta, entry["depth"]["scale"],
                                                            half_fov_deg, group)
        entry["pose"] = pose
        entry["pose_diagnostics"] = pose_diagnostics(network_predictor(model, cfg, depth_scale, seq),
                                                     seq.poses, stride=s)
        results["sequences"][name] = entry
        if not figures:
            continue
        # The figures show the prediction times one factor per sequence: the paper's (a per-frame
        # or shifted alignment has no single factor to draw with).
        seq_scale = entry["depth"]["scale"] if protocol == "paper" else depth_metrics(pred, ref)["scale"]
        depth_figure(seq, cfg, pred, ref, seq_scale, out / f"depth_{name}.png")
        trajectory_figure(traj, seq.poses[::s], pose_group, out / f"trajectory_{name}.png", s)
        K = resize_intrinsics(seq.K, (seq.width, seq.height), (cfg.width, cfg.height))
        lens = seq.lens
        rays = None if lens.is_pinhole else lenses.radial_camera(
            seq.K, lens, (seq.width, seq.height), (cfg.width, cfg.height))["rays"]
        i = len(seq) // 2
        img = load_image(seq, i, "rgb", (cfg.width, cfg.height)).permute(1, 2, 0).numpy()
        write_point_cloud(out / f"cloud_{name}_pred.ply", pred[i] * seq_scale, K, img, rays)
        write_point_cloud(out / f"cloud_{name}_ref.ply", ref[i], K, img, rays)
    results["camera_note"] = camera_note(results["trained_camera"],
                                         {n: e["camera"] for n, e in results["sequences"].items()})
    results["inference_fps"] = inference_rate(model, cfg)
    with atomic_path(out / "metrics.json") as tmp:
        tmp.write_text(json_text(results))
    with atomic_path(out / "metrics.md") as tmp:
        tmp.write_text((results["camera_note"] + "\n\n" if results["camera_note"] else "")
                       + tables_markdown({cfg.method: results}, protocol) + "\n"
                       + diagnostics_markdown({cfg.method: results}) + field_angle_markdown({cfg.method: results}))
    return results


def add_frame_to_frame_rotation(result: dict, data: list[str | Path], out: str | Path) -> dict:
    """A network evaluation without the per-step rotation errors (rpe_rot_*) gets them: each
    sequence's trajectory is predicted again (the pose network only: seconds, where the depth
    of every frame takes minutes) and scored frame to frame (relative_rotation_error, at the
    run's stride), the rest kept, out/metrics.json rewritten. Returned as it is when it has them
    already or when its checkpoint is gone (results kept without checkpoints)."""
    entries = result["sequences"]
    if has_blocks(list(entries.values()), "rpe_rot_mean") or not Path(result["checkpoint"]).is_file():
        return result
    model, cfg, depth_scale = load_checkpoint(result["checkpoint"])
    for path in sequence_folders(data):
        pose = entries[path.name]["pose"]
        s = pose["stride"]
        traj, ref = predict_trajectory(model, cfg, depth_scale, path, stride=s), fmt.read_sequence(path).poses[::s]
        # the same trajectory as the evaluation's, or this is not the evaluation of this run
        again = pose_ape(traj, ref, group=pose["group_sizes"][0])["rot_mean"]
        if not math.isclose(again, pose["rot_mean"], rel_tol=1e-4, abs_tol=1e-9):
            raise EndosimError(f"{Path(out) / 'metrics.json'}: {path.name}'s rot_mean {pose['rot_mean']:.6g} is "
                               f"not that of {result['checkpoint']}'s trajectory ({again:.6g}); evaluate it again")
        pose.update(relative_rotation_error(traj, ref))
    with atomic_path(Path(out) / "metrics.json") as tmp:
        tmp.write_text(json_text(result))
    return result


def evaluate_vo(data: list[str | Path], out: str | Path, group: int = 150, stride: int = 1) -> dict:
    """The classical baseline of Table II: OpenCV monocular visual odometry on each sequence
    (tracked through every frame), scored like the networks (pose_ape), plus the fraction of
    steps it tracked. Its frame-to-frame rotation error is taken between every stride-th pose,
    so that it compares with networks run at that stride. Writes out/metrics.json,
    out/metrics.md and out/trajectory_<seq>.png."""
    from train.visual_odometry import run_vo
    out = Path(out)
    require_references(data, ("poses",), "vo scores its trajectory against the reference poses", pose_frames=2)
    out.mkdir(parents=True, exist_ok=True)
    results = {"method": VO_NAME, "sequences": {}}
    for path in sequence_folders(data):
        seq = fmt.read_sequence(path)
        fmt.require_pinhole_z(seq, "vo (OpenCV's pinhole essential-matrix tracking)")
        vo = run_vo((seq.rgb(i) for i in range(len(seq))), seq.K)
        pose = {**pose_ape(vo.poses, seq.poses, group=group),
                **relative_rotation_error(vo.poses[::stride], seq.poses[::stride]), "rpe_stride": stride}
        pose["tracked"] = vo.tracked
        results["sequences"][path.name] = {"frames": len(seq), "pose": pose}
        trajectory_figure(vo.poses, seq.poses, group, out / f"trajectory_{path.name}.png")
    with atomic_path(out / "metrics.json") as tmp:
        tmp.write_text(json_text(results))
    with atomic_path(out / "metrics.md") as tmp:
        tmp.write_text(tables_markdown({VO_NAME: results}))
    return results


def tables_markdown(runs: dict[str, dict], protocol: str = "paper", marks: dict[str, str] | None = None) -> str:
    """Tables I (depth) and II (pose) in the paper's layout: one row per method and data set;
    with several methods, the best value per column among the methods on the same data is in
    bold (highest accuracy, lowest error). A run without depth (the VO baseline) has no row in
    Table I; Table II gets a `tracked` column when a run reports one. A value may be a float or
    [mean, std] over seeds (written "mean \u00b1 std", ranked by the mean). Where a `mean motion`
    row exists, a learned row's trans_mean, rot_mean or rpe_rot_mean that does not beat it on the same data
    gets a \u2020. protocol (train.protocols) picks the columns and titles; all runs must share it.
    marks: {method: text} adds a `training` column after `data` (the ablation's convergence
    marks, train.convergence); "-" for a method without one."""
    marked = []

    def table(kind: str, keys: tuple[str, ...], higher_is_better: set[str]) -> str:
        rows = [(m, s, r["sequences"][s][kind]) for m, r in runs.items() for s in r["sequences"]
                if kind in r["sequences"][s]]
        if any("tracked" in v for _, _, v in rows):
            keys = keys + ("tracked",)
        lead = ["method", "data"] + (["training"] if marks is not None else [])
        lines = ["| " + " | ".join(lead + list(keys)) + " |", "|" + "---|" * (len(lead) + len(keys))]
        for m, s, v in sorted(rows, key=lambda row: row[1]):
            rivals = [w for _, s2, w in rows if s2 == s]
            floor = next((w for m2, s2, w in rows if m2 == MEAN_MOTION_NAME and s2 == s), None)
            cells = []
            for k in keys:
                mean = mean_std(v[k])[0] if k in v else None
                if mean is None:
                    cells.append("-")
                    continue
                pick = max if k in higher_is_better else min
                means = [mean_std(w[k])[0] for w in rivals if k in w]
                best = len(rivals) > 1 and k != "tracked" and mean == pick(x for x in means if x is not None)
                text = f"**{cell_text(v[k])}**" if best else cell_text(v[k])
                if (kind == "pose" and k in ("trans_mean", "rot_mean", "rpe_rot_mean") and floor is not None
                        and m not in NOT_LEARNED and k in floor and mean >= mean_std(floor[k])[0]):
                    text += " " + DAGGER
                    marked.append(m)
                cells.append(text)
            mark = [marks.get(m, "-")] if marks is not None else []
            lines.append("| " + " | ".join([m, s] + mark + cells) + " |")
        return "\n".join(lines)
    depth_keys, pose_keys = TABLE_KEYS[protocol]
    depth = table("depth", depth_keys, HIGHER_IS_BETTER)
    pose = table("pose", pose_keys, set())
    depth_title, pose_title = TITLES[protocol]
    legend = (f"\n\n{DAGGER} does not beat `{MEAN_MOTION_NAME}` (the training data's mean step, applied "
              "at every step) on the same data in this column." if marked else "")
    return (f"## Table I: {depth_title}\n\n" + depth + f"\n\n## Table II: {pose_title}\n\n"
            + pose + legend + "\n")


DIAGNOSTIC_COLUMNS = (("step mm", "true_step_mm"), ("step \u00b0", "true_step_deg"),
                      ("(a, a) mm", "identity_pair_mm"), ("(a, a) \u00b0", "identity_pair_deg"),
                      ("reversal mm", "reversal_mm"), ("reversal \u00b0", "reversal_deg"),
                      ("corr rot x/y/z", ("corr_rot_x", "corr_rot_y", "corr_rot_z")),
                      ("corr trans x/y/z", ("corr_trans_x", "corr_trans_y", "corr_trans_z")),
                      ("slope trans", "stride_slope_trans"), ("slope rot", "stride_slope_rot"))


def diagnostics_markdown(runs: dict[str, dict]) -> str:
    """The pose diagnostics (train.diagnostics) as a table, one row per method and data set
    holding `pose_diagnostics` (nested as evaluate writes it, or flat; values may be [mean,
    std], of which the mean is shown); "-" where a value could not be computed."""
    rows = [(m, s, flatten(r["sequences"][s]["pose_diagnostics"])) for m, r in runs.items()
            for s in r["sequences"] if "pose_diagnostics" in r["sequences"][s]]
    if not rows:
        return ""
    lines = ["## Pose diagnostics: does the network measure motion or remember it?", "",
             "Pairs at the training stride unless said otherwise. `step`: the true motion of one "
             "step; `(a, a)`: the motion predicted for a frame paired with itself (0 if it measures); "
             "`reversal`: prediction for (b, a) against the inverse of that for (a, b) (0 if "
             "consistent); `corr`: Pearson correlation of predicted and true rotation (axis-angle) "
             "and translation per axis (1 if it measures; - where the prediction does not vary); "
             "`slope`: predicted against true motion magnitude for pairs 1, 2 and 3 strides apart, "
             "least squares with intercept (1 if it measures, 0 if it predicts one motion for all).",
             "", "| method | data | " + " | ".join(c for c, _ in DIAGNOSTIC_COLUMNS) + " |",
             "|---|---|" + "---|" * len(DIAGNOSTIC_COLUMNS)]
    for m, s, d in sorted(rows, key=lambda row: row[1]):
        cells = []
        for _, key in DIAGNOSTIC_COLUMNS:
            if isinstance(key, tuple):
                cells.append("/".join(cell_text(mean_std(d.get(k))[0], 2) for k in key))
            else:
                cells.append(cell_text(mean_std(d.get(key))[0], 3))
        lines.append(f"| {m} | {s} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def depth_figure(seq, cfg, pred: np.ndarray, ref: np.ndarray, s: float, png: Path, rows: int = 4) -> None:
    """Fig. 4 style: for a few frames, input | reference | prediction scaled by s (the metrics'
    scale) | |error|."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    picks = np.linspace(0, len(pred) - 1, min(rows, len(pred))).astype(int)
    valid = ref > 0
    lo, hi = np.percentile(ref[valid], [1, 99])
    fig, axes = plt.subplots(len(picks), 4, figsize=(10, 2.0 * len(picks)), squeeze=False)
    for row, i in zip(axes, picks):
        img = load_image(seq, int(i), "rgb", (cfg.width, cfg.height)).permute(1, 2, 0).numpy()
        err = np.where(valid[i], np.abs(pred[i] * s - ref[i]), np.nan)
        for ax, data, title, kw in ((row[0], img, f"frame {i}", {}),
                                    (row[1], np.where(valid[i], ref[i], np.nan), "reference mm", dict(cmap="turbo_r", vmin=lo, vmax=hi)),
                                    (row[2], pred[i] * s, "prediction (scaled)", dict(cmap="turbo_r", vmin=lo, vmax=hi)),
                                    (row[3], err, "|error| mm", dict(cmap="magma", vmin=0, vmax=0.2 * hi))):
            im = ax.imshow(data, **kw)
            ax.set_title(title, fontsize=8)
            ax.axis("off")
            if kw:
                fig.colorbar(im, ax=ax, fraction=0.04)
    fig.tight_layout()
    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    plt.close(fig)


def trajectory_figure(pred: np.ndarray, ref: np.ndarray, group: int, png: Path, stride: int = 1) -> None:
    """Fig. 6 style: the first group's reference and Sim(3)-aligned predicted camera centres
    (poses of every stride-th frame)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from train.metrics import umeyama
    n = min(group, len(ref))
    a, b = pred[:n, :3, 3], ref[:n, :3, 3]
    s, R, t = umeyama(a, b, degenerate="minimal")
    aligned = (s * a @ R.T) + t
    fig, axes = plt.subplots(1, 2, figsize=(8, 3.6))
    for ax, (i, j), lab in zip(axes, ((0, 1), (0, 2)), ("x-y", "x-z")):
        ax.plot(b[:, i], b[:, j], "k-", lw=1.5, label="reference")
        ax.plot(aligned[:, i], aligned[:, j], "r--", lw=1.2, label="prediction (aligned)")
        ax.set_title(f"{lab} (mm), frames 0-{(n - 1) * stride}" + (f" every {stride}" if stride > 1 else ""),
                     fontsize=9)
        ax.set_aspect("equal", adjustable="datalim")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=80, format="png")
    plt.close(fig)


def write_point_cloud(path: Path, depth: np.ndarray, K: np.ndarray, rgb: np.ndarray,
                      rays: np.ndarray | None = None) -> None:
    """Fig. 5 style: one frame back-projected (camera frame, mm) as an ASCII PLY with colours:
    z-depth through the pinhole K, or, with ``rays`` (H, W, 3) unit rays of a wide-angle lens,
    range along them (endosim.lens.radial_camera)."""
    h, w = depth.shape
    u, v = np.meshgrid(np.arange(w), np.arange(h))
    keep = depth > 0
    if rays is not None:
        keep &= np.isfinite(rays).all(axis=-1)
        x, y, z = (rays[keep] * depth[keep][:, None]).T
    else:
        z = depth[keep]
        x = (u[keep] - K[0, 2]) / K[0, 0] * z
        y = (v[keep] - K[1, 2]) / K[1, 1] * z
    colours = (np.clip(rgb[keep], 0, 1) * 255).astype(np.uint8)
    header = ["ply", "format ascii 1.0", f"element vertex {len(z)}", "property float x",
              "property float y", "property float z", "property uchar red", "property uchar green",
              "property uchar blue", "end_header"]
    body = "\n".join(f"{a:.3f} {b:.3f} {c:.3f} {r} {g} {bl}" for a, b, c, (r, g, bl) in zip(x, y, z, colours))
    atomic_write_bytes(path, ("\n".join(header) + "\n" + body + "\n").encode())
