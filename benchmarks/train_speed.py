"""Training speed per method: images per second, and the ratio of a full training step to the
networks' forward + backward alone on the same batch (aim on CPU: <= 1.3 for self, <= 1.6 for
generalized). Everything is measured side by side in this one run.

    .venv/bin/python benchmarks/train_speed.py [--steps 3] [--batch 8] [--sizes 288x256,96x64]

The batch is synthetic (random images, a plane's depth, small motions): speed does not depend on
the pixels.
"""

from __future__ import annotations

import argparse
import time

import torch

from train.geometry import pose_vec_to_mat
from train.losses import METHODS, method_loss
from train.networks import DepthPoseModel


def synthetic_batch(b: int, w: int, h: int) -> dict:
    g = torch.Generator().manual_seed(0)
    K = torch.tensor([[0.42 * w, 0, (w - 1) / 2], [0, 0.42 * w, (h - 1) / 2], [0, 0, 1.0]])
    small = lambda: pose_vec_to_mat(torch.randn(b, 3, generator=g) * 0.01,  # noqa: E731
                                    torch.randn(b, 3, generator=g) * 0.02)
    return {"prev": torch.rand(b, 1, h, w, generator=g), "target": torch.rand(b, 1, h, w, generator=g),
            "next": torch.rand(b, 1, h, w, generator=g), "K": K.expand(b, 3, 3).clone(),
            "depth": torch.ones(b, 1, h, w), "T_prev_t": small(), "T_next_t": small()}


def timed(fn, steps: int) -> float:
    fn()                                          # warm-up (allocations, thread pools)
    t0 = time.perf_counter()
    for _ in range(steps):
        fn()
    return (time.perf_counter() - t0) / steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=3)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--sizes", default="288x256,96x64")
    args = ap.parse_args()
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, batch {args.batch}")
    print(f"{'size':>9s} {'method':>12s} {'step s':>8s} {'img/s':>7s} {'nets f+b s':>11s} {'ratio':>6s}")
    for size in args.sizes.split(","):
        w, h = (int(x) for x in size.split("x"))
        batch = synthetic_batch(args.batch, w, h)
        model = DepthPoseModel("red")
        optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)

        def networks_only():
            disps, poses = model(batch)
            (sum(d.mean() for d in disps.values()) + sum(p.sum() for p in poses.values())).backward()
        bare = timed(networks_only, args.steps)
        for method in METHODS:
            def full_step():
                optimizer.zero_grad(set_to_none=True)
                disps, poses = model(batch)
                method_loss(method, batch, disps, poses, 0.1, 10.0)[0].backward()
                optimizer.step()
            step = timed(full_step, args.steps)
            print(f"{size:>9s} {method:>12s} {step:8.3f} {args.batch / step:7.2f} {bare:11.3f} {step / bare:6.2f}")


if __name__ == "__main__":
    main()
