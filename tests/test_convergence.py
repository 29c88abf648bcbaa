"""The convergence rule on synthetic curves (both ways, with margin on either side of each
threshold), the row marks, the verdict text for a row still improving, and val.csv's reader."""

from __future__ import annotations

import numpy as np
import pytest

from endosim import EndosimError
from train.convergence import (
    A1_RISE,
    CONVERGED,
    IMPROVING,
    NO_CURVE,
    POSE_RATIO,
    ROT_FALL,
    TOO_SHORT,
    Convergence,
    judge,
    row_mark,
    window_change,
)
from train.curves import COLUMNS, FIRST_LINE, curve_from_rows, read_curve, read_curve_if_any, write_curve
from train.verdicts import judged

STEPS = np.arange(25, 401, 25)                 # 16 evaluations of a 400-step run, 4 in its last quarter


def curve(a1, rot, steps=STEPS, tmp=None):
    rows = [{"step": int(s), "a1": float(a), "rot_deg": float(r), "tdir_deg": 30.0, "identity_rot_deg": 10.0,
             "constant_depth_a1": 0.4, "mean_motion_tdir_deg": 50.0, "eval_s": 1.0,
             "eval_cpu_s": 1.8}
            for s, a, r in zip(steps, a1, rot)]
    return curve_from_rows(tmp or "val.csv", rows)


def noise(scale, seed=0):
    return np.random.default_rng(seed).normal(0, scale, len(STEPS))


def saturating(top, rate):
    """1 - exp(-step / rate), scaled: a curve that flattens."""
    return top * (1 - np.exp(-STEPS / rate))


def test_a_flat_noisy_curve_has_converged():
    c = judge(curve(0.7 + noise(0.002), 5.0 + noise(0.03, 1)))
    assert c.status == CONVERGED and abs(c.a1_rise) < A1_RISE / 3 and abs(c.rot_fall) < ROT_FALL / 3
    assert c.text == CONVERGED and c.steps == 400


def test_a_curve_that_has_flattened_out_has_converged():
    # most of the learning in the first half: the last quarter rises 0.0013 and falls 0.03 degrees
    c = judge(curve(0.3 + saturating(0.4, 60), 10.0 - saturating(5.0, 60)))
    assert c.status == CONVERGED and 0 < c.a1_rise < A1_RISE / 3 and 0 < c.rot_fall < ROT_FALL / 3


@pytest.mark.parametrize("a1, rot, what", [
    (0.4 + STEPS / 400 * 0.2, np.full(len(STEPS), 5.0), "a1 rises 0.05 in the last quarter"),
    (np.full(len(STEPS), 0.6), 10.0 - STEPS / 400 * 4.0, "rotation falls 1 degree in the last quarter"),
])
def test_a_curve_still_rising_or_falling_is_still_improving(a1, rot, what):
    c = judge(curve(a1 + noise(0.002), rot + noise(0.03, 1)))
    assert c.status == IMPROVING, what
    assert c.a1_rise > 3 * A1_RISE or c.rot_fall > 3 * ROT_FALL
    assert c.text == "still improving at 400 steps"


def test_each_threshold_with_margin_on_both_sides():
    """A rise of a third of A1_RISE passes, three times it fails; likewise the rotation's fall."""
    ramp = (STEPS - 300).clip(0) / 100                     # 0 before the last quarter, 1 at its end
    flat_a1, flat_rot = np.full(len(STEPS), 0.6), np.full(len(STEPS), 5.0)
    assert judge(curve(flat_a1 + ramp * A1_RISE / 3, flat_rot)).status == CONVERGED
    assert judge(curve(flat_a1 + ramp * A1_RISE * 3, flat_rot)).status == IMPROVING
    assert judge(curve(flat_a1, flat_rot - ramp * ROT_FALL / 3)).status == CONVERGED
    assert judge(curve(flat_a1, flat_rot - ramp * ROT_FALL * 3)).status == IMPROVING
    # getting worse is not improving
    assert judge(curve(flat_a1 - ramp * 0.1, flat_rot + ramp * 2)).status == CONVERGED


def test_one_outlying_evaluation_does_not_decide():
    a1, rot = np.full(len(STEPS), 0.6), np.full(len(STEPS), 5.0)
    a1[-2], rot[-2] = 0.5, 7.0                             # one bad evaluation near the end
    assert judge(curve(a1, rot)).status == CONVERGED
    a1[-2:] = 0.7                                           # the last two evaluations rise: a trend
    assert judge(curve(a1, rot)).status == IMPROVING


