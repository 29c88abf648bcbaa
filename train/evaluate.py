"""Score a checkpoint the way the paper does (Sec. III-B/C): inference and metrics into one
typed result (train.results.Evaluation), written as out/metrics.json.

evaluate(ckpt, [seq, ...], out) writes out/metrics.json and, through train.eval_report, its
reports: out/metrics.md (Tables I and II layout), out/depth_<seq>.png (input | reference |
prediction | error, like Fig. 4), out/trajectory_<seq>.png (one 150-frame group, like Fig. 6)
and out/cloud_<seq>_{pred,ref}.ply (one frame as a coloured point cloud, like Fig. 5), and
measures the inference rate. Per sequence metrics.json also holds what pooling over sequences
and the block bootstrap need (depth_groups, the pose's per-frame errors) and the
pose_diagnostics (train.diagnostics). evaluate_vo(...) scores the classical visual-odometry
baseline the same way.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from endosim import EndosimError, format as fmt, lens as lenses
from endosim.atomic import atomic_path
from train.data import load_image, require_references, sequence_folders
from train.diagnostics import pose_diagnostics
from train.eval_report import diagnostics_markdown, sequence_figures, tables_markdown, trajectory_figure
from train.field_angle import DEFAULT_HALF_FOV_DEG, field_angle_markdown, ray_angles, split_by_field_angle
from train.geometry import pose_vec_to_mat
from train.inference import load_checkpoint, predict_depths
from train.metrics import depth_groups, depth_metrics, pose_ape, relative_rotation_error
from train.networks import normalise_input
from train.protocols import CITES, TABLE_KEYS, resolve, score_depth, score_pose
from train.results import VO_NAME, Evaluation, write_evaluation

__all__ = [
    "network_predictor", "predict_trajectory", "inference_rate", "trained_camera", "camera_note", "evaluate",
    "evaluate_vo",
]

DEPTH_KEYS, POSE_KEYS = TABLE_KEYS["paper"]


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
             half_fov_deg: float = DEFAULT_HALF_FOV_DEG) -> Evaluation:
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
    result = Evaluation(checkpoint=str(ckpt), method=cfg.method, protocol=protocol, protocol_source=CITES[protocol],
                        scaling={"paper": "sequence", "monodepth2": "median"}.get(protocol, protocol),
                        trained_on=list(cfg.data), trained_camera=trained_camera(ckpt, cfg),
                        half_fov_deg=float(half_fov_deg))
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
        result.sequences[name] = entry
        if figures:
            # The figures show the prediction times one factor per sequence: the paper's (a
            # per-frame or shifted alignment has no single factor to draw with).
            seq_scale = entry["depth"]["scale"] if protocol == "paper" else depth_metrics(pred, ref)["scale"]
            sequence_figures(name, seq, cfg, pred, ref, seq_scale, traj, pose_group, s, out)
    result.camera_note = camera_note(result.trained_camera, {n: e["camera"] for n, e in result.sequences.items()})
    result.inference_fps = inference_rate(model, cfg)
    write_evaluation(result, out)
    runs = {cfg.method: result.to_dict()}
    with atomic_path(out / "metrics.md") as tmp:
        tmp.write_text((result.camera_note + "\n\n" if result.camera_note else "")
                       + tables_markdown(runs, protocol) + "\n" + diagnostics_markdown(runs)
                       + field_angle_markdown(runs))
    return result


def evaluate_vo(data: list[str | Path], out: str | Path, group: int = 150, stride: int = 1) -> Evaluation:
    """The classical baseline of Table II: OpenCV monocular visual odometry on each sequence
    (tracked through every frame), scored like the networks (pose_ape), plus the fraction of
    steps it tracked. Its frame-to-frame rotation error is taken between every stride-th pose,
    so that it compares with networks run at that stride. Writes out/metrics.json,
    out/metrics.md and out/trajectory_<seq>.png."""
    from train.visual_odometry import run_vo
    out = Path(out)
    require_references(data, ("poses",), "vo scores its trajectory against the reference poses", pose_frames=2)
    out.mkdir(parents=True, exist_ok=True)
    result = Evaluation(method=VO_NAME)
    for path in sequence_folders(data):
        seq = fmt.read_sequence(path)
        fmt.require_pinhole_z(seq, "vo (OpenCV's pinhole essential-matrix tracking)")
        vo = run_vo((seq.rgb(i) for i in range(len(seq))), seq.K)
        pose = {**pose_ape(vo.poses, seq.poses, group=group),
                **relative_rotation_error(vo.poses[::stride], seq.poses[::stride]), "rpe_stride": stride}
        pose["tracked"] = vo.tracked
        result.sequences[path.name] = {"frames": len(seq), "pose": pose}
        trajectory_figure(vo.poses, seq.poses, group, out / f"trajectory_{path.name}.png")
    write_evaluation(result, out)
    with atomic_path(out / "metrics.md") as tmp:
        tmp.write_text(tables_markdown({VO_NAME: result.to_dict()}))
    return result
