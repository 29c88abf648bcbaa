"""`endosim export`: a sequence in a public dataset's own layout (real/exporters, docs/export.md)."""

from __future__ import annotations

from cli import checks
from real.options import EXPORT_LAYOUTS, SIMCOL3D_SCENE

__all__ = ["add", "check", "run"]


def add(sub) -> None:
    x = sub.add_parser(
        "export", help="write a sequence in a public dataset's own layout (c3vd, simcol3d, scared, tum, colmap)",
        description="Write a sequence as the dataset ships it (file names, encodings, pose files, "
                    "intrinsics), with EXPORT.md saying what was written and what was clipped or lost. "
                    "The inverse of `endosim import`; docs/export.md.")
    x.add_argument("path", metavar="SEQ", help="sequence folder")
    x.add_argument("--layout", required=True, choices=EXPORT_LAYOUTS, help="the dataset layout to write")
    x.add_argument("--out", required=True, help="folder to write the layout into")
    x.add_argument("--scene", default=SIMCOL3D_SCENE,
                   help="SimCol3D's trajectory name: Frames_<scene>, SavedPosition_<scene>.txt "
                   f"(default {SIMCOL3D_SCENE})")
    x.add_argument("--overwrite", action="store_true",
                   help="replace the files this command writes in an --out that holds something else (its own "
                        "earlier export of SEQ in the same layout is replaced without it)")
    x.set_defaults(func=run, check=check)


def check(a) -> None:
    checks.path("SEQ", a.path)
    checks.path("--out", a.out)


def run(args) -> None:
    from real.exporters import export_sequence  # claims --out itself, before writing
    report = export_sequence(args.path, args.out, args.layout, overwrite=args.overwrite, scene=args.scene)
    print(f"wrote the {args.layout} layout of {args.path} into {args.out} (see {args.out}/EXPORT.md)")
    for line in report.lost:
        print(f"  lost: {line}")
