"""Every command-line value checked against its documented range before any work or file.

Each command module has a `check(args)` (set as the parser's default), which
`check_arguments(args)` runs once, in `cli.entry.main`, after argparse and before the command:
a value out of range is an EndosimError naming the flag, the value and the range, so no command
starts, imports mitsuba or torch, or writes a file with it. This module holds what the checks
share. The scene's own values are checked where the scene is loaded (`endosim.config.check`);
the job's memory for its frame count here (`endosim.resources`). The commands whose output is
not a sequence also claim it in their check (`endosim.outputs`): an output that is not their
own earlier one, or lies inside an input, is refused before work; `check_arguments` returns the
claims for `cli.entry.main` to enter around the command.

`join_negative_values(argv, parser)` lets `--size -64x48` reach its type check (argparse would
otherwise take "-64x48" for an option and answer "expected one argument").
"""

from __future__ import annotations

import argparse
import math
import re
from pathlib import Path

from endosim import EndosimError, outputs, resources

__all__ = [
    "MAX_SEED", "MAX_FRAMES", "MAX_SUBJECTS", "MAX_WORKERS", "MAX_SHEET_FRAMES", "int_range", "positive",
    "unit_interval", "OVERWRITE_FOLDER_HELP", "path", "paths", "folders", "finite_intrinsics", "check_device",
    "frames_memory", "check_arguments", "join_negative_values",
]

# Seeds feed numpy's SeedSequence, which takes any integer >= 0; int64 is what we promise.
MAX_SEED = 2 ** 63 - 1
# 10 million frames: 93 hours at 30 fps, far beyond any real sequence.
MAX_FRAMES = 10_000_000
MAX_SUBJECTS = 100_000
MAX_WORKERS = 256
MAX_SHEET_FRAMES = 1000       # frames on one contact sheet (preview --frames)


def int_range(flag: str, value: int | None, lo: int, hi: int) -> None:
    if value is not None and not lo <= value <= hi:
        raise EndosimError(f"{flag} must be an integer in [{lo}, {hi}], got {value}")


def positive(flag: str, value: float | None, allow_zero: bool = False) -> None:
    if value is None:
        return
    if not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        what = ">= 0" if allow_zero else "> 0"
        raise EndosimError(f"{flag} must be a finite number {what}, got {value}")


def unit_interval(flag: str, value: float | None) -> None:
    if value is not None and not (math.isfinite(value) and 0 <= value <= 1):
        raise EndosimError(f"{flag} must be in [0, 1], got {value}")


# --overwrite of a command that writes a folder of its own files (endosim.outputs.claim_folder)
OVERWRITE_FOLDER_HELP = ("replace the files this command writes in an --out that holds something else (its own "
                         "earlier output of the same input is replaced without it)")


def path(flag: str, value: str | None) -> None:
    """An empty path would silently mean the current folder (or a default one)."""
    if value is not None and not str(value).strip():
        raise EndosimError(f"{flag} must not be empty")


def paths(flag: str, values: list[str] | None) -> None:
    for v in values or []:
        path(flag, v)


def folders(flag: str, values: list[str] | None) -> None:
    """Folders that must exist (a missing one would fail only after the work it is for)."""
    paths(flag, values)
    for v in values or []:
        if not Path(v).is_dir():
            raise EndosimError(f"{flag} {v}: no such folder")


def finite_intrinsics(flag: str, K: tuple | None) -> None:
    if K is None:
        return
    if not all(math.isfinite(v) for v in K) or K[0] <= 0 or K[1] <= 0:
        raise EndosimError(f"{flag} needs finite fx, fy > 0 and finite cx, cy, got {','.join(map(str, K))}")


def check_device(flag: str, name: str | None) -> None:
    """auto, cpu, cuda or cuda:N, and a CUDA device only where torch sees one."""
    if name is None or name in ("auto", "cpu"):
        return
    m = re.fullmatch(r"cuda(?::(\d+))?", name)
    if not m:
        raise EndosimError(f"{flag} must be auto, cpu, cuda or cuda:N, got '{name}'")
    import torch  # only here: the check needs it, and only for a CUDA device
    if not torch.cuda.is_available():
        raise EndosimError(f"{flag} {name}: CUDA is not available on this machine "
                           f"(torch {torch.__version__}); use --device cpu")
    index, count = int(m.group(1) or 0), torch.cuda.device_count()
    if index >= count:
        raise EndosimError(f"{flag} {name}: this machine has {count} CUDA device(s), 0 to {count - 1}")


def frames_memory(frames: int, what: str) -> None:
    resources.require_memory(frames * resources.BYTES_PER_FRAME, what)


def check_arguments(args: argparse.Namespace) -> list[outputs.Claim]:
    """Raise EndosimError at the first value of the parsed command line outside its range; the
    command's claimed outputs (`endosim.outputs.Claim`) otherwise, to enter around its work."""
    check = getattr(args, "check", None)
    claim = check(args) if check else None      # a claim, a list of claims, or None
    return list(claim) if isinstance(claim, list) else [claim] if claim is not None else []


def _value_options(parser: argparse.ArgumentParser) -> set[str]:
    """Option strings (of the parser and every subparser) that take a value."""
    found = set()
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                found |= _value_options(sub)
        elif action.option_strings and action.nargs != 0:
            found.update(action.option_strings)
    return found


def join_negative_values(argv: list[str], parser: argparse.ArgumentParser) -> list[str]:
    """['--size', '-64x48'] -> ['--size=-64x48'] for options that take a value, so a value that
    starts with '-' and a digit reaches the option's own check instead of argparse's
    "expected one argument"."""
    options = _value_options(parser)
    out: list[str] = []
    i = 0
    while i < len(argv):
        tok = argv[i]
        if tok in options and i + 1 < len(argv) and re.match(r"-[\d.]", argv[i + 1]):
            out.append(f"{tok}={argv[i + 1]}")
            i += 2
            continue
        out.append(tok)
        i += 1
    return out
