"""Paired two-level bootstrap of differences of pooled metrics, for the ablation's verdicts.

A *cell* is one row of the ablation (a method) on one pool of test data, given as additive
counts per seed and per block: num, den (S, B), the metric pooled over any choice of seeds
and blocks being sum(num) / sum(den) (depth a1: pixels within 1.25 / valid pixels; rot_mean:
summed per-frame rotation error / frames). Blocks are the 150-frame groups: neighbouring frames
are not independent, whole groups nearly are.

Each replicate draws S seed indices with replacement, the same for every cell (paired by seed
index: seed k of one row against seed k of another), and per block pool B block indices with
replacement, the same for every cell on that pool (the same frames for both rows); the
statistic (e.g. a difference of two cells' pooled metrics) is taken on the replicate. The
interval is the percentile one. The generator is seeded, so a report is reproducible.
"""

from __future__ import annotations

from typing import Callable, Hashable

import numpy as np

from endosim import EndosimError

__all__ = ["bootstrap", "bootstrap_one"]

N_BOOT = 2000
SEED = 20240909


def _counts(rng: np.random.Generator, n_boot: int, n: int) -> np.ndarray:
    """(n_boot, n) how often each of n items is drawn in each replicate of n draws."""
    idx = rng.integers(0, n, size=(n_boot, n))
    counts = np.zeros((n_boot, n))
    np.add.at(counts, (np.repeat(np.arange(n_boot), n), idx.ravel()), 1.0)
    return counts


def bootstrap(cells: dict[Hashable, tuple[np.ndarray, np.ndarray]], pools: dict[Hashable, str],
              statistic: Callable[[dict], np.ndarray], n_boot: int = N_BOOT, level: float = 0.95,
              seed: int = SEED) -> tuple[float, float, float]:
    """(estimate, low, high): the statistic on the data and its percentile interval.

    cells: key -> (num, den), each (S, B_pool) with the same S for all cells; pools: key -> the
    name of its block pool (cells on one pool must have the same B and share block draws);
    statistic: {key: pooled values (R,)} -> (R,), vectorised over replicates."""
    if not cells:
        raise EndosimError("bootstrap needs at least one cell")
    arrays = {k: (np.asarray(n, dtype=np.float64), np.asarray(d, dtype=np.float64)) for k, (n, d) in cells.items()}
    seeds = {a[0].shape[0] for a in arrays.values()}
    if len(seeds) != 1 or any(n.shape != d.shape or n.ndim != 2 for n, d in arrays.values()):
        raise EndosimError(f"cells must be (seeds, blocks) pairs with one seed count, got "
                           f"{sorted(str(n.shape) for n, _ in arrays.values())}")
    S = seeds.pop()
    blocks = {}
    for k, (n, _) in arrays.items():
        if blocks.setdefault(pools[k], n.shape[1]) != n.shape[1]:
            raise EndosimError(f"pool {pools[k]!r} has cells with {blocks[pools[k]]} and {n.shape[1]} blocks")
    rng = np.random.default_rng(seed)
    w_seed = _counts(rng, n_boot, S)
    w_block = {p: _counts(rng, n_boot, B) for p, B in sorted(blocks.items())}

    def pooled(w_s, w_b) -> dict:
        out = {}
        for k, (n, d) in arrays.items():
            wb = w_b[pools[k]]
            with np.errstate(invalid="ignore", divide="ignore"):
                out[k] = np.einsum("rs,sb,rb->r", w_s, n, wb) / np.einsum("rs,sb,rb->r", w_s, d, wb)
        return out

    ones = {p: np.ones((1, B)) for p, B in blocks.items()}
    estimate = float(statistic(pooled(np.ones((1, S)), ones))[0])
    reps = np.asarray(statistic(pooled(w_seed, w_block)))
    reps = reps[np.isfinite(reps)]                 # a replicate whose denominator drew only zeros
    if reps.size == 0:
        return estimate, float("nan"), float("nan")
    lo, hi = np.quantile(reps, [(1 - level) / 2, (1 + level) / 2])
    return estimate, float(lo), float(hi)


def bootstrap_one(num: np.ndarray, den: np.ndarray, **kwargs) -> tuple[float, float, float]:
    """(estimate, low, high) of one cell's pooled metric, sum(num) / sum(den), seeds and blocks
    resampled as in `bootstrap`."""
    return bootstrap({0: (num, den)}, {0: "pool"}, lambda v: v[0], **kwargs)
