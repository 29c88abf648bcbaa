"""The shared algebra of endosim/rotations.py and the numpy sampler of endosim/channels.py
(docs/design.md, "Rotations and rigid transforms"): the rigid inverse, the relative pose
T_s_t = inv(P_s) @ P_t of the Conventions, and the one bilinear sampler."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from endosim import channels, format as fmt
from endosim.rotations import relative_pose, rigid_inverse


def rigid(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    P = np.tile(np.eye(4), (n, 1, 1))
    P[:, :3, :3] = Rotation.random(n, random_state=seed).as_matrix()
    P[:, :3, 3] = rng.uniform(-50, 50, (n, 3))
    return P


def test_rigid_inverse_inverts_one_pose_and_a_batch():
    P = rigid(20)
    inv = rigid_inverse(P)
    np.testing.assert_allclose(inv @ P, np.broadcast_to(np.eye(4), P.shape), atol=1e-13)
    np.testing.assert_allclose(inv, np.linalg.inv(P), atol=1e-12)
    np.testing.assert_array_equal(inv[:, :3, :3], np.swapaxes(P[:, :3, :3], 1, 2))   # exact transpose
    np.testing.assert_array_equal(inv[:, 3], np.broadcast_to([0, 0, 0, 1.0], (20, 4)))
    np.testing.assert_array_equal(rigid_inverse(P[3]), inv[3])                    # (4, 4) alone


def test_rigid_inverse_refuses_other_shapes():
    with pytest.raises(ValueError, match="4, 4"):
        rigid_inverse(np.eye(3))


def test_relative_pose_carries_points_of_camera_t_into_camera_s():
    """X_world = P_t X_t = P_s X_s, so X_s = T_s_t X_t with T_s_t = relative_pose(P_s, P_t)."""
    P = rigid(2, seed=1)
    X_t = np.array([3.0, -2.0, 40.0, 1.0])
    X_s = np.linalg.solve(P[0], P[1] @ X_t)
    np.testing.assert_allclose(relative_pose(P[0], P[1]) @ X_t, X_s, atol=1e-12)


def test_relative_pose_broadcasts_like_the_chain_of_steps():
    P = rigid(6, seed=2)
    steps = relative_pose(P[:-1], P[1:])                    # T_i_{i+1}, (5, 4, 4)
    assert steps.shape == (5, 4, 4)
    chained = P[0] @ steps[0] @ steps[1] @ steps[2]
    np.testing.assert_allclose(chained, P[3], atol=1e-12)
    np.testing.assert_allclose(relative_pose(P, P[0])[2], np.linalg.inv(P[2]) @ P[0], atol=0)
    np.testing.assert_allclose(relative_pose(P, P), np.broadcast_to(np.eye(4), P.shape), atol=1e-13)


def test_bilinear_is_exact_on_an_affine_map_and_names_its_corners():
    h, w = 5, 7
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    img = 2.0 * u - 3.0 * v + 1.0
    uq, vq = np.array([0.0, 2.25, 5.5, 6.0]), np.array([0.0, 1.75, 3.5, 4.0])
    value, corners = channels.bilinear(img, uq, vq)
    np.testing.assert_allclose(value, 2.0 * uq - 3.0 * vq + 1.0, atol=1e-12)
    # at (2.25, 1.75) the corners are pixels (2, 1), (3, 1), (2, 2), (3, 2), in that order
    assert [float(c[1]) for c in corners] == [img[1, 2], img[1, 3], img[2, 2], img[2, 3]]


def test_bilinear_clamps_to_the_image_and_its_corners_tell_an_edge():
    depth = np.array([[10.0, 10.0, 0.0], [10.0, 10.0, 0.0]])
    value, corners = channels.bilinear(depth, np.array([-3.0, 0.5, 1.5]), np.array([9.0, 0.5, 0.5]))
    assert value[0] == 10.0                                     # clamped to pixel (0, 1)
    all_surface = np.logical_and.reduce([c > 0 for c in corners])
    assert all_surface.tolist() == [True, True, False]         # (1.5, 0.5) touches "no surface"


def test_point_depth_reads_numpy_and_torch_alike():
    X = np.random.default_rng(3).normal(size=(50, 3)) * 20
    for kind in fmt.DEPTH_KINDS:
        expected = X[:, 2] if kind == fmt.DEPTH_KIND_Z else np.linalg.norm(X, axis=-1)
        np.testing.assert_array_equal(channels.point_depth(X, kind), expected)
        got = channels.point_depth(torch.from_numpy(X), kind)
        assert torch.is_tensor(got)
        np.testing.assert_allclose(got.numpy(), expected, rtol=1e-15)


def test_the_docstring_examples_run():
    import doctest

    from endosim import rotations
    from train import cells
    for module in (rotations, channels, cells):
        result = doctest.testmod(module)
        assert result.attempted > 0 and result.failed == 0, module.__name__
