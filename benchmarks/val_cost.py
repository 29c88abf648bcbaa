"""What `train --val` costs: the CPU time of the evaluations against that of the training steps.

    .venv/bin/python benchmarks/val_cost.py --data SEQ [--val SEQ] [--every 25] [--preset medium]
        [--epochs E --steps-per-epoch S] [--method generalized] [--out RUN]

Trains once with --val (the data themselves when --val is not given: what an evaluation costs
does not depend on which sequence it reads). Measured in CPU seconds of the process (all its
threads), which other work on a shared machine does not lengthen as it does wall time: the
whole run, each evaluation (val.csv's eval_cpu_s), setting the validator up (its frames read
once) and one drawing of curves.png (once per epoch). Training = the run less all of these.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--val")
    ap.add_argument("--epochs", type=int, help="default: the preset's")
    ap.add_argument("--steps-per-epoch", type=int, help="default: the preset's")
    ap.add_argument("--every", type=int, default=25)
    ap.add_argument("--preset", default="medium")
    ap.add_argument("--method", default="generalized")
    ap.add_argument("--out", help="run folder (default: a temporary one)")
    args = ap.parse_args()
    import torch

    from train.config import make_config
    from train.curves import CURVES_PNG, VAL_CSV, plot_curve, read_curve
    from train.inference import load_checkpoint
    from train.trainer import CHECKPOINT, train
    from train.validation import Validator
    out = Path(args.out or tempfile.mkdtemp(prefix="val_cost_"))
    cfg = make_config(args.method, [args.data], args.preset, epochs=args.epochs, steps_per_epoch=args.steps_per_epoch,
                      val=(args.val or args.data,), val_every=args.every)
    cpu0, wall0 = time.process_time(), time.perf_counter()
    steps = train(cfg, out, progress=False)["steps"]
    run_cpu, run_wall = time.process_time() - cpu0, time.perf_counter() - wall0
    curve = read_curve(out / VAL_CSV)
    model, cfg, depth_scale = load_checkpoint(out / CHECKPOINT)
    cpu0 = time.process_time()
    Validator(cfg, out / "again", model, depth_scale, "cpu")          # reads its frames, writes nothing
    setup_cpu = time.process_time() - cpu0
    cpu0 = time.process_time()
    plot_curve(curve, out / "again.png")
    draw_cpu = time.process_time() - cpu0
    evals = curve["eval_cpu_s"]
    train_cpu = run_cpu - evals.sum() - setup_cpu - draw_cpu * cfg.epochs
    print(f"{args.preset} preset, {cfg.width}x{cfg.height}, {cfg.epochs} epochs, {steps} steps of {args.method}, "
          f"--val-every {args.every}, torch threads {torch.get_num_threads()}; "
          f"run {run_wall:.0f} s wall, {run_cpu:.0f} s CPU")
    print("| part | CPU s | per unit | share of training |")
    print("|---|---|---|---|")
    print(f"| training ({steps} steps) | {train_cpu:.1f} | {train_cpu / steps:.2f} s/step | 100 % |")
    print(f"| evaluations ({len(evals)}) | {evals.sum():.1f} | {np.median(evals):.2f} s median | "
          f"{100 * evals.sum() / train_cpu:.1f} % |")
    print(f"| validator set-up (once) | {setup_cpu:.1f} | | {100 * setup_cpu / train_cpu:.1f} % |")
    print(f"| drawing {CURVES_PNG} (x {cfg.epochs}, once an epoch) | {draw_cpu * cfg.epochs:.1f} | "
          f"{draw_cpu:.2f} s each | {100 * draw_cpu * cfg.epochs / train_cpu:.1f} % |")
    print(f"evaluation wall times: {', '.join(f'{v:.1f}' for v in curve['eval_s'])} s")


if __name__ == "__main__":
    main()
