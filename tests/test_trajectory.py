"""The endoscope path: inside the lumen, never closer to the wall than the margin, smooth, and
moving by realistic amounts per frame."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from endosim import EndosimError, config
from endosim.motion import motion_statistics, rotation_vectors, steps
from sim.anatomy import make_stomach
from sim.generate import build_subject
from sim.lumen import make_lumen
from sim.trajectory import ACCEL_DEG, ACCEL_MM, WallProximity, _stroke_arc, make_trajectory, motion_stats


@pytest.fixture(scope="module", params=["stomach", "colon"])
def scene(request):
    """(cfg, lumen, timestamps, poses) of a 500-frame path in each anatomy kind's lumen (the
    colon's mesh coarser than its preset's, 70 k triangles, so the brute-force checks stay fast)."""
    cfg = config.load(request.param)
    if request.param == "colon":
        cfg = config.replace(cfg, "anatomy", rings=480, segments=72)
    rng = np.random.default_rng(4)
    st = make_lumen(cfg.anatomy, rng)
    t, poses, _ = make_trajectory(cfg.trajectory, st, 500, rng)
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
    """sim/trajectory.py: strokes at 0.7-1.3 x a speed of at most 40 mm/s (1.73 mm per frame at
    30 fps, plus the slow drift), turns of at most burst_deg per view angle."""
    cfg = scene[0]
    stats = motion_stats(scene[3])
    lo_t, mean_t, hi_t = stats["translation_mm"]
    lo_r, mean_r, hi_r = stats["rotation_deg"]
    assert 0.02 < mean_t and hi_t < 1.3 * cfg.trajectory.speed_mm_s[1] / cfg.trajectory.fps + 0.3
    assert 0.1 < mean_r and hi_r < 2 * cfg.trajectory.burst_deg


def test_motion_is_smooth(scene):
    """No jumps: translation acceleration stays under ACCEL_MM (plus the slow drift's), and the
    optical axis's angular acceleration under the two view angles' ACCEL_DEG each (plus the
    bent lumen's share), though bursts turn the view by up to burst_deg per frame."""
    x = scene[3][:, :3, 3]
    velocity = np.diff(x, axis=0)
    acceleration = np.diff(velocity, axis=0)
    assert np.linalg.norm(acceleration, axis=1).max() < ACCEL_MM + 0.03      # mm / frame^2
    z = scene[3][:, :3, 2]                                                     # optical axis
    turn = np.degrees(np.arccos(np.clip((z[1:] * z[:-1]).sum(1), -1, 1)))
    assert np.abs(np.diff(turn)).max() < 1.5 * ACCEL_DEG + 0.05               # deg / frame^2


def test_the_arc_stays_in_the_span_and_is_smooth_at_every_speed():
    cfg = config.load("stomach").trajectory
    for seed in range(40):
        arc, drawn = _stroke_arc(cfg, np.random.default_rng(seed), 400, 50.0, 150.0)
        assert 50.0 - 1e-9 <= arc.min() and arc.max() <= 150.0 + 1e-9
        assert np.abs(np.diff(arc, 2)).max() <= ACCEL_MM + 1e-9
        assert cfg.speed_mm_s[0] <= drawn["speed_mm_s"] <= cfg.speed_mm_s[1]


def test_a_fixed_speed_is_kept_and_recorded(scene):
    cfg, st = scene[0], scene[1]
    fixed = config.replace(cfg, "trajectory", speed_mm_s=(24.0, 24.0), pause=0.0).trajectory
    path = make_trajectory(fixed, st, 300, np.random.default_rng(2))
    assert path.drawn["speed_mm_s"] == pytest.approx(24.0)
    arc_speed = np.linalg.norm(np.diff(path.poses[:, :3, 3], axis=0), axis=1)
    assert np.percentile(arc_speed, 90) > 0.7 * 24.0 / fixed.fps        # moving, not pausing
    assert arc_speed.max() < 1.3 * 24.0 / fixed.fps + 0.3


def test_the_first_frames_do_not_depend_on_the_number_of_frames(scene):
    cfg, st = scene[0], scene[1]
    short = make_trajectory(cfg.trajectory, st, 40, np.random.default_rng(9))
    long = make_trajectory(cfg.trajectory, st, 500, np.random.default_rng(9))
    np.testing.assert_array_equal(short.poses, long.poses[:40])
    assert short.drawn["speed_mm_s"] == long.drawn["speed_mm_s"]


def test_bursts_turn_fast_and_can_be_turned_off(scene):
    cfg, st = scene[0], scene[1]
    fast, top = {}, {}
    for burst in (0.0, 1.0):
        tr = config.replace(cfg, "trajectory", burst=burst).trajectory
        _, rot = steps(make_trajectory(tr, st, 600, np.random.default_rng(5)).poses)
        turn = np.linalg.norm(rot, axis=1)
        fast[burst], top[burst] = np.mean(turn > 2.0), turn.max()
    # Share of steps turning > 2 deg, bursts on minus off, over seeds 0-9: stomach 0.18-0.33,
    # colon 0.115-0.21 (seed 5: 0.31, 0.16); the largest step with bursts 2.6-4.2 deg (bar 6).
    # (The former 'largest step: on > 2.5, off < 2.0' held for seed 5, but the stomach's
    # largest step without bursts reaches 2.33 at seed 7 and the colon's with them 2.62 at 0.)
    assert fast[1.0] > fast[0.0] + 0.05 and top[1.0] < 2 * cfg.trajectory.burst_deg, (fast, top)


def test_motion_targets_over_the_training_subjects():
    """Issue targets over subjects 3-6 of `endosim dataset --subjects 6 --n 300` (subject k has
    seed + k) for dataset seeds 0, 1 and 2: the clips move both ways, turn both ways, and at
    different speeds."""
    cfg = config.load("stomach")
    paths = {}
    for dataset_seed in (0, 1, 2):
        for k in (3, 4, 5, 6):
            if dataset_seed + k not in paths:
                paths[dataset_seed + k] = build_subject(cfg, dataset_seed + k, 300).poses
        s = motion_statistics([paths[dataset_seed + k] for k in (3, 4, 5, 6)])
        assert 0.35 <= s["forward_fraction"] <= 0.65, (dataset_seed, s["forward_fraction"])
        assert max(s["mean_over_std"].values()) < 0.25, (dataset_seed, s["mean_over_std"])
        assert s["translation_mm"]["p90"] >= 3 * s["translation_mm"]["p10"], (dataset_seed, s["translation_mm"])


def test_motion_statistics_by_hand():
    """Two steps: 1 mm forward, then 2 mm backward with a 10 degree turn about camera y."""
    c, s_ = np.cos(np.radians(10)), np.sin(np.radians(10))
    P = np.tile(np.eye(4), (3, 1, 1))
    P[1, 2, 3] = 1.0
    step = np.eye(4)
    step[:3, :3] = [[c, 0, s_], [0, 1, 0], [-s_, 0, c]]
    step[2, 3] = -2.0
    P[2] = P[1] @ step
    s = motion_statistics([P])
    assert s["steps"] == 2 and s["forward_fraction"] == 0.5
    assert s["rate_deg_per_frame"]["y"]["mean"] == pytest.approx(5.0)
    assert s["rate_deg_per_frame"]["x"]["mean"] == pytest.approx(0.0, abs=1e-12)
    assert s["translation_mm"]["max"] == pytest.approx(2.0)
    t, r = steps(P)
    np.testing.assert_allclose(t[1], [0, 0, -2.0], atol=1e-12)


@pytest.mark.parametrize("angle", [1e-8, 0.3, 2.0, np.pi - 1e-5, np.pi])
def test_rotation_vectors_round_trip(angle):
    axis = np.array([0.3, -0.5, 0.81])
    axis /= np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    R = np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K
    got = rotation_vectors(R[None])[0]
    if angle == np.pi:      # +-axis * pi are the same rotation
        got = got if got @ axis > 0 else -got
    np.testing.assert_allclose(got, axis * angle, atol=1e-6)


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


def test_flow_and_depth_shift_by_hand():
    """A sideways step b at constant depth z moves every pixel by fx b / z; a 10 % deeper
    surface moves it by fx b / (1.1 z) instead, a shift of fx b / z (1 - 1 / 1.1)."""
    from endosim.motion import flow_and_depth_shift
    K = np.array([[50.0, 0, 15.5], [0, 50.0, 11.5], [0, 0, 1]])
    depth = np.full((24, 32), 40.0)
    depth[0, 0] = 0.0                                           # invalid pixels are left out
    T = np.eye(4)
    T[0, 3] = -2.0                                              # the source camera is 2 mm to +x
    flow, shift = flow_and_depth_shift(depth, K, T)
    assert flow.shape == (24 * 32 - 1,)
    np.testing.assert_allclose(flow, 50 * 2 / 40)
    np.testing.assert_allclose(shift, 50 * 2 / 40 * (1 - 1 / 1.1))
    # a pure rotation moves pixels but no depth error can be seen in it
    c, s = np.cos(0.02), np.sin(0.02)
    R = np.eye(4)
    R[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    flow, shift = flow_and_depth_shift(depth, K, R)
    assert flow.min() > 0.9 and shift.max() < 1e-9
