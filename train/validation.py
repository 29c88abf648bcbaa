"""Learning curves: the networks scored on validation sequences during training (`train --val`).

A Validator is the trainer's hook after each step. Every `val_every` steps (default: a quarter
of an epoch) and after the last step it scores the networks on a fixed subset of every
validation sequence and rewrites RUN/val.csv (train.curves) and RUN/curves.png:

- depth a1 over VAL_FRAMES evenly spaced frames per sequence, one least-squares scale per
  sequence as `endosim eval` (train.metrics.depth_groups, the counts of depth_metrics), pooled
  over the sequences' pixels;
- rotation and translation direction error (degrees, train.metrics) of VAL_PAIRS evenly spaced
  pairs (i, i + stride) per sequence, the pose network shown them as `eval` does
  (train.evaluate.network_predictor), pooled over the pairs;
- on the same frames and pairs, once: identity's rotation error, one constant depth's a1 and
  the training data's mean step's direction error (train.baselines), the curves' reference lines.

The subset is chosen once, so evaluations differ by the networks alone. Scoring runs in eval
mode (BatchNorm's running statistics, no update) under torch.no_grad and a forked random state,
and gives the networks back in the mode it found them: a run with --val trains exactly as one
without (tests/test_validation.py). docs/ablation.md says how the subset was sized.
"""

from __future__ import annotations

import contextlib
import time
from pathlib import Path

import numpy as np
import torch

from endosim import format as fmt
from endosim.rotations import relative_pose
from train.baselines import mean_motion
from train.curves import CURVES_PNG, VAL_CSV, curve_from_rows, plot_curve, truncate_curve, write_curve
from train.data import load_depth, load_image, require_references, sequence_folders
from train.evaluate import network_predictor
from train.inference import depth_mm
from train.metrics import depth_groups, pair_rotation_errors, translation_direction_errors

__all__ = ["depth_mm", "evenly_spaced", "Validator"]

# Per validation sequence: the forward work of about four training batches, so an evaluation
# every 25 steps should cost a few percent of training (docs/ablation.md, "Learning curves",
# says what benchmarks/val_cost.py has measured of it).
VAL_FRAMES = 32
VAL_PAIRS = 32


def evenly_spaced(n: int, count: int) -> np.ndarray:
    """At most `count` distinct, evenly spaced indices of range(n), first and last included."""
    return np.unique(np.linspace(0, n - 1, min(count, n)).round().astype(int)) if n > 0 else np.zeros(0, int)


class _Sequence:
    """One validation sequence's fixed subset: frames with their reference depth, pairs with
    their true relative poses T_j_i, and the pose predictor that reads (and keeps) their frames."""

    def __init__(self, path: Path, model, cfg, depth_scale: float, device):
        seq = fmt.read_sequence(path)
        size, s = (cfg.width, cfg.height), cfg.stride
        self.frames = evenly_spaced(len(seq), VAL_FRAMES)
        self.images = torch.stack([load_image(seq, int(i), cfg.channels, size) for i in self.frames]).to(device)
        self.ref = np.stack([load_depth(seq, int(i), size)[0].numpy() for i in self.frames])
        self.i = evenly_spaced(len(seq) - s, VAL_PAIRS)
        self.j = self.i + s
        P = seq.poses
        self.truth = relative_pose(P[self.j], P[self.i])                       # T_j_i
        self.predict = network_predictor(model, cfg, depth_scale, seq, device=device)


