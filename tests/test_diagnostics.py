"""Pose diagnostics: a predictor that returns the truth passes every check, one that returns a
constant motion fails every check, on a real simulated endoscope path."""

from __future__ import annotations

import json

import numpy as np
import pytest

from endosim import EndosimError, config
from sim.anatomy import make_stomach
from sim.trajectory import make_trajectory
from train.diagnostics import flatten, pose_diagnostics, rotation_vector


@pytest.fixture(scope="module")
def poses():
    cfg = config.load("stomach")
    rng = np.random.default_rng(7)
    P = make_trajectory(cfg.trajectory, make_stomach(cfg.anatomy, rng), 300, rng).poses
    return P


def truth_predictor(P):
    return lambda i, j: np.linalg.inv(P[j]) @ P[i]


def test_true_relative_pose_passes_every_check(poses):
    d = pose_diagnostics(truth_predictor(poses), poses, stride=2)
    assert d["pairs"] == 64 and d["true_step_mm"] > 0.05 and d["true_step_deg"] > 0.05
    assert d["identity_pair_mm"] < 1e-9 and d["identity_pair_deg"] < 1e-5
    assert d["reversal_mm"] < 1e-9 and d["reversal_deg"] < 1e-5
    for k, v in d["corr"].items():
        assert v == pytest.approx(1.0, abs=1e-9), k
    assert d["stride_slope"]["trans"] == pytest.approx(1.0, abs=1e-9)
    assert d["stride_slope"]["rot"] == pytest.approx(1.0, abs=1e-6)


def test_constant_motion_fails_every_check(poses):
    step = np.linalg.inv(poses[2]) @ poses[0]                 # a plausible one-step motion
    d = pose_diagnostics(lambda i, j: np.broadcast_to(step, (len(i), 4, 4)), poses, stride=2)
    assert d["identity_pair_mm"] > 0.5 * d["true_step_mm"] > 0
    assert d["identity_pair_deg"] > 0.01
    assert d["reversal_mm"] > 0.1 * d["true_step_mm"] and d["reversal_deg"] > 0.01
    assert all(np.isnan(v) for v in d["corr"].values())        # no variation: undefined, no crash
    assert abs(d["stride_slope"]["trans"]) < 1e-9 and abs(d["stride_slope"]["rot"]) < 1e-6
    # nan must survive a JSON round trip as null
    text = json.dumps(flatten(d)).replace("NaN", "null")
    assert json.loads(text)["corr_rot_x"] is None


def test_a_network_that_predicts_half_the_motion_has_slope_one_half(poses):
    def half(i, j):
        T = np.linalg.inv(poses[j]) @ poses[i]
        T[:, :3, 3] *= 0.5
        return T
    d = pose_diagnostics(half, poses, stride=1)
    assert d["stride_slope"]["trans"] == pytest.approx(0.5, abs=1e-9)
    assert d["corr"]["trans_x"] == pytest.approx(1.0, abs=1e-9)


def test_short_sequences_give_nan_not_a_crash(poses):
    d = pose_diagnostics(truth_predictor(poses[:2]), poses[:2], stride=2)
    assert d["pairs"] == 0 and np.isnan(d["reversal_mm"]) and np.isnan(d["stride_slope"]["rot"])
    assert d["identity_pair_mm"] < 1e-9
    with pytest.raises(EndosimError, match="stride"):
        pose_diagnostics(truth_predictor(poses), poses, stride=0)


def test_rotation_vector_matches_known_rotations():
    from scipy.spatial.transform import Rotation
    r = np.array([[0.0, 0, 0], [0.1, -0.2, 0.3], [0, 0, np.pi - 1e-3], [1.0, 1.0, 0.0]])
    np.testing.assert_allclose(rotation_vector(Rotation.from_rotvec(r).as_matrix()), r, atol=1e-6)
