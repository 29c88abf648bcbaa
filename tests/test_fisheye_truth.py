"""Ground truth through a wide-angle lens stays exact (docs/optics.md): range along every pixel
centre's ray of a 160-degree fisheye against an independent trimesh cast, the flat-lit warp with
the fisheye on both frames, and a marker imaged at its projection through the lens."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from conftest import small_config
from endosim import config, format as fmt, lens as L
from sim import camera, render
from test_render import a_pose
from warp_numpy import rotation, translation, warp_rays

FISHEYE = {"model": "opencv_fisheye", "fov_deg": 160.0, "fov_axis": "x", "lens_params": [0.02, -0.004, 0.0, 0.0]}


@pytest.fixture(scope="module")
def fisheye_seq(tmp_path_factory):
    """6 flat-lit stomach frames at 96 x 80 through a fisheye of 160 degrees across the width
    (its corners look ~108 degrees off the axis, behind the image plane)."""
    from sim.generate import generate_sequence
    cfg = config.replace(small_config("stomach_flat", 96, 80, spp=4), "camera", **FISHEYE)
    out = tmp_path_factory.mktemp("fisheye") / "seq"
    generate_sequence(cfg, 5, out, 6, progress=False)
    return fmt.read_sequence(out)


def seq_lens(seq):
    return L.lens_from_camera_meta(seq.meta["camera"])


def test_meta_states_the_model_and_range_depth(fisheye_seq):
    meta = fisheye_seq.meta
    assert meta["depth_kind"] == "range" and fisheye_seq.depth_kind == "range"
    assert meta["camera"]["model"] == "OPENCV_FISHEYE" and "theta" in meta["camera"]["unprojection"]
    assert seq_lens(fisheye_seq) == L.Lens("OPENCV_FISHEYE", (0.02, -0.004, 0.0, 0.0))
    rays = L.pixel_ray_grid(fisheye_seq.K, seq_lens(fisheye_seq), (96, 80))
    assert np.degrees(np.arccos(rays[0, 0, 2])) > 100         # the corners see behind the image plane
    with pytest.raises(fmt.FormatError, match="needs z-depth of a pinhole"):
        fmt.require_pinhole_z(fisheye_seq, "this reader")


def test_range_is_the_first_hit_through_every_pixel_centre(fisheye_seq):
    """Independent of Mitsuba: trimesh casts every pixel centre's ray (from the lens model, itself
    checked against cv2.fisheye) into mesh.ply; the nearest hit's distance is the depth. At a
    32 x 24 copy of the sequence's 160-degree camera (trimesh is slow), whose caster is the one
    that re-derives the stored depth of the sequence itself."""
    seq, lens = fisheye_seq, seq_lens(fisheye_seq)
    mesh = trimesh.load(seq.mesh_path, process=False)
    i = 2
    again = render.Renderer.depth_only(mesh.vertices, mesh.faces, seq.K, seq.width, seq.height,
                                       lens=lens).depth(seq.poses[i])
    np.testing.assert_array_equal(again, seq.depth(i))
    W, H = 32, 24
    K, lens = camera.model_camera(W, H, **FISHEYE)
    depth = render.Renderer.depth_only(mesh.vertices, mesh.faces, K, W, H, lens=lens).depth(seq.poses[i])
    rays = L.pixel_ray_grid(K, lens, (W, H)).reshape(-1, 3)
    R, origin = seq.poses[i][:3, :3], seq.poses[i][:3, 3]
    caster = trimesh.ray.ray_triangle.RayMeshIntersector(mesh)
    hits, ray_index, _ = caster.intersects_location(np.tile(origin, (len(rays), 1)), rays @ R.T,
                                                    multiple_hits=True)
    dist = np.full(len(rays), np.inf)
    np.minimum.at(dist, ray_index, np.linalg.norm(hits - origin, axis=1))
    assert (rays[:, 2] < 0).any()                     # some rays look behind the image plane
    assert (depth > 0).all()                          # a closed lumen: every ray meets the wall
    np.testing.assert_allclose(depth.ravel(), dist, rtol=1e-4)


def warp_error(seq, t, s, perturb=None):
    lens = seq_lens(seq)
    T_s_t = np.linalg.inv(seq.poses[s]) @ seq.poses[t]
    if perturb is not None:
        T_s_t = perturb @ T_s_t
    rays = L.pixel_ray_grid(seq.K, lens, (seq.width, seq.height))
    warped, valid = warp_rays(seq.rgb(s) / 255.0, seq.depth(t), T_s_t, rays,
                              lambda X: L.project_rays(X, seq.K, lens), range_s=seq.depth(s))
    return float(np.abs(warped - seq.rgb(t) / 255.0)[valid].mean()), int(valid.sum())


def test_flat_warp_through_the_fisheye_reproduces_the_next_frame(fisheye_seq):
    seq = fisheye_seq
    for t in range(len(seq) - 1):
        err, n = warp_error(seq, t, t + 1)
        assert n > 0.5 * seq.width * seq.height, f"frame {t}: only {n} valid pixels"
        assert err < 0.02, f"frame {t} <- {t + 1}: mean abs error {err:.4f}"


@pytest.mark.parametrize("perturb", [translation([1, 0, 0]), rotation([0, 1, 0], 1.0)])
def test_a_pose_error_makes_the_fisheye_warp_worse(fisheye_seq, perturb):
    exact, _ = warp_error(fisheye_seq, 2, 3)
    wrong, _ = warp_error(fisheye_seq, 2, 3, perturb)
    assert wrong > 1.5 * exact, (wrong, exact)


@pytest.mark.parametrize("X_cam", [(6.0, -4.0, 40.0), (30.0, 12.0, 15.0), (-18.0, 9.0, 8.0)])
def test_marker_lands_at_its_projection_through_the_fisheye(X_cam):
    """A small glowing sphere at a known camera-frame point (up to ~72 degrees off the axis):
    its image centroid is the lens's projection of its centre within 0.15 px."""
    W, H = 160, 120
    K, lens = camera.model_camera(W, H, **FISHEYE)
    P = a_pose()
    X_cam = np.array(X_cam)
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.02 * np.linalg.norm(X_cam))
    sphere.apply_translation((P @ np.append(X_cam, 1.0))[:3])
    cfg = config.load("stomach")
    r = render.Renderer(render.MeshData(np.asarray(sphere.vertices), np.asarray(sphere.faces),
                                        np.zeros((len(sphere.vertices), 2))),
                        np.full((4, 4, 3), 0.9, np.float32), K, W, H, config.replace(cfg, "light", mode="flat").light,
                        config.replace(cfg, "render", spp=64).render, lens=lens)
    r.set_pose(P)
    img = r.rgb(seed=0).mean(axis=2)
    v, u = np.mgrid[0:H, 0:W]
    centroid = np.array([(u * img).sum(), (v * img).sum()]) / img.sum()
    expected = L.project_rays(X_cam, K, lens)
    assert np.abs(centroid - expected).max() < 0.15, (centroid, expected)
    # the depth at the nearest pixel is where that pixel's ray meets the sphere (range, not z)
    u0, v0 = (int(round(c)) for c in expected)
    ray = L.unproject_pixels(np.array([u0, v0], float), K, lens)
    radius = 0.02 * np.linalg.norm(X_cam)
    b, c = ray @ X_cam, X_cam @ X_cam - radius ** 2
    assert r.depth(P)[v0, u0] == pytest.approx(b - np.sqrt(b * b - c), abs=0.01)


