"""`endosim export-colmap`: a sequence as a COLMAP text model."""

from __future__ import annotations

from pathlib import Path

from cli import checks
from endosim import outputs

__all__ = ["add", "check", "run"]


def add(sub) -> None:
    x = sub.add_parser("export-colmap", help="write a sequence as a COLMAP text model")
    x.add_argument("path", help="sequence folder")
    x.add_argument("--out", required=True, help="folder for cameras.txt, images.txt, points3D.txt")
    x.add_argument("--overwrite", action="store_true", help=checks.OVERWRITE_FOLDER_HELP)
    x.set_defaults(func=run, check=check)


def check(a):
    checks.path("path", a.path)
    checks.path("--out", a.out)
    return outputs.claim_folder(a.out, a.overwrite, command="export-colmap", inputs=[a.path])


def run(args) -> None:
    from real.colmap import export_sequence
    out = export_sequence(args.path, args.out)
    print(f"wrote {out}/cameras.txt, images.txt, points3D.txt (images: {Path(args.path) / 'rgb'})")
