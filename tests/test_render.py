"""The renderer against analytic scenes: camera axes, pixel centres, intrinsics and z-depth."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from endosim import config
from sim import camera, llvm, render
from warp_numpy import rotation

W, H = 96, 80
FOV = 80.0


def renderer_for(mesh: trimesh.Trimesh, mode: str = "flat", spp: int = 64, width=W, height=H,
                 albedo_value: float = 0.9):
    cfg = config.load("stomach")
    light = config.replace(cfg, "light", mode=mode).light
    rcfg = config.replace(cfg, "render", spp=spp).render
    uv = np.zeros((len(mesh.vertices), 2))
    albedo = np.full((4, 4, 3), albedo_value, np.float32)
    K = camera.intrinsics(width, height, FOV)
    return render.Renderer(render.MeshData(np.asarray(mesh.vertices), np.asarray(mesh.faces), uv),
                           albedo, K, width, height, light, rcfg), K


def a_pose() -> np.ndarray:
    """A camera-to-world pose that is neither identity nor axis-aligned."""
    P = rotation([0.3, -0.5, 0.8], 37.0)
    P[:3, 3] = [12.0, -7.0, 30.0]
    return P


def test_intrinsics_by_hand():
    K = camera.intrinsics(100, 60, 90.0)
    # tan(45 deg) = 1, so f = W / 2; the centre of a 100 px row is pixel 49.5
    np.testing.assert_allclose(K, [[50, 0, 49.5], [0, 50, 29.5], [0, 0, 1]], atol=1e-12)


def test_ray_length_to_z_by_hand():
    K = camera.intrinsics(3, 3, 90.0)   # f = 1.5, centre pixel (1, 1)
    z = camera.ray_length_to_z(np.full((3, 3), 10.0), K)
    assert z[1, 1] == pytest.approx(10.0)
    corner = np.array([-1 / 1.5, -1 / 1.5, 1.0])
    assert z[0, 0] == pytest.approx(10.0 / np.linalg.norm(corner))


def test_opencv_to_mitsuba_flips_x_and_y_only():
    P = a_pose()
    M = camera.opencv_to_mitsuba(P)
    np.testing.assert_allclose(M[:3, 0], -P[:3, 0])
    np.testing.assert_allclose(M[:3, 1], -P[:3, 1])
    np.testing.assert_allclose(M[:3, 2:], P[:3, 2:])


@pytest.mark.parametrize("X_cam", [(6.0, -4.0, 50.0), (-9.0, 5.5, 40.0), (0.0, 0.0, 45.0)])
def test_marker_renders_where_K_predicts(X_cam):
    """A small glowing sphere at a known camera-frame point: its image centroid is K @ X within
    0.15 px (a half-pixel shift, a flipped axis or a wrong focal length would all fail)."""
    P = a_pose()
    X_cam = np.array(X_cam)
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.6)
    sphere.apply_translation((P @ np.append(X_cam, 1.0))[:3])
    r, K = renderer_for(sphere, spp=256)
    r.set_pose(P)
    img = r.rgb(seed=0).mean(axis=2)
    v, u = np.mgrid[0:H, 0:W]
    centroid = np.array([(u * img).sum(), (v * img).sum()]) / img.sum()
    expected = camera.project(K, X_cam)
    assert np.abs(centroid - expected).max() < 0.15, (centroid, expected)
    # and the depth at the nearest pixel is where that pixel's ray meets the sphere
    u0, v0 = (int(round(c)) for c in expected)
    ray = camera.pixel_rays(K, W, H)[v0, u0]            # z = 1, so t along it is z-depth
    b, c = ray @ X_cam, X_cam @ X_cam - 0.6 ** 2
    z = (b - np.sqrt(b * b - (ray @ ray) * c)) / (ray @ ray)
    assert r.depth(P)[v0, u0] == pytest.approx(z, abs=0.01)


def _plane(P: np.ndarray, n_cam: np.ndarray, d: float, size: float = 500.0) -> trimesh.Trimesh:
    """A big square {X : n . X = d} in the camera frame of P, facing the camera."""
    n = n_cam / np.linalg.norm(n_cam)
    a = np.cross(n, [0.0, 1.0, 0.0]) if abs(n[1]) < 0.9 else np.cross(n, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    c = n * d
    corners = np.array([c + size * (sa * a + sb * b) for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
    world = corners @ P[:3, :3].T + P[:3, 3]
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    mesh = trimesh.Trimesh(world, faces, process=False)
    if np.dot(mesh.face_normals[0], P[:3, :3] @ n) > 0:   # make it face the camera
        mesh.faces = mesh.faces[:, ::-1]
    return mesh


def test_fronto_parallel_plane_has_constant_z_depth():
    """Every pixel, corners included, has z-depth d (ray length would be up to 1.4 d here)."""
    P = a_pose()
    r, K = renderer_for(_plane(P, np.array([0.0, 0.0, 1.0]), 37.5))
    depth = r.depth(P)
    assert depth.dtype == np.float32 and depth.shape == (H, W)
    np.testing.assert_allclose(depth, 37.5, rtol=2e-6)


def test_tilted_plane_depth_matches_pixel_centre_rays():
    """z(u, v) = d / (n . K^-1 [u, v, 1]): pins pixel centres at integer coordinates (a half
    pixel shift changes z by ~0.5 px * slope, far above the tolerance)."""
    P = a_pose()
    n = np.array([0.5, -0.3, 1.0])
    n /= np.linalg.norm(n)
    r, K = renderer_for(_plane(P, n, 30.0))
    depth = r.depth(P).astype(np.float64)
    rays = camera.pixel_rays(K, W, H)
    expected = 30.0 / (rays @ n)
    np.testing.assert_allclose(depth, expected, rtol=1e-5)
    shifted = 30.0 / (camera.pixel_rays(K + np.array([[0, 0, 0.5], [0, 0, 0], [0, 0, 0]]), W, H) @ n)
    assert np.abs(shifted - depth).max() > 100 * np.abs(expected - depth).max()


def test_nothing_behind_the_camera_gives_zero_depth():
    P = a_pose()
    r, _ = renderer_for(_plane(P, np.array([0.0, 0.0, -1.0]), 20.0))   # plane behind the camera
    assert (r.depth(P) == 0).all()


def test_back_faces_give_zero_depth():
    """Seen from behind (from outside the wall) a surface is not a valid lumen surface."""
    P = a_pose()
    mesh = _plane(P, np.array([0.0, 0.0, 1.0]), 25.0)
    mesh.faces = mesh.faces[:, ::-1]
    r, _ = renderer_for(mesh)
    assert (r.depth(P) == 0).all()


def test_depths_of_several_poses_equal_one_at_a_time():
    P = a_pose()
    r, _ = renderer_for(_plane(P, np.array([0.2, 0.1, 1.0]), 30.0))
    poses = np.stack([P, P @ rotation([0, 1, 0], 5.0), P @ rotation([1, 0, 0], -4.0)])
    batch = r.depths(poses)
    for k in range(3):
        np.testing.assert_array_equal(batch[k], r.depth(poses[k]))


def test_spotlight_moves_with_the_camera():
    """A plane straight ahead under the spot light: brightest at the image centre, symmetric
    left/right, and the same image wherever the camera (with its light) is placed."""
    P = a_pose()
    mesh = _plane(P, np.array([0.0, 0.0, 1.0]), 30.0)
    r, _ = renderer_for(mesh, mode="spot", spp=16)
    r.set_pose(P)
    img = r.rgb(seed=1).mean(axis=2)
    cy, cx = np.unravel_index(np.argmax(img), img.shape)
    assert abs(cx - (W - 1) / 2) <= 2 and abs(cy - (H - 1) / 2) <= 2
    assert img[H // 2, 2] == pytest.approx(img[H // 2, W - 3], rel=0.05)
    assert img[H // 2, W // 2] > 2 * img[2, 2]


def test_host_cpu_is_llvms_name_for_this_cpu():
    """The pins' llvm_cpu (tests/pinned_output.render_stack): LLVM's own name, e.g. znver5."""
    assert llvm.host_cpu("/nonexistent/libLLVM.so.19") is None
    if llvm.usable_libllvm() is None:
        pytest.skip("no libLLVM >= 16 on this machine")
    name = llvm.host_cpu()
    assert name and name == name.strip() and " " not in name      # "generic" where LLVM does not know it


def test_libllvm_version_from_file_names():
    assert llvm.libllvm_version("/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1") == 15
    assert llvm.libllvm_version("/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1") == 19
    assert llvm.libllvm_version("/usr/lib/x86_64-linux-gnu/libLLVM-14.0.6.so.1") == 14
    assert llvm.libllvm_version("/usr/lib/llvm-16/lib/libLLVM-16.so") == 16
    assert llvm.libllvm_version("/usr/lib/libfoo.so") is None


def test_fallback_to_scalar_variant_warns_and_still_renders_depth():
    """Without libLLVM >= 16 the renderer picks scalar_rgb, says how to get the fast variant in
    one line, and depth still comes out right (here a plane at 12 mm, 8 x 6 pixels)."""
    code = (
        "import os, numpy as np, trimesh\n"
        "import sim.llvm, sim.render as r\n"
        "sim.llvm.find_libllvm = lambda *a, **k: None\n"
        "os.environ.pop('DRJIT_LIBLLVM_PATH', None)\n"
        "print(r.variant())\n"
        "from endosim import config\n"
        "from sim import camera\n"
        "cfg = config.load('stomach')\n"
        "v = np.array([[-50, -50, 12], [50, -50, 12], [50, 50, 12], [-50, 50, 12.]])\n"
        "m = r.MeshData(v, np.array([[0, 2, 1], [0, 3, 2]]), np.zeros((4, 2)))\n"
        "K = camera.intrinsics(8, 6, 60)\n"
        "rr = r.Renderer(m, np.full((2, 2, 3), .5, np.float32), K, 8, 6, cfg.light, cfg.render)\n"
        "print(float(rr.depth(np.eye(4)).min()), float(rr.depth(np.eye(4)).max()))\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("ENDOSIM_VARIANT", "DRJIT_LIBLLVM_PATH")}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.split()
    assert lines[0] == "scalar_rgb"
    assert float(lines[1]) == pytest.approx(12.0, rel=1e-5) and float(lines[2]) == pytest.approx(12.0, rel=1e-5)
    warning = [line for line in out.stderr.splitlines() if "scalar_rgb" in line]
    assert len(warning) == 1 and "apt-get install libllvm19" in warning[0]


def test_smooth_normals_of_a_sphere_point_outwards_and_share_seams():
    sphere = trimesh.creation.uv_sphere(radius=5.0, count=[16, 24])   # has duplicated seam vertices
    n = render.smooth_normals(sphere.vertices, sphere.faces)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, rtol=1e-6)
    radial = sphere.vertices / np.linalg.norm(sphere.vertices, axis=1, keepdims=True)
    assert (n * radial).sum(axis=1).min() > 0.99
    # vertices at the same position get the same normal
    _, first, group = np.unique(np.round(sphere.vertices, 9), axis=0, return_index=True, return_inverse=True)
    np.testing.assert_array_equal(n, n[first][group.ravel()])


@pytest.mark.parametrize("sampler, cls, spp, override, taken", [
    ("multijitter", "MultijitterSampler", 4, None, 4),
    ("ldsampler", "LowDiscrepancySampler", 4, 1, 4),
    ("independent", "IndependentSampler", 3, 5, 5)])
def test_sensor_takes_the_configured_sampler(sampler, cls, spp, override, taken, monkeypatch):
    """[render] sampler reaches Mitsuba's sensor, and an spp given to rgb() is rounded to a count
    the sampler takes before mi.render sees it (e.g. the exposure probes' 1 spp)."""
    cfg = config.load("stomach")
    r = render.Renderer(render.MeshData(np.zeros((3, 3)), np.array([[0, 1, 2]]), np.zeros((3, 2))),
                        np.full((4, 4, 3), 0.5, np.float32), camera.intrinsics(16, 12, FOV), 16, 12,
                        cfg.light, config.replace(cfg, "render", sampler=sampler, spp=spp).render)
    sampler_obj = r.scene.sensors()[0].sampler()
    assert sampler_obj.sample_count() == spp
    assert str(sampler_obj).split("[")[0].strip() == cls
    seen = []
    real = r._mi.render
    monkeypatch.setattr(r._mi, "render", lambda scene, seed, spp: seen.append(spp) or real(scene, seed=seed, spp=spp))
    r.rgb(seed=0, spp=override)
    assert seen == [taken]