class Validator:
    """The trainer's hook: `validator(step, total_steps)` after every step (rank 0 only)."""

    def __init__(self, cfg, out: Path, model, depth_scale: float, device, step: int = 0):
        require_references(list(cfg.val), ("depth", "poses"), "train --val scores the networks against both",
                           pose_frames=cfg.stride + 1)
        self.cfg, self.out, self.model, self.depth_scale = cfg, Path(out), model, depth_scale
        self.device = torch.device(device)
        self.sequences = [_Sequence(p, model, cfg, depth_scale, self.device) for p in sequence_folders(list(cfg.val))]
        self.references = self._references()
        self.rows = truncate_curve(self.out / VAL_CSV, step)         # a resumed run: rows past its checkpoint go
        self._drawn = True                                            # nothing new to draw yet

    def _references(self) -> dict:
        ones = [np.ones_like(q.ref) for q in self.sequences]
        identity = np.concatenate([pair_rotation_errors(np.broadcast_to(np.eye(4), q.truth.shape), q.truth)
                                   for q in self.sequences])
        train_seqs = [fmt.read_sequence(p) for p in sequence_folders(list(self.cfg.data))]
        tdir = float("nan")
        if all(q.has_poses for q in train_seqs):
            step = np.linalg.inv(mean_motion([q.poses for q in train_seqs], self.cfg.stride))   # T_{i+s}_i
            tdir = float(np.nanmean(np.concatenate([
                translation_direction_errors(np.broadcast_to(step, q.truth.shape), q.truth) for q in self.sequences])))
        return {"identity_rot_deg": float(identity.mean()), "constant_depth_a1": self._a1(ones),
                "mean_motion_tdir_deg": tdir}

    def _a1(self, preds: list[np.ndarray]) -> float:
        """Pooled a1, one scale per sequence (eval's depth_groups, one block per sequence)."""
        blocks = [depth_groups(p, q.ref, "sequence", group=len(q.ref))[0] for p, q in zip(preds, self.sequences)]
        return sum(b["a1"] for b in blocks) / max(1, sum(b["valid"] for b in blocks))

    def _measure(self) -> dict:
        preds, rot, tdir = [], [], []
        for q in self.sequences:
            preds.append(np.concatenate([depth_mm(self.model, self.cfg, self.depth_scale, q.images[k:k + 8])
                                         for k in range(0, len(q.images), 8)]))
            T = q.predict(q.i, q.j)
            rot.append(pair_rotation_errors(T, q.truth))
            tdir.append(translation_direction_errors(T, q.truth))
        tdir = np.concatenate(tdir)
        return {"a1": self._a1(preds), "rot_deg": float(np.concatenate(rot).mean()),
                "tdir_deg": float(np.nanmean(tdir)) if np.isfinite(tdir).any() else float("nan")}

    def due(self, step: int, total: int) -> bool:
        every = self.cfg.val_every or max(1, total // max(1, self.cfg.epochs) // 4)
        return step % every == 0 or step == total

    def __call__(self, step: int, total: int) -> None:
        """After training step `step` of `total`: score and write when due; draw at an epoch's end."""
        if self.due(step, total):
            self._evaluate(step)
        self._draw_at_epoch_end(step, total)

    def _evaluate(self, step: int) -> None:
        t0, cpu0 = time.perf_counter(), time.process_time()
        devices = [self.device.index or 0] if self.device.type == "cuda" else []
        was_training = self.model.training
        with torch.random.fork_rng(devices=devices), torch.no_grad(), contextlib.ExitStack() as restore:
            self.model.eval()
            restore.callback(self.model.train, was_training)
            row = {"step": step, **self._measure(), **self.references}
        row["eval_s"], row["eval_cpu_s"] = time.perf_counter() - t0, time.process_time() - cpu0
        self.rows.append(row)
        write_curve(self.out / VAL_CSV, self.rows)
        self._drawn = False

    def _draw_at_epoch_end(self, step: int, total: int) -> None:
        """curves.png at the end of each epoch with new rows (a drawing costs about as much as an
        evaluation: once per epoch keeps it a small share)."""
        if self._drawn or step % max(1, total // max(1, self.cfg.epochs)) and step != total:
            return
        plot_curve(curve_from_rows(self.out / VAL_CSV, self.rows), self.out / CURVES_PNG,
                   f"{self.cfg.method}: validation on {len(self.sequences)} sequence(s)")
        self._drawn = True
