"""`endosim eval`: score a checkpoint as the paper does, or as published work does (--protocol)."""

from __future__ import annotations

from cli import checks
from endosim import EndosimError, outputs
from train.options import PROTOCOLS, SCALING_TO_PROTOCOL  # torch-free: the names only

__all__ = ["add", "check", "run"]


def add(sub) -> None:
    e = sub.add_parser("eval", help="score a checkpoint as the paper does (Tables I and II, figures)")
    e.add_argument("--ckpt", required=True, help="RUN/last.pt")
    e.add_argument("--data", required=True, nargs="+", help="sequence or dataset folders")
    e.add_argument("--out", required=True, help="folder for metrics.json, metrics.md and figures")
    e.add_argument("--protocol", choices=PROTOCOLS, help=(
        "how depth and pose are aligned and scored (docs/protocols.md): paper (default: one scale per "
        "sequence, APE over 150-frame groups), monodepth2 (per-frame median scaling, 150 mm cap, 5-frame "
        "ATE), scale-shift (per-frame scale and shift of inverse depth, as MiDaS), simcol3d (the "
        "SimCol3D challenge's metrics: median ATE and RTE)"))
    e.add_argument("--scaling", choices=tuple(SCALING_TO_PROTOCOL), help=(
        "an alias of --protocol: sequence = paper, median = monodepth2"))
    e.add_argument("--half-fov-deg", type=float, default=50.0, metavar="DEG", help=(
        "on a wide-angle test sequence, also score depth inside and outside this angle off the axis "
        "(default 50: the half field of view of the default 100-degree pinhole; docs/optics.md)"))
    e.add_argument("--overwrite", action="store_true", help=checks.OVERWRITE_FOLDER_HELP)
    e.set_defaults(func=run, check=check)


def check(a):
    checks.path("--ckpt", a.ckpt)
    if not 0 < a.half_fov_deg < 180:
        raise EndosimError(f"--half-fov-deg must be in (0, 180) degrees, got {a.half_fov_deg:g}")
    checks.paths("--data", a.data)
    checks.path("--out", a.out)
    return outputs.claim_folder(a.out, a.overwrite, command="eval", inputs=[a.ckpt, *a.data])


def run(args) -> None:
    from train.evaluate import evaluate
    from train.protocols import TABLE_KEYS, resolve
    protocol = resolve(args.protocol, args.scaling)        # a conflict is an error before any work
    results = evaluate(args.ckpt, args.data, args.out, protocol=protocol, half_fov_deg=args.half_fov_deg)
    if results.camera_note:
        print(results.camera_note)
    depth_keys, pose_keys = TABLE_KEYS[protocol]
    for name, r in results.sequences.items():
        d, p = r["depth"], r["pose"]
        if protocol == "paper":
            print(f"{name}: a1 {d['a1']:.3f}, rel {d['rel_mean']:.3f}; rot {p['rot_mean']:.4f}, "
                  f"trans {p['trans_mean']:.2f} mm; rpe rot {p['rpe_rot_mean']:.3f} deg")
        else:
            print(f"{name} ({protocol}): " + ", ".join(f"{k} {d[k]:.4g}" for k in depth_keys) + "; "
                  + ", ".join(f"{k} {p[k]:.4g}" for k in pose_keys))
    print(f"wrote {args.out}/metrics.json, metrics.md and figures; "
          f"inference {results.inference_fps:.1f} frames/s (depth + pose)")
