"""Can the pose network learn rotation from the photometric signal when the depth is right?
(issue 29, item 5: why `generalized` and `self` pose networks stay at identity.)

    .venv/bin/python benchmarks/pose_alone.py DATA/subject_{3,4,5,6} --val DATA/subject_7
        [--size 96x64] [--stride 4] [--steps 600] [--lr 2e-4] [--every 50] [--seed 0] [--out RUN]
        [--fixed-batch]

Trains the pose network alone on generalized's L_r->p (eq. 12: the source warped with the
REFERENCE depth and the PREDICTED pose, min-reprojection and automask as the trainer), with the
trainer's networks, data, batch of 8, Adam and augmentation, and no depth network in the loss.
Every --every steps it scores the pose network on the validation pairs as `train --val` does
(train.validation: frame-to-frame rotation error at --stride against identity's). The full
generalized loss adds L_p, whose gradient reaches the pose network through the predicted depth;
comparing this curve with a `train --method generalized` run at the same size and stride tells
whether that term, or the signal itself, keeps the pose network at identity.

Each line also gives the median rotation error on the batches trained since the last line (in
training mode, before each step, against identity's on the same pairs): whether the network fits
the pairs it sees, apart from whether that carries to the validation subject. --fixed-batch
trains on the first batch over and over: a network that cannot fit 8 pairs cannot learn the
signal at all.

Prints one line per evaluation and writes RUN/val.csv and RUN/curves.png (default RUN: a
temporary folder).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from train.config import make_config
from train.data import TripletDataset  # noqa: E402
from train.geometry import camera_of  # noqa: E402
from train.losses import SOURCES, identity_error, photometric_term  # noqa: E402
from train.metrics import pair_rotation_errors  # noqa: E402
from train.networks import DepthPoseModel  # noqa: E402
from train.trainer import epoch_batches  # noqa: E402
from train.validation import Validator  # noqa: E402


def ref_to_photo(batch: dict, poses: dict) -> torch.Tensor:
    """L_r->p of one batch (train.losses.generalized_loss's "ref_to_photo")."""
    target, sources = batch["target"], [batch[s] for s in SOURCES]
    return photometric_term(target, sources, batch["depth"], [poses[s] for s in SOURCES], camera_of(batch),
                            identity_error(target, sources), image_mask=batch.get("mask")).loss()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", nargs="+", help="training sequences (with depth and poses)")
    ap.add_argument("--val", required=True, nargs="+", help="validation sequences")
    ap.add_argument("--size", default="96x64", help="WxH (default 96x64, the converge preset's)")
    ap.add_argument("--stride", type=int, default=4)
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--lr", type=float, default=2e-4)
    ap.add_argument("--every", type=int, default=50)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", help="folder for val.csv and curves.png (default: a temporary one)")
    ap.add_argument("--fixed-batch", action="store_true", help="train on the first batch only (can it fit 8 pairs?)")
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.lower().split("x"))
    cfg = dataclasses.replace(make_config("generalized", args.data, "converge"), width=w, height=h,
                              stride=args.stride, stride_warmup=(), lr=args.lr, seed=args.seed,
                              val=tuple(args.val), val_every=args.every, epochs=1)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp())
    out.mkdir(parents=True, exist_ok=True)

    torch.manual_seed(cfg.seed)
    dataset = TripletDataset(list(cfg.data), size=(w, h), channels=cfg.channels, augment=cfg.augment,
                             seed=cfg.seed, stride=cfg.stride)
    model = DepthPoseModel(cfg.channels, cfg.scales).train()
    optimizer = torch.optim.Adam(model.pose.parameters(), lr=cfg.lr, fused=True)
    validate = Validator(cfg, out, model, dataset.depth_scale, torch.device("cpu"))
    step, epoch, t0 = 0, 0, time.perf_counter()
    print(f"pose network alone on L_r->p: {w}x{h}, stride {cfg.stride}, lr {cfg.lr:g}, "
          f"{args.steps} steps, out {out}", flush=True)
    fixed = None
    fitted, still = [], []                      # training pairs' rotation errors since the last line
    while step < args.steps:
        for indices in epoch_batches(dataset, cfg, epoch, 0, 1):
            if fixed is None or not args.fixed_batch:
                fixed = torch.utils.data.default_collate([dataset[i] for i in indices])
            batch = fixed
            poses = model.poses(batch)
            for s in SOURCES:
                truth = batch[f"T_{s}_t"].numpy()
                fitted.append(pair_rotation_errors(poses[s].detach().numpy(), truth))
                still.append(pair_rotation_errors(np.broadcast_to(np.eye(4), truth.shape), truth))
            loss = ref_to_photo(batch, poses)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            step += 1
            evaluated = len(validate.rows)
            validate(step, args.steps)          # scores when due; draws curves.png after the last step
            if len(validate.rows) > evaluated:
                row = validate.rows[-1]
                print(f"step {step:5d}  loss {float(loss.detach()):.4f}  rot {row['rot_deg']:.2f} deg "
                      f"(identity {row['identity_rot_deg']:.2f})  tdir {row['tdir_deg']:.1f} deg  "
                      f"train rot {np.median(np.concatenate(fitted)):.2f} (identity "
                      f"{np.median(np.concatenate(still)):.2f})  {time.perf_counter() - t0:.0f} s", flush=True)
                fitted, still = [], []
            if step == args.steps:
                break
        epoch += 1


if __name__ == "__main__":
    main()
