"""The CPU multi-view stereo of `endosim sfm --depth dense` (train/mvs.py), on a render's exact
poses: the sweep finds the true depth (so its plane warp agrees with the poses' and K's
conventions), the geometric filter keeps exact depth and drops a depth that disagrees."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from endosim import format as fmt
from train import mvs


@pytest.fixture(scope="module")
def seq(render40):
    return fmt.read_sequence(render40)


def test_the_sweep_finds_the_true_depth(seq):
    r = 20
    settings = mvs.MvsSettings(planes=32)
    sources = mvs.choose_sources(seq.poses, np.full(len(seq), 30.0), settings)[r]
    assert len(sources) == 4 and {s < r for s in sources} == {True, False}        # both sides
    T = torch.from_numpy(np.linalg.inv(seq.poses[sources]) @ seq.poses[r]).float()
    images = torch.stack([mvs.gray(seq.rgb(i)) for i in [r, *sources]])
    truth = seq.depth(r)
    lo, hi = 0.7 * np.percentile(truth[truth > 0], 2), 1.4 * np.percentile(truth[truth > 0], 98)
    d = mvs.sweep(images[0], images[1:], T, torch.from_numpy(seq.K).float(), lo, hi, settings).numpy()
    both = (d > 0) & (truth > 0)
    rel = np.abs(d[both] - truth[both]) / truth[both]
    # measured: 99 % of pixels, median 2.3 %, a1 0.99; a pose or K slip gives tens of per cent
    assert both.mean() > 0.8 and np.median(rel) < 0.06 and np.mean(rel < 0.25) > 0.9


def test_the_geometric_filter_keeps_agreeing_depth_and_drops_the_rest(seq):
    r, sources = 20, [14, 26]
    frames = [r, *sources]
    depths = torch.stack([torch.from_numpy(seq.depth(i)) for i in frames])
    T = {k: np.linalg.inv(seq.poses[frames[k]]) @ seq.poses[r] for k in (1, 2)}
    settings = mvs.MvsSettings(min_consistent=2)
    K = torch.from_numpy(seq.K).float()
    kept = mvs.consistent(depths, 0, [1, 2], T, K, settings)
    assert kept.float().mean() > 0.8                      # exact depth: kept wherever both sources see it
    wrong = depths.clone()
    wrong[0] *= 1.05                                      # 5 % off: beyond max_rel_depth (1 %)
    assert mvs.consistent(wrong, 0, [1, 2], T, K, settings).float().mean() < 0.05
