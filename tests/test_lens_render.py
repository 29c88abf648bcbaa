"""The renderer's own ray-and-shading path (sim/render.py, _trace/_shade), used for every lens
but the pinhole: through a lens that is a pinhole to 1e-12 it gives Mitsuba's own render within
its noise, for the spotlit (diffuse and wet) and the flat-lit wall, and its depth is range."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from endosim import config, lens as L
from sim import camera, render

W, H = 48, 40


def inward_sphere():
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=40.0)
    mesh.faces = mesh.faces[:, ::-1]                      # faces the inside, as the lumen does
    v = mesh.vertices
    uv = np.stack([np.arctan2(v[:, 1], v[:, 0]) / (2 * np.pi) + 0.5, v[:, 2] / 80 + 0.5], 1)
    return render.MeshData(np.asarray(v), np.asarray(mesh.faces), uv)


@pytest.mark.parametrize("mode, specular", [("spot", 0.0), ("spot", 0.3), ("flat", 0.0)])
def test_ray_path_equals_mitsuba_render_within_noise(mode, specular):
    cfg = config.load("stomach")
    light = config.replace(cfg, "light", mode=mode).light
    # independent: the ray path's jittered grid is within that sampler's noise (multijitter's is lower)
    rc = config.replace(cfg, "render", spp=32, specular=specular, sampler="independent").render
    albedo = np.random.default_rng(0).uniform(0.2, 0.9, (16, 16, 3)).astype(np.float32)
    K = camera.intrinsics(W, H, 80.0)
    mesh = inward_sphere()
    mitsuba = render.Renderer(mesh, albedo, K, W, H, light, rc)
    rays = render.Renderer(mesh, albedo, K, W, H, light, rc, lens=L.Lens("OPENCV", (1e-12, 0, 0, 0)))
    assert rays.depth_kind == "range" and mitsuba.depth_kind == "z"
    P = np.eye(4)
    P[:3, 3] = [5.0, -3.0, 2.0]
    for r in (mitsuba, rays):
        r.set_pose(P)
    a, a2, b = mitsuba.rgb(1), mitsuba.rgb(2), rays.rgb(1)
    noise = np.abs(a - a2).mean()                          # Mitsuba against itself
    assert np.abs(b - a).mean() < 1.5 * noise, (np.abs(b - a).mean(), noise)
    assert abs(b.mean() - a.mean()) < 0.005 * a.mean()
    range_as_z = rays.depth(P) / np.linalg.norm(camera.pixel_rays(K, W, H), axis=-1)
    np.testing.assert_allclose(range_as_z, mitsuba.depth(P), rtol=1e-5)


def test_omnidirectional_camera_renders_along_its_rays():
    """A wide omnidirectional camera inside a sphere: every pixel's range is the sphere's radius
    seen from the centre, and the flat-lit wall's albedo comes back."""
    K, lens = camera.model_camera(W, H, 170.0, "omnidirectional", "diagonal", (-0.2, 0.01, -0.002))
    cfg = config.load("stomach")
    r = render.Renderer(inward_sphere(), np.full((4, 4, 3), 0.5, np.float32), K, W, H,
                        config.replace(cfg, "light", mode="flat").light, config.replace(cfg, "render", spp=4).render,
                        lens=lens)
    r.set_pose(np.eye(4))
    depth = r.depth(np.eye(4))
    np.testing.assert_allclose(depth, 40.0, rtol=2e-3)   # the icosphere's facets lie inside r = 40
    np.testing.assert_allclose(r.rgb(0), 0.5, atol=1e-5)
