"""The optional ground-truth channels (docs/channels.md): normals from the mesh, forward flow to
the next frame and its occlusion codes, written by `render --channels`; each checked against an
independent computation (trimesh's cast, finite differences of depth, projection by hand, the
numpy warp of tests/warp_numpy.py) and on planted faults."""

from __future__ import annotations

import hashlib
import shutil
from pathlib import Path

import numpy as np
import pytest
import trimesh

import cli
from conftest import FISHEYE_CAMERA, small_config
from endosim import EndosimError, channels as ch, config, format as fmt, lens as L
from endosim.validate import validate
from endosim.writer import remove_format_files
from warp_numpy import bilinear, warp, warp_rays

ALL = ("normals", "flow", "occlusion")
N = 5


def fast_config(width: int = 48, height: int = 40, **camera):
    """Flat light, and 6 frames a second at 25-30 mm/s: ~5 mm and up to ~10 px per frame, so
    that points leave the view and flow is large enough to be told from its errors."""
    cfg = small_config("stomach_flat", width, height, spp=4)
    cfg = config.replace(cfg, "trajectory", fps=6.0, speed_mm_s=(25.0, 30.0))
    return config.replace(cfg, "camera", **camera) if camera else cfg


def render(out: Path, cfg=None, channels=ALL, frames=N, **kw):
    from sim.generate import generate_sequence
    return generate_sequence(cfg or fast_config(), 3, out, frames, progress=False, channels=channels, **kw)


@pytest.fixture(scope="module")
def seq_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("channels") / "seq"
    render(out)
    return out


@pytest.fixture(scope="module")
def seq(seq_dir):
    return fmt.read_sequence(seq_dir)


@pytest.fixture(scope="module")
def fisheye(tmp_path_factory):
    """4 flat frames at 64 x 56 through the 160-degree fisheye (its corners look behind the image plane)."""
    out = tmp_path_factory.mktemp("channels_fisheye") / "seq"
    render(out, fast_config(64, 56, **FISHEYE_CAMERA), frames=4)
    return fmt.read_sequence(out)


def rays_of(s):
    return ch.pixel_rays(s.K, L.lens_from_camera_meta(s.meta.get("camera")), (s.width, s.height))


def angle_deg(a, b):
    return np.degrees(np.arccos(np.clip((a * b).sum(-1), -1, 1)))


# --------------------------------------------------------------------------------------------
# Normals


@pytest.mark.parametrize("which", ["pinhole", "fisheye"])
def test_normals_are_unit_where_there_is_surface_and_face_the_camera(seq, fisheye, which):
    s = seq if which == "pinhole" else fisheye
    rays = rays_of(s)
    for i in range(len(s)):
        n, surface = s.normals(i).astype(np.float64), s.depth(i) > 0
        assert surface.mean() > 0.9
        np.testing.assert_allclose(np.linalg.norm(n[surface], axis=-1), 1.0, atol=1e-6)
        assert (n[~surface] == 0).all()
        facing = (n * rays).sum(-1)[surface]
        assert (facing < 0).all(), f"frame {i}: {int((facing >= 0).sum())} normals face away"
    if which == "fisheye":
        assert (rays[..., 2] < 0).any()          # rays behind the image plane are among them


def test_normals_are_the_faces_hit_through_the_pixel_centres(seq):
    """Independent of Mitsuba: trimesh casts every pixel centre's ray into mesh.ply; the normal
    of the nearest triangle it meets (from the triangle's winding), in the camera frame."""
    mesh = trimesh.load(seq.mesh_path, process=False)
    i = 2
    R, origin = seq.poses[i][:3, :3], seq.poses[i][:3, 3]
    rays = rays_of(seq).reshape(-1, 3)
    caster = trimesh.ray.ray_triangle.RayMeshIntersector(mesh)
    hits, ray_index, tri = caster.intersects_location(np.tile(origin, (len(rays), 1)), rays @ R.T,
                                                      multiple_hits=True)
    dist = np.linalg.norm(hits - origin, axis=1)
    nearest = np.full(len(rays), -1)
    best = np.full(len(rays), np.inf)
    for r, d, t in zip(ray_index, dist, tri):
        if d < best[r]:
            best[r], nearest[r] = d, t
    assert (nearest >= 0).all()
    expected = mesh.face_normals[nearest] @ R            # world to camera: R^T n
    err = angle_deg(seq.normals(i).reshape(-1, 3).astype(np.float64), expected)
    # Mitsuba's face normals are float32 (~1e-4 rad); a pixel centre on an edge may meet
    # either triangle: a few pixels
    assert np.mean(err < 0.05) > 0.98, np.sort(err)[-10:]
    assert np.median(err) < 0.01


