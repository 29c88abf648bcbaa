"""`endosim view`: a sequence, prediction or evaluation as a rerun recording (train/view.py)."""

from __future__ import annotations

from cli import checks
from train.options import VIEW_INSTALL_HINT, VIEW_MAX_FRAMES

__all__ = ["add", "check", "run"]


def add(sub) -> None:
    v = sub.add_parser(
        "view", help="a sequence, prediction or evaluation as a rerun recording (needs endosim[view])",
        description="Log a sequence (frames, depth, camera path with a pinhole per frame, mesh), a "
                    "prediction beside its reference, or an evaluation's clouds and figures to a rerun "
                    f"recording. Needs rerun-sdk: {VIEW_INSTALL_HINT}. docs/export.md.")
    v.add_argument("path", metavar="SEQ|PRED|EVAL", help="sequence, `endosim predict` or `endosim eval` folder")
    where = v.add_mutually_exclusive_group(required=True)
    where.add_argument("--out", help="the .rrd file to write (open it with `rerun FILE.rrd`)")
    where.add_argument("--spawn", action="store_true", help="open a rerun viewer and stream to it")
    v.add_argument("--every", type=int, default=None,
                   help=f"log every N-th frame (default: enough to log at most {VIEW_MAX_FRAMES} frames)")
    v.add_argument("--no-mesh", dest="mesh", action="store_false", help="leave mesh.ply out")
    v.add_argument("--overwrite", action="store_true",
                   help="replace an --out file that is not this command's recording of the same input")
    v.set_defaults(func=run, check=check)


def check(a) -> None:
    checks.path("SEQ|PRED|EVAL", a.path)
    checks.path("--out", a.out)


def run(args) -> None:
    from train.view import view
    summary = view(args.path, out=args.out, spawn=args.spawn, every=args.every, mesh=args.mesh,
                   overwrite=args.overwrite)
    what = (f"{len(summary['sequences'])} sequence(s), {summary['clouds']} point cloud(s)"
            if summary["kind"] == "evaluation" else f"{summary['frames']} frame(s), every {summary['every']}")
    print(f"{summary['kind']} {args.path}: {what} -> {summary['out'] or 'a rerun viewer'}")
