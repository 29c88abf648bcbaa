"""Values computed once per training step and read by several loss terms.

The photometric terms of one step share much: every term warps the same two sources into the
same target, and the light model's target side (points, normals, distances, the spot's profile)
depends only on the depth a term warps with, which the generalized loss uses twice per scale.
``Memo.get`` computes such a value the first time and returns the same tensor afterwards: the
same operations on the same inputs, so the numbers are those of computing it again.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

__all__ = ["Memo", "memoised"]


class Memo:
    """Values keyed by a name and the objects (tensors, a light model) they are computed from,
    by identity. The memo keeps those objects alive, so no other object can take their id
    while it lives: make one per step (train.losses.method_loss does) and let it go with the
    step's graph."""

    def __init__(self):
        self._values: dict[tuple, tuple[tuple, Any]] = {}

    def get(self, name: str, inputs: tuple, compute: Callable[[], Any]) -> Any:
        key = (name, *map(id, inputs))
        if key not in self._values:
            self._values[key] = (inputs, compute())
        return self._values[key][1]


def memoised(memo: Memo | None, name: str, inputs: tuple, compute: Callable[[], Any]) -> Any:
    """memo.get(...), or compute() without a memo."""
    return compute() if memo is None else memo.get(name, inputs, compute)
