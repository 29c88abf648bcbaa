"""The `endosim` parser: every command module adds its own subcommand, in the order
`endosim --help` lists them. A new command: its module in cli/ (add, check, run) and one line here."""

from __future__ import annotations

import argparse

from cli import (
    ablate,
    check,
    compare,
    dataset,
    eval,
    export,
    export_colmap,
    fuse,
    importers,
    info,
    perturb,
    predict,
    preview,
    render,
    sfm,
    train,
    upgrade_results,
    view,
    vo,
)

__all__ = ["build_parser"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="endosim", description=(
        "Synthetic endoscope sequences of a procedural stomach with exact depth, pose and intrinsics."))
    sub = p.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for command in (render, dataset, info, train, eval, ablate, compare, vo, predict, fuse, preview, check, perturb,
                    view, sfm, upgrade_results):
        command.add(sub)
    importers.add_aliases(sub)        # `reference`: an alias of `import colmap`
    export.add(sub)
    export_colmap.add(sub)        # `export --layout colmap` under a verb of its own
    importers.add(sub)
    return p
