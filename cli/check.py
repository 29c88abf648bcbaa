"""`endosim check`: whether a sequence's depth, poses, K and images agree (docs/check.md)."""

from __future__ import annotations

from pathlib import Path

from cli import checks
from endosim import EndosimError, outputs

__all__ = ["add", "check", "run"]


def add(sub) -> None:
    ck = sub.add_parser("check", help="ground-truth self-consistency of a sequence: warp, depth, RGB/depth alignment",
                        description=(
        "Check that a sequence's depth, poses, K and images agree (docs/check.md): the photometric warp "
        "error at the true depth and pose for gaps 1, 2, 4 against +-1 px, +-1 deg, +-1 mm perturbations; "
        "depth consistency between frames and the reading of K and poses it prefers (transposed or "
        "inverse poses, half-pixel centre, swapped fx/fy, focal +-5 %%); the offset between depth and "
        "image edges. One verdict per check: consistent, suspect (...) or inconsistent (...)."))
    ck.add_argument("path", metavar="SEQ", help="sequence folder with depth (mm) and poses")
    ck.add_argument("--out", help="folder for check.json, check.txt, check.png (default ./check_<SEQ name>)")
    ck.add_argument("--overwrite", action="store_true",
                    help="replace the report files in an --out that holds something else than this check's own "
                    "earlier report of SEQ (that one is replaced without it)")
    ck.add_argument("--strict", action="store_true",
                    help="exit 1 unless every check is consistent (one not checked fails it too)")
    ck.set_defaults(func=run, check=check)


def check(a):
    checks.path("SEQ", a.path)
    if a.out is not None:
        checks.path("--out", a.out)
    else:     # the default report folder, in the current one (decided here: it is claimed here)
        a.out = f"check_{Path(a.path).resolve().name}"
    return outputs.claim_folder(a.out, a.overwrite, command="check", inputs=[a.path])


def run(args) -> None:
    from endosim.check import check_sequence, failed_checks, load_checkable, report_text, write_report
    out = Path(args.out)            # the default is set where --out is claimed (check, above)
    load_checkable(args.path)       # before any work
    result = check_sequence(args.path)
    print(report_text(result))
    files = write_report(result, out, overwrite=True)     # the claim decided whose --out it is
    print("wrote " + ", ".join(str(f) for f in files))
    if args.strict and failed_checks(result):
        raise EndosimError(f"not every check is consistent (--strict): {', '.join(failed_checks(result))}")
