"""The one entry point, `main`: parse the command line, check its values, run the command, and
handle what can end it in one place: an error the user can act on is one line and exit 1,
Ctrl-C exit 130 with a resume hint, a closed stdout the status SIGPIPE would give."""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
from pathlib import Path

from cli import checks
from cli.parser import build_parser
from endosim import EndosimError, ParameterError, interrupts

__all__ = ["build_parser", "main"]

# Ctrl-C before the command line is parsed (after it, _resume_hint says what to run)
INTERRUPTED = "endosim: interrupted; run the same command again to resume"

# A library parameter whose flag has another name (the library says "frames", render's flag is --n).
FLAG_OF = {"frames": "n", "voxel": "voxel_mm", "trunc": "trunc_mm"}


def _flag(args: argparse.Namespace, parameter: str) -> str:
    """The flag of this command that set ``parameter`` (the parameter's name if none did)."""
    for dest in (parameter, FLAG_OF.get(parameter)):
        if dest and dest in vars(args):
            return "--" + dest.replace("_", "-")
    return parameter


def _resume_hint(args: argparse.Namespace) -> str:
    """What to run after Ctrl-C. A training run continues only when asked (--resume), so that a
    new run never silently picks up an old one's checkpoint; every other command resumes, or
    replaces its own output, when run again as it was."""
    if args.command == "train" and not args.resume and (Path(args.out) / "last.pt").is_file():
        return f"run the same command with --resume to continue from {Path(args.out) / 'last.pt'}"
    return "run the same command again to resume"


def main(argv: list[str] | None = None) -> int:
    """The command line (``argv``, or sys.argv when None) -> exit status. A Ctrl-C anywhere in
    it, parsing included, is exit 130 with the one-line hint. Run as the program (argv None),
    SIGINT is ignored once the command's work is done: the interpreter's exit (drjit's and
    torch's teardown) runs after Python has put SIGINT back to its default action, and a
    Ctrl-C there killed the finished command by the signal, with no message."""
    try:
        code = _main(argv)
    except KeyboardInterrupt:
        print(INTERRUPTED, file=sys.stderr)
        code = 130
    if argv is None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)    # Python's exit leaves SIG_IGN as it is
        interrupts.stage("exit")
    return code


def _main(argv: list[str] | None) -> int:
    interrupts.stage("parse")
    parser = build_parser()
    args = parser.parse_args(checks.join_negative_values(sys.argv[1:] if argv is None else argv, parser))
    try:
        claims = checks.check_arguments(args)   # every value in its range, outputs claimed: before any work
        with contextlib.ExitStack() as stack:
            for claim in claims:
                stack.enter_context(claim)      # marks the output as this command's (endosim.outputs)
            args.func(args)
        sys.stdout.flush()                # a reader that has gone (info | head) shows up here
    except BrokenPipeError:
        # stdout was closed: end quietly, with the status of a program SIGPIPE ended, and keep
        # the interpreter's own flush at exit from failing again
        with contextlib.suppress(OSError, ValueError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 128 + signal.SIGPIPE
    except ParameterError as e:
        print(f"endosim: error: {e.naming(_flag(args, e.parameter))}", file=sys.stderr)
        return 1
    except EndosimError as e:
        print(f"endosim: error: {' '.join(str(e).split())}", file=sys.stderr)   # always one line
        return 1
    except OSError as e:
        where = f"{e.filename}: " if e.filename else ""
        print(f"endosim: error: {where}{e.strerror or e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"endosim: interrupted; {_resume_hint(args)}", file=sys.stderr)
        return 130
    return 0