def test_normals_match_finite_differences_of_back_projected_depth(seq):
    """Where the wall is smooth (the back-projected depth's second differences are under a fifth
    of its first), the normal of its central differences is within a few degrees of the stored
    one: the mesh's faces span ~3 px here, so the differences average neighbouring faces (5
    degrees apart). A normal in another frame (world, Mitsuba's axes) is tens of degrees off."""
    rays = rays_of(seq)
    errors = []
    for i in range(len(seq)):
        X = ch.back_project(seq.depth(i), rays, seq.depth_kind)
        du = (X[1:-1, 2:] - X[1:-1, :-2]) / 2
        dv = (X[2:, 1:-1] - X[:-2, 1:-1]) / 2
        n_fd = np.cross(du, dv)
        n_fd /= np.linalg.norm(n_fd, axis=-1, keepdims=True)
        n_fd *= -np.sign((n_fd * rays[1:-1, 1:-1]).sum(-1, keepdims=True))   # towards the camera
        bend = (np.linalg.norm(X[1:-1, 2:] - 2 * X[1:-1, 1:-1] + X[1:-1, :-2], axis=-1) / np.linalg.norm(du, axis=-1)
                + np.linalg.norm(X[2:, 1:-1] - 2 * X[1:-1, 1:-1] + X[:-2, 1:-1], axis=-1) / np.linalg.norm(dv, axis=-1))
        smooth = np.isfinite(bend) & (bend < 0.2)
        errors.append(angle_deg(n_fd[smooth], seq.normals(i)[1:-1, 1:-1][smooth].astype(np.float64)))
    err = np.concatenate(errors)
    assert err.size > 2000
    assert np.median(err) < 2.5 and np.percentile(err, 90) < 6.0, (np.median(err), np.percentile(err, 90))


# --------------------------------------------------------------------------------------------
# Flow


def test_flow_is_the_projection_of_the_back_projected_point(seq):
    """By hand, pixel by pixel: X = z K^-1 (u, v, 1), into frame i + 1, through K."""
    K, Kinv = seq.K, np.linalg.inv(seq.K)
    rng = np.random.default_rng(0)
    for i in range(len(seq) - 1):
        depth, flow = seq.depth(i), seq.flow(i)
        T = np.linalg.inv(seq.poses[i + 1]) @ seq.poses[i]
        for v, u in zip(rng.integers(0, seq.height, 40), rng.integers(0, seq.width, 40)):
            X = depth[v, u] * (Kinv @ [u, v, 1.0])
            Y = T[:3, :3] @ X + T[:3, 3]
            p = (K @ Y)[:2] / Y[2]
            np.testing.assert_allclose(flow[v, u], p - [u, v], atol=1e-3)
    assert max(np.abs(seq.flow(i)).max() for i in range(len(seq) - 1)) > 5   # not a still camera


def test_warping_the_next_frame_by_the_flow_reproduces_the_frame(seq):
    """Flat light: frame i + 1 sampled at (u, v) + flow is frame i wherever the code is valid, and
    those samples are tests/warp_numpy.py's own warp; 1 px off, the error grows."""
    for i in range(len(seq) - 1):
        flow, codes = seq.flow(i).astype(np.float64), seq.occlusion(i)
        valid = codes == fmt.OCC_VALID
        assert valid.mean() > 0.7
        u, v = np.meshgrid(np.arange(seq.width, dtype=float), np.arange(seq.height, dtype=float))
        src, target = seq.rgb(i + 1) / 255.0, seq.rgb(i) / 255.0
        by_flow = bilinear(src, u + flow[..., 0], v + flow[..., 1])
        err = np.abs(by_flow - target)[valid].mean()
        assert err < 0.03, f"frame {i}: {err:.4f}"
        off = np.abs(bilinear(src, u + flow[..., 0] + 1, v + flow[..., 1]) - target)[valid].mean()
        assert off > 1.3 * err, (off, err)
        T_s_t = np.linalg.inv(seq.poses[i + 1]) @ seq.poses[i]
        warped, ok = warp(src, seq.depth(i), T_s_t, seq.K, depth_s=seq.depth(i + 1))
        both = ok & valid
        assert both.sum() > 0.9 * valid.sum()
        np.testing.assert_allclose(by_flow[both], warped[both], atol=2e-4)


