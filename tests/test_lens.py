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


def raw_position_of_output_edges(K_out, lens):
    """Raw-image pixel coordinates of points along the pixel-edge outline of the output image."""
    us, vs = np.linspace(-0.5, W - 0.5, 400), np.linspace(-0.5, H - 0.5, 300)
    edge = np.concatenate([np.stack([us, np.full_like(us, -0.5)], 1), np.stack([us, np.full_like(us, H - 0.5)], 1),
                           np.stack([np.full_like(vs, -0.5), vs], 1), np.stack([np.full_like(vs, W - 0.5), vs], 1)])
    xy = (edge - K_out[:2, 2]) / np.diag(K_out)[:2]
    return L.project_points(np.concatenate([xy, np.ones((len(xy), 1))], 1), K, lens)


@pytest.mark.parametrize("lens", [BARREL, FISHEYE])
def test_choose_pinhole_balance_0_has_no_empty_pixel_and_1_keeps_every_raw_pixel(lens):
    K0 = L.choose_pinhole(K, lens, (W, H), balance=0.0)
    K1 = L.choose_pinhole(K, lens, (W, H), balance=1.0)
    assert K0[0, 0] > K1[0, 0]
    np.testing.assert_allclose(K0[:2, 2], [(W - 1) / 2, (H - 1) / 2])
    # the output's outline (pixel edges) maps inside the raw image's outline, touching it
    uv = raw_position_of_output_edges(K0, lens)
    margin = np.minimum.reduce([uv[:, 0] + 0.5, W - 0.5 - uv[:, 0], uv[:, 1] + 0.5, H - 0.5 - uv[:, 1]])
    assert margin.min() > -0.02 and margin.min() < 0.02
    # every raw pixel centre lands inside the balance-1 pinhole
    rays = L.raw_pixel_rays(K, lens, (W, H)).reshape(-1, 3)
    uv = L.project_points(rays, K1, L.Lens())
    assert (uv[:, 0] >= -0.5).all() and (uv[:, 0] <= W - 0.5).all()
    assert (uv[:, 1] >= -0.5).all() and (uv[:, 1] <= H - 0.5).all()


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
    assert BARREL.to_dict() == {"model": "OPENCV", "k1": -0.28, "k2": 0.09, "p1": 0.0012, "p2": -0.0021}
    assert L.Lens().is_pinhole and L.Lens("OPENCV", (0, 0, 0, 0)).is_pinhole and not BARREL.is_pinhole
