"""A rendered sequence carries its own truth: mesh.ply re-derives the stored depth, exposure
keeps frames neither black nor clipped, and the optional wet layer changes the shading."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from endosim import config, format as fmt
from sim import render


@pytest.mark.parametrize("sequence", ["flat_sequence", "colon_flat_sequence"])
def test_mesh_ply_re_derives_the_stored_depth(request, sequence):
    """Anyone can ray-cast mesh.ply (world frame, mm) with the stored poses and K and get the
    stored depth back (through the pixel centres), for the stomach and the colon."""
    seq = fmt.read_sequence(request.getfixturevalue(sequence))
    mesh = trimesh.load(seq.mesh_path, process=False)
    cfg = config.load("stomach_flat")
    r = render.Renderer(render.MeshData(mesh.vertices, mesh.faces, np.zeros((len(mesh.vertices), 2))),
                        np.full((2, 2, 3), 0.5, np.float32), seq.K, seq.width, seq.height,
                        cfg.light, cfg.render)
    again = r.depths(seq.poses)
    for i in range(len(seq)):
        stored = seq.depth(i)
        assert (stored > 0).mean() > 0.999              # a closed lumen: every pixel sees wall
        np.testing.assert_allclose(again[i], stored, rtol=1e-6)


def test_colon_depth_is_the_first_hit_through_each_pixel_centre(colon_flat_sequence):
    """Independent of Mitsuba: trimesh casts the rays through pixel centres (u, v) = (col, row)
    into mesh.ply; the nearest hit's z in the camera frame is the stored depth, for a sample of
    pixels of two frames. (The stomach's depth is pinned against analytic scenes in
    test_render.py and against mesh.ply above.)"""
    from sim import camera
    seq = fmt.read_sequence(colon_flat_sequence)
    mesh = trimesh.load(seq.mesh_path, process=False)
    caster = trimesh.ray.ray_triangle.RayMeshIntersector(mesh)
    rng = np.random.default_rng(0)
    rays = camera.pixel_rays(seq.K, seq.width, seq.height)           # (H, W, 3), z = 1
    for i in (0, len(seq) - 1):
        rows, cols = rng.integers(0, seq.height, 64), rng.integers(0, seq.width, 64)
        R, origin = seq.poses[i][:3, :3], seq.poses[i][:3, 3]
        dirs = rays[rows, cols] @ R.T
        hits, ray_index, _ = caster.intersects_location(np.tile(origin, (64, 1)), dirs, multiple_hits=True)
        z = np.full(64, np.inf)
        np.minimum.at(z, ray_index, (hits - origin) @ R[:, 2])     # nearest hit along each ray
        np.testing.assert_allclose(seq.depth(i)[rows, cols], z, rtol=1e-4)


def test_exposure_keeps_frames_neither_black_nor_clipped(spot_sequence):
    seq = fmt.read_sequence(spot_sequence)
    assert len(seq.meta["exposures"]) == len(seq) and min(seq.meta["exposures"]) > 0
    for i in range(len(seq)):
        rgb = seq.rgb(i)
        assert (rgb == 255).any(axis=2).mean() < 0.01, f"frame {i}: clipped"
        assert rgb.mean() / 255 > 0.1, f"frame {i}: nearly black"


def test_flat_frames_show_the_albedo_unexposed(flat_sequence):
    seq = fmt.read_sequence(flat_sequence)
    assert seq.meta["exposures"] == [1.0] * len(seq)
    assert "tone" not in seq.meta                         # flat: no tone curve, the albedo itself
    assert seq.rgb(0).max() < 255                         # albedo <= 0.95 never clips


def test_wet_layer_changes_the_spotlit_image():
    cfg = config.load("stomach")
    plane = np.array([[-80, -80, 30], [80, -80, 30], [80, 80, 30], [-80, 80, 30.0]])
    mesh = render.MeshData(plane, np.array([[0, 2, 1], [0, 3, 2]]), np.zeros((4, 2)))
    K = np.array([[40.0, 0, 31.5], [0, 40.0, 23.5], [0, 0, 1]])
    images = {}
    for specular in (0.0, 0.5):
        rc = config.replace(cfg, "render", specular=specular, spp=4).render
        r = render.Renderer(mesh, np.full((2, 2, 3), 0.5, np.float32), K, 64, 48, cfg.light, rc)
        r.set_pose(np.eye(4))
        images[specular] = r.rgb(seed=0).mean(axis=2)
    wet, dry = images[0.5], images[0.0]
    # a highlight at the centre, where the view and light directions meet the plane's normal
    assert wet[24, 32] > 1.2 * dry[24, 32]
    assert np.abs(wet - dry).mean() > 0.01 * dry.mean()
