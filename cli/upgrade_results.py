"""`endosim upgrade-results DIR`: one-off conversion of results written before they were versioned."""

from __future__ import annotations

from cli import checks

__all__ = ["add", "check", "run"]


def add(sub) -> None:
    u = sub.add_parser("upgrade-results", help="one-off: version the metrics.json and timings.json under DIR "
                       "that were written before results were versioned", description=(
        "One-off, for results written before metrics.json and timings.json carried a version: "
        "converts every such file under DIR in place (each checked first, then replaced "
        "atomically), so that `ablate`, `compare` and `view` read them again. The numbers are "
        "kept as they are; files already versioned are left alone, so running it twice is safe. "
        "Refuses a folder that holds no results file, or one of an unknown layout or version "
        "(docs/training.md)."))
    u.add_argument("dir", metavar="DIR", help="a folder of results: an `endosim ablate` --out, its kept copy, "
                   "or one evaluation")
    u.set_defaults(func=run, check=check)


def check(a) -> None:
    checks.folders("DIR", [a.dir])


def run(args) -> None:
    from train.results import RESULTS_VERSION, upgrade_results
    done = upgrade_results(args.dir)
    for path in done["converted"]:
        print(f"converted {path}")
    print(f"{len(done['converted'])} file(s) converted to results version {RESULTS_VERSION}, "
          f"{len(done['current'])} already at it")
