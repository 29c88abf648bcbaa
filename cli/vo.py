"""`endosim vo`: the classical visual-odometry baseline (OpenCV), scored like Table II."""

from __future__ import annotations

from cli import checks
from endosim import outputs

__all__ = ["add", "check", "run"]


def add(sub) -> None:
    o = sub.add_parser("vo", help="the classical visual-odometry baseline (OpenCV), scored as Table II")
    o.add_argument("--data", required=True, nargs="+", help="sequence or dataset folders")
    o.add_argument("--out", required=True, help="folder for metrics.json, metrics.md and figures")
    o.add_argument("--overwrite", action="store_true", help=checks.OVERWRITE_FOLDER_HELP)
    o.set_defaults(func=run, check=check)


def check(a):
    checks.paths("--data", a.data)
    checks.path("--out", a.out)
    return outputs.claim_folder(a.out, a.overwrite, command="vo", inputs=a.data)


def run(args) -> None:
    from train.evaluate import evaluate_vo
    results = evaluate_vo(args.data, args.out)
    for name, r in results.sequences.items():
        p = r["pose"]
        print(f"{name}: tracked {p['tracked']:.1%} of steps; rot {p['rot_mean']:.4f}, "
              f"trans {p['trans_mean']:.2f} mm")
    print(f"wrote {args.out}/metrics.json, metrics.md and trajectory figures")
