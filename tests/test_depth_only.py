"""Renderer.depth_only: exact z-depth from a bare mesh for any pinhole K (fx != fy, off-centre)."""

from __future__ import annotations

import numpy as np
import pytest

from sim import camera, render
from warp_numpy import rotation

W, H = 90, 70
K = np.array([[70.0, 0.0, 31.7], [0.0, 95.0, 41.2], [0.0, 0.0, 1.0]])   # fx != fy, cx, cy off-centre


def a_pose() -> np.ndarray:
    P = rotation([0.3, -0.5, 0.8], 37.0)
    P[:3, 3] = [12.0, -7.0, 30.0]
    return P


def plane(P, n_cam, d, facing=True, size=500.0):
    """Vertices and faces of a big square {X : n . X = d} in the camera frame of P; its winding
    makes it face the camera (facing) or turn its back to it."""
    n = np.asarray(n_cam, float) / np.linalg.norm(n_cam)
    a = np.cross(n, [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    corners = np.array([n * d + size * (sa * a + sb * b) for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    normal = np.cross(corners[1] - corners[0], corners[2] - corners[0])
    if (np.dot(normal, n) > 0) == facing:   # facing the camera means the normal points back at it
        faces = faces[:, ::-1]
    return corners @ P[:3, :3].T + P[:3, 3], faces


def test_tilted_plane_with_an_arbitrary_K_has_the_analytic_z_depth():
    """z(u, v) = d / (n . K^-1 [u, v, 1]) with this K; the same rays with fx and fy swapped (cx,
    cy kept), or cx shifted by half a pixel, are far outside the tolerance."""
    P = a_pose()
    n = np.array([0.4, -0.35, 1.0])
    n /= np.linalg.norm(n)
    r = render.Renderer.depth_only(*plane(P, n, 30.0), K, W, H)
    depth = r.depth(P).astype(np.float64)
    expected = 30.0 / (camera.pixel_rays(K, W, H) @ n)
    np.testing.assert_allclose(depth, expected, rtol=1e-5)
    swapped = K.copy()
    swapped[0, 0], swapped[1, 1] = K[1, 1], K[0, 0]
    for wrong in (swapped, K + np.array([[0, 0, 0.5], [0, 0, 0], [0, 0, 0]])):
        other = 30.0 / (camera.pixel_rays(wrong, W, H) @ n)
        assert np.abs(other - depth).max() > 100 * np.abs(expected - depth).max()


def test_fronto_parallel_plane_is_constant_z_in_every_pixel():
    P = a_pose()
    depth = render.Renderer.depth_only(*plane(P, [0, 0, 1], 42.5), K, W, H).depth(P)
    assert depth.shape == (H, W) and depth.dtype == np.float32
    np.testing.assert_allclose(depth, 42.5, rtol=2e-6)


def test_back_faces_are_zero_unless_two_sided():
    P = a_pose()
    mesh = plane(P, [0.1, 0.0, 1.0], 25.0, facing=False)
    assert (render.Renderer.depth_only(*mesh, K, W, H).depth(P) == 0).all()
    two = render.Renderer.depth_only(*mesh, K, W, H, two_sided=True).depth(P)
    n = np.array([0.1, 0.0, 1.0]) / np.linalg.norm([0.1, 0.0, 1.0])
    np.testing.assert_allclose(two, 25.0 / (camera.pixel_rays(K, W, H) @ n), rtol=1e-5)


def test_depth_only_has_no_rgb_and_the_full_renderer_still_refuses_such_a_K():
    P = a_pose()
    r = render.Renderer.depth_only(*plane(P, [0, 0, 1], 20.0), K, W, H)
    assert isinstance(r, render.DepthRenderer) and not hasattr(r, "rgb")   # no camera, no light
    from endosim import config
    cfg = config.load("stomach")
    v, f = plane(P, [0, 0, 1], 20.0)
    with pytest.raises(ValueError, match="centred pinhole"):
        render.Renderer(render.MeshData(v, f, np.zeros((4, 2))), np.ones((2, 2, 3), np.float32), K, W, H,
                        cfg.light, cfg.render)
