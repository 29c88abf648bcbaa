"""The ray-based lens models (endosim.lens.unproject_pixels / project_rays) against independent
references: OpenCV's cv2.fisheye for OPENCV_FISHEYE, and Scaramuzza's omnidirectional model
written here from the OCamCalib paper's equations (Scaramuzza, Martinelli, Siegwart, IROS 2006)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from endosim import lens as L

K_FISH = np.array([[62.0, 0.0, 80.4], [0.0, 61.0, 59.7], [0.0, 0.0, 1.0]])
FISHEYE = L.Lens("OPENCV_FISHEYE", (0.03, -0.01, 0.002, -0.0003))
# A C3VD-like omnidirectional calibration scaled to ~160 px: a0, polynomial, stretch, centre.
A0, CX, CY = 80.0, 81.2, 58.9
OMNI = L.Lens("OMNIDIRECTIONAL", (-8.1e-3, 5.0e-5, -1.0e-7,
                                  0.99998, -0.0029, 0.0028))
K_OMNI = np.array([[A0, 0.0, CX], [0.0, A0, CY], [0.0, 0.0, 1.0]])


def unit_dirs(n, max_deg, seed=0):
    rng = np.random.default_rng(seed)
    theta = np.radians(rng.uniform(0, max_deg, n))
    phi = rng.uniform(0, 2 * np.pi, n)
    return np.stack([np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)], 1)


def test_fisheye_rays_match_cv2_fisheye_projectPoints():
    X = unit_dirs(500, 85.0) * np.random.default_rng(1).uniform(3, 90, (500, 1))
    ref, _ = cv2.fisheye.projectPoints(X[:, None], np.zeros(3), np.zeros(3), K_FISH, np.array(FISHEYE.params))
    np.testing.assert_allclose(L.project_rays(X, K_FISH, FISHEYE), ref[:, 0], atol=1e-6)


def test_fisheye_unprojection_matches_cv2_fisheye_undistortPoints():
    uv = L.project_rays(unit_dirs(500, 80.0, seed=2), K_FISH, FISHEYE)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    xy = cv2.fisheye.undistortPoints(uv[:, None], K_FISH, np.array(FISHEYE.params), criteria=crit)[:, 0]
    d = L.unproject_pixels(uv, K_FISH, FISHEYE)
    # compared where it matters, in pixels: both rays through the ideal pinhole K
    ours = d[:, :2] / d[:, 2:] @ K_FISH[:2, :2].T + K_FISH[:2, 2]
    np.testing.assert_allclose(ours, xy @ K_FISH[:2, :2].T + K_FISH[:2, 2], atol=1e-6)


def test_fisheye_reaches_beyond_90_degrees_on_the_unit_sphere():
    wide = L.Lens("OPENCV_FISHEYE", (0.02, -0.001, 0.0, 0.0))   # grows up to 180 degrees
    d = unit_dirs(2000, 170.0, seed=3)
    uv = L.project_rays(d, K_FISH, wide)
    assert L.fold_angle(wide) == np.pi
    assert np.isfinite(uv).all()
    back = L.unproject_pixels(uv, K_FISH, wide)
    assert (back[:, 2] < 0).any()                         # rays behind the image plane exist
    np.testing.assert_allclose(back, d, atol=1e-9)


def test_fisheye_fold_is_refused():
    folding = L.Lens("OPENCV_FISHEYE", (-0.2, 0.0, 0.0, 0.0))   # d theta_d / d theta = 0 at 1.29 rad
    assert L.fold_angle(folding) == pytest.approx(np.sqrt(1 / 0.6))
    d = unit_dirs(200, 120.0, seed=4)
    uv = L.project_rays(d, K_FISH, folding)
    wide = np.arccos(d[:, 2]) >= L.fold_angle(folding)
    assert np.isnan(uv[wide]).all() and np.isfinite(uv[~wide]).all()


# --- Scaramuzza's model, from the paper: a pixel (u, v) -> (u'', v'') by the inverse of the affine
# [u; v] = [[c, d], [e, 1]] [u''; v''] + [xc; yc] (eq. 9); its ray is (u'', v'', f(rho)),
# f(rho) = a0 + a1 rho + ... + aN rho^N with a1 = 0 (eq. 3-5). A world point X: rho is the
# smallest positive real root of a0 + (a1 - m) rho + a2 rho^2 + ... = 0, m = Z / sqrt(X^2 + Y^2)
# (the toolbox's world2cam solves this polynomial with roots()).

def reference_omni_params():
    a2, a3, a4, c, d, e = OMNI.params
    return [A0, 0.0, a2, a3, a4], np.array([[c, d], [e, 1.0]]), np.array([CX, CY])


def reference_cam2world(uv):
    poly, A, centre = reference_omni_params()
    p = (uv - centre) @ np.linalg.inv(A).T
    rho = np.hypot(p[:, 0], p[:, 1])
    ray = np.concatenate([p, np.polyval(poly[::-1], rho)[:, None]], axis=1)
    return ray / np.linalg.norm(ray, axis=1, keepdims=True)


def reference_world2cam(X):
    poly, A, centre = reference_omni_params()
    out = []
    for x, y, z in X:
        r = np.hypot(x, y)
        coeffs = np.array(poly, dtype=float)
        coeffs[1] -= z / r
        roots = np.roots(coeffs[::-1])
        real = roots.real[(np.abs(roots.imag) < 1e-9) & (roots.real > 0)]
        rho = real.min()
        out.append(A @ (np.array([x, y]) / r * rho) + centre)
    return np.array(out)


def test_omnidirectional_projection_matches_the_ocamcalib_equations():
    X = unit_dirs(300, 100.0, seed=5) * 40.0
    ours = L.project_rays(X, K_OMNI, OMNI)
    assert np.isfinite(ours).all()
    np.testing.assert_allclose(ours, reference_world2cam(X), atol=1e-6)


def test_omnidirectional_unprojection_matches_the_ocamcalib_equations():
    rng = np.random.default_rng(6)
    uv = rng.uniform([0, 0], [160, 120], (500, 2))
    np.testing.assert_allclose(L.unproject_pixels(uv, K_OMNI, OMNI), reference_cam2world(uv), atol=1e-12)
    # and back to the pixel, to 1e-6 px
    np.testing.assert_allclose(L.project_rays(reference_cam2world(uv), K_OMNI, OMNI), uv, atol=1e-6)


def test_c3vd_calibration_is_the_shared_model():
    from real.c3vd import C3VD_CALIBRATION as cal
    K, lens = cal.camera()
    uv = np.array([[10.0, 20.0], [700.0, 500.0], [1300.0, 1000.0]])
    p = (uv - [cal.cx, cal.cy]) @ np.linalg.inv(cal.stretch()).T     # the renderer's stretch
    rho = np.hypot(p[:, 0], p[:, 1])
    ray = np.concatenate([p, (cal.a0 + cal.a2 * rho**2 + cal.a3 * rho**3 + cal.a4 * rho**4)[:, None]], 1)
    np.testing.assert_allclose(L.unproject_pixels(uv, K, lens), ray / np.linalg.norm(ray, axis=1, keepdims=True),
                               atol=1e-12)
    np.testing.assert_allclose(cal.project(ray), uv, atol=1e-6)


def test_ray_only_model_is_refused_by_the_z1_functions():
    with pytest.raises(L.LensError, match="no normalised"):
        L.distort_points(np.zeros((1, 2)), OMNI)
    with pytest.raises(L.LensError, match="a0, 0, cx"):
        L.unproject_pixels(np.zeros((1, 2)), np.array([[80.0, 0, 1], [0, 81.0, 1], [0, 0, 1]]), OMNI)


@pytest.mark.parametrize("K, lens", [(K_FISH, FISHEYE), (K_OMNI, OMNI)], ids=["fisheye", "omnidirectional"])
@pytest.mark.parametrize("old, new", [((160, 120), (64, 48)), ((160, 120), (96, 64)), ((135, 108), (320, 256))])
def test_a_resized_camera_images_every_ray_at_the_resized_pixel(K, lens, old, new):
    """resize_camera, isotropic or not (96 x 64 and 320 x 256 change the aspect): each ray lands at
    u' = sx (u + 0.5) - 0.5, v' = sy (v + 0.5) - 0.5, pixel centres kept (resize_intrinsics)."""
    K2, lens2 = L.resize_camera(K, lens, old, new)
    X = unit_dirs(400, 80.0, seed=7)
    uv, uv2 = L.project_rays(X, K, lens), L.project_rays(X, K2, lens2)
    sx, sy = new[0] / old[0], new[1] / old[1]
    assert np.isfinite(uv).all()
    np.testing.assert_allclose(uv2, np.stack([sx * (uv[:, 0] + 0.5) - 0.5, sy * (uv[:, 1] + 0.5) - 0.5], 1),
                               atol=1e-6)
    np.testing.assert_allclose(L.unproject_pixels(uv2, K2, lens2), X, atol=1e-9)
