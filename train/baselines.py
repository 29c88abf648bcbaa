"""Trivial pose baselines of Table II, which a learned pose network has to beat.

- `identity`: no motion at all.
- `mean motion`: the training data's mean relative pose at the training stride s, the mean of
  T_i_{i+s} = inv(P_i) @ P_{i+s} over every i of every training sequence (translations averaged
  arithmetically, rotations by the chordal L2 mean: the rotation nearest, in the Frobenius
  norm, to the sum of the rotation matrices, found by SVD), applied at every step. A network
  that only remembers how its training data moves does as well as this and no better.

Both are scored like the networks: poses of every s-th frame, groups of `group // s` poses,
pose_ape. Each group's trajectory starts at the reference pose of its first frame (the
networks' trajectories start at the identity and get their orientation from the Sim(3)
alignment of the camera centres; a motionless trajectory has coincident centres, which
determine no rotation, so without this the identity row's rotation error would measure the
world frame's axes, not the motion).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from endosim import EndosimError, format as fmt
from endosim.rotations import relative_pose
from train.data import sequence_folders
from train.metrics import pose_ape, relative_rotation_error, split_groups
from train.results import Evaluation, write_evaluation

__all__ = [
    "IDENTITY_NAME", "MEAN_MOTION_NAME", "rotation_mean", "mean_motion", "constant_motion_trajectory",
    "evaluate_baselines",
]

IDENTITY_NAME = "identity"
MEAN_MOTION_NAME = "mean motion"


def rotation_mean(R: np.ndarray) -> np.ndarray:
    """Chordal L2 mean of (K, 3, 3) rotations: argmin_Q sum ||Q - R_k||_F^2 over rotations Q,
    the projection of sum R_k onto SO(3) (U diag(1, 1, det(U V^T)) V^T)."""
    U, _, Vt = np.linalg.svd(np.sum(R, axis=0))
    d = np.sign(np.linalg.det(U @ Vt))
    return U @ np.diag([1.0, 1.0, d]) @ Vt


def mean_motion(trajectories: list[np.ndarray], stride: int = 1) -> np.ndarray:
    """(4, 4) mean of T_i_{i+s} = inv(P_i) @ P_{i+s} over all the (N, 4, 4) camera-to-world
    trajectories (mm); translation: arithmetic mean, rotation: rotation_mean."""
    steps = [relative_pose(P[:-stride], P[stride:]) for P in map(np.asarray, trajectories) if len(P) > stride]
    if not steps:
        raise EndosimError(f"no training sequence is longer than the stride {stride}")
    T = np.concatenate(steps)
    out = np.eye(4)
    out[:3, :3] = rotation_mean(T[:, :3, :3])
    out[:3, 3] = T[:, :3, 3].mean(axis=0)
    return out


def constant_motion_trajectory(step: np.ndarray, ref: np.ndarray, group: int) -> np.ndarray:
    """(M, 4, 4): per group of `group` poses (split_groups), the reference pose of its first
    frame followed by `step` applied once per pose: P_{k+1} = P_k @ step."""
    out = np.empty_like(np.asarray(ref, dtype=np.float64))
    for g in split_groups(len(ref), group):
        out[g.start] = ref[g.start]
        for k in range(g.start + 1, g.stop):
            out[k] = out[k - 1] @ step
    return out


def evaluate_baselines(train_data: list[str | Path], data: list[str | Path], out: str | Path,
                       stride: int = 1, group: int = 150) -> dict[str, Evaluation]:
    """Both baselines on each sequence of data: {name: its Evaluation (train.results: method,
    step, stride, sequences {seq: {"frames", "pose"}})}, also written to out/<name>/metrics.json
    (name with _ for spaces).
    Poses of every stride-th frame in groups of max(3, group // stride), as evaluate() does, and
    the frame-to-frame rotation error (train.metrics.relative_rotation_error)."""
    out = Path(out)
    step = {IDENTITY_NAME: np.eye(4),
            MEAN_MOTION_NAME: mean_motion([fmt.read_sequence(p).poses for p in sequence_folders(train_data)], stride)}
    pose_group = max(3, group // stride)
    results = {name: Evaluation(method=name, step=T.tolist(), stride=stride) for name, T in step.items()}
    for path in sequence_folders(data):
        seq = fmt.read_sequence(path)
        ref = seq.poses[::stride]
        for name, T in step.items():
            # APE re-anchors each group; the frame-to-frame error is of the unbroken chain of steps
            pose = {**pose_ape(constant_motion_trajectory(T, ref, pose_group), ref, group=pose_group),
                    **relative_rotation_error(constant_motion_trajectory(T, ref, len(ref)), ref)}
            results[name].sequences[path.name] = {"frames": len(seq), "pose": {**pose, "stride": stride}}
    for name, r in results.items():
        folder = out / name.replace(" ", "_")
        folder.mkdir(parents=True, exist_ok=True)
        write_evaluation(r, folder)
    return results
