"""The OpenCV visual-odometry baseline: pose convention, scale propagation, lost steps, and a
rendered sequence it must follow."""

from __future__ import annotations

import numpy as np
import pytest

from endosim import format as fmt
from train.metrics import pose_ape, relative_from_absolute
from train.visual_odometry import _step, run_vo

K = np.array([[200.0, 0, 159.5], [0, 200.0, 119.5], [0, 0, 1]])


def _rot(axis, deg):
    from scipy.spatial.transform import Rotation
    return Rotation.from_rotvec(np.radians(deg) * np.asarray(axis, float)).as_matrix()


def _project(X_cam):
    x = X_cam @ K.T
    return (x[:, :2] / x[:, 2:]).astype(np.float32)


@pytest.fixture
def scene():
    """Points 20-60 mm in front of camera 0, and two camera-to-world poses after it."""
    rng = np.random.default_rng(0)
    X = np.column_stack([rng.uniform(-25, 25, 400), rng.uniform(-20, 20, 400), rng.uniform(20, 60, 400)])
    P = [np.eye(4), np.eye(4), np.eye(4)]
    P[1][:3, :3], P[1][:3, 3] = _rot([0, 1, 0], 2.0), [1.0, 0.2, 0.5]
    P[2][:3, :3], P[2][:3, 3] = _rot([1, 0, 0], -1.5) @ P[1][:3, :3], [3.0, 0.5, 1.5]
    return X, P


def _in_camera(P, X):
    inv = np.linalg.inv(P)
    return X @ inv[:3, :3].T + inv[:3, 3]


def test_step_returns_T_1_0_with_the_right_direction(scene):
    X, P = scene
    ids = np.arange(len(X))
    T = _step(_project(_in_camera(P[0], X)), _project(_in_camera(P[1], X)), ids, K, {}, 1.0)[0]
    truth = np.linalg.inv(P[1]) @ P[0]                  # T_1_0 maps camera-0 points into camera 1
    assert np.allclose(T[:3, :3], truth[:3, :3], atol=1e-3)
    direction = truth[:3, 3] / np.linalg.norm(truth[:3, 3])
    assert np.allclose(T[:3, 3] / np.linalg.norm(T[:3, 3]), direction, atol=1e-3)
    assert not np.allclose(T[:3, :3], P[1][:3, :3], atol=1e-3)   # not the camera-to-world pose


def test_scale_carries_over_from_the_previous_pair(scene):
    X, P = scene
    ids = np.arange(len(X))
    px = [_project(_in_camera(p, X)) for p in P]
    T01, length01, depth_in_1 = _step(px[0], px[1], ids, K, {}, 1.0)
    T12, length12, _ = _step(px[1], px[2], ids, K, depth_in_1, 1.0)
    true01 = np.linalg.norm(P[1][:3, 3] - P[0][:3, 3])
    true12 = np.linalg.norm(P[2][:3, 3] - P[1][:3, 3])
    # the first step has length 1 (unknown scale); the second must keep the true ratio
    assert length01 == 1.0
    assert length12 == pytest.approx(true12 / true01, rel=1e-3)
    # and the depths handed on are those of camera 1, in that scale
    z1 = _in_camera(P[1], X)[:, 2] / true01
    got = np.array([depth_in_1[i] for i in sorted(depth_in_1)])
    assert np.allclose(got, z1[sorted(depth_in_1)], rtol=1e-3)


def test_a_featureless_step_is_lost_and_keeps_the_camera_still():
    rng = np.random.default_rng(1)
    textured = (rng.uniform(0, 255, (120, 160, 3))).astype(np.uint8)
    blank = np.full((120, 160, 3), 90, np.uint8)
    result = run_vo([textured, blank, blank], K)
    assert result.lost.tolist() == [True, True]
    assert result.tracked == 0.0
    assert np.allclose(result.poses, np.eye(4))


def test_follows_a_rendered_sequence(flat_sequence):
    seq = fmt.read_sequence(flat_sequence)
    result = run_vo((seq.rgb(i) for i in range(len(seq))), seq.K)
    assert result.tracked == 1.0
    ape = pose_ape(result.poses, seq.poses)
    path = np.linalg.norm(np.diff(seq.poses[:, :3, 3], axis=0), axis=1).sum()
    # measured trans_mean 0.054 mm against 0.51 (AVX2 stack, also with OPENCV_CPU_DISABLE=AVX512_SKX: 0.054);
    # rotation error 0.056 deg (AVX2 0.055) against 0.15 and half the inverted step's 0.36
    assert ape["trans_mean"] < 0.1 * path
    # frame-to-frame rotations: far closer than an inverted step (off by twice the true turn).
    # Two frames a fraction of a mm apart leave rotation and translation entangled, so the error
    # per step is about a tenth of a degree (0.08-0.09 measured, whatever the true turn).
    est, ref = relative_from_absolute(result.poses), relative_from_absolute(seq.poses)
    error = _angles(np.swapaxes(ref[:, :3, :3], 1, 2) @ est[:, :3, :3])
    inverted = _angles(np.swapaxes(ref[:, :3, :3], 1, 2) @ np.swapaxes(ref[:, :3, :3], 1, 2))
    assert error.mean() < 0.5 * inverted.mean() and error.mean() < 0.15


def _angles(R):
    return np.degrees(np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1)))
