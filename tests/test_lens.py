"""endosim.lens against OpenCV's own projection and undistortion, and image round trips."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from endosim import lens as L

W, H = 160, 120
K = np.array([[150.0, 0.0, 81.3], [0.0, 146.0, 58.6], [0.0, 0.0, 1.0]])   # fx != fy, off-centre
BARREL = L.Lens("OPENCV", (-0.28, 0.09, 0.0012, -0.0021))
FISHEYE = L.Lens("OPENCV_FISHEYE", (0.06, -0.02, 0.004, -0.001))


def camera_points(n=200, seed=0):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-0.6, 0.6, (n, 2))
    z = rng.uniform(5.0, 80.0, (n, 1))
    return np.concatenate([xy * z, z], axis=1)


def test_distortion_matches_cv2_projectPoints():
    X = camera_points()
    ref, _ = cv2.projectPoints(X, np.zeros(3), np.zeros(3), K, np.array(BARREL.params))
    ours = L.project_points(X, K, BARREL)
    np.testing.assert_allclose(ours, ref[:, 0], atol=1e-9)
    assert np.abs(ours - L.project_points(X, K, L.Lens())).max() > 5   # the lens does distort


def test_fisheye_distortion_matches_cv2_fisheye_projectPoints():
    X = camera_points()
    ref, _ = cv2.fisheye.projectPoints(X[:, None], np.zeros(3), np.zeros(3), K, np.array(FISHEYE.params))
    ours = L.project_points(X, K, FISHEYE)
    np.testing.assert_allclose(ours, ref[:, 0], atol=1e-9)
    assert np.abs(ours - L.project_points(X, K, L.Lens())).max() > 5


def test_equidistant_fisheye_with_zero_coefficients_is_not_a_pinhole():
    """OPENCV_FISHEYE (0, 0, 0, 0) is theta_d = theta, a real lens: it must project like
    cv2.fisheye, not like a pinhole (X = (1, 0.5, 1): pinhole u = 150 + 81.3, fisheye less)."""
    equidistant = L.Lens("OPENCV_FISHEYE", (0.0, 0.0, 0.0, 0.0))
    assert not equidistant.is_pinhole
    X = np.concatenate([np.array([[1.0, 0.5, 1.0]]), camera_points()])
    ref, _ = cv2.fisheye.projectPoints(X[:, None], np.zeros(3), np.zeros(3), K, np.zeros(4))
    ours = L.project_points(X, K, equidistant)
    np.testing.assert_allclose(ours, ref[:, 0], atol=1e-9)
    assert abs(ours[0, 0] - (150.0 + 81.3)) > 20
    np.testing.assert_allclose(L.undistort_points(L.distort_points(X[:, :2] / X[:, 2:], equidistant), equidistant),
                               X[:, :2] / X[:, 2:], atol=1e-10)
    mx, _ = L.undistort_maps(K, equidistant, K, (W, H))     # undistorting moves pixels
    assert np.abs(mx - np.arange(W)[None, :]).max() > 5


# k1 = -0.35 alone: r_d = r (1 - 0.35 r^2) turns back at r = 1 / sqrt(1.05) ~ 0.976; with f = 200 px
# at 400x300 the image corners (r ~ 1.25) are beyond it
FOLD_K = np.array([[200.0, 0.0, 199.5], [0.0, 200.0, 149.5], [0.0, 0.0, 1.0]])
FOLD = L.Lens("OPENCV", (-0.35, 0.0, 0.0, 0.0))


def test_monotonic_radius_is_where_the_radial_distortion_turns_back():
    assert L.monotonic_radius(FOLD) == pytest.approx(1 / np.sqrt(1.05), rel=1e-12)
    assert L.monotonic_radius(L.Lens("OPENCV", (0.1, 0.02, 0.0, 0.0))) == np.inf
    # fisheye k1 = -0.2: d theta_d / d theta = 1 - 0.6 theta^2 = 0 at theta = 1.29 rad < 90 deg
    assert L.monotonic_radius(L.Lens("OPENCV_FISHEYE", (-0.2, 0, 0, 0))) == pytest.approx(np.tan(np.sqrt(1 / 0.6)))
    assert L.monotonic_radius(L.Lens("OPENCV_FISHEYE", (0.0, 0, 0, 0))) == np.inf   # up to 90 degrees


def test_undistort_maps_mark_pixels_beyond_the_fold_outside():
    """Past the fold the polynomial lands back inside the raw image (on pixels that belong to
    smaller rays): before, sampled_inside kept those ~16,000 pixels as a mirrored ghost."""
    size = (400, 300)
    mx, my = L.undistort_maps(FOLD_K, FOLD, FOLD_K, size)
    inside = L.sampled_inside(mx, my, size)
    xy = (np.stack(np.meshgrid(np.arange(400.0), np.arange(300.0)), -1) - FOLD_K[:2, 2]) / 200.0
    r = np.linalg.norm(xy, axis=-1)
    beyond = r >= L.monotonic_radius(FOLD)
    assert beyond.sum() > 10000
    assert not inside[beyond].any()
    # what the polynomial alone would do there: land inside the raw image
    uv = L.project_points(np.concatenate([xy, np.ones_like(r)[..., None]], -1), FOLD_K, FOLD)
    ghost = beyond & (uv[..., 0] >= 0) & (uv[..., 0] <= 399) & (uv[..., 1] >= 0) & (uv[..., 1] <= 299)
    assert ghost.sum() > 10000
    # inside the fold nothing changes: those pixels sample where the polynomial says
    near = (r < 0.95) & (uv[..., 0] >= 0) & (uv[..., 0] <= 399) & (uv[..., 1] >= 0) & (uv[..., 1] <= 299)
    assert inside[near].all()
    np.testing.assert_allclose(mx[near], uv[..., 0][near], atol=1e-3)
    img = np.full((300, 400), 200, np.uint8)
    assert (L.remap(img, mx, my)[beyond] == 0).all()


def test_choose_pinhole_does_not_pretend_to_keep_pixels_beyond_the_fold():
    """balance 1 promises every raw pixel; the corners here cannot be undistorted at all, so it
    raises (before, it silently dropped them). balance 0 crops inside the fold."""
    size = (400, 300)
    for balance in (1.0, 0.5):
        with pytest.raises(L.LensError, match="cannot be undistorted"):
            L.choose_pinhole(FOLD_K, FOLD, size, balance=balance)
    K0 = L.choose_pinhole(FOLD_K, FOLD, size, balance=0.0)
    assert L.sampled_inside(*L.undistort_maps(FOLD_K, FOLD, K0, size), size).all()
    corner = np.hypot(199.5, 149.5) / K0[0, 0]
    assert corner < L.monotonic_radius(FOLD)


@pytest.mark.parametrize("lens", [BARREL, FISHEYE, L.Lens("OPENCV", (0.15, 0.02, 0.0, 0.0))])
def test_undistort_points_inverts_distort_points(lens):
    xy = camera_points()[:, :2] / camera_points()[:, 2:]
    back = L.undistort_points(L.distort_points(xy, lens), lens)
    np.testing.assert_allclose(back, xy, atol=1e-10)


def test_undistort_points_is_nan_where_the_lens_folds_over():
    """k1 < 0 alone: r_d = r (1 + k1 r^2) peaks at r = 1 / sqrt(-3 k1); no r maps beyond the peak."""
    lens = L.Lens("OPENCV", (-0.5, 0.0, 0.0, 0.0))
    r_peak = 1 / np.sqrt(1.5)
    rd_max = r_peak * (1 - 0.5 * r_peak ** 2)
    out = L.undistort_points(np.array([[0.9 * rd_max, 0.0], [1.1 * rd_max, 0.0]]), lens)
    assert np.isfinite(out[0]).all() and np.isnan(out[1]).all()


@pytest.mark.parametrize("lens, cv_maps", [
    (BARREL, lambda K_out: cv2.initUndistortRectifyMap(K, np.array(BARREL.params), None, K_out, (W, H), cv2.CV_32FC1)),
    (FISHEYE, lambda K_out: cv2.fisheye.initUndistortRectifyMap(K, np.array(FISHEYE.params), np.eye(3), K_out,
                                                                (W, H), cv2.CV_32FC1)),
])
def test_undistort_maps_match_opencv(lens, cv_maps):
    K_out = L.choose_pinhole(K, lens, (W, H), balance=0.5)
    mx, my = L.undistort_maps(K, lens, K_out, (W, H))
    cx, cy = cv_maps(K_out)
    assert np.abs(mx - cx).max() < 2e-3 and np.abs(my - cy).max() < 2e-3


def smooth_image(w, h):
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    img = np.stack([128 + 100 * np.sin(u / 7.0) * np.cos(v / 9.0),
                    128 + 90 * np.cos((u + v) / 11.0),
                    128 + 80 * np.sin((u - 2 * v) / 13.0)], axis=-1)
    return np.clip(img, 0, 255).astype(np.uint8)


@pytest.mark.parametrize("lens", [BARREL, FISHEYE])
def test_distort_then_undistort_image_gives_the_original_in_the_interior(lens):
    img = smooth_image(W, H)
    raw = L.distort_image(img, K, lens, K, (W, H))
    assert np.abs(raw.astype(int) - img).mean() > 10           # distortion moved the pixels
    back = L.undistort_image(raw, K, lens, K, (W, H))
    # interior: pixels whose sample chain stays one pixel away from every border
    mx, my = L.undistort_maps(K, lens, K, (W, H))
    inside = L.sampled_inside(mx, my, (W, H))
    ix, iy = np.clip(np.round(mx).astype(int), 0, W - 1), np.clip(np.round(my).astype(int), 0, H - 1)
    dx, dy = L.distort_maps(K, lens, K, (W, H))
    inside &= L.sampled_inside(dx, dy, (W, H))[iy, ix]
    inside[:2], inside[-2:], inside[:, :2], inside[:, -2:] = False, False, False, False
    assert inside.mean() > 0.5
    err = np.abs(back.astype(int) - img)[inside]
    assert err.mean() < 1.5 and np.percentile(err, 99) < 8


def test_images_of_a_pinhole_lens_are_unchanged():
    img = smooth_image(W, H)
    np.testing.assert_array_equal(L.undistort_image(img, K, L.Lens(), K, (W, H)), img)


def test_depth_resampling_with_nearest_never_blends():
    depth = np.where(np.arange(W)[None, :] < W // 2, 10.0, 50.0).astype(np.float32).repeat(H, 0)
    out = L.undistort_image(depth, K, BARREL, K, (W, H), interpolation="nearest")
    assert set(np.unique(out)) <= {0.0, 10.0, 50.0}


def raw_position_of_output_outline(K_out, lens, size_out=(W, H)):
    """Raw-image pixel coordinates of points along the output's pixel-centre outline
    (the border of [0, W-1] x [0, H-1], the rectangle sampled_inside checks)."""
    w, h = size_out
    us, vs = np.linspace(0, w - 1, 400), np.linspace(0, h - 1, 300)
    edge = np.concatenate([np.stack([us, np.zeros_like(us)], 1), np.stack([us, np.full_like(us, h - 1.0)], 1),
                           np.stack([np.zeros_like(vs), vs], 1), np.stack([np.full_like(vs, w - 1.0), vs], 1)])
    xy = (edge - K_out[:2, 2]) / np.diag(K_out)[:2]
    return L.project_points(np.concatenate([xy, np.ones((len(xy), 1))], 1), K, lens)


@pytest.mark.parametrize("lens", [BARREL, FISHEYE])
def test_choose_pinhole_balance_0_has_no_empty_pixel_and_1_keeps_every_raw_pixel(lens):
    K0 = L.choose_pinhole(K, lens, (W, H), balance=0.0)
    K1 = L.choose_pinhole(K, lens, (W, H), balance=1.0)
    assert K0[0, 0] > K1[0, 0]
    np.testing.assert_allclose(K0[:2, 2], [(W - 1) / 2, (H - 1) / 2])
    # the output's pixel-centre outline maps inside the raw one, touching it
    uv = raw_position_of_output_outline(K0, lens)
    margin = np.minimum.reduce([uv[:, 0], W - 1 - uv[:, 0], uv[:, 1], H - 1 - uv[:, 1]])
    assert margin.min() >= 0 and margin.min() < 0.02
    # every raw pixel centre lands inside the balance-1 pinhole's pixel-centre rectangle
    rays = L.raw_pixel_rays(K, lens, (W, H)).reshape(-1, 3)
    uv = L.project_points(rays, K1, L.Lens())
    assert (uv[:, 0] >= 0).all() and (uv[:, 0] <= W - 1).all()
    assert (uv[:, 1] >= 0).all() and (uv[:, 1] <= H - 1).all()


@pytest.mark.parametrize("K_raw, lens, size", [
    (K, BARREL, (W, H)), (K, FISHEYE, (W, H)),
    # the reviewer's case: a 640x480 fisheye, where fitting pixel edges left ~60 border pixels
    # sampling at v ~ -0.22, outside what sampled_inside accepts
    (np.array([[300.0, 0, 319.5], [0, 300.0, 239.5], [0, 0, 1]]),
     L.Lens("OPENCV_FISHEYE", (0.05, 0.01, -0.003, 0.0005)), (640, 480)),
])
def test_choose_pinhole_balance_0_every_output_pixel_is_sampled_inside(K_raw, lens, size):
    """choose_pinhole and sampled_inside use one definition of "inside" (pixel centres)."""
    K0 = L.choose_pinhole(K_raw, lens, size, balance=0.0)
    mx, my = L.undistort_maps(K_raw, lens, K0, size)
    assert L.sampled_inside(mx, my, size).all()
    # and it is the largest such focal length: 0.1% more and the border samples outside
    K_more = K0.copy()
    K_more[0, 0] = K_more[1, 1] = K0[0, 0] / 1.001     # 0.1% shorter focal: a wider view
    assert not L.sampled_inside(*L.undistort_maps(K_raw, lens, K_more, size), size).all()


def test_choose_pinhole_of_a_centred_pinhole_is_itself():
    Kc = np.array([[120.0, 0, (W - 1) / 2], [0, 120.0, (H - 1) / 2], [0, 0, 1]])
    np.testing.assert_allclose(L.choose_pinhole(Kc, L.Lens(), (W, H), balance=0.0), Kc, rtol=1e-12)
    np.testing.assert_allclose(L.choose_pinhole(Kc, L.Lens(), (W, H), balance=1.0), Kc, rtol=1e-12)


def test_raw_pixel_rays_project_back_to_their_pixels():
    rays = L.raw_pixel_rays(K, FISHEYE, (W, H))
    uv = L.project_points(rays, K, FISHEYE)
    v, u = np.mgrid[0:H, 0:W]
    np.testing.assert_allclose(uv, np.stack([u, v], -1), atol=1e-6)


def test_lens_checks_its_parameters_and_round_trips_as_a_dict():
    with pytest.raises(L.LensError, match="takes 4 parameters"):
        L.Lens("OPENCV", (0.1, 0.2))
    with pytest.raises(L.LensError, match="unknown lens model"):
        L.Lens("FOV", (0.1,))
    assert L.Lens.from_dict(FISHEYE.to_dict()) == FISHEYE
    with pytest.raises(L.LensError, match="missing: k4"):
        L.Lens.from_dict({"model": "OPENCV_FISHEYE", "k1": 0.1, "k2": 0, "k3": 0})
    assert BARREL.to_dict() == {"model": "OPENCV", "k1": -0.28, "k2": 0.09, "p1": 0.0012, "p2": -0.0021}
    assert L.Lens().is_pinhole and L.Lens("OPENCV", (0, 0, 0, 0)).is_pinhole and not BARREL.is_pinhole
    assert not L.Lens("OPENCV_FISHEYE", (0, 0, 0, 0)).is_pinhole
