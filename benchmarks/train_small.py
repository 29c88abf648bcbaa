"""Does the `small` preset learn? Train one method on subjects 3-6, then compare its depth on an
unseen subject (1) with predicting one constant depth (both scaled per sequence, Sec. III-B).

    .venv/bin/python benchmarks/train_small.py --data DATASET [--method generalized] [--out RUN]

DATASET holds subject_1 ... subject_6 (`endosim dataset --subjects 6 --n 300 --size 192x128
--out DATASET` renders one in about a minute). Prints the training time and both rows.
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
    ap.add_argument("--method", default="generalized")
    ap.add_argument("--out", help="run folder (default: a temporary one)")
    ap.add_argument("--test", default="subject_1")
    args = ap.parse_args()
    from train.config import make_config
    from train.inference import load_checkpoint, predict_depths
    from train.metrics import depth_metrics
    from train.trainer import train

    data = Path(args.data)
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp()) / args.method
    cfg = make_config(args.method, [str(data / f"subject_{k}") for k in (3, 4, 5, 6)], "small")
    t0 = time.perf_counter()
    trained_here = not (out / "last.pt").exists()
    if trained_here:
        train(cfg, out, progress=False)
    took = f"trained in {time.perf_counter() - t0:.0f} s" if trained_here else f"already trained in {out}"
    model, cfg, scale = load_checkpoint(out / "last.pt")
    pred, ref = predict_depths(model, cfg, scale, data / args.test)
    rows = {args.method: depth_metrics(pred, ref), "constant depth": depth_metrics(np.ones_like(pred), ref)}
    print(f"{args.method}, preset small: {cfg.epochs} epochs x {cfg.steps_per_epoch} steps, "
          f"{cfg.width}x{cfg.height}, {took}; evaluated on {args.test} ({len(pred)} frames)")
    print(f"{'':16s}" + "".join(f"{k:>11s}" for k in ("a1", "a2", "a3", "rel_mean", "rel_median")))
    for name, m in rows.items():
        print(f"{name:16s}" + "".join(f"{m[k]:11.3f}" for k in ("a1", "a2", "a3", "rel_mean", "rel_median")))


if __name__ == "__main__":
    main()
