"""endosim: synthetic endoscope sequences with exact depth and pose.

Importing the package stays light (no torch, no mitsuba): heavy parts are imported by the
subcommand that needs them.
"""

import os

__version__ = "0.1.0"

# numpy advises the kernel to back every array of 4 MB or more with transparent huge pages. On
# virtual machines each such fault is slow: a render's albedo took 2.1 s with the advice and
# 0.6 s without, and `endosim render --n 500` ~1.2 s longer (docs/benchmarks.md). This only
# takes effect when endosim is imported before numpy (the CLI); a user's own setting wins.
os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")


class EndosimError(Exception):
    """An error the user can act on: the CLI prints it as one line and exits with code 1."""


class ParameterError(EndosimError):
    """A bad argument value. The message names the library's parameter ("frames must be at least
    1, got 0"; a problem starting with ":" follows the name directly: "K: fx must be ..."); the
    CLI prints the flag the value came from instead ("--n must be ...", see :meth:`naming`)."""

    def __init__(self, parameter: str, problem: str):
        self.parameter = parameter
        self.problem = problem
        super().__init__(self.naming(parameter))

    def naming(self, name: str) -> str:
        """The message with ``name`` (e.g. the CLI flag) for the parameter."""
        return f"{name}{'' if self.problem.startswith(':') else ' '}{self.problem}"
