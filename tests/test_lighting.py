"""train.lighting on synthetic inputs: shapes, hand-computed values, round trips, gradients."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from endosim import EndosimError
from sim.generate import srgb_encode
from train.geometry import pose_vec_to_mat
from train.lighting import (
    Compensation,
    LearnedSpotProfile,
    SpotLight,
    compensate,
    irradiance_ratio,
    least_squares_gain,
    light_terms,
    linear_to_srgb,
    spot_profile,
    srgb_to_linear,
    surface_normals,
)


def camera(W=8, H=6, f=5.0, dtype=torch.float64):
    return torch.tensor([[[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]]], dtype=dtype)


def plane_depth(W=8, H=6, z0=2.0, slope=0.0, dtype=torch.float64, K=None):
    """z-depth of the plane z = z0 + slope * x seen by camera K."""
    K = camera(W, H, dtype=dtype) if K is None else K
    u = torch.arange(W, dtype=dtype)[None, :].expand(H, W)
    x_over_z = (u - K[0, 0, 2]) / K[0, 0, 0]
    return (z0 / (1 - slope * x_over_z))[None, None]


def test_srgb_round_trip_and_known_values():
    x = torch.linspace(0, 1, 1001, dtype=torch.float64)
    assert torch.allclose(linear_to_srgb(srgb_to_linear(x)), x, atol=1e-12)
    assert float(srgb_to_linear(torch.tensor(0.5))) == pytest.approx(0.214041, abs=1e-6)
    assert float(linear_to_srgb(torch.tensor(0.0031308 / 2))) == pytest.approx(12.92 * 0.0031308 / 2)
    # the simulator's encoder writes the same curve
    lin = np.linspace(0, 1, 257)
    ours = np.round(linear_to_srgb(torch.from_numpy(lin)).numpy() * 255).astype(np.uint8)
    assert np.array_equal(ours, srgb_encode(lin))
    assert float(linear_to_srgb(torch.tensor(2.0))) == pytest.approx(1.0, abs=1e-6)   # clipped


def test_srgb_gradients_are_finite_at_zero_and_one():
    x = torch.tensor([0.0, 1e-5, 0.04, 0.5, 1.0], dtype=torch.float64, requires_grad=True)
    linear_to_srgb(x).sum().backward()
    assert torch.isfinite(x.grad).all()
    x.grad = None
    srgb_to_linear(x).sum().backward()
    assert torch.isfinite(x.grad).all()
    y = torch.rand(5, dtype=torch.float64).mul(0.9).add(0.05).requires_grad_()
    assert torch.autograd.gradcheck(lambda t: linear_to_srgb(srgb_to_linear(t) * 0.7), (y,))


def test_spot_profile_is_mitsubas_curve():
    a = torch.tensor([0.0, 45.0, 50.0, 57.5, 70.0, 80.0]).deg2rad()
    s = spot_profile(a, math.radians(70), math.radians(45))
    assert torch.allclose(s, torch.tensor([1.0, 1.0, 0.8, 0.5, 0.0, 0.0]), atol=1e-6)
    # per-item beams broadcast over the batch
    a = torch.full((2, 1, 1, 1), math.radians(50.0))
    s = spot_profile(a, torch.tensor([70.0, 60.0]).deg2rad(), torch.tensor([45.0, 40.0]).deg2rad())
    assert torch.allclose(s.flatten(), torch.tensor([0.8, 0.5]), atol=1e-6)


def test_spotlight_from_meta():
    light = SpotLight.from_meta({"mode": "spot", "cutoff_deg": 70.0, "beam_width_deg": 45.0})
    assert light.cutoff == pytest.approx(math.radians(70)) and not light.flat
    assert SpotLight.from_meta({"mode": "flat"}).flat
    with pytest.raises(EndosimError, match="flat-lit"):
        SpotLight.from_meta({"mode": "flat"}, allow_flat=False)
    with pytest.raises(EndosimError, match="cannot model light mode 'ring'"):
        SpotLight.from_meta({"mode": "ring"})
    with pytest.raises(EndosimError, match="no light"):
        SpotLight.from_meta(None)
    with pytest.raises(EndosimError, match="beam_width <= cutoff"):
        SpotLight.from_degrees(40.0, 50.0)


def test_normals_of_a_tilted_plane_face_the_camera():
    K = camera()
    depth = plane_depth(slope=0.5, K=K)
    from train.geometry import backproject
    n, ok = surface_normals(backproject(depth, K))
    expected = torch.tensor([0.5, 0.0, -1.0], dtype=torch.float64) / math.sqrt(1.25)
    assert n.shape == (1, 3, 6, 8) and ok.all()
    assert torch.allclose(n, expected[None, :, None, None].expand_as(n), atol=1e-9)
    # invalid depth poisons the pixel and its neighbours only
    depth[..., 2, 3] = 0
    _, ok = surface_normals(backproject(depth, K), depth > 0)
    assert int((~ok).sum()) == 5


def test_ratio_by_hand_for_a_frontal_plane_and_a_forward_step():
    """A fronto-parallel wall at z = 2, the source camera 1 unit further back (T_s_t moves
    target points to z = 3): on the axis cos = 1 and S = 1 in both, so E_t / E_s = 3^2 / 2^2."""
    W = H = 5
    K = camera(W, H)
    depth = torch.full((1, 1, H, W), 2.0, dtype=torch.float64)
    T = pose_vec_to_mat(torch.zeros(1, 3, dtype=torch.float64), torch.tensor([[0, 0, 1.0]], dtype=torch.float64))
    light = SpotLight.from_degrees(70, 45)
    r = irradiance_ratio(depth, T, K, light)
    assert r.shape == (1, 1, H, W)
    assert float(r[0, 0, 2, 2]) == pytest.approx(9 / 4, rel=1e-9)
    # off axis: E = S cos / r^2 with cos = z / r for a frontal wall
    X = torch.tensor([2.0 / 5.0 * 2, 0.0, 2.0], dtype=torch.float64)    # pixel (4, 2)
    Xs = X + torch.tensor([0, 0, 1.0], dtype=torch.float64)
    E = lambda p: float(p[2] / p.norm() / p.norm() ** 2)             # noqa: E731 (S = 1 here)
    assert float(r[0, 0, 2, 4]) == pytest.approx(E(X) / E(Xs), rel=1e-9)


def test_flat_light_gives_exactly_one():
    depth = plane_depth(slope=0.3)
    T = pose_vec_to_mat(torch.tensor([[0.01, 0.02, 0.0]], dtype=torch.float64),
                        torch.tensor([[0.1, 0, 0.2]], dtype=torch.float64))
    r = irradiance_ratio(depth, T, camera(), SpotLight.from_meta({"mode": "flat"}))
    assert torch.equal(r, torch.ones_like(depth))


def test_identity_pose_gives_ratio_one():
    depth = plane_depth(slope=0.3)
    T = torch.eye(4, dtype=torch.float64)[None]
    r = irradiance_ratio(depth, T, camera(), SpotLight.from_degrees(70, 45))
    assert torch.allclose(r, torch.ones_like(r), atol=1e-12)


def test_ratio_round_trip_is_reciprocal():
    """E_t/E_s for (t, s) and E_s/E_t for (s, t) multiply to 1 at the same surface point: a
    frontal plane seen from two cameras translated along z, at the central pixel."""
    K = camera(5, 5)
    d_t = torch.full((1, 1, 5, 5), 2.0, dtype=torch.float64)
    d_s = torch.full((1, 1, 5, 5), 2.5, dtype=torch.float64)
    T = pose_vec_to_mat(torch.zeros(1, 3, dtype=torch.float64), torch.tensor([[0, 0, 0.5]], dtype=torch.float64))
    light = SpotLight.from_degrees(70, 45)
    fwd = irradiance_ratio(d_t, T, K, light)[0, 0, 2, 2]
    back = irradiance_ratio(d_s, torch.linalg.inv(T), K, light)[0, 0, 2, 2]
    assert float(fwd * back) == pytest.approx(1.0, rel=1e-12)


@pytest.mark.parametrize("light", [SpotLight.from_degrees(30, 10), LearnedSpotProfile(bins=4)])
def test_gradcheck_in_depth_and_pose(light):
    torch.manual_seed(0)
    if isinstance(light, LearnedSpotProfile):
        with torch.no_grad():
            light.logits.copy_(torch.tensor([-1.0, 0.0, 0.5, -0.5]))
        light = light.double()
    K = camera(6, 5, f=3.0)
    depth = (plane_depth(6, 5, slope=0.2, K=K) + 0.05 * torch.rand(1, 1, 5, 6, dtype=torch.float64)).requires_grad_()
    aa = torch.tensor([[0.02, -0.03, 0.01]], dtype=torch.float64, requires_grad=True)
    tr = torch.tensor([[0.1, -0.05, 0.3]], dtype=torch.float64, requires_grad=True)
    f = lambda d, a, t: irradiance_ratio(d, pose_vec_to_mat(a, t), K, light)   # noqa: E731
    assert torch.autograd.gradcheck(f, (depth, aa, tr))
    out = f(depth, aa, tr)
    out.sum().backward()
    assert depth.grad.abs().sum() > 0 and aa.grad.abs().sum() > 0 and tr.grad.abs().sum() > 0


def test_learned_profile_is_monotone_normalised_and_starts_flat():
    p = LearnedSpotProfile()
    a = torch.linspace(0, 1.5, 200)
    s = p.profile(a)
    assert float(p.profile(torch.zeros(1)).detach()) == 1.0
    assert (s <= 1).all() and (s > 0.95).all()
    with torch.no_grad():
        p.logits.normal_()
    s = p.profile(a)
    assert (s[1:] <= s[:-1] + 1e-7).all() and float(s[0]) == 1.0
    assert "logits" in p.state_dict()
    # linear between knots: halfway between knots 1 and 2
    k = p.knots()
    mid = torch.tensor([1.5 * p.max_angle / p.bins])
    assert float(p.profile(mid)) == pytest.approx(float((k[1] + k[2]) / 2), rel=1e-6)


def test_least_squares_gain_by_hand():
    pred = torch.tensor([1.0, 2.0, 3.0, 100.0]).reshape(1, 1, 2, 2)
    target = 0.5 * pred
    mask = torch.tensor([True, True, True, False]).reshape(1, 1, 2, 2)
    target[0, 0, 1, 1] = 7.0                       # masked out: no effect
    assert float(least_squares_gain(target, pred, mask)) == pytest.approx(0.5)
    assert float(least_squares_gain(target, pred, torch.zeros_like(mask))) == 1.0


def test_compensate_recovers_a_relit_and_gained_source():
    """A synthetic pair that obeys the model exactly: target = gain * ratio * warped source in
    linear light; compensate reproduces the target wherever it keeps pixels."""
    torch.manual_seed(1)
    W, H = 16, 12
    K = camera(W, H, f=8.0)
    depth = plane_depth(W, H, z0=3.0, slope=0.2, K=K)
    T = pose_vec_to_mat(torch.zeros(1, 3, dtype=torch.float64), torch.tensor([[0, 0, 0.4]], dtype=torch.float64))
    # a source whose warp is smooth enough for bilinear sampling: a constant albedo
    src = torch.full((1, 3, H, W), 0.4, dtype=torch.float64)
    light = SpotLight.from_degrees(70, 45)
    ratio = irradiance_ratio(depth, T, K, light)
    target = linear_to_srgb(srgb_to_linear(src) * ratio * 1.3)
    out, valid = compensate(target, src, depth, T, K, Compensation(light))
    assert out.shape == target.shape and valid.shape == (1, 1, H, W) and valid.float().mean() > 0.5
    assert torch.allclose(out[valid.expand_as(out)], target[valid.expand_as(out)], atol=1e-9)
    # without the gain, off by the gain
    out, valid = compensate(target, src, depth, T, K, Compensation(light, gain=False))
    assert not torch.allclose(out[valid.expand_as(out)], target[valid.expand_as(out)], atol=1e-3)


def test_masks_drop_saturated_grazing_and_unlit_pixels():
    W, H = 16, 12
    K = camera(W, H, f=8.0)
    depth = torch.full((1, 1, H, W), 3.0, dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64)[None]
    src = torch.full((1, 1, H, W), 0.5, dtype=torch.float64)
    target = src.clone()
    src[..., 5, 5] = 1.0                            # saturated in the source ...
    target[..., 2, 9] = 0.995                       # ... and in the target
    _, valid = compensate(target, src, depth, T, K, Compensation(SpotLight.from_degrees(70, 45)))
    assert not valid[0, 0, 5, 5] and not valid[0, 0, 2, 9] and valid[0, 0, 8, 2]
    # a narrow beam leaves the rim unlit: masked
    _, valid = compensate(target, target, depth, T, K, Compensation(SpotLight.from_degrees(20, 10)))
    assert valid[0, 0, 6, 7] and not valid[0, 0, 0, 0]
    # a wall turning edge-on towards the right: its grazing part is masked
    steep = plane_depth(W, H, z0=3.0, slope=12.0, K=K)
    steep = torch.where(steep > 0, steep, torch.zeros_like(steep))   # the half in front of the camera
    lt = light_terms(steep, T, K, SpotLight.from_degrees(70, 45))
    seen = lt.normals_ok & (steep > 0)
    grazing = seen & (lt.cos_t < 0.3)
    assert grazing.sum() > 3 and (seen & ~grazing).sum() > 3
    _, valid = compensate(target, target, steep, T, K, Compensation(SpotLight.from_degrees(70, 45), min_cos=0.3))
    assert not valid[grazing].any() and valid[seen & ~grazing].all()
    _, valid = compensate(target, target, steep, T, K, Compensation(SpotLight.from_degrees(70, 45), min_cos=0.0))
    assert valid[seen].all()
