"""`endosim perturb`: a copy of a sequence whose references carry errors of a known kind and size
(real/perturb.py, docs/perturb.md)."""

from __future__ import annotations

import math

from cli import checks
from endosim import EndosimError, outputs

__all__ = ["add", "perturbation", "check", "run"]

# real.perturb.Perturbation's fields, each the dest of its flag (--rot-noise-deg ...): the units in the names
FIELDS = ("rot_noise_deg", "trans_noise_mm", "drift_deg", "drift_mm", "scale", "depth_noise", "depth_bias_mm",
          "depth_blur_mm", "holes")


def add(sub) -> None:
    p = sub.add_parser("perturb",
                       help="a copy of a sequence whose depth and poses carry errors of a known kind and size",
                       description="Write a copy of SEQ whose references (depth maps, poses.txt) carry errors of a "
                       "known kind and size, drawn from --seed and recorded in meta.json source; the frames are the "
                       "source's files, hard-linked. Pose noise and drift are applied in the camera frame; --scale "
                       "scales translations and depth together (docs/perturb.md).")
    p.add_argument("path", metavar="SEQ", help="sequence folder")
    p.add_argument("--out", required=True, help="the perturbed sequence's folder")
    p.add_argument("--rot-noise-deg", type=float, default=0.0, metavar="DEG",
                   help="per-frame rotation error, RMS angle in degrees (about the camera's centre)")
    p.add_argument("--trans-noise-mm", type=float, default=0.0, metavar="MM",
                   help="per-frame translation error, RMS length in mm (camera axes)")
    p.add_argument("--drift-deg", type=float, default=0.0, metavar="DEG", help="rotation drift, degrees per 100 frames")
    p.add_argument("--drift-mm", type=float, default=0.0, metavar="MM", help="translation drift, mm per 100 frames")
    p.add_argument("--scale", type=float, default=1.0, metavar="F",
                   help="global scale error: camera centres and depth times F (1: none)")
    p.add_argument("--depth-noise", type=float, default=0.0, metavar="SD",
                   help="multiplicative depth noise per pixel: depth x exp(SD z), z standard normal (0.05: ~5 %%)")
    p.add_argument("--depth-bias-mm", type=float, default=0.0, metavar="MM", help="added to every valid depth, mm")
    p.add_argument("--depth-blur-mm", type=float, default=0.0, metavar="MM",
                   help="Gaussian blur of the surface, sigma in mm (in pixels: MM x fx / the frame's median depth)")
    p.add_argument("--holes", type=float, default=0.0, metavar="FRAC",
                   help="fraction of each frame's valid depth pixels set to 0 (no depth), in [0, 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--overwrite", action="store_true", help="replace a sequence in --out made otherwise")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run, check=check)


def perturbation(a):
    from real.perturb import Perturbation
    return Perturbation(**{field: getattr(a, field) for field in FIELDS})


def check(a) -> None:
    checks.path("SEQ", a.path)
    checks.path("--out", a.out)
    checks.folders("SEQ", [a.path])
    checks.int_range("--seed", a.seed, 0, checks.MAX_SEED)
    for flag in ("rot_noise_deg", "trans_noise_mm", "drift_deg", "drift_mm", "depth_noise", "depth_blur_mm"):
        checks.positive("--" + flag.replace("_", "-"), getattr(a, flag), allow_zero=True)
    checks.positive("--scale", a.scale)
    if not math.isfinite(a.depth_bias_mm):
        raise EndosimError(f"--depth-bias-mm must be a finite number, got {a.depth_bias_mm}")
    if not 0 <= a.holes < 1:
        raise EndosimError(f"--holes must be in [0, 1), got {a.holes}")
    outputs.refuse_unusable(a.out, [a.path])


def run(args) -> None:
    from real.perturb import perturb_sequence
    out = perturb_sequence(args.path, args.out, perturbation(args), seed=args.seed, overwrite=args.overwrite,
                           progress=not args.quiet)
    print(f"wrote {out}: the references of {args.path} perturbed (meta.json source says how)")
