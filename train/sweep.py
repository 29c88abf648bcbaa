"""`endosim ablate --sweep KEY=V1,V2,...`: one ablation row per value of a loss weight or of a
TrainConfig key (docs/ablation.md, "Sweeps").

Torch-free, so that the command line checks a sweep before torch is imported and before any
work. KEY is one of:

- a loss weight (train.losses.LossWeights): alpha, smoothness, gamma, psi, zeta, theta; the
  value replaces the row's weight;
- `supervised_scale`: a factor on gamma, zeta and theta together (direct's supervised terms
  against its photometric one, psi; 1 is the row's own weights);
- `zeta/theta`: the ratio of the translation to the rotation weight of L_pose, with their
  product kept (zeta = sqrt(r z0 t0), theta = sqrt(z0 t0 / r); the paper's 15/160 = 0.09375 is
  the row's own weights);
- a TrainConfig key of CONFIG_KEYS (lr, batch_size, stride, ...): the value replaces the
  preset's.

A weight key sweeps only the rows whose loss reads one of its weights (WEIGHTS_READ: direct
reads gamma, psi, zeta and theta; self and generalized read smoothness); the other rows of the
call stay as they are, one row each, as the sweep's references. A TrainConfig key sweeps every
row. Row labels: `<row> KEY=<value>`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from endosim import EndosimError
from train.options import CHANNELS, LIGHTS

__all__ = [
    "WEIGHT_KEYS", "WEIGHTS_READ", "SUPERVISED_SCALE", "POSE_RATIO", "CONFIG_KEYS", "KEYS", "Sweep", "parse_sweep",
    "require_swept_row", "swept_overrides", "sweep_rows",
]

WEIGHT_KEYS = ("alpha", "smoothness", "gamma", "psi", "zeta", "theta")   # train.losses.LossWeights' fields
MAX_WEIGHT = 1e6
# The weights each method's loss reads (train.losses; tests/test_sweep.py checks it against the losses).
WEIGHTS_READ = {"self": ("alpha", "smoothness"),
                "direct": ("alpha", "gamma", "psi", "zeta", "theta"),
                "generalized": ("alpha", "smoothness")}
SUPERVISED_SCALE = "supervised_scale"
SUPERVISED_WEIGHTS = ("gamma", "zeta", "theta")      # what supervised_scale multiplies
POSE_RATIO = "zeta/theta"


def _number(v: float) -> bool:
    return math.isfinite(v)


# TrainConfig keys a sweep may set: key -> (type, rule, what the rule says)
CONFIG_KEYS = {
    "lr": (float, lambda v: v > 0, "a positive number"),
    "batch_size": (int, lambda v: v >= 1, "an integer of at least 1"),
    "epochs": (int, lambda v: v >= 1, "an integer of at least 1"),
    "steps_per_epoch": (int, lambda v: v >= 0, "an integer of at least 0 (0: the whole dataset)"),
    "stride": (int, lambda v: v >= 1, "an integer of at least 1"),
    "min_depth": (float, lambda v: v > 0, "a positive number (in units of the data's median depth)"),
    "max_depth": (float, lambda v: v > 0, "a positive number (in units of the data's median depth)"),
    "light_lr_factor": (float, lambda v: v > 0, "a positive number"),
    "light": (str, lambda v: v in LIGHTS, f"one of {', '.join(LIGHTS)}"),
    "channels": (str, lambda v: v in CHANNELS, f"one of {', '.join(CHANNELS)}"),
}
WEIGHT_RULES = {"alpha": (lambda v: 0 <= v <= 1, "a number in [0, 1]"),
                **{k: (lambda v: 0 <= v <= MAX_WEIGHT, f"a number in [0, {MAX_WEIGHT:g}]")
                   for k in WEIGHT_KEYS if k != "alpha"},
                SUPERVISED_SCALE: (lambda v: 0 < v <= MAX_WEIGHT, f"a factor in (0, {MAX_WEIGHT:g}]"),
                POSE_RATIO: (lambda v: 0 < v <= MAX_WEIGHT, f"a ratio in (0, {MAX_WEIGHT:g}]")}
KEYS = (*WEIGHT_KEYS, SUPERVISED_SCALE, POSE_RATIO, *CONFIG_KEYS)


@dataclass(frozen=True)
class Sweep:
    key: str
    values: tuple            # float, int or str, in the order given
    texts: tuple[str, ...]   # each value as its rows' labels show it

    def weights(self) -> tuple[str, ...]:
        """The loss weights this sweep changes (none for a TrainConfig key)."""
        if self.key in WEIGHT_KEYS:
            return (self.key,)
        return {SUPERVISED_SCALE: SUPERVISED_WEIGHTS, POSE_RATIO: ("zeta", "theta")}.get(self.key, ())

    def sweeps(self, method: str) -> bool:
        """Whether a row of this method gets one row per value (else it stays one reference row)."""
        return not self.weights() or any(w in WEIGHTS_READ[method] for w in self.weights())

    def label(self, row: str, k: int) -> str:
        return f"{row} {self.key}={self.texts[k]}"


def parse_sweep(text: str, flag: str = "--sweep") -> Sweep:
    """'gamma=3,30,300' -> Sweep; an EndosimError naming the flag and the bad part in one line."""
    key, eq, rest = text.partition("=")
    key = key.strip()
    if not eq or key not in KEYS:
        what = "no KEY=V1,V2,..." if not eq else f"unknown key '{key}'"
        raise EndosimError(f"{flag} {text}: {what}; keys: {', '.join(KEYS)}")
    parts = [p.strip() for p in rest.split(",")]
    if not parts or any(not p for p in parts):
        raise EndosimError(f"{flag} {text}: an empty value; give V1,V2,... (comma-separated)")
    kind, rule, what = CONFIG_KEYS[key] if key in CONFIG_KEYS else (float, *WEIGHT_RULES[key])
    values, texts = [], []
    for p in parts:
        try:
            v = p if kind is str else kind(p)
        except ValueError:
            raise EndosimError(f"{flag} {text}: '{p}' is not {'an integer' if kind is int else 'a number'}") from None
        if (kind is float and not _number(v)) or not rule(v):
            raise EndosimError(f"{flag} {text}: {key} must be {what}, got {p}")
        shown = v if kind is str else f"{v:.10g}"
        if shown in texts:
            raise EndosimError(f"{flag} {text}: the value {shown} is given twice")
        values.append(v)
        texts.append(str(shown))
    return Sweep(key, tuple(values), tuple(texts))


def require_swept_row(sweep: Sweep, methods: dict[str, str]) -> None:
    """Refuses a sweep that no row of the call ({row: method}) reads, in one line."""
    if not any(sweep.sweeps(m) for m in methods.values()):
        readers = [m for m in WEIGHTS_READ if sweep.sweeps(m)]
        raise EndosimError(f"--sweep {sweep.key}: no row of this ablation ({', '.join(methods)}) has a loss that "
                           f"reads {', '.join(sweep.weights())}; add a row of {' or '.join(readers)} (--methods)")


def swept_overrides(sweep: Sweep, k: int, overrides: dict, base_weights: dict[str, float]) -> dict:
    """A row's TrainConfig overrides at the sweep's k-th value. Weights come back as a dict
    under "weights" (the row's own on top of base_weights, LossWeights' defaults)."""
    out = dict(overrides)
    value = sweep.values[k]
    if sweep.key in CONFIG_KEYS:
        out[sweep.key] = value
        return out
    w = {**base_weights, **dict(overrides.get("weights") or {})}
    if sweep.key in WEIGHT_KEYS:
        w[sweep.key] = float(value)
    elif sweep.key == SUPERVISED_SCALE:
        w.update({n: w[n] * value for n in SUPERVISED_WEIGHTS})
    else:                          # zeta/theta: the ratio, the product kept
        product = w["zeta"] * w["theta"]
        w["zeta"], w["theta"] = math.sqrt(value * product), math.sqrt(product / value)
    out["weights"] = w
    return out


def sweep_rows(variants: dict[str, dict], sweep: Sweep, base_weights: dict[str, float]
               ) -> tuple[dict[str, dict], dict[str, str]]:
    """({label: overrides} of the swept ablation, {label: the row it varies}): every swept row
    once per value (labelled by the value, in the order given), every other row as it is."""
    rows, bases = {}, {}
    for row, overrides in variants.items():
        if not sweep.sweeps(overrides["method"]):
            rows[row], bases[row] = overrides, row
            continue
        for k in range(len(sweep.values)):
            label = sweep.label(row, k)
            rows[label], bases[label] = swept_overrides(sweep, k, overrides, base_weights), row
    return rows, bases
