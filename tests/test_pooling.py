"""Pooling over sequences equals the metrics of all pixels and frames taken together, and the
block counts and verdicts are built from them."""

from __future__ import annotations

import numpy as np
import pytest

from train.metrics import depth_groups, depth_metrics, pooled_rel_median, pose_ape, relative_rotation_error
from train.pooling import blocks, has_blocks, pool
from train.verdicts import Claim, verdict, verdict_lines


def depth_entry(rng, frames: int, noise: float, scale: float = 1.0) -> tuple[dict, np.ndarray, np.ndarray]:
    ref = rng.uniform(20, 60, (frames, 8, 10))
    ref[:, 0, :3] = 0                                      # some invalid pixels
    pred = scale * ref * np.exp(rng.normal(0, noise, ref.shape))
    return ({"depth": depth_metrics(pred, ref), "depth_groups": depth_groups(pred, ref, group=4)},
            pred, ref)


def test_pooled_depth_is_the_metric_of_all_pixels_together():
    rng = np.random.default_rng(0)
    (e1, p1, r1), (e2, p2, r2) = depth_entry(rng, 10, 0.2), depth_entry(rng, 6, 0.4, scale=2.0)
    pooled = pool([e1, e2])["depth"]
    # the scale is fitted per sequence, so pool the per-sequence scaled predictions
    s1, s2 = e1["depth"]["scale"], e2["depth"]["scale"]
    exact = depth_metrics(np.concatenate([p1 * s1, p2 * s2]), np.concatenate([r1, r2]))
    for k in ("a1", "a2", "a3", "rel_mean", "rel_max"):
        assert pooled[k] == pytest.approx(exact[k], rel=1e-4), k     # exact up to a rescale of ~1
    # The histogram median (4.7 % bins, interpolated) was 0.43 % off here against rel=0.01, and
    # -0.53 to +0.75 % over seeds 0-9; a frame-weighted mean of the sequences' medians is off by
    # 4.7-15.7 %. a1 differs from the mean of the a1s by >= 6.5 % over the same seeds.
    assert pooled["rel_median"] == pytest.approx(exact["rel_median"], rel=0.02)
    assert pooled["a1"] != pytest.approx((e1["depth"]["a1"] + e2["depth"]["a1"]) / 2, rel=1e-6)
    assert pool([e1])["depth"]["rel_median"] == e1["depth"]["rel_median"]


def test_histogram_median_is_within_its_stated_precision():
    rel = np.random.default_rng(1).lognormal(-2.5, 1.0, 100_001)
    hist = np.bincount(np.searchsorted(np.logspace(-5, 2, 351), rel, side="right"), minlength=352)
    # stated bound 4.7 %; interpolation does far better: measured at most 0.085 % over seeds 0-9
    assert pooled_rel_median(hist) == pytest.approx(np.median(rel), rel=0.005)
    assert np.isnan(pooled_rel_median(np.zeros(352)))


def pose_entry(rng, n: int) -> dict:
    from scipy.spatial.transform import Rotation
    P = np.tile(np.eye(4), (n, 1, 1))
    P[:, :3, 3] = np.cumsum(rng.normal(0, 1, (n, 3)), axis=0)
    P[:, :3, :3] = Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.05, (n, 3)), axis=0)).as_matrix()
    Q = P.copy()
    Q[:, :3, 3] += rng.normal(0, 0.3, (n, 3))
    Q[:, :3, :3] = Q[:, :3, :3] @ Rotation.from_rotvec(rng.normal(0, 0.02, (n, 3))).as_matrix()
    return {"pose": {**pose_ape(Q, P, group=10), **relative_rotation_error(Q, P)}}


def test_pooled_pose_uses_every_frame_and_blocks_are_the_groups():
    rng = np.random.default_rng(2)
    e1, e2 = pose_entry(rng, 25), pose_entry(rng, 12)
    pooled = pool([e1, e2])["pose"]
    errs = np.concatenate([e1["pose"]["trans_errors"], e2["pose"]["trans_errors"]])
    assert pooled["trans_median"] == pytest.approx(np.median(errs)) and pooled["frames"] == 37
    num, den = blocks([e1, e2], "trans_mean")
    assert den.tolist() == [10, 10, 5, 12] and num.sum() / den.sum() == pytest.approx(errs.mean())
    with pytest.raises(Exception, match="no block counts for metric 'nope'"):
        blocks([e1], "nope")


def test_frame_to_frame_rotation_pools_every_step_and_blocks_by_the_steps_first_frame():
    rng = np.random.default_rng(4)
    e1, e2 = pose_entry(rng, 25), pose_entry(rng, 12)
    steps = np.concatenate([e1["pose"]["rpe_rot_errors"], e2["pose"]["rpe_rot_errors"]])
    assert len(steps) == 24 + 11 and steps.max() > 0
    pooled = pool([e1, e2])["pose"]
    assert pooled["rpe_rot_mean"] == pytest.approx(steps.mean())
    assert pooled["rpe_rot_median"] == pytest.approx(np.median(steps))
    num, den = blocks([e1, e2], "rpe_rot_mean")
    # groups of 10, 10, 5 frames hold steps 0-9, 10-19, 20-23 (the last step starts at frame 23)
    assert den.tolist() == [10, 10, 4, 11]
    assert num[0] == pytest.approx(sum(e1["pose"]["rpe_rot_errors"][:10]))
    assert num.sum() / den.sum() == pytest.approx(steps.mean())


