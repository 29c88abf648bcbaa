"""The training methods by name, and what each needs and gives, without importing torch.

The CLI takes ``--method``'s choices from :data:`METHODS` (so ``endosim --help`` stays fast);
the loss of each method is ``train.losses.LOSSES[name]``, a test checks both tables name the
same methods. A new method: an entry here and its loss function in ``train/losses.py``.
The ablation's rows (:data:`VARIANTS`) live here too, so that ``endosim ablate --methods`` is
checked before torch is imported.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["Method", "BY_NAME", "METHODS", "VARIANTS", "parse_variants"]


@dataclass(frozen=True)
class Method:
    name: str
    needs_ground_truth: bool   # the loss reads the reference depth and poses
    metric_depth: bool         # its depth comes out in mm (else up to one unknown factor)
    summary: str


_TABLE = (
    Method("self", needs_ground_truth=False, metric_depth=False,
           summary="self-supervised: photometric + smoothness (paper eq. 6)"),
    Method("direct", needs_ground_truth=True, metric_depth=True,
           summary="supervised by depth and pose, plus photometric (eq. 10)"),
    Method("generalized", needs_ground_truth=True, metric_depth=True,
           summary="photometric with reference depth and with reference poses, plus self (eq. 13)"),
)
BY_NAME = {m.name: m for m in _TABLE}
METHODS = tuple(BY_NAME)

# The ablation's rows (train/ablate.py): a row label -> TrainConfig overrides (method plus anything else).
VARIANTS = {"self": dict(method="self"), "direct": dict(method="direct"),
            "generalized": dict(method="generalized"),
            "self+light": dict(method="self", light="known"),
            "generalized+light": dict(method="generalized", light="known")}


def parse_variants(text: str, flag: str = "--methods") -> list[str]:
    """``direct,generalized`` -> the named rows of VARIANTS in the order given (repeats once);
    an EndosimError naming a bad one and listing the valid ones."""
    from endosim import EndosimError
    names = [n.strip() for n in text.split(",")]
    for name in names:
        if name not in VARIANTS:
            what = "an empty name" if not name else f"unknown row '{name}'"
            raise EndosimError(f"{flag} {text}: {what}; choose from {', '.join(VARIANTS)} (comma-separated)")
    return list(dict.fromkeys(names))
