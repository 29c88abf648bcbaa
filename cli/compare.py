"""`endosim compare`: two ablations row by row, each difference with a paired interval and verdict."""

from __future__ import annotations

from pathlib import Path

from cli import checks
from endosim import EndosimError, outputs

__all__ = ["add", "check", "run"]


def add(sub) -> None:
    cp = sub.add_parser("compare", help="two ablations side by side: does a change of data or code change each row?",
                        description=(
        "For every learned row both ablations ran, on the same test sequences (their geometry: "
        "a new look, lens or code on the same subjects), the difference B - A in depth a1 and "
        "rotation error over the seeds both ran, with a paired 95 % bootstrap interval and a "
        "verdict; a Markdown table on standard output (docs/results.md)."))
    cp.add_argument("a", metavar="A", help="an `endosim ablate` --out folder, or its kept evaluations")
    cp.add_argument("b", metavar="B", help="the other one")
    cp.add_argument("--names", metavar="A,B", help="what the table calls them (default: the folders)")
    cp.add_argument("--contrast", metavar="X,Y",
                    help="also judge the claim \"row X loses less than row Y from A to B\" (e.g. generalized,direct): "
                         "X's change minus Y's, with its paired interval")
    cp.add_argument("--figure", metavar="FILE.png", help="also draw the differences and intervals, a panel per metric")
    cp.add_argument("--overwrite", action="store_true",
                    help="replace a --figure file this command did not make from A and B")
    cp.set_defaults(func=run, check=check)


def check(a):
    checks.path("A", a.a)
    checks.path("B", a.b)
    if a.names is not None and (len(a.names.split(",")) != 2 or not all(n.strip() for n in a.names.split(","))):
        raise EndosimError(f"--names: expected two names, A,B, got {a.names!r}")
    if a.contrast is not None:
        _contrast_rows(a.contrast)
    if a.figure is not None:
        checks.path("--figure", a.figure)
        claim = outputs.claim_file(a.figure, a.overwrite, "--figure", command="compare", inputs=[a.a, a.b])
        if Path(a.figure).suffix.lower() != ".png":
            raise EndosimError(f"--figure {a.figure}: the figure is a PNG; give a name ending in .png")
        return claim


def _contrast_rows(text: str) -> tuple[str, str]:
    from train.compare import ROWS
    rows = tuple(r.strip() for r in text.split(","))
    if len(rows) != 2 or rows[0] == rows[1] or not all(r in ROWS for r in rows):
        raise EndosimError(f"--contrast: expected two different rows X,Y of {', '.join(ROWS)}, got {text!r}")
    return rows


def run(args) -> None:
    from train.compare import compare, compare_markdown, contrast, contrast_markdown, forest_plot, read_ablation
    names = args.names.split(",") if args.names else [args.a, args.b]
    a, b = read_ablation(args.a), read_ablation(args.b)
    records = compare(a, b)
    print(compare_markdown(records, *names), end="")
    if args.contrast is not None:
        print()
        print(contrast_markdown(contrast(a, b, *_contrast_rows(args.contrast)), *names), end="")
    if args.figure:
        forest_plot(records, *names, args.figure)
        print(f"wrote {args.figure}")
