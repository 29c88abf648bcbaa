"""The paired two-level bootstrap: its 95 % interval covers a known true difference about 95 %
of the time, contains 0 when there is no difference, excludes it when there is a large one."""

from __future__ import annotations

import numpy as np
import pytest

from endosim import EndosimError
from train.bootstrap import bootstrap

S, B = 3, 20


def simulated(rng, delta: float):
    """Two rows on the same B blocks and S seeds: per block a shared difficulty (the pairing
    removes it), a per-row seed effect, per-(seed, block) noise and binomial pixel counts."""
    difficulty = rng.normal(0, 0.05, B)
    seed_effect = rng.normal(0, 0.01, (2, S, 1))
    n = rng.integers(500, 1500, B)
    den = np.broadcast_to(n, (S, B)).astype(float)

    def hits(row, d):
        return rng.binomial(n, np.clip(0.8 + difficulty + d + seed_effect[row] + rng.normal(0, 0.02, (S, B)), 0, 1))
    return {"a": (hits(0, delta), den), "b": (hits(1, 0.0), den)}


def diff(v):
    return v["a"] - v["b"]


POOLS = {"a": "test", "b": "test"}


def test_interval_covers_the_true_difference_at_about_95_percent():
    rng = np.random.default_rng(1)
    delta = 0.03
    covered = 0
    for k in range(200):
        _, lo, hi = bootstrap(simulated(rng, delta), POOLS, diff, n_boot=500, seed=k)
        covered += lo <= delta <= hi
    assert 0.90 <= covered / 200 <= 0.99


def test_zero_difference_contains_zero_and_large_one_excludes_it():
    rng = np.random.default_rng(2)
    est, lo, hi = bootstrap(simulated(rng, 0.0), POOLS, diff)
    assert lo < 0 < hi and lo < est < hi
    est, lo, hi = bootstrap(simulated(rng, 0.1), POOLS, diff)
    assert 0 < lo < est < hi and est == pytest.approx(0.1, abs=0.03)


def test_same_seed_same_interval_and_blocks_are_paired():
    rng = np.random.default_rng(3)
    cells = simulated(rng, 0.02)
    assert bootstrap(cells, POOLS, diff) == bootstrap(cells, POOLS, diff)
    # the same cell twice on one pool: every replicate draws the same blocks, the difference is 0
    twice = {"a": cells["a"], "b": cells["a"]}
    assert bootstrap(twice, POOLS, diff) == (0.0, 0.0, 0.0)


def test_cells_must_agree_on_seeds_and_blocks():
    num = np.ones((2, 5))
    with pytest.raises(EndosimError, match="seed count"):
        bootstrap({"a": (num, num), "b": (num[:1], num[:1])}, POOLS, diff)
    with pytest.raises(EndosimError, match="pool 'test'"):
        bootstrap({"a": (num, num), "b": (num[:, :3], num[:, :3])}, POOLS, diff)