def test_stored_flow_and_codes_are_recomputed_from_the_depth_and_pose_files(seq):
    for i in range(len(seq) - 1):
        flow, codes = ch.forward_flow(seq.depth(i), seq.depth(i + 1), seq.poses[i], seq.poses[i + 1], seq.K)
        np.testing.assert_array_equal(flow, seq.flow(i))
        np.testing.assert_array_equal(codes, seq.occlusion(i))


def test_the_last_frame_has_no_flow_file(seq, seq_dir):
    assert len(list((seq_dir / "flow").iterdir())) == len(list((seq_dir / "occlusion").iterdir())) == N - 1
    assert len(list((seq_dir / "normals").iterdir())) == N
    with pytest.raises(IndexError, match="no next frame"):
        seq.flow(N - 1)
    with pytest.raises(IndexError, match="no next frame"):
        seq.occlusion(N - 1)
    assert seq.normals(N - 1).shape == (seq.height, seq.width, 3)


def test_fisheye_flow_goes_through_the_lens(fisheye):
    """Range depth along the lens's rays, projected through the lens by hand (endosim.lens),
    and warping the next frame by it reproduces the frame (tests/warp_numpy.py warp_rays)."""
    s, lens = fisheye, L.lens_from_camera_meta(fisheye.meta["camera"])
    rays = rays_of(s)
    u, v = np.meshgrid(np.arange(s.width, dtype=float), np.arange(s.height, dtype=float))
    for i in range(len(s) - 1):
        T = np.linalg.inv(s.poses[i + 1]) @ s.poses[i]
        X = rays * s.depth(i)[..., None].astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        p = L.project_rays(X, s.K, lens)
        flow, codes = s.flow(i).astype(np.float64), s.occlusion(i)
        valid = codes == fmt.OCC_VALID
        assert valid.mean() > 0.6
        np.testing.assert_allclose(flow[valid], (p - np.stack([u, v], -1))[valid], atol=1e-3)
        src = s.rgb(i + 1) / 255.0
        by_flow = bilinear(src, u + flow[..., 0], v + flow[..., 1])
        assert np.abs(by_flow - s.rgb(i) / 255.0)[valid].mean() < 0.03
        warped, ok = warp_rays(src, s.depth(i), T, rays, lambda Y: L.project_rays(Y, s.K, lens),
                               range_s=s.depth(i + 1))
        both = ok & valid
        np.testing.assert_allclose(by_flow[both], warped[both], atol=2e-4)


# --------------------------------------------------------------------------------------------
# Occlusion codes on planted cases


def plane(width=40, height=30, z=100.0):
    K = np.array([[30.0, 0, (width - 1) / 2], [0, 30.0, (height - 1) / 2], [0, 0, 1]])
    return K, np.full((height, width), z, np.float32)


def moved(x=0.0, y=0.0, z=0.0):
    P = np.eye(4)
    P[:3, 3] = [x, y, z]
    return P


def test_a_planted_occluder_makes_its_pixels_occluded():
    K, depth = plane()
    behind = depth.copy()
    behind[10:20, 15:25] = 90.0          # a nearer patch, 10 % in front, only in the next frame
    flow, codes = ch.forward_flow(depth, behind, np.eye(4), np.eye(4), K)
    np.testing.assert_allclose(flow, 0.0, atol=1e-9)
    inner = np.zeros_like(codes, bool)
    inner[11:19, 16:24] = True           # away from the patch's edge, where depth interpolates
    assert (codes[inner] == fmt.OCC_OCCLUDED).all()
    outer = np.ones_like(codes, bool)
    outer[9:21, 14:26] = False
    assert (codes[outer] == fmt.OCC_VALID).all()


@pytest.mark.parametrize("gap, code", [(0.01, fmt.OCC_VALID), (0.03, fmt.OCC_OCCLUDED)])
def test_the_occlusion_tolerance_is_two_percent_of_depth(gap, code):
    K, depth = plane()
    nearer = (depth * (1 - gap)).astype(np.float32)
    _, codes = ch.forward_flow(depth, nearer, np.eye(4), np.eye(4), K)
    assert (codes == code).all()
    assert ch.OCCLUSION_TOL == 0.02


