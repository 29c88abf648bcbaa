"""The endoscope path: inside the lumen, never closer to the wall than the margin, smooth, and
moving by realistic amounts per frame."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from endosim import EndosimError, config
from sim.anatomy import make_stomach
from sim.trajectory import WallProximity, make_trajectory, motion_stats


@pytest.fixture(scope="module")
def scene():
    cfg = config.load("stomach")
    rng = np.random.default_rng(4)
    st = make_stomach(cfg.anatomy, rng)
    t, poses = make_trajectory(cfg.trajectory, st, 500, rng)
    return cfg, st, t, poses


def brute_force_distance(stomach, points: np.ndarray) -> np.ndarray:
    """Exact point-to-mesh distance against every triangle (slow, independent of the code)."""
    tri = stomach.vertices[stomach.faces]
    out = []
    for p in points:
        closest = trimesh.triangles.closest_point(tri, np.broadcast_to(p, (len(tri), 3)))
        out.append(np.linalg.norm(closest - p, axis=1).min())
    return np.array(out)


def test_camera_keeps_the_wall_margin(scene):
    cfg, st, _, poses = scene
    centres = poses[:, :3, 3]
    # the closest 12 frames by a cheap upper bound (nearest vertex), checked exactly
    d_vertex = np.array([np.linalg.norm(st.vertices - c, axis=1).min() for c in centres])
    worst = np.argsort(d_vertex)[:12]
    exact = brute_force_distance(st, centres[worst])
    assert exact.min() >= cfg.trajectory.wall_margin_mm - 1e-9, exact.min()


def test_wall_proximity_matches_brute_force(scene):
    cfg, st, _, poses = scene
    points = poses[::50, :3, 3] + np.random.default_rng(0).normal(0, 8, (10, 3))
    fast = WallProximity(st.vertices, st.faces).distance(points, limit=1e9)
    np.testing.assert_allclose(fast, brute_force_distance(st, points), rtol=1e-9, atol=1e-9)


def test_camera_is_inside_the_lumen(scene):
    _, st, _, poses = scene
    mesh = trimesh.Trimesh(st.vertices, st.faces)
    mesh.merge_vertices()
    assert mesh.contains(poses[::5, :3, 3]).all()


def test_poses_are_rigid_and_timestamps_follow_fps(scene):
    cfg, _, t, poses = scene
    R = poses[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_array_equal(poses[:, 3], np.broadcast_to([0, 0, 0, 1], (len(poses), 4)))
    np.testing.assert_allclose(t, np.arange(len(poses)) / cfg.trajectory.fps)


def test_per_frame_motion_is_in_the_documented_range(scene):
    """README and sim/trajectory.py: 0-1 mm and 0-2 degrees per frame at 30 fps."""
    stats = motion_stats(scene[3])
    lo_t, mean_t, hi_t = stats["translation_mm"]
    lo_r, mean_r, hi_r = stats["rotation_deg"]
    assert 0.1 < mean_t and hi_t < 1.0
    assert 0.1 < mean_r and hi_r < 2.0


def test_motion_is_smooth(scene):
    """No jumps: the change of per-frame velocity stays far below the velocity itself."""
    x = scene[3][:, :3, 3]
    velocity = np.diff(x, axis=0)
    acceleration = np.diff(velocity, axis=0)
    assert np.linalg.norm(acceleration, axis=1).max() < 0.1      # mm / frame^2
    z = scene[3][:, :3, 2]                                         # optical axis
    turn = np.degrees(np.arccos(np.clip((z[1:] * z[:-1]).sum(1), -1, 1)))
    assert np.abs(np.diff(turn)).max() < 0.2                       # deg / frame^2


def test_the_camera_travels_and_looks_down_the_lumen(scene):
    cfg, st, _, poses = scene
    travelled = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum()
    assert travelled > 60                                          # mm in 500 frames
    # the optical axis stays within the look-around range of the local centreline direction
    arc_index = [np.argmin(np.linalg.norm(st.centres - p, axis=1)) for p in poses[:, :3, 3]]
    cos = (poses[:, :3, 2] * st.tangent[arc_index]).sum(axis=1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < np.sqrt(2) * cfg.trajectory.look_deg + 15


def test_same_seed_same_path():
    cfg = config.replace(config.load("stomach"), "anatomy", rings=120, segments=48)
    paths = []
    for seed in (7, 7, 8):
        rng = np.random.default_rng(seed)
        st = make_stomach(cfg.anatomy, rng)
        paths.append(make_trajectory(cfg.trajectory, st, 50, rng)[1])
    np.testing.assert_array_equal(paths[0], paths[1])
    assert np.abs(paths[0] - paths[2]).max() > 1.0


def test_margin_wider_than_the_lumen_is_a_clear_error():
    cfg = config.load("stomach")
    cfg = config.replace(cfg, "anatomy", rings=120, segments=48)
    cfg = config.replace(cfg, "trajectory", wall_margin_mm=60.0)
    rng = np.random.default_rng(1)
    st = make_stomach(cfg.anatomy, rng)
    with pytest.raises(EndosimError, match="wall_margin_mm"):
        make_trajectory(cfg.trajectory, st, 10, rng)
