"""The `endosim` command line: the top layer, above sim, real and train, which nothing imports
(docs/design.md, "Layers and the import rule"). One module per command, each with its parser
(`add`), its argument checks (`check`) and its run function (`run`); `cli.parser` puts them
together and `cli.entry.main` runs one, handling errors and Ctrl-C once for all.

Importing this package starts the command line (the `endosim` script calls `cli:main`,
`python -m cli` runs `cli/__main__.py`), so the process-wide setting below is made here, in the
command-line process only, before anything imports numpy.
"""

import os

# numpy advises the kernel to back every array of 4 MB or more with transparent huge pages. On
# virtual machines each such fault is slow: a render's albedo took 2.1 s with the advice and
# 0.6 s without, and `endosim render --n 500` ~1.2 s longer (docs/benchmarks.md). numpy reads
# the variable when it is imported, so it is set before the imports below; a user's own setting
# wins. Importing endosim as a library leaves the environment alone (tests/test_startup.py).
os.environ.setdefault("NUMPY_MADVISE_HUGEPAGE", "0")

from cli.entry import build_parser, main  # noqa: E402  (after the setting: it loads numpy)

__all__ = ["build_parser", "main"]