def test_points_that_leave_the_image_are_out_of_view_and_keep_their_flow():
    K, depth = plane()
    flow, codes = ch.forward_flow(depth, depth, np.eye(4), moved(x=20.0), K)   # camera 20 mm right
    np.testing.assert_allclose(flow[..., 0], -6.0, atol=1e-5)    # 20 mm at 100 mm, f 30 px: 6 px left
    np.testing.assert_allclose(flow[..., 1], 0.0, atol=1e-5)
    assert (codes[:, :6] == fmt.OCC_OUT_OF_VIEW).all()             # u - 6 < -0.5
    assert (codes[:, 6:] == fmt.OCC_VALID).all()


def test_points_behind_the_next_camera_and_pixels_without_surface():
    K, depth = plane()
    depth[0, 0] = 0.0
    flow, codes = ch.forward_flow(depth, depth, np.eye(4), moved(z=150.0), K)   # past the wall
    assert codes[0, 0] == fmt.OCC_NO_SURFACE and (flow[0, 0] == 0).all()
    rest = np.ones_like(codes, bool)
    rest[0, 0] = False
    assert (codes[rest] == fmt.OCC_OUT_OF_VIEW).all() and (flow[rest] == 0).all()


def test_a_planted_occluder_in_a_rendered_frame(seq):
    """The rendered frame i + 1 with a patch of it 10 % nearer: the pixels of frame i that land
    in the patch (and were valid) turn occluded, and no others change."""
    i = 1
    depth_j = seq.depth(i + 1).copy()
    depth_j[12:28, 16:32] *= 0.9
    flow, codes = ch.forward_flow(seq.depth(i), depth_j, seq.poses[i], seq.poses[i + 1], seq.K)
    before = seq.occlusion(i)
    target = flow + np.stack(np.meshgrid(np.arange(seq.width), np.arange(seq.height)), -1)
    lands = (target[..., 0] > 17) & (target[..., 0] < 30) & (target[..., 1] > 13) & (target[..., 1] < 26)
    assert (lands & (before == fmt.OCC_VALID)).sum() > 50
    assert (codes[lands & (before == fmt.OCC_VALID)] == fmt.OCC_OCCLUDED).all()
    far = ~((target[..., 0] > 14) & (target[..., 0] < 33) & (target[..., 1] > 10) & (target[..., 1] < 29))
    np.testing.assert_array_equal(codes[far], before[far])


# --------------------------------------------------------------------------------------------
# Format, fingerprint, resume, the command line


def test_meta_lists_the_channels_and_validate_reports_them(seq_dir):
    meta = fmt.read_meta(seq_dir)
    assert meta["channels"] == list(ALL) and meta["version"] == 1
    assert validate(seq_dir)["channels"] == list(ALL)


def break_copy(seq_dir, tmp_path) -> Path:
    dst = tmp_path / "copy"
    shutil.copytree(seq_dir, dst)
    return dst


@pytest.mark.parametrize("damage, message", [
    (lambda d: (d / "flow" / "000001.npy").unlink(), "flow/000001.npy: missing frame file"),
    (lambda d: np.save(d / "flow" / f"{N - 1:06d}.npy", np.zeros((40, 48, 2), np.float32)), "unexpected file"),
    (lambda d: np.save(d / "normals" / "000002.npy", np.zeros((40, 48, 2), np.float32)), "normals must be"),
    (lambda d: np.save(d / "normals" / "000002.npy", np.full((40, 48, 3), 0.5, np.float32)), "neither unit"),
    (lambda d: np.save(d / "normals" / "000002.npy", np.zeros((40, 48, 3), np.float32)), "normals are 0"),
    (lambda d: fmt.write_occlusion(d, 0, np.full((40, 48), 1, np.uint8)), "code 1"),
    (lambda d: (d / "occlusion" / "000000.png").write_bytes(b"\x89PNG\r\n"), "truncated"),
])
def test_validate_refuses_damaged_channel_files(seq_dir, tmp_path, damage, message):
    d = break_copy(seq_dir, tmp_path)
    damage(d)
    with pytest.raises(fmt.FormatError, match=message):
        validate(d)


