"""`endosim preview`: a contact sheet of frames beside colour-mapped depth."""

from __future__ import annotations

from pathlib import Path

from cli import checks
from endosim import EndosimError, outputs

__all__ = ["add", "check", "run"]


def add(sub) -> None:
    v = sub.add_parser("preview", help="contact sheet of frames beside colour-mapped depth")
    v.add_argument("path", help="sequence folder")
    v.add_argument("-o", "--output", default="sheet.png", help="PNG to write (default sheet.png)")
    v.add_argument("--frames", type=int, default=6, help="frames on the sheet (default 6)")
    v.add_argument("--overwrite", action="store_true",
                   help="replace an -o file this command did not make from this sequence")
    v.set_defaults(func=run, check=check)


def check(a):
    checks.path("path", a.path)
    checks.path("-o", a.output)
    claim = outputs.claim_file(a.output, a.overwrite, command="preview", inputs=[a.path])
    if Path(a.output).suffix.lower() != ".png":
        raise EndosimError(f"-o {a.output}: the contact sheet is a PNG; give a name ending in .png")
    checks.int_range("--frames", a.frames, 1, checks.MAX_SHEET_FRAMES)
    return claim


def run(args) -> None:
    from endosim.preview import contact_sheet
    path = contact_sheet(args.path, args.output, frames=args.frames)
    print(f"wrote {path}")
