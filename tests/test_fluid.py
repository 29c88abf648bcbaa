"""The optional fluid pool and bubbles ([fluid], sim/fluid.py): level, inside the lumen, seen by
depth exactly (ray-plane, ray-sphere), kept clear by the camera, declared in meta.json, and
off by default with every other draw unchanged."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import trimesh

import cli
from conftest import small_config
from endosim import config, format as fmt
from endosim.config import ConfigError, SceneValueError
from endosim.validate import validate
from sim import camera, fluid as fluids
from sim.generate import build_subject, generate_sequence

SEED = 5
FRAMES = 40


@pytest.fixture(scope="module")
def cfg():
    return small_config("stomach_fluid", 64, 56)


@pytest.fixture(scope="module")
def subject(cfg):
    return build_subject(cfg, SEED, FRAMES)


def look_at(eye: np.ndarray, forward: np.ndarray) -> np.ndarray:
    """An OpenCV camera-to-world pose at ``eye`` with its optical axis (+z) along ``forward``."""
    z = forward / np.linalg.norm(forward)
    x = np.cross(z, [0.3, 0.5, 0.8])
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, :3] = np.stack([x, np.cross(z, x), z], axis=1)
    pose[:3, 3] = eye
    return pose


def depth_of(vertices, faces, K, W, H, pose):
    from sim import render
    return render.Renderer.depth_only(vertices, faces, K, W, H).depth(pose).astype(np.float64)


def camera_rays(pose, K, W, H):
    """(H*W, 3) world directions of the pixel-centre rays, scaled to unit z-depth."""
    return camera.pixel_rays(K, W, H).reshape(-1, 3) @ pose[:3, :3].T


def test_pool_is_level_at_the_declared_depth_and_faces_up(subject, cfg):
    f = subject.fluid
    h = subject.lumen.vertices @ f.up
    np.testing.assert_allclose(f.up, -np.asarray(cfg.fluid.gravity) / np.linalg.norm(cfg.fluid.gravity))
    assert f.height == pytest.approx(h.min() + cfg.fluid.level_mm, abs=1e-9)
    assert len(f.surface_faces) > 100
    np.testing.assert_allclose(f.surface_vertices @ f.up, f.height, atol=1e-9)   # perpendicular to gravity
    tri = f.surface_vertices[f.surface_faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert (n @ f.up > 0).all()                                                  # wound to face up


def inside_lumen(lumen, points: np.ndarray) -> np.ndarray:
    """(N,) bool: a ray from the point meets the wall's front (its faces face the lumen)."""
    from sim import render
    r = render.Renderer.depth_only(lumen.vertices, lumen.faces, np.eye(3), 8, 8)
    dirs = np.tile(np.array([0.36, 0.48, 0.8]), (len(points), 1))
    return r._cast(points, dirs) > 0


def test_pool_sheet_is_inside_the_lumen_but_for_its_hidden_overshoot(subject):
    """Each cell of the sheet is inside the lumen, or outside (behind the wall) by no more
    than the overshoot; and most of it is inside."""
    f, lumen = subject.fluid, subject.lumen
    centroids = f.surface_vertices[f.surface_faces].mean(axis=1)
    inside = inside_lumen(lumen, centroids)
    assert inside.mean() > 0.6, inside.mean()
    wall = trimesh.Trimesh(lumen.vertices, lumen.faces, process=False)
    _, d, _ = trimesh.proximity.closest_point(wall, centroids[~inside])
    assert d.max() <= (fluids.OVERSHOOT_CELLS + 1) * fluids.CELL_MM * np.sqrt(2), d.max()


def test_depth_of_the_pool_is_the_ray_plane_distance_without_gaps(subject):
    """From a camera above the pool looking down: every pixel whose ray meets submerged wall
    (below the surface) sees the surface instead, at the analytic ray-plane z-depth (so the
    waterline has no gaps); every other pixel sees the wall (or a bubble) as before."""
    f, lumen = subject.fluid, subject.lumen
    mesh = subject.surfaces
    lowest = lumen.vertices[np.argmin(lumen.vertices @ f.up)]
    centre = lumen.centres[np.argmin(np.linalg.norm(lumen.centres - lowest, axis=1))]
    K, W, H = camera.intrinsics(96, 80, 100.0), 96, 80
    pose = look_at(centre, -f.up + 0.3 * lumen.tangent[0])
    wall = depth_of(lumen.vertices, lumen.faces, K, W, H, pose).ravel()
    union = depth_of(mesh.vertices, mesh.faces, K, W, H, pose).ravel()
    d = camera_rays(pose, K, W, H)
    o = pose[:3, 3]
    submerged = (wall > 0) & ((o + wall[:, None] * d) @ f.up < f.height - 1e-3)
    assert submerged.sum() > 0.2 * W * H, submerged.sum()
    plane = (f.height - o @ f.up) / (d @ f.up)
    np.testing.assert_allclose(union[submerged], plane[submerged], rtol=1e-4, atol=1e-3)
    dry = (wall > 0) & ((o + wall[:, None] * d) @ f.up > f.height + 1e-3)
    assert (union[dry] <= wall[dry] + 1e-3).all()
    assert (union > 0).all()