def test_the_fisheye_preset_renders(tmp_path):
    """scenes/stomach_fisheye.toml: 160 degrees across the diagonal, spotlit, range depth."""
    from sim.generate import generate_sequence
    generate_sequence(small_config("stomach_fisheye", 48, 40, spp=1), 1, tmp_path / "s", 2, progress=False)
    seq = fmt.read_sequence(tmp_path / "s")
    rays = L.pixel_ray_grid(seq.K, seq_lens(seq), (48, 40))
    corner_edge = L.unproject_pixels(np.array([-0.5, -0.5]), seq.K, seq_lens(seq))   # the image's corner
    assert np.degrees(np.arccos(corner_edge[2])) == pytest.approx(80.0, abs=1e-6)
    assert seq.depth_kind == "range" and (seq.depth(0) > 0).all() and np.isfinite(rays).all()
    assert seq.rgb(1).mean() > 20                      # lit, not black


def test_a_field_of_view_beyond_the_fold_is_refused_before_any_file(tmp_path):
    from endosim import EndosimError
    from sim.generate import generate_sequence
    # refused where the scene is made (endosim.config.check), which names its source
    with pytest.raises(EndosimError, match="<command line>: .*beyond the lens's fold"):
        config.replace(small_config("stomach_flat", 32, 24), "camera", model="opencv_fisheye", fov_deg=170.0,
                       lens_params=[-0.2, 0.0, 0.0, 0.0])       # folds at 74 degrees
    # and by the renderer, should a config come past the check
    import dataclasses
    cfg = small_config("stomach_flat", 32, 24)
    cfg = dataclasses.replace(cfg, camera=dataclasses.replace(cfg.camera, model="opencv_fisheye", fov_deg=170.0,
                                                              lens_params=(-0.2, 0.0, 0.0, 0.0)))
    with pytest.raises(EndosimError, match="beyond the lens's fold"):
        generate_sequence(cfg, 1, tmp_path / "s", 2, progress=False)
    assert not (tmp_path / "s").exists()
