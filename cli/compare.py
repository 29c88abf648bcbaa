"""`endosim compare`: ablations row by row, each difference with a paired interval and verdict;
more than two, also each row's trend across them."""

from __future__ import annotations

from pathlib import Path

from cli import checks
from endosim import EndosimError, outputs

__all__ = ["add", "check", "run"]


def add(sub) -> None:
    cp = sub.add_parser("compare", help="ablations side by side: does a change of data or code change each row?",
                        description=(
        "For every learned row both ablations ran, on the same test sequences (their geometry: "
        "a new look, lens or code on the same subjects), the difference B - A in depth a1 and "
        "rotation error over the seeds both ran, with a paired 95 % bootstrap interval and a "
        "verdict; a Markdown table on standard output (docs/results.md). With more ablations "
        "(C ...: a reference made worse step by step), each one against A, and first the trend: "
        "each row's unseen value in every ablation with its interval."))
    cp.add_argument("ablations", nargs="+", metavar="A B [C ...]",
                    help="`endosim ablate` --out folders, or their kept evaluations; each after the first is "
                         "compared with the first")
    cp.add_argument("--names", metavar="A,B,...", help="what the tables call them (default: the folders)")
    cp.add_argument("--contrast", metavar="X,Y",
                    help="also judge the claim \"row X loses less than row Y from A to B\" (e.g. generalized,direct): "
                         "X's change minus Y's, with its paired interval")
    cp.add_argument("--figure", metavar="FILE.png", help="also draw B - A and its intervals, a panel per metric "
                    "(two ablations)")
    cp.add_argument("--trend", metavar="FILE.png",
                    help="also draw each row's unseen depth a1 and frame-to-frame rotation against the ablations, "
                         "in the order given, with intervals")
    cp.add_argument("--levels", metavar="X,...", help="the trend's x value of each ablation (e.g. an error level; "
                    "default: evenly spaced, labelled by --names)")
    cp.add_argument("--level-name", default="ablation", metavar="TEXT", help="the trend's x-axis label")
    cp.add_argument("--overwrite", action="store_true",
                    help="replace a --figure or --trend file this command did not make from these ablations")
    cp.set_defaults(func=run, check=check)


def check(a) -> list:
    if len(a.ablations) < 2:
        raise EndosimError(f"compare needs at least two ablations, got {len(a.ablations)}")
    for folder in a.ablations:
        checks.path("ablation", folder)
    names = _names(a)
    if a.contrast is not None:
        _contrast_rows(a.contrast)
    if a.levels is not None:
        _levels(a.levels, len(names))
    if a.figure is not None and len(a.ablations) != 2:
        raise EndosimError(f"--figure draws two ablations, got {len(a.ablations)}; use --trend for more")
    claims = []
    for flag, png in (("--figure", a.figure), ("--trend", a.trend)):
        if png is not None:
            checks.path(flag, png)
            if Path(png).suffix.lower() != ".png":
                raise EndosimError(f"{flag} {png}: the figure is a PNG; give a name ending in .png")
            claims.append(outputs.claim_file(png, a.overwrite, flag, command="compare", inputs=a.ablations))
    if a.figure is not None and a.trend is not None and Path(a.figure).resolve() == Path(a.trend).resolve():
        raise EndosimError(f"--figure and --trend are the same file, {a.figure}")
    return claims


def _names(a) -> list[str]:
    if a.names is None:
        return list(a.ablations)
    names = [n.strip() for n in a.names.split(",")]
    if len(names) != len(a.ablations) or not all(names):
        raise EndosimError(f"--names: expected {len(a.ablations)} names, one per ablation, got {a.names!r}")
    return names


def _levels(text: str, n: int) -> list[float]:
    try:
        levels = [float(v) for v in text.split(",")]
    except ValueError:
        raise EndosimError(f"--levels: expected {n} numbers, one per ablation, got {text!r}") from None
    if len(levels) != n:
        raise EndosimError(f"--levels: expected {n} numbers, one per ablation, got {text!r}")
    return levels


def _contrast_rows(text: str) -> tuple[str, str]:
    from train.compare import ROWS
    rows = tuple(r.strip() for r in text.split(","))
    if len(rows) != 2 or rows[0] == rows[1] or not all(r in ROWS for r in rows):
        raise EndosimError(f"--contrast: expected two different rows X,Y of {', '.join(ROWS)}, got {text!r}")
    return rows


def run(args) -> None:
    from train import compare as tc
    names = _names(args)
    several = len(args.ablations) > 2
    # the identity row is read for the trend only; compare and contrast take ROWS, which it is not in
    ablations = [tc.read_ablation(f, identity=several or bool(args.trend)) for f in args.ablations]
    points = tc.trend(ablations) if several or args.trend else []
    if several:
        print(tc.trend_markdown(points, names))
    runs_a = tc.read_convergence(args.ablations[0]) if args.contrast is not None else {}
    for b, name, folder in zip(ablations[1:], names[1:], args.ablations[1:]):
        if several:
            print(f"## {name} against {names[0]}\n")
        records = tc.compare(ablations[0], b)
        print(tc.compare_markdown(records, names[0], name), end="")
        if args.contrast is not None:
            print()
            runs = {names[0]: runs_a, name: tc.read_convergence(folder)}
            claims = tc.contrast(ablations[0], b, *_contrast_rows(args.contrast), runs=runs)
            print(tc.contrast_markdown(claims, names[0], name), end="")
        if several and b is not ablations[-1]:
            print()
        if args.figure:
            tc.forest_plot(records, names[0], name, args.figure)
            print(f"wrote {args.figure}")
    if args.trend:
        levels = _levels(args.levels, len(names)) if args.levels else None
        tc.trend_figure(points, names, levels, args.level_name, args.trend)
        print(f"wrote {args.trend}")