@pytest.mark.parametrize("listed, message", [(["flow", "depthx"], "unknown channel 'depthx'"),
                                             (["flow", "flow"], "twice"), ("flow", "must be a list")])
def test_validate_refuses_a_bad_channels_key(seq_dir, tmp_path, listed, message):
    d = break_copy(seq_dir, tmp_path)
    meta = fmt.read_meta(d)
    meta["channels"] = listed
    fmt.write_meta(d, meta)
    with pytest.raises(fmt.FormatError, match=message):
        fmt.read_sequence(d)


def test_a_channel_folder_meta_json_does_not_list_is_refused_and_overwrite_removes_them(seq_dir, tmp_path):
    d = break_copy(seq_dir, tmp_path)
    meta = fmt.read_meta(d)
    meta["channels"] = ["normals"]
    fmt.write_meta(d, meta)
    with pytest.raises(fmt.FormatError, match="flow: present, but meta.json's channels does not list"):
        validate(d)
    s = fmt.read_sequence(d)
    with pytest.raises(fmt.FormatError, match="lists no 'flow' channel"):
        s.flow(0)
    (d / "notes.txt").write_text("mine")
    remove_format_files(d)
    assert sorted(p.name for p in d.iterdir()) == ["notes.txt"]


def test_a_render_without_channels_writes_the_same_bytes_and_no_channel(seq_dir, tmp_path):
    plain = tmp_path / "plain"
    render(plain, channels=())
    assert "channels" not in fmt.read_meta(plain)
    assert not any((plain / c).exists() for c in ALL)
    for name in ["mesh.ply", "poses.txt", *(f"{k}/{i:06d}.{e}" for k, e in (("rgb", "png"), ("depth", "npy"))
                                            for i in range(N))]:
        assert (plain / name).read_bytes() == (seq_dir / name).read_bytes(), name


def test_a_rerun_with_other_channels_is_not_complete(seq_dir, tmp_path):
    d = break_copy(seq_dir, tmp_path)
    assert render(d).rendered == 0                             # the same channels: complete
    with pytest.raises(EndosimError, match=r"different config \(channels\)"):
        render(d, channels=("normals",))
    with pytest.raises(EndosimError, match=r"different config \(channels\)"):
        render(d, channels=())
    assert render(d, channels=("normals",), overwrite=True).rendered == N
    assert validate(d)["channels"] == ["normals"] and not (d / "flow").exists()


def digests(folder: Path) -> dict:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def test_an_interrupted_channel_pass_resumes_to_the_same_bytes(seq_dir, tmp_path, monkeypatch):
    out = tmp_path / "resumed"
    real, calls = fmt.write_flow, []

    def interrupted(seq, i, flow):
        calls.append(i)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(seq, i, flow)

    monkeypatch.setattr(fmt, "write_flow", interrupted)
    with pytest.raises(KeyboardInterrupt):
        render(out)
    monkeypatch.undo()
    assert fmt.is_incomplete(out) and len(list((out / "flow").iterdir())) == 2
    (out / "normals" / "000003.npy").unlink()                 # and a frame lacking its normals
    assert render(out).rendered == 1
    assert digests(out) == digests(seq_dir) | {"meta.json": digests(out)["meta.json"]}
    meta, ref = fmt.read_meta(out), fmt.read_meta(seq_dir)
    assert {k: v for k, v in meta.items() if k != "source"} == {k: v for k, v in ref.items() if k != "source"}


@pytest.mark.parametrize("value, bad", [("normals,bogus", "unknown channel 'bogus'"),
                                        ("flow,,occlusion", "an empty name"),
                                        ("Normals", "unknown channel 'Normals'")])
