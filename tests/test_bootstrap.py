"""The paired two-level bootstrap: its 95 % interval covers a known true difference about 90 %
of the time (3 seeds: the percentile interval undercovers), contains 0 when there is no
difference, excludes it when there is a large one."""

from __future__ import annotations

import numpy as np
import pytest

from endosim import EndosimError
from train.bootstrap import bootstrap, bootstrap_one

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


def test_interval_covers_the_true_difference_at_about_90_percent():
    # Coverage measured over 1000 trials: 0.887-0.914 for generator seeds 0-9 (binomial sd
    # 0.01), so with 3 seeds the nominal 95 % interval covers about 90 %. Defects measured:
    # unpaired blocks 0.998-1.0, no seed resampling 0.59-0.62, no block resampling 0.72-0.75.
    # (With 200 trials, as before, seed 1 gave 0.91 against a bound of 0.90.)
    rng = np.random.default_rng(1)
    delta = 0.03
    covered = 0
    for k in range(1000):
        _, lo, hi = bootstrap(simulated(rng, delta), POOLS, diff, n_boot=500, seed=k)
        covered += lo <= delta <= hi
    assert 0.85 <= covered / 1000 <= 0.97, covered / 1000


def test_zero_difference_contains_zero_and_large_one_excludes_it():
    # Measured over generator seeds 0-11: 0 inside the interval for 11 of 12 (seed 9 excludes
    # it, as a 90 %-covering interval does one time in ten); seed 2 puts 0 at 40 % of the width
    # from the nearer end. Delta 0.1: lo >= 0.072 and est 0.087-0.112 over the same seeds.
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


def test_one_cell_is_its_pooled_metric_with_the_same_draws():
    num, den = simulated(np.random.default_rng(4), 0.0)["a"]
    est, lo, hi = bootstrap_one(num, den)
    assert est == pytest.approx(num.sum() / den.sum(), rel=1e-12) and lo < est < hi
    assert (est, lo, hi) == bootstrap({"x": (num, den)}, {"x": "any"}, lambda v: v["x"])
