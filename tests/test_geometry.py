"""train.geometry: projection round trips, the pixel-centre convention, warp against numpy,
float64 gradchecks and axis-angle conversions."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from train import geometry as g
from warp_numpy import warp as warp_np

D = torch.float64


def random_K(B: int, H: int, W: int, gen: torch.Generator) -> torch.Tensor:
    """Random plausible intrinsics, with a small skew so K^-1 is not just a diagonal."""
    K = torch.zeros(B, 3, 3, dtype=D)
    K[:, 0, 0] = W * (0.6 + 0.4 * torch.rand(B, generator=gen, dtype=D))
    K[:, 1, 1] = H * (0.6 + 0.4 * torch.rand(B, generator=gen, dtype=D))
    K[:, 0, 1] = 0.01 * torch.randn(B, generator=gen, dtype=D)
    K[:, 0, 2] = (W - 1) / 2 + torch.randn(B, generator=gen, dtype=D)
    K[:, 1, 2] = (H - 1) / 2 + torch.randn(B, generator=gen, dtype=D)
    K[:, 2, 2] = 1
    return K


def small_pose(B: int, gen: torch.Generator, rot: float = 0.05, trans: float = 0.3):
    r = rot * torch.randn(B, 3, generator=gen, dtype=D)
    t = trans * torch.randn(B, 3, generator=gen, dtype=D)
    return r, t


def test_pixel_grid():
    p = g.pixel_grid(2, 3, D)
    assert p.shape == (1, 3, 2, 3)
    assert p[0, :, 1, 2].tolist() == [2.0, 1.0, 1.0]        # (u, v, 1) at row 1, column 2
    assert p[0, 0, 0].tolist() == [0.0, 1.0, 2.0]


@pytest.mark.parametrize("B,H,W", [(1, 5, 7), (3, 6, 4)])
def test_backproject_then_project_returns_the_grid(B, H, W):
    gen = torch.Generator().manual_seed(0)
    K = random_K(B, H, W, gen)
    depth = 1 + 10 * torch.rand(B, 1, H, W, generator=gen, dtype=D)
    X = g.backproject(depth, K)
    assert X.shape == (B, 3, H, W)
    torch.testing.assert_close(X[:, 2:3], depth, rtol=0, atol=1e-12)   # z-depth, not ray length
    uv, z = g.project(X, K)
    assert uv.shape == (B, 2, H, W) and z.shape == (B, 1, H, W)
    grid = g.pixel_grid(H, W, D)[:, :2].expand(B, -1, -1, -1)
    torch.testing.assert_close(uv, grid, rtol=0, atol=1e-10)
    torch.testing.assert_close(z, depth, rtol=0, atol=1e-12)


def test_transform_points_matches_matrix_product():
    gen = torch.Generator().manual_seed(1)
    r, t = small_pose(2, gen, rot=1.0, trans=2.0)
    T = g.pose_vec_to_mat(r, t)
    X = torch.randn(2, 3, 3, 4, generator=gen, dtype=D)
    Y = g.transform_points(T, X)
    Xh = torch.cat([X.reshape(2, 3, -1), torch.ones(2, 1, 12, dtype=D)], 1)
    torch.testing.assert_close(Y.reshape(2, 3, -1), (T @ Xh)[:, :3])


@pytest.mark.parametrize("B,C,H,W", [(1, 1, 6, 8), (3, 2, 7, 5)])
def test_identity_warp_returns_the_source(B, C, H, W):
    gen = torch.Generator().manual_seed(2)
    src = torch.rand(B, C, H, W, generator=gen, dtype=D)
    depth = 1 + torch.rand(B, 1, H, W, generator=gen, dtype=D)
    depth[:, :, 2, 3] = 0                                     # no surface there
    K = random_K(B, H, W, gen)
    T = torch.eye(4, dtype=D).expand(B, 4, 4)
    warped, valid = g.warp(src, depth, T, K)
    assert warped.shape == (B, C, H, W) and valid.shape == (B, 1, H, W)
    assert valid.dtype == torch.bool
    assert valid.sum() == B * (H * W - 1) and not valid[:, :, 2, 3].any()
    # exact up to round-off wherever the pixel is valid (the image border included)
    m = valid.expand_as(src)
    torch.testing.assert_close(warped[m], src[m], rtol=0, atol=1e-10)


def test_hand_computed_shift_pins_pixel_centres_and_axes():
    """W=5, H=4, fx=fy=2, cx=2, cy=1.5. A surface point at target pixel (u=1, v=1) with depth 4
    is X_t = ((1-2)/2*4, (1-1.5)/2*4, 4) = (-2, -1, 4). The source camera sits 2 mm further
    along +x (P_s = P_t @ translation(+2 x)), so X_s = X_t - (2, 0, 0) = (-4, -1, 4) and
    u_s = 2 * -4/4 + 2 = 0: moving the camera right moves the scene left in the image, by
    fx * 2 / 4 = 1 pixel. The sample must be exactly column 0 of the source row 1.
    With align_corners=False the same normalised coordinate would land half a pixel off
    (blending columns 0 and 1 with an edge), and with the wrong sign at column 2."""
    H, W = 4, 5
    K = torch.tensor([[[2.0, 0, 2.0], [0, 2.0, 1.5], [0, 0, 1]]], dtype=D)
    src = torch.arange(H * W, dtype=D).reshape(1, 1, H, W) ** 2   # distinct, non-linear
    depth = torch.full((1, 1, H, W), 4.0, dtype=D)
    P_t = torch.eye(4, dtype=D)
    P_s = P_t.clone()
    P_s[0, 3] = 2.0
    T_s_t = (torch.linalg.inv(P_s) @ P_t)[None]
    warped, valid = g.warp(src, depth, T_s_t, K)
    assert warped[0, 0, 1, 1] == src[0, 0, 1, 0]
    # the whole plane shifts by exactly one column: column u of the target is column u-1
    torch.testing.assert_close(warped[0, 0, :, 1:], src[0, 0, :, :-1], rtol=0, atol=1e-9)
    assert valid[0, 0, :, 1:].all() and not valid[0, 0, :, 0].any()   # u_s = -1 is outside

    # a half-pixel shift (translation 1 mm) samples halfway between two centres
    P_s[0, 3] = 1.0
    warped, valid = g.warp(src, depth, (torch.linalg.inv(P_s) @ P_t)[None], K)
    expect = (src[0, 0, 2, 2] + src[0, 0, 2, 3]) / 2           # target (3, 2) -> u_s = 2.5
    torch.testing.assert_close(warped[0, 0, 2, 3], expect, rtol=0, atol=1e-9)


def test_warp_agrees_with_numpy():
    gen = torch.Generator().manual_seed(3)
    B, C, H, W = 2, 3, 9, 11
    src = torch.rand(B, C, H, W, generator=gen, dtype=D)
    depth = 2 + 3 * torch.rand(B, 1, H, W, generator=gen, dtype=D)
    depth[0, 0, 0, :3] = 0
    K = random_K(B, H, W, gen)
    K[:, 0, 1] = 0                                           # the numpy warp has no skew
    r, t = small_pose(B, gen, rot=0.1, trans=0.5)
    T = g.pose_vec_to_mat(r, t)
    warped, valid = g.warp(src, depth, T, K)
    assert 0.3 * H * W < valid[0].sum() < H * W              # a case with some pixels leaving
    for b in range(B):
        ref, ref_valid = warp_np(src[b].permute(1, 2, 0).numpy(), depth[b, 0].numpy(),
                                 T[b].numpy(), K[b].numpy())
        np.testing.assert_array_equal(valid[b, 0].numpy(), ref_valid)
        np.testing.assert_allclose(warped[b].permute(1, 2, 0).numpy()[ref_valid],
                                   ref[ref_valid], rtol=0, atol=1e-10)


def test_valid_excludes_points_behind_the_camera_and_outside_the_image():
    H, W = 4, 6
    K = torch.tensor([[[3.0, 0, 2.5], [0, 3.0, 1.5], [0, 0, 1]]], dtype=D)
    src = torch.ones(1, 1, H, W, dtype=D)
    depth = torch.full((1, 1, H, W), 2.0, dtype=D)
    # source camera 5 mm ahead along +z: every point (z = 2) is behind it
    T = torch.eye(4, dtype=D)[None].clone()
    T[0, 2, 3] = -5.0
    _, valid = g.warp(src, depth, T, K)
    assert not valid.any()
    # sideways: u_s = u + 3 * 2 / 2 = u + 3; columns 3..5 leave the image
    T = torch.eye(4, dtype=D)[None].clone()
    T[0, 0, 3] = 2.0
    warped, valid = g.warp(src, depth, T, K)
    assert valid[0, 0, :, :3].all() and not valid[0, 0, :, 3:].any()
    assert torch.isfinite(warped).all()
    # a point exactly on the camera plane (z = 0) is invalid and gives finite values
    T = torch.eye(4, dtype=D)[None].clone()
    T[0, 2, 3] = -2.0
    warped, valid = g.warp(src, depth, T, K)
    assert not valid.any() and torch.isfinite(warped).all()


def test_warp_float32_any_size():
    src = torch.rand(2, 3, 5, 9)
    depth = torch.ones(2, 1, 5, 9)
    K = torch.tensor([[4.0, 0, 4.0], [0, 4.0, 2.0], [0, 0, 1]]).expand(2, 3, 3)
    warped, valid = g.warp(src, depth, torch.eye(4).expand(2, 4, 4), K)
    assert warped.dtype == torch.float32 and warped.shape == (2, 3, 5, 9)
    torch.testing.assert_close(warped, src, rtol=0, atol=1e-5)


def _tiny_warp_case():
    """A 4x5 image, a smooth source, depth and pose chosen so that every projection stays
    inside the image and away from integer coordinates (bilinear sampling has kinks there)."""
    gen = torch.Generator().manual_seed(4)
    H, W = 4, 5
    v, u = torch.meshgrid(torch.arange(H, dtype=D), torch.arange(W, dtype=D), indexing="ij")
    src = (torch.sin(0.9 * u + 0.3) + torch.cos(0.7 * v))[None, None].repeat(1, 2, 1, 1)
    src[:, 1] *= 0.5
    depth = 3 + 0.3 * torch.rand(1, 1, H, W, generator=gen, dtype=D)
    K = torch.tensor([[[2.0, 0, 2.0], [0, 2.0, 1.5], [0, 0, 1]]], dtype=D)
    r = torch.tensor([[0.01, -0.02, 0.015]], dtype=D)
    t = torch.tensor([[0.35, 0.2, 0.05]], dtype=D)
    return src, depth, K, r, t


def test_tiny_warp_case_is_away_from_kinks():
    src, depth, K, r, t = _tiny_warp_case()
    X = g.transform_points(g.pose_vec_to_mat(r, t), g.backproject(depth, K))
    uv, _ = g.project(X, K)
    frac = uv - uv.round()
    # the pixel column 0 / row 0 projections fall outside; the rest must be off the kinks
    _, valid = g.warp(src, depth, g.pose_vec_to_mat(r, t), K)
    assert valid.sum() >= 6
    assert (frac.abs() > 0.02).all()


def test_gradcheck_warp_wrt_depth():
    src, depth, K, r, t = _tiny_warp_case()
    T = g.pose_vec_to_mat(r, t)
    depth.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda d: g.warp(src, d, T, K)[0], (depth,))


def test_gradcheck_warp_wrt_pose_vector():
    src, depth, K, r, t = _tiny_warp_case()
    r.requires_grad_(True)
    t.requires_grad_(True)
    f = lambda r, t: g.warp(src, depth, g.pose_vec_to_mat(r, t), K)[0]   # noqa: E731
    assert torch.autograd.gradcheck(f, (r, t))


def test_gradcheck_axis_angle_at_and_near_zero():
    for r in [torch.zeros(1, 3, dtype=D), 1e-5 * torch.tensor([[1.0, -2.0, 0.5]], dtype=D),
              1e-2 * torch.tensor([[1.0, -2.0, 0.5]], dtype=D),
              torch.tensor([[0.7, -1.2, 2.0]], dtype=D)]:
        assert torch.autograd.gradcheck(g.axis_angle_to_matrix, (r.requires_grad_(True),))


def test_axis_angle_to_matrix_hand_values():
    R = g.axis_angle_to_matrix(torch.tensor([[0, 0, math.pi / 2]], dtype=D))[0]
    expect = torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=D)   # +90 deg about z
    torch.testing.assert_close(R, expect, rtol=0, atol=1e-15)
    torch.testing.assert_close(g.axis_angle_to_matrix(torch.zeros(2, 3, dtype=D)),
                               torch.eye(3, dtype=D).expand(2, 3, 3), rtol=0, atol=0)
    # the Taylor branch agrees with the closed form across its threshold
    r = torch.tensor([[1.0, 2.0, -2.0]], dtype=D) / 3
    a = g.axis_angle_to_matrix(r * (1e-3 * (1 - 1e-9)))     # just inside the Taylor branch
    b = g.axis_angle_to_matrix(r * (1e-3 * (1 + 1e-9)))     # just outside it
    torch.testing.assert_close(a, b, rtol=0, atol=1e-11)


def _random_rotvecs(gen, n, angles):
    axis = torch.randn(n, 3, generator=gen, dtype=D)
    axis = axis / axis.norm(dim=1, keepdim=True)
    return axis * angles[:, None]


@pytest.mark.parametrize("kind", ["random", "tiny", "zero", "near_pi", "quarter"])
def test_axis_angle_round_trip(kind):
    gen = torch.Generator().manual_seed(5)
    n = 64
    angles = {
        "random": math.pi * torch.rand(n, generator=gen, dtype=D) * 0.999,
        "tiny": 10 ** (-8 + 6 * torch.rand(n, generator=gen, dtype=D)),
        "zero": torch.zeros(n, dtype=D),
        "near_pi": math.pi - 10 ** (-7 + 5 * torch.rand(n, generator=gen, dtype=D)),
        "quarter": math.pi / 2 + 1e-3 * torch.randn(n, generator=gen, dtype=D),  # branch switch
    }[kind]
    r = _random_rotvecs(gen, n, angles)
    R = g.axis_angle_to_matrix(r)
    torch.testing.assert_close(R.transpose(1, 2) @ R, torch.eye(3, dtype=D).expand(n, 3, 3),
                               rtol=0, atol=1e-13)
    r2 = g.matrix_to_axis_angle(R)
    torch.testing.assert_close(r2, r, rtol=0, atol=1e-9)
    torch.testing.assert_close(g.axis_angle_to_matrix(r2), R, rtol=0, atol=1e-12)


def test_axis_angle_at_exactly_pi():
    R = torch.diag(torch.tensor([-1.0, 1.0, -1.0], dtype=D))[None]   # 180 deg about y
    r = g.matrix_to_axis_angle(R)
    assert torch.allclose(r.abs(), torch.tensor([[0, math.pi, 0]], dtype=D), atol=1e-12)
    torch.testing.assert_close(g.axis_angle_to_matrix(r), R, rtol=0, atol=1e-12)


def test_matrix_to_axis_angle_gradient_is_finite_at_identity():
    R = torch.eye(3, dtype=D)[None].requires_grad_(True)
    g.matrix_to_axis_angle(R).sum().backward()
    assert torch.isfinite(R.grad).all()


@pytest.mark.parametrize("B", [1, 3])
def test_pose_vec_round_trip_and_inverse(B):
    gen = torch.Generator().manual_seed(6)
    r, t = small_pose(B, gen, rot=1.0, trans=5.0)
    T = g.pose_vec_to_mat(r, t)
    assert T.shape == (B, 4, 4)
    assert (T[:, 3] == torch.tensor([0, 0, 0, 1], dtype=D)).all()
    torch.testing.assert_close(T[:, :3, 3], t, rtol=0, atol=0)
    Ti = g.pose_vec_to_mat(r, t, invert=True)
    torch.testing.assert_close(Ti, torch.linalg.inv(T), rtol=0, atol=1e-12)
    torch.testing.assert_close(Ti @ T, torch.eye(4, dtype=D).expand(B, 4, 4), rtol=0, atol=1e-12)
    r2, t2 = g.mat_to_pose_vec(T)
    torch.testing.assert_close(r2, r, rtol=0, atol=1e-10)
    torch.testing.assert_close(t2, t, rtol=0, atol=0)
