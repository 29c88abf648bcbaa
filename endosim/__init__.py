"""endosim: synthetic endoscope sequences with exact depth and pose.

The foundation layer: the format, configs, lens maths and what every layer above shares.
Importing it stays light (no torch, no mitsuba) and changes no process-wide setting; the
command line (the `cli` package) makes the ones it needs.
"""

__all__ = ["EndosimError", "ParameterError"]

__version__ = "0.1.0"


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
