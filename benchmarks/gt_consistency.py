"""Print how well the rendered ground truth agrees with itself, flat vs spotlight lighting.

For each scene: render a short sequence, warp frame t+1 into t with the stored depth and poses,
and print the mean absolute error (intensities in [0, 1]) over valid, unoccluded pixels, at the
true pose and with 1 mm / 1 degree errors.

    .venv/bin/python benchmarks/gt_consistency.py [--frames 12] [--seed 3]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from warp_numpy import rotation, translation, warp  # noqa: E402

from endosim import config, format as fmt  # noqa: E402
from sim.generate import generate_sequence  # noqa: E402


def mean_error(seq, perturb=None) -> float:
    errs = []
    for t in range(len(seq) - 1):
        T = np.linalg.inv(seq.poses[t + 1]) @ seq.poses[t]
        if perturb is not None:
            T = perturb @ T
        warped, valid = warp(seq.rgb(t + 1) / 255.0, seq.depth(t), T, seq.K, depth_s=seq.depth(t + 1))
        errs.append(np.abs(warped - seq.rgb(t) / 255.0)[valid].mean())
    return float(np.mean(errs))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args()
    cases = {"true pose": None, "1 mm (x)": translation([1, 0, 0]), "1 mm (z)": translation([0, 0, 1]),
             "1 deg (yaw)": rotation([0, 1, 0], 1.0), "1 deg (roll)": rotation([0, 0, 1], 1.0)}
    with tempfile.TemporaryDirectory() as tmp:
        print(f"{'scene':14s}{'mean level':>12s}" + "".join(f"{c:>14s}" for c in cases))
        for scene in ("stomach_flat", "stomach"):
            out = Path(tmp) / scene
            generate_sequence(config.load(scene), args.seed, out, args.frames, progress=False)
            seq = fmt.read_sequence(out)
            level = np.mean([seq.rgb(i).mean() / 255 for i in range(len(seq))])
            print(f"{scene:14s}{level:12.3f}" + "".join(f"{mean_error(seq, p):14.4f}" for p in cases.values()))


if __name__ == "__main__":
    main()
