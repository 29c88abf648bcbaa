"""The ``export`` subcommand: ``add_parser(subparsers)`` adds it, ``run(args)`` executes it.

Self-contained so that the CLI only has to call these two (the CLI's own module is being
moved; docs/export.md says how it is wired)."""

from __future__ import annotations

import argparse

from real.exporters import LAYOUTS, export_sequence
from real.exporters.simcol3d import DEFAULT_SCENE


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``export SEQ --layout L --out DIR [--scene S] [--overwrite]`` to an argparse subparsers."""
    x = subparsers.add_parser(
        "export", help="write a sequence in a public dataset's own layout (c3vd, simcol3d, scared, tum, colmap)",
        description="Write a sequence as the dataset ships it (file names, encodings, pose files, "
                    "intrinsics), with EXPORT.md saying what was written and what was clipped or lost. "
                    "The inverse of `endosim import`; docs/export.md.")
    x.add_argument("path", metavar="SEQ", help="sequence folder")
    x.add_argument("--layout", required=True, choices=list(LAYOUTS), help="the dataset layout to write")
    x.add_argument("--out", required=True, help="folder to write the layout into")
    x.add_argument("--scene", default=DEFAULT_SCENE,
                   help=f"SimCol3D's trajectory name: Frames_<scene>, SavedPosition_<scene>.txt (default {DEFAULT_SCENE})")
    x.add_argument("--overwrite", action="store_true",
                   help="replace the files this command writes in an --out that holds something else (its own "
                        "earlier export of SEQ in the same layout is replaced without it)")
    x.set_defaults(func=run)
    return x


def run(args: argparse.Namespace) -> None:
    report = export_sequence(args.path, args.out, args.layout, overwrite=args.overwrite, scene=args.scene)
    print(f"wrote the {args.layout} layout of {args.path} into {args.out} (see {args.out}/EXPORT.md)")
    for line in report.lost:
        print(f"  lost: {line}")
