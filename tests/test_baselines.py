"""Trivial pose baselines: the mean motion of a constant-motion path is that motion, it
reproduces such a path exactly, and the identity baseline does not."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from endosim import EndosimError
from train.baselines import constant_motion_trajectory, evaluate_baselines, mean_motion, rotation_mean
from train.metrics import chain_relative, pose_ape


def step(rotvec, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = t
    return T


def test_rotation_mean_of_symmetric_perturbations_is_the_centre():
    centre = Rotation.from_rotvec([0.3, -0.2, 0.5])
    d = Rotation.from_rotvec([[0.1, 0, 0], [-0.1, 0, 0], [0, 0.05, 0], [0, -0.05, 0]])
    R = (centre * d).as_matrix()
    np.testing.assert_allclose(rotation_mean(R), centre.as_matrix(), atol=1e-12)
    assert np.linalg.det(rotation_mean(R)) == pytest.approx(1.0)


def test_mean_motion_of_a_constant_motion_path_is_that_motion_at_the_stride():
    T = step([0.01, 0.02, -0.005], [0.1, -0.2, 0.4])
    P = chain_relative(np.broadcast_to(T, (40, 4, 4)), first=step([1.0, 2.0, 0.5], [5, 6, 7]))
    np.testing.assert_allclose(mean_motion([P, P[:10]], stride=1), T, atol=1e-12)
    np.testing.assert_allclose(mean_motion([P], stride=3), T @ T @ T, atol=1e-12)
    with pytest.raises(EndosimError, match="stride 50"):
        mean_motion([P], stride=50)


def test_mean_motion_baseline_reproduces_a_constant_motion_path_and_identity_does_not():
    T = step([0.01, 0.02, -0.005], [0.1, -0.2, 0.4])
    P = chain_relative(np.broadcast_to(T, (40, 4, 4)), first=step([1.0, 2.0, 0.5], [5, 6, 7]))
    exact = pose_ape(constant_motion_trajectory(T, P, 15), P, group=15)
    assert exact["trans_max"] < 1e-9 and exact["rot_max"] < 1e-9
    still = pose_ape(constant_motion_trajectory(np.eye(4), P, 15), P, group=15)
    assert still["trans_mean"] > 1.0 and still["rot_mean"] > 0.01
    # every group starts at its reference pose
    traj = constant_motion_trajectory(np.eye(4), P, 15)
    np.testing.assert_array_equal(traj[[0, 15, 30]], P[[0, 15, 30]])


def test_baselines_frame_to_frame_rotation_is_of_their_unbroken_chain(tmp_path, flat_sequence):
    """identity's error per step is the true step's rotation; the constant chain has no jump
    back to the reference at group starts (which only the APE's per-group anchoring needs)."""
    from endosim import format as fmt
    from train.metrics import rotation_angle
    res = evaluate_baselines([flat_sequence], [flat_sequence], tmp_path, stride=1, group=6)
    P = fmt.read_sequence(flat_sequence).poses
    true_steps = np.degrees(rotation_angle(np.swapaxes(P[:-1, :3, :3], 1, 2) @ P[1:, :3, :3]))
    pose = res["identity"].sequences[flat_sequence.name]["pose"]
    np.testing.assert_allclose(pose["rpe_rot_errors"], true_steps, atol=1e-9)
    assert pose["rpe_steps"] == len(P) - 1 and pose["groups"] > 1
    mean = res["mean motion"].sequences[flat_sequence.name]["pose"]["rpe_rot_errors"]
    chained = mean_motion([P], 1)
    expected = np.degrees(rotation_angle(np.swapaxes(P[:-1, :3, :3] @ chained[:3, :3], 1, 2) @ P[1:, :3, :3]))
    np.testing.assert_allclose(mean, expected, atol=1e-9)