def test_bad_channels_are_one_line_errors_before_any_file(tmp_path, capsys, value, bad):
    out = tmp_path / "out"
    code = cli.main(["render", "--n", "2", "--size", "48x40", "--out", str(out), "--channels", value, "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1 and len(err) == 1
    assert err[0].startswith("endosim: error: --channels") and bad in err[0], err
    assert not out.exists()


def test_channels_parse_into_format_order():
    from cli.render import parse_channels
    assert parse_channels("occlusion, normals") == ("normals", "occlusion")
    assert parse_channels("") == ()


SCALAR_CAST = """
import sys, numpy as np, trimesh
from sim import camera, render
sphere = trimesh.creation.icosphere(subdivisions=2, radius=20.0)
K = camera.intrinsics(16, 12, 70)
pose = np.eye(4)
pose[:3, 3] = [3.0, -2.0, -60.0]     # outside, looking at the sphere along +z
out = {}
for two_sided, P in ((False, pose), (True, np.eye(4))):   # and from inside: back faces count
    r = render.Renderer.depth_only(sphere.vertices, sphere.faces, K, 16, 12, two_sided=two_sided)
    out[f"depth{int(two_sided)}"], out[f"normals{int(two_sided)}"] = (a[0] for a in r.depths(P[None], normals=True))
out["variant"] = np.array(render.variant())
np.savez(sys.argv[1], **out)
"""


def test_normals_of_the_scalar_variant_are_the_vectorised_ones(tmp_path):
    """scalar_rgb casts ray by ray in Python (no drjit kernel); its normals and depth must be
    those of the vectorised variant, outside a sphere (front faces) and inside it (two-sided)."""
    import os
    import subprocess
    import sys
    results = {}
    for variant in ("scalar_rgb", None):
        env = {k: v for k, v in os.environ.items() if k != "ENDOSIM_VARIANT"}
        if variant:
            env["ENDOSIM_VARIANT"] = variant
        path = tmp_path / f"{variant}.npz"
        out = subprocess.run([sys.executable, "-c", SCALAR_CAST, str(path)], capture_output=True, text=True,
                             env=env, timeout=300)
        assert out.returncode == 0, out.stderr
        results[variant] = np.load(path)
    scalar, vectorised = results["scalar_rgb"], results[None]
    assert str(scalar["variant"]) == "scalar_rgb" and str(vectorised["variant"]) != "scalar_rgb"
    for k in ("0", "1"):
        hit = vectorised["depth" + k] > 0
        assert hit.mean() > (0.2 if k == "0" else 0.99)
        np.testing.assert_allclose(scalar["depth" + k], vectorised["depth" + k], rtol=1e-5)
        np.testing.assert_allclose(scalar["normals" + k], vectorised["normals" + k], atol=1e-5)
        assert (vectorised["normals" + k][~hit] == 0).all()
        assert (vectorised["normals" + k][hit][:, 2] < 0).all()    # they face the camera (on +z)


def test_a_randomised_render_and_a_dataset_carry_their_channels(tmp_path, capsys):
    """stomach_random casts depth with a second, bare mesh (its lens): normals come from that
    one; and `endosim dataset --channels` writes them for every subject."""
    out = tmp_path / "random"
    render(out, small_config("stomach_random", 48, 40, spp=2), frames=3)
    assert validate(out)["channels"] == list(ALL)
    code = cli.main(["dataset", "--subjects", "2", "--n", "2", "--size", "48x40", "--spp", "1", "--quiet",
                     "--scene", "stomach_flat", "--out", str(tmp_path / "D"), "--channels", "flow"])
    assert code == 0, capsys.readouterr().err
    for k in (1, 2):
        summary = validate(tmp_path / "D" / f"subject_{k}")
        assert summary["channels"] == ["flow"]
        assert sorted(p.name for p in (tmp_path / "D" / f"subject_{k}" / "flow").iterdir()) == ["000000.npy"]
    capsys.readouterr()
    assert cli.main(["info", str(tmp_path / "D" / "subject_1")]) == 0
    assert "; channels: flow" in capsys.readouterr().out


def test_a_lens_mask_leaves_no_valid_flow_outside_it(tmp_path):
    """Outside the mask depth is 0, so its pixels have no surface and nothing inside may be a
    valid correspondence that lands outside the next frame's mask."""
    render(tmp_path / "masked", config.replace(fast_config(), "camera", mask="round"))
    s = fmt.read_sequence(tmp_path / "masked")
    mask = s.image_mask
    assert mask is not None and 0.3 < mask.mean() < 0.9
    for i in range(len(s) - 1):
        codes, flow = s.occlusion(i), s.flow(i)
        assert (codes[~mask] == fmt.OCC_NO_SURFACE).all()
        v, u = np.nonzero(codes == fmt.OCC_VALID)
        assert len(u) > 0.3 * mask.sum()
        tu = np.clip(np.rint(u + flow[v, u, 0]).astype(int), 0, s.width - 1)
        tv = np.clip(np.rint(v + flow[v, u, 1]).astype(int), 0, s.height - 1)
        assert mask[tv, tu].all()
