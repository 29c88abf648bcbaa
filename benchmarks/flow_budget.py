"""Can a photometric loss see depth at this size and stride? Flow statistics from ground truth.

For the training subjects of a preset (subjects 3-6 of `endosim dataset --seed S`, paths only:
depth is ray-cast from the mesh at the training size, no image is rendered), print for each
stride the median optical flow between a target and its sources (px), and the median shift a
10 % depth error causes (px) — the signal the depth network learns from. The `medium` preset
asks for at least 1.5 px and 0.3 px; the rendering noise of a 4-16 spp frame is a few tenths of
a pixel's worth of intensity, so below ~0.3 px a depth error is invisible.

    .venv/bin/python benchmarks/flow_budget.py [--size 160x128] [--strides 1,2,3,4,6] [--frames 300] [--seed 0]
"""

from __future__ import annotations

import argparse

import numpy as np

from endosim import config
from endosim.motion import flow_and_depth_shift
from endosim.rotations import relative_pose


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", default="160x128", help="training size WxH")
    ap.add_argument("--strides", default="1,2,3,4,6")
    ap.add_argument("--frames", type=int, default=300, help="frames per subject")
    ap.add_argument("--seed", type=int, default=0, help="dataset seed (subject k has seed + k)")
    ap.add_argument("--targets", type=int, default=30, help="target frames sampled per subject")
    args = ap.parse_args()
    from sim import camera, render
    from sim.generate import build_subject
    w, h = (int(x) for x in args.size.split("x"))
    strides = [int(s) for s in args.strides.split(",")]
    cfg = config.load("stomach")
    K = camera.intrinsics(w, h, cfg.camera.fov_deg)
    flows = {s: [] for s in strides}
    shifts = {s: [] for s in strides}
    for k in (3, 4, 5, 6):
        sub = build_subject(cfg, args.seed + k, args.frames)
        caster = render.Renderer.depth_only(sub.lumen.vertices, sub.lumen.faces, K, w, h)
        P = sub.poses
        top = max(strides)
        targets = np.unique(np.linspace(top, len(P) - 1 - top, args.targets).astype(int))
        depth = caster.depths(P[targets])
        for s in strides:
            for d, t in zip(depth, targets):
                for src in (t - s, t + s):
                    f, e = flow_and_depth_shift(d, K, relative_pose(P[src], P[t]))
                    flows[s].append(f)
                    shifts[s].append(e)
    print(f"size {w}x{h}, subjects 3-6 of dataset seed {args.seed}, {args.frames} frames each "
          f"(K fx {K[0, 0]:.1f})")
    print(f"{'stride':>6s} {'median flow px':>15s} {'p10 flow':>9s} "
          f"{'median shift of 10 % depth px':>30s} {'p10 shift':>10s}")
    for s in strides:
        f, e = np.concatenate(flows[s]), np.concatenate(shifts[s])
        print(f"{s:6d} {np.median(f):15.2f} {np.percentile(f, 10):9.2f} {np.median(e):30.3f} "
              f"{np.percentile(e, 10):10.3f}")


if __name__ == "__main__":
    main()
