"""Where does a dense SfM reference's depth-edge offset come from? (docs/sfm.md)

    python benchmarks/depth_edge_offset.py TRUTH REF [--every 60] [--windows 3,7,11]

TRUTH is a rendered sequence with mesh.ply, REF `endosim sfm TRUTH --depth dense`'s output. For
every `--every`-th REF frame (from 20 on), the shift (dx, dy) that best lays the true depth's
edges (gradient magnitude of log depth) onto another depth's, by normalised correlation over
shifts of up to 4 px, for: the true mesh ray cast at the true poses (the ray cast itself), the
true mesh at REF's poses (the SfM orientations), the plane sweep (train/mvs.py) at the true
poses and frames for each NCC window (the stereo), REF's mesh at the true poses, and REF's depth.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from endosim import format as fmt  # noqa: E402
from endosim.ply import read_ply  # noqa: E402
from real.sfm_reference import mesh_depths  # noqa: E402
from train import mvs  # noqa: E402

MAX_SHIFT, BORDER = 4, 6
SOURCES = (-6, 6, -12, 12)          # the plane sweep's source frames, relative to the reference


def edges(depth: np.ndarray) -> np.ndarray:
    log = np.log(np.where(depth > 0, depth, np.nan))
    gy, gx = np.gradient(log)
    return np.nan_to_num(np.hypot(gx, gy))


def best_shift(depths: list[np.ndarray], truths: list[np.ndarray]) -> tuple[tuple[int, int], float, float]:
    """((dx, dy), mean correlation there, at no shift): the true edges moved by (dx, dy)."""
    score = {}
    for d, t in zip(depths, truths):
        a, b = edges(d)[BORDER:-BORDER, BORDER:-BORDER], edges(t)
        for dy in range(-MAX_SHIFT, MAX_SHIFT + 1):
            for dx in range(-MAX_SHIFT, MAX_SHIFT + 1):
                s = np.roll(b, (dy, dx), axis=(0, 1))[BORDER:-BORDER, BORDER:-BORDER]
                score[dx, dy] = score.get((dx, dy), 0.0) + (a * s).sum() / np.sqrt((a * a).sum() * (s * s).sum())
    best = max(score, key=score.get)
    return best, score[best] / len(depths), score[0, 0] / len(depths)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("truth")
    ap.add_argument("ref")
    ap.add_argument("--every", type=int, default=60)
    ap.add_argument("--windows", default="3,7,11")
    args = ap.parse_args(argv)
    truth, ref = fmt.read_sequence(args.truth), fmt.read_sequence(args.ref)
    frames = ref.meta["source"]["frames"]           # REF frame k is truth frame frames[k]
    ks = [k for k in range(20, len(ref) - 20, args.every)
          if all(0 <= frames[k] + o < len(truth) for o in SOURCES)]
    W, H, K = truth.width, truth.height, truth.K
    true_poses = truth.poses[[frames[k] for k in ks]]
    gt = [truth.depth(frames[k]) for k in ks]
    mesh, ref_mesh = read_ply(truth.path / "mesh.ply"), read_ply(ref.path / "mesh.ply")
    rows = [("the true mesh at the true poses", mesh_depths(*mesh, K, W, H, true_poses, False)),
            ("the true mesh at REF's poses", mesh_depths(*mesh, K, W, H, ref.poses[ks], False))]
    for window in (int(w) for w in args.windows.split(",")):
        settings, sweeps = mvs.MvsSettings(window=window), []
        for k in ks:
            r, src = frames[k], [frames[k] + o for o in SOURCES]
            T = torch.from_numpy(np.linalg.inv(truth.poses[src]) @ truth.poses[r]).float()
            valid = gt[len(sweeps)][gt[len(sweeps)] > 0]
            sweeps.append(mvs.sweep(mvs.gray(truth.rgb(r)), torch.stack([mvs.gray(truth.rgb(i)) for i in src]), T,
                                    torch.from_numpy(K).float(), 0.7 * np.percentile(valid, 2),
                                    1.4 * np.percentile(valid, 98), settings).numpy())
        rows.append((f"the plane sweep at the true poses, {window} x {window} NCC", sweeps))
    rows += [("REF's mesh at the true poses", mesh_depths(*ref_mesh, K, W, H, true_poses, False)),
             ("REF's depth", [ref.depth(k) for k in ks])]
    print(f"{len(ks)} frames of {args.ref} against {args.truth}\n")
    print("| depth | best shift px | correlation there / at 0 |\n|---|---|---|")
    for name, depths in rows:
        (dx, dy), there, at0 = best_shift(depths, gt)
        print(f"| {name} | ({dx}, {dy}) | {there:.2f} / {at0:.2f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
