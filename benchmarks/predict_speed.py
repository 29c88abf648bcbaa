"""Speed of `endosim predict` against the bare networks, from one run.

    .venv/bin/python benchmarks/predict_speed.py [--frames 96] [--size 160x128] [--batch 8] [--stride 1]

Writes an untrained checkpoint (random weights: speed does not depend on them) and an image folder
of random frames at the given size, then times (a) predict on that folder on the CPU, whole
function (decoding, depth + pose networks, writing PNG/NPY frames, poses, meta and the preview
sheet), and (b) the bare networks on the same number of frames at the same size and batch: the
depth network on every frame, the pose network on every pair (i, i + stride) that predict chains.
Prints both rates and their ratio (aim: >= 0.8).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from PIL import Image

from train.config import config_to_dict, make_config
from train.networks import DepthPoseModel
from train.predict import predict


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=96)
    ap.add_argument("--size", default="160x128")
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--stride", type=int, default=1)
    args = ap.parse_args()
    w, h = (int(x) for x in args.size.split("x"))
    torch.manual_seed(0)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cfg = make_config("generalized", ["none"], "paper", width=w, height=h, stride=args.stride)
        model = DepthPoseModel(cfg.channels, cfg.scales).eval()
        torch.save({"model": model.state_dict(), "config": config_to_dict(cfg), "depth_scale": 30.0},
                   tmp / "last.pt")
        rng = np.random.default_rng(0)
        (tmp / "frames").mkdir()
        for i in range(args.frames):
            Image.fromarray(rng.integers(0, 256, (h, w, 3), dtype=np.uint8)).save(tmp / "frames" / f"{i:04d}.png")
        K = (0.5 * w, 0.5 * w, (w - 1) / 2, (h - 1) / 2)

        # the bare networks: depth on every frame, pose on every chained pair, same batches
        x = torch.randn(args.frames, 1, h, w)
        pairs = list(range(0, args.frames - args.stride, args.stride))
        with torch.no_grad():
            model.depth(x[:args.batch]), model.pose(x[:2], x[:2])          # warm-up
            t0 = time.perf_counter()
            for start in range(0, args.frames, args.batch):
                model.depth(x[start:start + args.batch])
            for start in range(0, len(pairs), args.batch):
                idx = pairs[start:start + args.batch]
                model.pose(x[idx], x[[i + args.stride for i in idx]])
            bare = args.frames / (time.perf_counter() - t0)

        report = predict(tmp / "last.pt", tmp / "frames", tmp / "out", K=K, batch=args.batch, progress=False)
        whole = report.frames / report.seconds
    print(f"{w}x{h}, {args.frames} frames, batch {args.batch}, stride {args.stride}, "
          f"{torch.get_num_threads()} threads")
    print(f"endosim predict (whole function): {whole:.2f} frames/s")
    print(f"bare depth + pose networks:       {bare:.2f} frames/s")
    print(f"ratio: {whole / bare:.2f} (aim >= 0.8)")


if __name__ == "__main__":
    main()
