"""The verdicts of a sweep (train/sweep_report.py, issue 32's weight study): the best value
against the rows left as they are and against the row's own setting, and the band of values
within the best's interval, on synthetic evaluations whose differences are known."""

from __future__ import annotations

import numpy as np

from test_pooling import depth_entry
from train.sweep import parse_sweep
from train.sweep_report import sweep_points, sweep_verdicts

NOISE = {"0.01": 0.6, "0.1": 0.3, "1": 0.1, "100": 0.6}    # "10" is given "1"'s very evaluations


def evaluations():
    rng = np.random.default_rng(4)
    sweep = parse_sweep("supervised_scale=0.01,0.1,1,10,100")
    row = {t: sweep.label("direct", k) for k, t in enumerate(sweep.texts)}
    learned = {row[t]: [{"test": [depth_entry(rng, 40, n)[0]], "train": [depth_entry(rng, 40, n)[0]]}
                        for _ in range(2)] for t, n in NOISE.items()}
    learned[row["10"]] = learned[row["1"]]
    learned = {row[t]: learned[row[t]] for t in sweep.texts}          # the sweep's order
    learned["generalized"] = [{"test": [depth_entry(rng, 40, 0.3)[0]], "train": [depth_entry(rng, 40, 0.3)[0]]}
                              for _ in range(2)]
    bases = {label: ("generalized" if label == "generalized" else "direct") for label in learned}
    return learned, sweep, bases, row


def test_the_best_value_its_claims_and_its_band():
    learned, sweep, bases, row = evaluations()
    points = sweep_points(learned, sweep, bases, "train")
    own = {row["0.1"]: True}
    lines = sweep_verdicts(learned, sweep, bases, "train", points, own)
    a1 = [line for line in lines if "depth a1" in line]
    # "1" and "10" tie exactly (the same evaluations): the first in the sweep's order is the best
    assert a1[0].startswith("- direct at its best `supervised_scale=1` beats generalized on unseen data in depth a1:")
    assert a1[0].endswith("(2 seeds): holds")
    assert a1[1].startswith("- direct at its best `supervised_scale=1` beats its own setting `supervised_scale=0.1`")
    assert a1[1].endswith("(2 seeds): holds")
    # a difference of exactly 0 is not resolved: "10" is in the band, the noisier values are not
    assert a1[2] == ("- direct's band in depth a1: 2 of 5 values within the best's interval (`1`, `10`), "
                     "a span of 10x.")
    assert "- direct, frame-to-frame rotation error (rpe_rot_mean): skipped, fewer than two values evaluated " \
           "on unseen data." in lines


def test_the_best_at_the_own_setting_and_open_rows():
    learned, sweep, bases, row = evaluations()
    points = sweep_points(learned, sweep, bases, "train")
    lines = sweep_verdicts(learned, sweep, bases, "train", points, {row["1"]: True}, still_improving={"generalized"})
    a1 = [line for line in lines if "depth a1" in line]
    assert a1[0].endswith("the intervals alone: holds; not resolved (generalized still improving)")
    assert a1[1] == "- direct's own setting `supervised_scale=1` is its best in depth a1 by the point estimate."
    assert sweep_verdicts({"generalized": learned["generalized"]}, sweep, {"generalized": "generalized"},
                          "train", points, {}) == []