def test_depth_of_a_bubble_is_the_ray_sphere_distance(subject):
    f, lumen = subject.fluid, subject.lumen
    mesh = subject.surfaces
    k = int(np.argmax(f.radii))
    c, r = f.centres[k], f.radii[k]
    wall = trimesh.Trimesh(lumen.vertices, lumen.faces, process=False)
    foot, _, _ = trimesh.proximity.closest_point(wall, c[None])
    normal = (c - foot[0]) / np.linalg.norm(c - foot[0])        # into the lumen
    K, W, H = camera.intrinsics(64, 64, 40.0), 64, 64
    pose = look_at(c + 8.0 * r * normal, -normal)
    union = depth_of(mesh.vertices, mesh.faces, K, W, H, pose).ravel()
    d = camera_rays(pose, K, W, H)
    oc = pose[:3, 3] - c
    a, b, q = (d * d).sum(1), 2 * d @ oc, oc @ oc - r * r
    disc = b * b - 4 * a * q
    t = np.where(disc > 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), np.inf)
    cos_in = np.abs(((pose[:3, 3] + t[:, None] * d - c) / r * d).sum(1)) / np.sqrt(a)
    seen = np.isfinite(t) & (cos_in > 0.5)
    assert seen.sum() > 100, seen.sum()
    # mesh.ply's icosphere is inscribed: at most its sagitta farther along the ray
    unit = trimesh.creation.icosphere(subdivisions=fluids.SPHERE_SUBDIVISIONS)
    tri = unit.vertices[unit.faces]
    plane_dist = np.abs((np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]) /
                         np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1,
                                        keepdims=True) * tri[:, 0]).sum(1))
    sagitta = r * (1 - plane_dist.min())
    err = union[seen] - t[seen]
    assert err.min() > -1e-3 and (err <= sagitta / cos_in[seen] + 1e-3).all(), (err.min(), err.max(), sagitta)


def brute_distance(vertices, faces, points):
    tri = vertices[faces]
    return np.array([np.linalg.norm(trimesh.triangles.closest_point(tri, np.broadcast_to(p, (len(tri), 3))) - p,
                                    axis=1).min() for p in points])


def test_camera_keeps_the_margin_from_every_component(cfg):
    """A pool just below the lowest the centreline gets: the drift must be shrunk above it.
    Every frame stays wall_margin_mm above the surface and from every component's mesh."""
    plain = build_subject(config.replace(cfg, "fluid", level_mm=0.0, bubbles=0), SEED, FRAMES)
    margin = cfg.trajectory.wall_margin_mm
    p = plain.poses[:, :3, 3]
    # the centreline near each frame (the nearest ring centre): the drift can shrink back to it
    c = plain.lumen.centres[np.argmin(np.linalg.norm(p[:, None] - plain.lumen.centres[None], axis=2), axis=1)]
    # gravity along one frame's drift, the one that puts the lowest camera farthest below the
    # lowest centreline point: a pool between the two must push cameras up, yet leaves room
    ups = (c - p) / np.linalg.norm(c - p, axis=1, keepdims=True)
    room = (c @ ups.T).min(axis=0) - (p @ ups.T).min(axis=0)
    up = ups[int(np.argmax(room))]
    assert room.max() > 1.0, room.max()
    lowest = (plain.lumen.vertices @ up).min()
    level = float((p @ up).min() + 0.5 * room.max() - margin - lowest)
    wet_cfg = config.replace(cfg, "fluid", level_mm=level, gravity=[float(v) for v in -up], bubbles=40,
                             bubble_radius_mm=[1.5, 3.0])
    wet = build_subject(wet_cfg, SEED, FRAMES)
    p, f = wet.poses[:, :3, 3], wet.fluid
    moved = np.linalg.norm(p - plain.poses[:, :3, 3], axis=1) > 1e-9
    assert moved.any()                               # the pool did push the camera
    assert (p @ f.up - f.height >= margin - 1e-9).all()
    assert (np.linalg.norm(p[:, None] - f.centres[None], axis=2) - f.radii >= margin - 1e-9).all()
    for name, (a, b) in wet.surfaces.ranges.items():
        d = brute_distance(wet.surfaces.vertices, wet.surfaces.faces[a:b], p[::4])
        assert d.min() >= margin - 1e-9, name


