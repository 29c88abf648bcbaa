"""Print how well the rendered ground truth agrees with itself, flat vs spotlight lighting.

For each scene: render a short sequence, warp frame t+1 into t with the stored depth and poses,
and print the mean absolute error (intensities in [0, 1]) over valid, unoccluded pixels, at the
true pose and with 1 mm / 1 degree errors.

Then the light model's gate (docs/light.md): on the fast spotlit test scene of
tests/light_scene.py, the true-depth-and-pose warp error at gaps 1, 2, 4 frames flat-lit,
spotlit, and spotlit relit by train.lighting (torch, train.geometry.warp); and on a specular
version of that scene, the relit error with and without the saturation mask.

    .venv/bin/python benchmarks/gt_consistency.py [--frames 12] [--seed 3] [--light-only]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from endosim import (
    config,  # noqa: E402
    format as fmt,
)
from endosim.rotations import relative_pose  # noqa: E402
from light_scene import gt_warp_errors, render_light_scene  # noqa: E402
from sim.generate import generate_sequence  # noqa: E402
from warp_numpy import rotation, translation, warp  # noqa: E402


def mean_error(seq, perturb=None) -> float:
    errs = []
    for t in range(len(seq) - 1):
        T = relative_pose(seq.poses[t + 1], seq.poses[t])
        if perturb is not None:
            T = perturb @ T
        warped, valid = warp(seq.rgb(t + 1) / 255.0, seq.depth(t), T, seq.K, depth_s=seq.depth(t + 1))
        errs.append(np.abs(warped - seq.rgb(t) / 255.0)[valid].mean())
    return float(np.mean(errs))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=12)
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--light-only", action="store_true", help="only the light model's tables")
    ap.add_argument("--translucent", action="store_true",
                    help="the light gate on the default's translucent wall (the tests' is opaque)")
    args = ap.parse_args()
    if not args.light_only:
        consistency(args)
    light_gate(args)


def light_gate(args) -> None:
    from train.lighting import Compensation, SpotLight
    with tempfile.TemporaryDirectory() as tmp:
        wall = {"translucent": args.translucent}
        spot = fmt.read_sequence(render_light_scene(Path(tmp) / "spot", "spot", seed=args.seed, frames=13, **wall))
        flat = fmt.read_sequence(render_light_scene(Path(tmp) / "flat", "flat", seed=args.seed, frames=13, **wall))
        steps = np.linalg.norm(np.diff(spot.poses[:, :3, 3], axis=0), axis=1)
        print(f"\nlight model gate: tests/light_scene.py, {spot.width}x{spot.height}, {len(spot)} frames, "
              f"mean step {steps.mean():.2f} mm, {'translucent' if args.translucent else 'opaque'} wall; "
              "mean |warped - target| at the true depth and pose")
        light = SpotLight.from_meta(spot.meta["light"])
        comp = lambda lt, **kw: Compensation.for_meta(lt, spot.meta, **kw)   # noqa: E731  (its tone curve)
        rows = {"flat-lit": ("flat", comp(light)), "spotlit": ("spot", comp(light)),
                "spotlit modelled": ("modelled", comp(light)),
                "  without S": ("modelled", comp(SpotLight(1.5, 1.5))),
                "  without gain": ("modelled", comp(light, gain=False))}
        gaps = (1, 2, 4)
        print(f"{'':20s}" + "".join(f"{'gap ' + str(g):>10s}" for g in gaps))
        for name, (key, comp) in rows.items():
            print(f"{name:20s}" + "".join(f"{gt_warp_errors(spot, flat, g, comp)[key]:10.4f}" for g in gaps))

        spec = fmt.read_sequence(render_light_scene(Path(tmp) / "spec", "spot", specular=0.2,
                                                    seed=args.seed, frames=13, **wall))
        sat = np.mean([(np.array(spec.rgb(i)).max(axis=2) >= 250).mean() for i in range(len(spec))])
        print(f"\nspecular 0.2 (roughness {spec.meta['source']['config']['render']['roughness']}), "
              f"{100 * sat:.2f} % of pixels saturated: spotlit modelled")
        print(f"{'':20s}" + "".join(f"{'gap ' + str(g):>10s}" for g in gaps))
        for name, comp in (("saturation mask", Compensation.for_meta(light, spec.meta)),
                           ("no saturation mask", Compensation.for_meta(light, spec.meta, saturation=2.0))):
            print(f"{name:20s}" + "".join(f"{gt_warp_errors(spec, flat, g, comp)['modelled']:10.4f}" for g in gaps))


def consistency(args) -> None:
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
