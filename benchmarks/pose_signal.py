"""How strongly the photometric pose loss points at the true motion, from ground truth (issue 29,
item 4; docs/ablation.md, "The pose signal").

    .venv/bin/python benchmarks/pose_signal.py DATA [DATA...] [--strides 1,2,4,7,10,14] [--pairs 96]
        [--size 96x64] [--automask DEG] [--descend STEPS]

For every stride and `--pairs` (target, target + stride) pairs spread evenly over the given
sequences (red channel, at the sequences' own size or --size, as the trainer resizes), it warps
the source with the TRUE depth and a pose at identity, where an untrained pose network starts,
and takes the gradient of the photometric error (eq. 1, as generalized's L_r->p, averaged over
the valid pixels) with respect to the rotation and translation vectors. It prints the cosine
between the descent direction (minus the gradient) and the true motion, median over the pairs,
for rotation and translation direction, and for the pairs rotating more than 10 degrees. The
automask is left out: at identity the warped source is the source itself and the automask masks
every pixel, so the loss's gradient there is that of the plain error.

With --descend STEPS, it also lets free poses, one per pair, descend from identity by Adam on the
same error (no network in between) and prints where they end: whether the loss itself leads to
the true rotation from where an untrained pose network starts.

Then, at strides 4 and 14, the photometric error at the true depth and pose against the
exposure ratio e_t / e_s of the pair (meta.json "exposures"), binned, beside not moving at all.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from train.data import TripletDataset  # noqa: E402
from train.geometry import mat_to_pose_vec, pose_vec_to_mat, warp  # noqa: E402
from train.losses import masked_mean, photometric_error  # noqa: E402
from train.metrics import pair_rotation_errors  # noqa: E402

EXPOSURE_BINS = (1.0, 1.1, 1.3, math.inf)   # max(r, 1/r): within 10 %, 10-30 %, beyond 30 %


def pairs(data: list[str], stride: int, count: int, size: tuple[int, int] | None = None) -> dict:
    ds = TripletDataset(data, size=size, channels="red", stride=stride)
    picks = np.unique(np.linspace(0, len(ds) - 1, min(count, len(ds))).astype(int))
    return torch.utils.data.default_collate([ds[int(i)] for i in picks])


def error_at(b: dict, T: torch.Tensor, automask: bool = False) -> torch.Tensor:
    """(B,) mean photometric error of warping 'next' into the target with the true depth and T;
    with automask, only over the pixels the automask (eq. 4) keeps: where warping with T beats
    not warping at all (the loss's own mask, without the minimum over two sources)."""
    warped, valid = warp(b["next"], b["depth"], T, b["K"])
    pe = photometric_error(b["target"], warped)
    keep = valid.bool()
    if automask:
        with torch.no_grad():
            keep = keep & (pe < photometric_error(b["target"], b["next"]))
    return torch.stack([masked_mean(pe[i], keep[i]) for i in range(len(pe))])


def cosine(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a * b).sum(-1) / (a.norm(dim=-1) * b.norm(dim=-1)).clamp(min=1e-12)


def signal(b: dict, start_deg: float = 0.0, masked: bool = False, seed: int = 0) -> dict[str, float]:
    """The cosines at identity, or with start_deg at a random pose of that rotation (and a
    translation of the same relative size), as an untrained pose network's small output."""
    n = len(b["target"])
    g = torch.Generator().manual_seed(seed)
    aa0 = torch.nn.functional.normalize(torch.randn(n, 3, generator=g), dim=-1) * math.radians(start_deg)
    t0 = torch.nn.functional.normalize(torch.randn(n, 3, generator=g), dim=-1) * math.radians(start_deg)
    aa = aa0.clone().requires_grad_(True)
    t = t0.clone().requires_grad_(True)
    error_at(b, pose_vec_to_mat(aa, t), automask=masked).sum().backward()
    true_aa, true_t = mat_to_pose_vec(b["T_next_t"])
    rot, trans = cosine(-aa.grad, true_aa), cosine(-t.grad, true_t)
    big = true_aa.norm(dim=-1) > math.radians(10)
    return {"rotation": float(rot.median()), "translation": float(trans.median()),
            "rotation >10 deg": float(rot[big].median()) if big.any() else float("nan"), "big": int(big.sum()),
            "pairs": len(rot), "degrees": float(true_aa.norm(dim=-1).rad2deg().median())}


def descend(b: dict, steps: int, lr: float = 2e-3, masked: bool = False) -> dict[str, float]:
    """Free poses, one per pair, from identity, by Adam on the photometric error at the true
    depth: where the loss itself leads, with no network in between. Median rotation error of
    the result and of identity against the true motion, degrees."""
    n = len(b["target"])
    aa = torch.zeros(n, 3, requires_grad=True)
    t = torch.zeros(n, 3, requires_grad=True)
    opt = torch.optim.Adam([aa, t], lr=lr)
    for _ in range(steps):
        opt.zero_grad()
        error_at(b, pose_vec_to_mat(aa, t), automask=masked).sum().backward()
        opt.step()
    with torch.no_grad():
        reached = pair_rotation_errors(pose_vec_to_mat(aa, t).numpy(), b["T_next_t"].numpy())
    still = pair_rotation_errors(np.broadcast_to(np.eye(4), (n, 4, 4)), b["T_next_t"].numpy())
    return {"reached": float(np.median(reached)), "identity": float(np.median(still)),
            "closer": float(np.mean(reached < still))}


def exposure_table(b: dict) -> list[tuple[str, int, float, float]]:
    with torch.no_grad():
        truth = error_at(b, b["T_next_t"])
        still = error_at(b, torch.eye(4).expand_as(b["T_next_t"]))
    r = b["exposure_ratio_next"] if "exposure_ratio_next" in b else torch.ones(len(truth))
    spread = torch.maximum(r, 1 / r)
    rows = []
    for lo, hi in zip(EXPOSURE_BINS[:-1], EXPOSURE_BINS[1:]):
        m = (spread >= lo) & (spread < hi)
        label = f"{lo:.1f}-{hi:.1f}" if math.isfinite(hi) else f">= {lo:.1f}"
        rows.append((label, int(m.sum()), float(truth[m].mean()) if m.any() else float("nan"),
                     float(still[m].mean()) if m.any() else float("nan")))
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", nargs="+", help="sequence or dataset folders (with depth, poses and exposures)")
    ap.add_argument("--strides", default="1,2,4,7,10,14")
    ap.add_argument("--pairs", type=int, default=96)
    ap.add_argument("--size", help="WxH to resize to, as the trainer does (default: the data's size)")
    ap.add_argument("--automask", metavar="DEG", type=float, help="also the cosines at a random start DEG "
                    "degrees from identity, without and with the automask (where the loss's mask lets a "
                    "pose gradient through at all)")
    ap.add_argument("--descend", metavar="STEPS", type=int, help="also descend free per-pair poses from "
                    "identity for STEPS Adam steps on the error at the true depth (no network), without and "
                    "with the automask, and print where they end")
    args = ap.parse_args()
    strides = [int(s) for s in args.strides.split(",")]
    size = tuple(int(v) for v in args.size.split("x")) if args.size else None
    print(f"{' '.join(args.data)}: {args.pairs} pairs per stride, red channel, the true depth"
          + (f", at {args.size}" if size else ""))
    print(f"{'stride':>6s} {'pairs':>5s} {'median deg':>10s} {'cos rotation':>12s} {'cos translation':>15s} "
          f"{'cos rot >10 deg (n)':>20s}")
    batches = {}
    for s in strides:
        batches[s] = b = pairs(args.data, s, args.pairs, size)
        r = signal(b)
        print(f"{s:6d} {r['pairs']:5d} {r['degrees']:10.2f} {r['rotation']:12.2f} {r['translation']:15.2f} "
              f"{r['rotation >10 deg']:14.2f} ({r['big']})", flush=True)
    if args.automask is not None:
        print(f"\nat a random start {args.automask} deg from identity: cosine of the descent direction, "
              "median over the pairs, without / with the automask")
        print(f"{'stride':>6s} {'cos rotation':>16s} {'cos translation':>16s}")
        for s in strides:
            plain, masked = (signal(batches[s], args.automask, m) for m in (False, True))
            print(f"{s:6d} {plain['rotation']:7.2f} / {masked['rotation']:5.2f} "
                  f"{plain['translation']:7.2f} / {masked['translation']:5.2f}", flush=True)
    if args.descend:
        print(f"\nfree poses from identity after {args.descend} Adam steps (lr 2e-3): median rotation error, "
              "degrees, without / with the automask; identity's; share of pairs ending closer than identity")
        print(f"{'stride':>6s} {'reached':>15s} {'identity':>9s} {'closer':>13s}")
        for s in strides:
            plain, masked = (descend(batches[s], args.descend, masked=m) for m in (False, True))
            print(f"{s:6d} {plain['reached']:6.2f} / {masked['reached']:6.2f} {plain['identity']:9.2f} "
                  f"{plain['closer']:5.2f} / {masked['closer']:4.2f}", flush=True)
    for s in (4, 14):
        b = batches.get(s) or pairs(args.data, s, args.pairs, size)
        print(f"\nstride {s}: photometric error at the true depth and pose by exposure ratio max(r, 1/r)")
        print(f"{'ratio':>10s} {'pairs':>5s} {'at truth':>9s} {'not moving':>10s}")
        for label, n, truth, still in exposure_table(b):
            print(f"{label:>10s} {n:5d} {truth:9.4f} {still:10.4f}")


if __name__ == "__main__":
    main()