def test_fluid_leaves_every_other_draw_unchanged(cfg, subject):
    """The fluid draws from its own stream: lumen, texture, path draws and orientations are the
    same as without it; positions differ at most where the drift was shrunk."""
    plain = build_subject(config.replace(cfg, "fluid", level_mm=0.0, bubbles=0), SEED, FRAMES)
    assert plain.fluid is None
    np.testing.assert_array_equal(plain.lumen.vertices, subject.lumen.vertices)
    np.testing.assert_array_equal(plain.albedo, subject.albedo)
    assert plain.motion == subject.motion
    np.testing.assert_array_equal(plain.timestamps, subject.timestamps)
    np.testing.assert_array_equal(plain.poses[:, :3, :3], subject.poses[:, :3, :3])
    # and the bubbles are the same draw whatever the path: they depend on the seed alone
    again = build_subject(config.replace(cfg, "trajectory", offset=0.2), SEED, FRAMES)
    np.testing.assert_array_equal(again.fluid.centres, subject.fluid.centres)


def test_default_scene_has_no_fluid_and_an_unchanged_dict():
    cfg = config.load()
    assert not cfg.fluid.enabled and "fluid" not in config.to_dict(cfg)
    d = config.to_dict(cfg)
    spelled = config.from_dict({**d, "fluid": dict(config.FLUID_DEFAULTS)}, name=cfg.name)
    assert config.to_dict(spelled) == d           # an explicit default [fluid] changes nothing
    assert "fluid" in config.to_dict(config.load("stomach_fluid"))


@pytest.mark.parametrize("changes, match", [
    ({"level_mm": -1.0}, "fluid.level_mm must be >= 0"),
    ({"gravity": [0.0, 0.0, 0.0]}, "fluid.gravity must be a non-zero"),
    ({"bubble_radius_mm": [2.0, 1.0]}, "fluid.bubble_radius_mm"),
    ({"bubbles": -2}, "fluid.bubbles"),
])
def test_bad_fluid_values_are_refused(changes, match):
    with pytest.raises(ConfigError, match=match):
        config.replace(config.load(), "fluid", **changes)


def test_a_pool_deeper_than_the_lumen_or_reaching_the_camera_is_refused(cfg):
    with pytest.raises(SceneValueError, match="fluid.level_mm = 500.0 mm fills the whole lumen"):
        build_subject(config.replace(cfg, "fluid", level_mm=500.0), SEED, 4)
    with pytest.raises(SceneValueError, match="fluid pool .* of the centreline"):
        build_subject(config.replace(cfg, "fluid", level_mm=60.0), SEED, 4)


def test_cli_refuses_a_deep_pool_in_one_line_before_writing(tmp_path, capsys):
    scene = tmp_path / "deep.toml"
    scene.write_text('base = "stomach_fluid"\n[anatomy]\nrings = 120\nsegments = 64\n'
                     '[texture]\nwidth = 128\nheight = 64\n[fluid]\nlevel_mm = 500.0\n')
    out = tmp_path / "seq"
    code = cli.main(["render", "--scene", str(scene), "--n", "2", "--size", "32x32", "--out", str(out)])
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if not ln.startswith("endosim: warning:")]
    assert code != 0 and len(err) == 1
    assert err[0].startswith("endosim: error:") and "deep.toml" in err[0] and "fluid.level_mm" in err[0]
    assert not out.exists()


def test_sequence_declares_its_surfaces_and_mesh_ply_is_their_union(tmp_path, cfg):
    out = tmp_path / "seq"
    generate_sequence(cfg, SEED, out, 3, progress=False)
    seq = fmt.read_sequence(out)
    validate(out, deep=True)
    meta = json.loads((out / fmt.META_FILE).read_text())
    assert meta["version"] == fmt.FORMAT_VERSION
    ranges = fmt.surface_ranges(meta)
    subject = build_subject(cfg, SEED, 3)
    assert ranges == {k: tuple(v) for k, v in subject.surfaces.ranges.items()}
    assert set(ranges) == {"wall", "fluid", "bubbles"}
    from endosim.ply import read_ply
    vertices, faces = read_ply(seq.mesh_path)
    assert len(faces) == ranges["bubbles"][1]
    plane = meta[fmt.SURFACES_KEY]["fluid"]["plane"]
    a, b = ranges["fluid"]
    np.testing.assert_allclose(vertices[np.unique(faces[a:b])] @ plane["normal"], plane["offset_mm"], atol=1e-4)
    assert meta[fmt.SURFACES_KEY]["fluid"]["level_mm"] == cfg.fluid.level_mm
    assert len(meta[fmt.SURFACES_KEY]["bubbles"]["spheres"]) == cfg.fluid.bubbles
    # a meta.json whose ranges do not cover mesh.ply is refused
    bad = dict(meta)
    bad[fmt.SURFACES_KEY] = {**meta[fmt.SURFACES_KEY], "wall": {"faces": [0, ranges["wall"][1] + 1]}}
    with pytest.raises(fmt.FormatError, match="surfaces"):
        fmt._check_meta(bad, out / fmt.META_FILE)


