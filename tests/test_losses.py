"""train.losses: SSIM against a direct numpy formula, the photometric error, minimum
reprojection, automask, smoothness, inverse-depth and pose supervision; float64 gradchecks."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from train import losses as L

D = torch.float64


def rand(*shape, seed=0, dtype=D):
    return torch.rand(*shape, generator=torch.Generator().manual_seed(seed), dtype=dtype)


def ssim_numpy(x: np.ndarray, y: np.ndarray, c1=0.01 ** 2, c2=0.03 ** 2) -> np.ndarray:
    """SSIM of two (H, W) images, one window at a time, reflection padding (edge not repeated)."""
    xp, yp = np.pad(x, 1, mode="reflect"), np.pad(y, 1, mode="reflect")
    out = np.empty_like(x)
    for i in range(x.shape[0]):
        for j in range(x.shape[1]):
            a, b = xp[i:i + 3, j:j + 3].ravel(), yp[i:i + 3, j:j + 3].ravel()
            ma, mb = a.mean(), b.mean()
            va, vb = ((a - ma) ** 2).mean(), ((b - mb) ** 2).mean()
            cov = ((a - ma) * (b - mb)).mean()
            out[i, j] = ((2 * ma * mb + c1) * (2 * cov + c2)
                         / ((ma ** 2 + mb ** 2 + c1) * (va + vb + c2)))
    return out


def test_masked_mean():
    x = torch.tensor([[1.0, 2.0], [3.0, float("inf")]])
    m = torch.tensor([[True, True], [True, False]])
    assert L.masked_mean(x, m) == 2.0                         # the inf is never summed
    assert L.masked_mean(x[:1]) == 1.5
    assert L.masked_mean(x, torch.zeros_like(m)) == 0.0
    # a (B, 1, H, W) mask broadcasts over channels and counts every channel
    y = torch.arange(8.0).reshape(1, 2, 2, 2)
    mask = torch.tensor([[[[1.0, 0.0], [0.0, 0.0]]]])
    assert L.masked_mean(y, mask) == (0.0 + 4.0) / 2


def test_ssim_of_identical_images_is_one():
    x = rand(2, 3, 6, 5)
    s = L.ssim(x, x)
    assert s.shape == (2, 3, 6, 5)
    torch.testing.assert_close(s, torch.ones_like(s), rtol=0, atol=1e-12)


def test_ssim_hand_value_3x3():
    """A 3x3 example worked by hand at the centre pixel, whose window is the whole image:
    x = (0, 1, ..., 8) / 10 and y = x + 0.1 except the centre, which is 0.
    mu_x = 0.4, var_x = (16+9+4+1+0+1+4+9+16) / 900 = 1/15;
    sum y = 3.6 + 0.9 - 0.5 = 4 -> mu_y = 4/9; sum y^2 = (1+4+...+81)/100 - 0.25 = 2.6
    -> var_y = 2.6/9 - 16/81 = 7.4/81; sum xy = sum_{k != 4} (k^2 + k)/100 = 1.88 + 0.32 = 2.2
    -> cov = 2.2/9 - 0.4 * 4/9 = 1/15."""
    x = np.arange(9, dtype=float).reshape(3, 3) / 10
    y = x + 0.1
    y[1, 1] = 0.0
    c1, c2 = 1e-4, 9e-4
    mx, my, vx, vy, cov = 0.4, 4 / 9, 1 / 15, 7.4 / 81, 1 / 15
    centre = (2 * mx * my + c1) * (2 * cov + c2) / ((mx ** 2 + my ** 2 + c1) * (vx + vy + c2))
    s = L.ssim(torch.tensor(x)[None, None], torch.tensor(y)[None, None])[0, 0].numpy()
    assert s[1, 1] == pytest.approx(centre, abs=1e-12)
    # and every pixel, the border ones through reflection padding, against the window loop
    np.testing.assert_allclose(s, ssim_numpy(x, y), rtol=0, atol=1e-12)


def test_ssim_matches_numpy_with_reflection_padding():
    x, y = rand(1, 1, 4, 5, seed=1), rand(1, 1, 4, 5, seed=2)
    expect = ssim_numpy(x[0, 0].numpy(), y[0, 0].numpy())
    np.testing.assert_allclose(L.ssim(x, y)[0, 0].numpy(), expect, rtol=0, atol=1e-12)
    s = L.ssim(x, y)
    assert (s <= 1).all() and (s >= -1).all()


def test_photometric_error_zero_for_identical_images():
    a = rand(2, 3, 5, 6)
    e = L.photometric_error(a, a)
    assert e.shape == (2, 1, 5, 6)
    torch.testing.assert_close(e, torch.zeros_like(e), rtol=0, atol=1e-12)


def test_photometric_error_pure_l1_and_pure_ssim():
    a = rand(1, 1, 4, 4, seed=3)
    b = a + 0.25
    torch.testing.assert_close(L.photometric_error(a, b, alpha=0.0), torch.full_like(a, 0.25))
    # alpha = 1: only (1 - SSIM) / 2, clamped to [0, 1]
    torch.testing.assert_close(L.photometric_error(a, b, alpha=1.0), (1 - L.ssim(a, b)) / 2)
    # the default mixes the two, the formula alpha/2 (1 - SSIM) + (1 - alpha) |a - b|
    expect = 0.85 / 2 * (1 - L.ssim(a, b)) + 0.15 * 0.25
    torch.testing.assert_close(L.photometric_error(a, b), expect)


def test_photometric_error_hand_value():
    """Constant images 0.2 and 0.6: every window has zero variance, so
    SSIM = (2 * 0.12 + c1) c2 / ((0.04 + 0.36 + c1) c2) = 0.2401 / 0.4001."""
    a, b = torch.full((1, 1, 3, 3), 0.2, dtype=D), torch.full((1, 1, 3, 3), 0.6, dtype=D)
    s = 0.2401 / 0.4001
    expect = 0.85 * (1 - s) / 2 + 0.15 * 0.4
    torch.testing.assert_close(L.photometric_error(a, b), torch.full_like(a, expect))


def test_photometric_error_averages_channels():
    a, b = rand(2, 3, 5, 4, seed=4), rand(2, 3, 5, 4, seed=5)
    per_channel = torch.cat([L.photometric_error(a[:, c:c + 1], b[:, c:c + 1])
                             for c in range(3)], 1)
    torch.testing.assert_close(L.photometric_error(a, b), per_channel.mean(1, keepdim=True))


def test_gradcheck_photometric_error():
    a = rand(1, 2, 4, 5, seed=6).requires_grad_(True)
    b = rand(1, 2, 4, 5, seed=7).requires_grad_(True)
    assert torch.autograd.gradcheck(L.photometric_error, (a, b))


def test_min_reprojection_without_masks():
    e1 = torch.tensor([[[[1.0, 5.0], [2.0, 0.5]]]])
    e2 = torch.tensor([[[[3.0, 4.0], [2.0, 0.7]]]])
    m, ok = L.min_reprojection([e1, e2])
    assert m.tolist() == [[[[1.0, 4.0], [2.0, 0.5]]]] and ok.all()


def test_min_reprojection_with_masks():
    e1 = torch.tensor([[[[1.0, 5.0], [2.0, 0.5]]]], requires_grad=True)
    e2 = torch.tensor([[[[3.0, 4.0], [2.0, 0.7]]]], requires_grad=True)
    v1 = torch.tensor([[[[False, True], [True, False]]]])
    v2 = torch.tensor([[[[1.0, 1.0], [0.0, 0.0]]]])                # float masks work too
    m, ok = L.min_reprojection([e1, e2], [v1, v2])
    # (0,0): only e2 valid -> 3; (0,1): min(5, 4); (1,0): only e1; (1,1): none valid -> 0
    assert m.tolist() == [[[[3.0, 4.0], [2.0, 0.0]]]]
    assert ok.tolist() == [[[[True, True], [True, False]]]]
    m.sum().backward()
    assert e1.grad.tolist() == [[[[0.0, 0.0], [1.0, 0.0]]]]
    assert e2.grad.tolist() == [[[[1.0, 1.0], [0.0, 0.0]]]]


def test_automask_hand_example():
    rep = torch.tensor([[[[0.1, 0.5], [0.3, 0.2]]]])
    ident = torch.tensor([[[[0.2, 0.4], [0.3, 0.9]]]])
    mu = L.automask(rep, ident)
    assert mu.dtype == rep.dtype
    assert mu.tolist() == [[[[1.0, 0.0], [0.0, 1.0]]]]        # the tie at (1, 0) is masked out


def test_identity_error_is_the_smaller_unwarped_error_without_gradient():
    target = rand(1, 3, 8, 8, seed=1).requires_grad_()
    near, far = target.detach() + 0.01, rand(1, 3, 8, 8, seed=2)
    e = L.identity_error(target, [far, near])
    assert not e.requires_grad and e.shape == (1, 1, 8, 8)
    assert torch.equal(e, torch.minimum(L.photometric_error(target, far), L.photometric_error(target, near)).detach())
    assert torch.equal(e, L.photometric_error(target, near).detach())   # the near source wins everywhere


def test_smoothness_constant_disparity_is_zero():
    img = rand(2, 3, 5, 6)
    assert L.smoothness(torch.full((2, 1, 5, 6), 0.3, dtype=D), img) == 0


def test_smoothness_is_scale_invariant():
    disp, img = 0.1 + rand(2, 1, 5, 6, seed=8), rand(2, 3, 5, 6, seed=9)
    s = L.smoothness(disp, img)
    assert s > 0
    torch.testing.assert_close(L.smoothness(7.5 * disp, img), s, rtol=1e-14, atol=0)


def test_smoothness_hand_value():
    """disp = [[1, 3]] (mean 2 -> d* = [[0.5, 1.5]]), a flat image: |dx d*| = 1, no y term
    (a single row gives an empty mean, which we avoid by using two equal rows)."""
    disp = torch.tensor([[[[1.0, 3.0], [1.0, 3.0]]]], dtype=D)
    flat = torch.zeros(1, 1, 2, 2, dtype=D)
    assert L.smoothness(disp, flat).item() == pytest.approx(1.0)
    # an image edge of height 1 between the columns, averaged over 2 channels: weight e^-1
    img = torch.tensor([[[[0.0, 1.0], [0.0, 1.0]]]], dtype=D).repeat(1, 2, 1, 1)
    assert L.smoothness(disp, img).item() == pytest.approx(np.exp(-1.0))


def test_gradcheck_smoothness():
    disp = (0.1 + rand(1, 1, 4, 5, seed=10)).requires_grad_(True)
    img = rand(1, 2, 4, 5, seed=11).requires_grad_(True)
    assert torch.autograd.gradcheck(L.smoothness, (disp, img))


def test_inverse_depth_loss_zero_when_equal_and_positive_otherwise():
    ref = 0.1 + rand(2, 1, 6, 7, seed=12)
    valid = torch.ones_like(ref, dtype=torch.bool)
    assert L.inverse_depth_loss(ref, ref, valid).abs() < 1e-12
    assert L.inverse_depth_loss(ref + 0.01 * rand(2, 1, 6, 7, seed=13), ref, valid) > 0


def test_inverse_depth_loss_hand_value():
    """A constant offset c on a 4x4 constant map: gradients cancel, L1 = c, and SSIM is that of
    two constants, (2 a b + c1) / (a^2 + b^2 + c1)."""
    a, c = 0.5, 0.1
    ref = torch.full((1, 1, 4, 4), a, dtype=D)
    valid = torch.ones_like(ref, dtype=torch.bool)
    s = (2 * a * (a + c) + 1e-4) / (a ** 2 + (a + c) ** 2 + 1e-4)
    expect = 0.1 * c + (1 - s) / 2
    assert L.inverse_depth_loss(ref + c, ref, valid).item() == pytest.approx(expect, abs=1e-12)


def test_inverse_depth_loss_ignores_invalid_pixels():
    ref = 0.1 + rand(1, 1, 6, 7, seed=14)
    pred = 0.1 + rand(1, 1, 6, 7, seed=15)
    valid = torch.ones_like(ref, dtype=torch.bool)
    valid[0, 0, 2, 3] = False
    valid[0, 0, 0, 0] = False
    ref = ref.clone()
    ref[~valid] = float("inf")                                 # 1 / 0 depth
    base = L.inverse_depth_loss(pred, ref, valid)
    assert torch.isfinite(base)
    changed = pred.clone()
    changed[~valid] = 100.0
    assert L.inverse_depth_loss(changed, ref, valid) == base
    # but a change at a valid pixel does change it
    changed[0, 0, 4, 4] += 0.3
    assert L.inverse_depth_loss(changed, ref, valid) != base
    # and the gradient is finite, zero at the invalid pixels
    p = pred.clone().requires_grad_(True)
    L.inverse_depth_loss(p, ref, valid).backward()
    assert torch.isfinite(p.grad).all() and (p.grad[~valid] == 0).all()


def test_inverse_depth_loss_gradient_terms_need_both_pixels_valid():
    """Only one pixel is valid: no difference has both ends valid and no 3x3 window is all
    valid, so the loss is exactly 0.1 |d^ - d| at that pixel (N = 1)."""
    ref, pred = torch.full((1, 1, 3, 3), 0.5, dtype=D), rand(1, 1, 3, 3, seed=16)
    valid = torch.zeros_like(ref, dtype=torch.bool)
    valid[0, 0, 1, 1] = True
    expect = 0.1 * abs(pred[0, 0, 1, 1].item() - 0.5)
    assert L.inverse_depth_loss(pred, ref, valid).item() == pytest.approx(expect, abs=1e-14)


def test_gradcheck_inverse_depth_loss():
    ref = 0.1 + rand(1, 1, 5, 5, seed=17)
    pred = (0.1 + rand(1, 1, 5, 5, seed=18)).requires_grad_(True)
    valid = torch.ones_like(ref, dtype=torch.bool)
    valid[0, 0, 0, 4] = False
    assert torch.autograd.gradcheck(lambda p: L.inverse_depth_loss(p, ref, valid), (pred,))


def test_pose_loss_hand_value():
    r_hat = torch.tensor([[0.0, 0.0, 0.1], [0.0, 0.0, 0.0]], dtype=D)
    x_hat = torch.tensor([[3.0, 4.0, 0.0], [1.0, 0.0, 0.0]], dtype=D)
    r = torch.zeros(2, 3, dtype=D)
    x = torch.zeros(2, 3, dtype=D)
    # sample 0: 15 * 5 + 160 * 0.1 = 91; sample 1: 15 * 1 = 15; mean 53
    assert L.pose_loss(r_hat, x_hat, r, x).item() == pytest.approx(53.0)
    assert L.pose_loss(r_hat, x_hat, r, x, zeta=1.0, theta=0.0).item() == pytest.approx(3.0)
    assert L.pose_loss(r, x, r, x) == 0


def test_box_mean_is_avg_pool2d_up_to_rounding():
    """ssim's 3x3 window mean (sums of shifted slices) against torch's avg_pool2d: equal in float64
    to round-off, in float32 to a few units of the last place; gradients likewise."""
    g = torch.Generator().manual_seed(0)
    for dtype, tol in ((torch.float64, 1e-14), (torch.float32, 1e-6)):
        x = torch.rand(2, 3, 9, 13, generator=g, dtype=dtype, requires_grad=True)
        box, pool = L.box_mean(x), torch.nn.functional.avg_pool2d(x, 3, stride=1)
        assert box.shape == pool.shape == (2, 3, 7, 11)
        assert torch.allclose(box, pool, rtol=0, atol=tol)
        w = torch.rand(box.shape, generator=g, dtype=dtype)
        (gb,) = torch.autograd.grad((box * w).sum(), x)
        (gp,) = torch.autograd.grad((pool * w).sum(), x)
        assert torch.allclose(gb, gp, rtol=0, atol=tol)
    # a window is 9 pixels: one bright pixel lifts exactly the 9 windows that hold it, by 1/9
    x = torch.zeros(1, 1, 5, 5, dtype=torch.float64)
    x[0, 0, 2, 2] = 9.0
    assert torch.equal(L.box_mean(x), torch.ones(1, 1, 3, 3, dtype=torch.float64))
    x = torch.zeros(1, 1, 5, 5, dtype=torch.float64)
    x[0, 0, 0, 4] = 9.0
    expected = torch.zeros(1, 1, 3, 3, dtype=torch.float64)
    expected[0, 0, 0, 2] = 1.0
    assert torch.equal(L.box_mean(x), expected)