def test_steps_between_every_stride_th_pose_block_by_their_first_frame():
    """VO's trajectory is scored at every frame, its frame-to-frame steps between every 14th pose
    (the networks' stride): step k starts at frame 14 k, so 4 groups of 150 frames hold steps
    0-10, 11-21, 22-32 and 33-41."""
    rng = np.random.default_rng(6)
    Q, P = (np.tile(np.eye(4), (600, 1, 1)) for _ in range(2))
    P[:, :3, 3] = np.cumsum(rng.normal(0, 1, (600, 3)), axis=0)
    vo = {"pose": {**pose_ape(Q, P, group=150), **relative_rotation_error(Q[::14], P[::14]), "rpe_stride": 14}}
    assert vo["pose"]["frames"] == 600 and vo["pose"]["rpe_steps"] == 42
    num, den = blocks([vo], "rpe_rot_mean")
    assert den.tolist() == [11, 11, 11, 9] and num.sum() == pytest.approx(sum(vo["pose"]["rpe_rot_errors"]))
    broken = {"pose": {**vo["pose"], "rpe_stride": 10}}             # 600 poses at stride 10 would be 59 steps
    with pytest.raises(Exception, match="which poses they join is not known"):
        blocks([broken], "rpe_rot_mean")


def test_an_evaluation_without_per_step_errors_has_no_rpe_blocks_and_its_claim_is_skipped():
    rng = np.random.default_rng(5)
    new = pose_entry(rng, 20)
    old = {"pose": {k: v for k, v in pose_entry(rng, 20)["pose"].items() if k != "rpe_rot_errors"}}
    assert has_blocks([new], "rpe_rot_mean") and not has_blocks([new, old], "rpe_rot_mean")
    assert has_blocks([new, old], "rot_mean")
    assert "rpe_rot_mean" not in pool([new, old])["pose"]      # not pooled from part of the steps
    with pytest.raises(Exception, match="no rpe_rot_errors in this evaluation"):
        blocks([old], "rpe_rot_mean")
    evals = {"a": [{"test": [old], "train": [old]}], "b": [{"test": [new], "train": [new]}]}
    claim = Claim("a beats b", "rpe_rot_mean", (((1, "b", "unseen"), (-1, "a", "unseen")),))
    line, = verdict_lines(evals, "train", (claim,))
    assert line.startswith("- a beats b: skipped, these evaluations predate `rpe_rot_mean`")


def test_verdict_words():
    assert verdict([(0.1, 0.2), (0.01, 0.3)]) == "holds"
    assert verdict([(0.1, 0.2), (-0.3, -0.01)]) == "reversed"
    assert verdict([(0.1, 0.2), (-0.1, 0.3)]) == "not resolved"


def test_verdict_lines_on_a_known_difference():
    rng = np.random.default_rng(3)

    def seq(bias: float) -> dict:
        return depth_entry(rng, 40, bias)[0]
    # "good" has 10 % noise, "bad" 40 %: a1 differs a lot
    evals = {"good": [{"test": [seq(0.1)], "train": [seq(0.1)]} for _ in range(2)],
             "bad": [{"test": [seq(0.4)], "train": [seq(0.4)]} for _ in range(2)]}
    claims = (Claim("good beats bad", "a1", (((1, "good", "unseen"), (-1, "bad", "unseen")),)),
              Claim("bad beats good", "a1", (((1, "bad", "unseen"), (-1, "good", "unseen")),)),
              Claim("other beats good", "a1", (((1, "other", "unseen"), (-1, "good", "unseen")),)))
    lines = verdict_lines(evals, "train", claims)
    assert lines[0].startswith("- good beats bad: a1(good, unseen) - a1(bad, unseen) = +")
    assert lines[0].endswith("(2 seeds): holds") and lines[1].endswith("reversed")
    assert lines[2] == "- other beats good: skipped, no `other` row in this run."
    # a row still improving (train.convergence) holds both claims open, with the same numbers
    # a row whose pose stayed at identity leaves pose claims open, not depth claims
    assert verdict_lines(evals, "train", claims[:2], pose_at_identity={"bad"}) == lines[:2]
    held = verdict_lines(evals, "train", claims[:2], still_improving={"bad"})
    assert held[0] == lines[0].removesuffix("holds") + "the intervals alone: holds; not resolved (bad still improving)"
    assert held[1].endswith("(2 seeds): the intervals alone: reversed; not resolved (bad still improving)")
    assert verdict_lines(evals, "train", claims[:2], still_improving={"other"}) == lines[:2]


def test_a_pose_claim_with_a_row_at_identity_is_not_resolved():
    rng = np.random.default_rng(6)
    evals = {r: [{"test": [pose_entry(rng, 30)], "train": [pose_entry(rng, 30)]} for _ in range(2)] for r in "ab"}
    claim = Claim("a beats b in rotation", "rot_mean", (((1, "b", "unseen"), (-1, "a", "unseen")),))
    plain, = verdict_lines(evals, "train", (claim,))
    held, = verdict_lines(evals, "train", (claim,), pose_at_identity={"a"})
    by_intervals = plain.rsplit(": ", 1)[1]
    assert by_intervals in ("holds", "reversed", "not resolved")
    assert held == (plain.rsplit(": ", 1)[0]
                    + f": the intervals alone: {by_intervals}; not resolved (a's pose at identity)")
