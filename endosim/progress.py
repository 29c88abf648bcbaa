"""One progress bar style for every long job (rendering, training)."""

from __future__ import annotations

__all__ = ["progress_bar"]


def progress_bar(total: int, enabled: bool, desc: str, unit: str):
    from tqdm import tqdm  # imported here: `import endosim` stays light
    return tqdm(total=total, desc=desc, unit=unit, disable=not enabled or total == 0,
                dynamic_ncols=True, leave=False)
