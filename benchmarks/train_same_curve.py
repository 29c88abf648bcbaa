"""Does the current code train as the baseline commit did? The loss curve of a short run of each
row on both code versions with the same seed, beside the baseline's curve with another seed (the
spread that seeds alone give), as a figure and as numbers (docs/benchmarks.md).

    .venv/bin/python benchmarks/train_same_curve.py --baseline COMMIT [--rows direct,generalized+light]
        [--steps 60] [--size 96x64] [--out curves.png]

Per row it prints the mean |difference| of the smoothed total loss (a running mean over 10
steps) between the versions at seed 0, and between seeds 0 and 1 on the baseline: a change that
keeps the numbers has the first well below the second.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train_speed import REPO, baseline_tree, medium_subject  # noqa: E402

from train.methods import VARIANTS  # noqa: E402

CHILD = r"""
import json, sys, tempfile
from pathlib import Path
from train.config import make_config
from train.trainer import train
a = json.loads(sys.argv[1])
cfg = make_config(a["method"], [a["data"]], "medium", width=a["width"], height=a["height"], epochs=1,
                  steps_per_epoch=a["steps"], seed=a["seed"], **a["overrides"])
with tempfile.TemporaryDirectory() as d:
    train(cfg, d + "/run", progress=False)
    print(json.dumps([json.loads(line)["total"] for line in open(Path(d) / "run" / "log.jsonl")]))
"""


def curve(tree: Path, spec: dict) -> np.ndarray:
    out = subprocess.run([sys.executable, "-c", CHILD, json.dumps(spec)], cwd=tree, capture_output=True,
                         text=True, env={**os.environ, "PYTHONPATH": str(tree)})
    if out.returncode:
        raise SystemExit(f"training in {tree} failed:\n{out.stderr[-3000:]}")
    return np.array(json.loads(out.stdout.strip().splitlines()[-1]))


def smooth(x: np.ndarray, n: int = 10) -> np.ndarray:
    return np.convolve(x, np.ones(n) / n, mode="valid")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", required=True)
    ap.add_argument("--rows", default="direct,generalized+light")
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--size", default="96x64")
    ap.add_argument("--data", type=Path)
    ap.add_argument("--work", type=Path, default=REPO / ".bench")
    ap.add_argument("--out", type=Path, default=REPO / ".bench" / "same_curve.png")
    args = ap.parse_args()
    rows = [r.strip() for r in args.rows.split(",")]
    data = args.data or medium_subject(args.work)
    width, height = (int(v) for v in args.size.split("x"))
    trees = {"baseline": baseline_tree(args.baseline, args.work), "current": REPO}
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, len(rows), figsize=(4.5 * len(rows), 3.2), squeeze=False)
    print(f"{args.steps} steps at {args.size}, medium preset, {data}; baseline {args.baseline}")
    print(f"{'row':>18s} {'|current - baseline|, seed 0':>30s} {'|seed 1 - seed 0|, baseline':>28s}")
    for ax, row in zip(axes[0], rows):
        spec = {"method": VARIANTS[row]["method"], "data": str(data), "width": width, "height": height,
                "steps": args.steps, "overrides": {k: v for k, v in VARIANTS[row].items() if k != "method"}}
        runs = {(name, seed): curve(trees[name], {**spec, "seed": seed})
                for name, seed in (("baseline", 0), ("current", 0), ("baseline", 1))}
        s = {k: smooth(v) for k, v in runs.items()}
        versions = np.abs(s["current", 0] - s["baseline", 0]).mean()
        seeds = np.abs(s["baseline", 1] - s["baseline", 0]).mean()
        print(f"{row:>18s} {versions:30.5f} {seeds:28.5f}", flush=True)
        for (name, seed), style in ((("baseline", 0), "-"), (("current", 0), "--"), (("baseline", 1), ":")):
            ax.plot(np.arange(1, args.steps + 1), runs[name, seed], style, lw=1, label=f"{name}, seed {seed}")
        ax.set_title(row, fontsize=9)
        ax.set_xlabel("step", fontsize=8)
        ax.set_ylabel("total loss", fontsize=8)
        ax.legend(fontsize=7)
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=90)
    print(f"figure: {args.out}")


if __name__ == "__main__":
    main()
