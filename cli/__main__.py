"""`python -m cli ...`: the `endosim` command (as `torchrun -m cli train ...` starts it too)."""

import sys

from cli import main

if __name__ == "__main__":
    sys.exit(main())