def looking_down_at_the_pool(cfg, subject):
    """(renderer at 64 x 56, K, pose): the camera on the centreline nearest the lowest wall
    point, looking down along gravity at the pool."""
    from sim.generate import make_renderer
    K = camera.intrinsics(64, 56, 100.0)
    r = make_renderer(cfg, dataclasses.replace(subject, K=K))
    f, lumen = subject.fluid, subject.lumen
    lowest = lumen.vertices[np.argmin(lumen.vertices @ f.up)]
    centre = lumen.centres[np.argmin(np.linalg.norm(lumen.centres - lowest, axis=1))]
    pose = look_at(centre, -f.up)
    r.set_pose(pose)
    return r, K, pose


def test_flat_light_shows_the_fluid_in_its_own_colour(subject, cfg):
    """Under flat light a Part emits its colour, as the wall emits its albedo: the pool's pixels
    are exactly the fluid's rgb."""
    r, K, pose = looking_down_at_the_pool(config.replace(cfg, "light", mode="flat"), subject)
    f, lumen = subject.fluid, subject.lumen
    img = r.rgb(seed=1).reshape(-1, 3)
    wall = depth_of(lumen.vertices, lumen.faces, K, 64, 56, pose).ravel()
    d = camera_rays(pose, K, 64, 56)
    submerged = (wall > 0) & ((pose[:3, 3] + wall[:, None] * d) @ f.up < f.height - 0.5)
    assert submerged.sum() > 100
    # pixels whose whole footprint is in the pool (away from the waterline): all its colour
    np.testing.assert_allclose(np.median(img[submerged], axis=0), cfg.fluid.rgb, rtol=1e-5)
    # the shading renderer's own depth (the one a pinhole sequence writes) sees the pool too
    plane = (f.height - pose[:3, 3] @ f.up) / (d @ f.up)
    np.testing.assert_allclose(r.depth(pose).ravel()[submerged], plane[submerged], rtol=1e-4, atol=1e-3)


def test_spot_light_shades_the_pool_with_its_own_bsdf(subject, cfg):
    """Under the spot the pool shows its own colour (a diffuse base under a glossy layer), not
    the mucosa's: the median green/red of its pixels is the fluid's, far from the wall's."""
    r, K, pose = looking_down_at_the_pool(cfg, subject)
    f = subject.fluid
    img = r.rgb(seed=1).reshape(-1, 3).astype(np.float64)
    depth = r.depth(pose).ravel()
    d = camera_rays(pose, K, 64, 56)
    on_pool = np.abs((pose[:3, 3] + depth[:, None] * d) @ f.up - f.height) < 1e-3
    assert on_pool.sum() > 100 and (~on_pool).sum() > 100
    ratio = img[:, 1] / np.maximum(img[:, 0], 1e-9)
    assert np.median(ratio[on_pool]) == pytest.approx(cfg.fluid.rgb[1] / cfg.fluid.rgb[0], rel=0.1)
    assert np.median(ratio[~on_pool]) < 0.7 * cfg.fluid.rgb[1] / cfg.fluid.rgb[0]


@pytest.mark.parametrize("level", [0.01, 0.3])
def test_a_pool_narrower_than_a_grid_cell_still_covers_the_lowest_point(cfg, level):
    lumen = build_subject(cfg, SEED, 2).lumen
    f = fluids.make_fluid(config.replace(cfg, "fluid", level_mm=level, bubbles=0).fluid, lumen,
                          np.random.default_rng(0), cfg.texture.mucosa_rgb)
    lowest = lumen.vertices[np.argmin(lumen.vertices @ f.up)]
    foot = lowest + (f.height - lowest @ f.up) * f.up          # the plane straight above it
    tri = f.surface_vertices[f.surface_faces]
    assert len(tri) and np.linalg.norm(trimesh.triangles.closest_point(
        tri, np.broadcast_to(foot, (len(tri), 3))) - foot, axis=1).min() < 1e-9
