"""The values of the Markdown tables (Tables I and II, the field-angle split): a number, None
(not computable) or [mean, std] over seeds, and how one is written in a cell."""

from __future__ import annotations

import math

__all__ = ["mean_std", "cell_text"]


def mean_std(v) -> tuple[float | None, float | None]:
    """A table value -> (mean, std): a float gives (it, None); None or a non-finite float gives
    (None, None); [mean, std] (over seeds) gives both, either of them possibly None.

    >>> mean_std([1, 0.5]), mean_std(2), mean_std(float("nan"))
    ((1.0, 0.5), (2.0, None), (None, None))
    """
    if isinstance(v, (list, tuple)):
        return (None if v[0] is None else float(v[0])), (None if v[1] is None else float(v[1]))
    return (None if v is None or (isinstance(v, float) and not math.isfinite(v)) else float(v)), None


def cell_text(v, digits: int = 4) -> str:
    """A table value as a Markdown cell: "mean" or "mean \u00b1 std" to `digits` decimals, "-"
    when there is no mean.

    >>> cell_text([1, 0.5], 2), cell_text(None)
    ('1.00 \u00b1 0.50', '-')
    """
    mean, std = mean_std(v)
    if mean is None or not math.isfinite(mean):
        return "-"
    return f"{mean:.{digits}f}" + ("" if std is None or not math.isfinite(std) else f" \u00b1 {std:.{digits}f}")
