"""endosim: synthetic endoscope sequences with exact depth and pose.

Importing the package stays light (no torch, no mitsuba): heavy parts are imported by the
subcommand that needs them.
"""

__version__ = "0.1.0"


class EndosimError(Exception):
    """An error the user can act on: the CLI prints it as one line and exits with code 1."""
