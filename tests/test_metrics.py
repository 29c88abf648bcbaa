"""Depth metrics against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from train.metrics import depth_metrics


def test_hand_computed_sequence_scaling():
    ref = np.array([[[1.0, 2.0, 4.0]]])
    pred = np.ones_like(ref)
    m = depth_metrics(pred, ref)
    s = 7 / 3                                      # sum(D D^) / sum(D^ D^)
    rel = [abs(s - 1) / 1, abs(s - 2) / 2, abs(s - 4) / 4]
    assert m["scale"] == pytest.approx(s)
    assert m["rel_mean"] == pytest.approx(np.mean(rel))
    assert m["rel_max"] == pytest.approx(4 / 3) and m["rel_median"] == pytest.approx(5 / 12)
    # ratios 7/3, 7/6, 12/7 against 1.25, 1.5625, 1.953
    assert (m["a1"], m["a2"], m["a3"]) == pytest.approx((1 / 3, 1 / 3, 2 / 3))
    assert m["scaling"] == "sequence"


def test_scale_is_removed_and_invalid_pixels_ignored():
    rng = np.random.default_rng(0)
    ref = rng.uniform(10, 90, (3, 8, 9))
    ref[0, 0, :4] = 0                              # invalid reference pixels
    pred = ref / 42.0
    pred[0, 0, :4] = 123.0                         # whatever is predicted there does not count
    m = depth_metrics(pred, ref)
    assert m["scale"] == pytest.approx(42.0)
    assert m["rel_max"] == pytest.approx(0.0, abs=1e-12) and m["a1"] == 1.0


def test_median_scaling_is_per_frame():
    ref = np.stack([np.full((2, 2), 10.0), np.full((2, 2), 20.0)])
    pred = np.stack([np.full((2, 2), 1.0), np.full((2, 2), 4.0)])   # different scale per frame
    assert depth_metrics(pred, ref, scaling="median")["rel_max"] == pytest.approx(0.0)
    assert depth_metrics(pred, ref, scaling="sequence")["rel_max"] > 0.1


def test_bad_input():
    with pytest.raises(ValueError, match="shape"):
        depth_metrics(np.ones((1, 2, 2)), np.ones((1, 2, 3)))
    with pytest.raises(ValueError, match="no valid"):
        depth_metrics(np.ones((1, 2, 2)), np.zeros((1, 2, 2)))
    with pytest.raises(ValueError, match="scaling"):
        depth_metrics(np.ones((1, 2, 2)), np.ones((1, 2, 2)), scaling="mean")