def test_window_change_is_the_change_of_a_straight_line():
    steps = np.arange(10, 101, 10)
    assert window_change(steps, 2.0 + 0.01 * steps) == pytest.approx(0.01 * 25)
    assert np.isnan(window_change([100], [0.5]))


def test_no_curve_and_too_few_evaluations():
    assert judge(None).status == NO_CURVE and judge(None).text == "no curve"
    short = judge(curve([0.5, 0.6], [5, 4], steps=[50, 100]))       # only step 100 in the last quarter
    assert short.status == TOO_SHORT and "too few evaluations" in short.text


def test_row_marks_over_seeds():
    ok, up = Convergence(CONVERGED, 400), Convergence(IMPROVING, 400)
    assert row_mark([ok, ok]) == CONVERGED
    assert row_mark([ok, up, up]) == "still improving at 400 steps (2 of 3 seeds)"
    assert row_mark([up]) == "still improving at 400 steps"
    assert row_mark([ok, Convergence(NO_CURVE)]) == "no curve"


def test_a_flat_curve_at_identity_is_converged_with_its_pose_at_identity():
    """The rule calls a never-started pose network flat; the ratio to identity (10 deg here) tells."""
    stuck = judge(curve(0.7 + noise(0.002), 10.0 + noise(0.03, 1)))
    learnt = judge(curve(0.7 + noise(0.002), 4.0 + noise(0.03, 1)))
    assert stuck.status == learnt.status == CONVERGED
    assert stuck.rot_ratio == pytest.approx(1.0, abs=0.02) and stuck.pose_at_identity
    assert learnt.rot_ratio == pytest.approx(0.4, abs=0.02) and not learnt.pose_at_identity
    # the gate's two sides, a margin away from POSE_RATIO
    assert judge(curve(np.full(16, 0.7), np.full(16, 10 * (POSE_RATIO + 0.05)))).pose_at_identity
    assert not judge(curve(np.full(16, 0.7), np.full(16, 10 * (POSE_RATIO - 0.05)))).pose_at_identity
    assert not judge(None).pose_at_identity                     # unknown is not "at identity"
    assert row_mark([learnt, stuck]) == "converged, pose at identity (1.00x identity's rotation error, 1 of 2 seeds)"
    assert row_mark([learnt]) == CONVERGED


def test_a_verdict_with_a_row_still_improving_is_not_resolved():
    for by_intervals in ("holds", "reversed", "not resolved"):
        text = judged(by_intervals, ["generalized"])
        assert text.endswith("not resolved (generalized still improving)")
        assert f"the intervals alone: {by_intervals}" in text
    assert judged("holds", []) == "holds"
    assert judged("reversed", ["direct", "self"]).endswith("not resolved (direct, self still improving)")
    assert judged("reversed", [], ["self"]) == "the intervals alone: reversed; not resolved (self's pose at identity)"
    assert judged("holds", ["direct"], ["self"]).endswith(
        "not resolved (direct still improving; self's pose at identity)")


def test_val_csv_round_trip_and_its_readers_errors(tmp_path):
    path = tmp_path / "val.csv"
    c = curve(0.6 + noise(0.01), 5 + noise(0.1), tmp=path)
    rows = [{k: (int(c[k][i]) if k == "step" else float(c[k][i])) for k in COLUMNS} for i in range(len(c))]
    rows[0]["mean_motion_tdir_deg"] = float("nan")         # not computable: written empty
    write_curve(path, rows)
    back = read_curve(path)
    assert back.steps.tolist() == STEPS.tolist() and np.isnan(back["mean_motion_tdir_deg"][0])
    np.testing.assert_allclose(back["a1"], c["a1"], rtol=1e-5)
    assert read_curve_if_any(tmp_path / "absent.csv") is None
    lines = path.read_text().splitlines()
    for broken, message in (
            (["# endosim val.csv version 2"] + lines[1:], "not a val.csv of version 1"),
            (lines[:1] + ["step,a1"] + lines[2:], "the header must be"),
            (lines[:3] + ["25,x" + ",1" * (len(COLUMNS) - 2)], "line 4 holds a value that is not a number"),
            (lines[:3] + [lines[2]], "increasing order"),
            (lines[:3] + ["1,2"], "line 4 has 2 values")):
        path.write_text("\n".join(broken) + "\n")
        with pytest.raises(EndosimError, match=message) as e:
            read_curve(path)
        assert str(path) in str(e.value) and "\n" not in str(e.value)
    assert lines[0] == FIRST_LINE
