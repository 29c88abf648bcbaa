"""Public-dataset adapters (real/c3vd.py, real/simcol3d.py) on small FAKE datasets.

Each fake is written the way the dataset writes its files (uint16 TIFF, 16-bit PNG, the pose
text formats) from a geometry the test knows; the conversion must give that geometry back in
the sequence format's conventions (mm, OpenCV camera axes, camera-to-world, pixel centres at
integers). The fakes' geometry is computed here by another route than the adapters': C3VD depth
by back-projecting pixels (the adapter projects forwards), Unity poses by building Unity's camera
basis vectors from the right-handed truth (the adapter applies a matrix formula). Not
independent: both C3VD routes read the stretch matrix the same way (see omni_rays).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from PIL import Image
from scipy.spatial.transform import Rotation

import cli
from endosim import EndosimError, format as fmt
from endosim.consistency import depth_consistency
from endosim.validate import validate
from endosim.writer import write_sequence
from real import simcol3d
from real.c3vd import C3VD_CALIBRATION, OmniCalibration, import_c3vd, read_c3vd_poses
from real.simcol3d import import_simcol3d


def truth_poses(n: int, seed: int = 0) -> np.ndarray:
    """(n, 4, 4) camera-to-world: non-symmetric rotations and translations of tens of mm."""
    rng = np.random.default_rng(seed)
    P = np.tile(np.eye(4), (n, 1, 1))
    P[:, :3, :3] = Rotation.from_rotvec(rng.normal(0, 0.6, (n, 3))).as_matrix()
    P[:, :3, 3] = rng.normal(0, 30, (n, 3))
    return P


# --------------------------------------------------------------------------------------------
# C3VD

S = 1 / 15   # the fake frames are 1350x1080 / 15 = 90x72


def small_calibration() -> OmniCalibration:
    """C3VD's calibration for images scaled by S: pixel offsets scale by S, so the ray
    (u', v', f'(rho')) must stay parallel to (u, v, f(rho)): f'(rho') = S f(rho' / S), i.e.
    a0' = S a0, a2' = a2 / S, a3' = a3 / S^2, a4' = a4 / S^3; centres follow c' = S (c + 0.5) - 0.5."""
    c = C3VD_CALIBRATION
    return dataclasses.replace(c, width=90, height=72, cx=S * (c.cx + 0.5) - 0.5, cy=S * (c.cy + 0.5) - 0.5,
                               a0=S * c.a0, a2=c.a2 / S, a3=c.a3 / S**2, a4=c.a4 / S**3)


def omni_rays(cal: OmniCalibration) -> np.ndarray:
    """(H, W, 3) ray of every pixel centre, as C3VD's renderer casts them (Render.cu, pixel2Ray):
    stretch matrix glm::mat2(c, d, e, 1), column-major = [[c, e], [d, 1]].

    This is the same reading of the stretch matrix as the adapter's (OmniCalibration.stretch),
    taken from Render.cu: the test cannot catch a wrong reading of it (the two candidates differ
    by ~0.006 shear); it checks the projection, the inversion and everything after it."""
    u, v = np.meshgrid(np.arange(cal.width, dtype=float), np.arange(cal.height, dtype=float))
    A = np.array([[cal.c, cal.e], [cal.d, 1.0]])
    uvpp = np.stack([u - cal.cx, v - cal.cy], axis=-1) @ np.linalg.inv(A).T
    rho = np.linalg.norm(uvpp, axis=-1)
    z = cal.a0 + cal.a2 * rho**2 + cal.a3 * rho**3 + cal.a4 * rho**4
    return np.concatenate([uvpp, z[..., None]], axis=-1)


PLANE_N, PLANE_C = np.array([0.15, -0.1, 1.0]), 40.0   # camera-frame plane n . X = c (mm)
MARKER = np.array([0.6, 0.45, 1.0]) * PLANE_C / (PLANE_N @ [0.6, 0.45, 1.0])   # a point on it
MARKER_RADIUS_MM = 2.0
HOLE = (slice(30, 34), slice(20, 26))    # source pixels marked "no surface" (0)
CLAMP = (slice(40, 44), slice(60, 66))   # source pixels clamped at 100 mm (65535)


def write_c3vd(folder, n=3, cal=None, poses=None):
    """A fake registered C3VD video: frames of a tilted plane with a red disc, the poses written
    column-major with 16 comma-separated values per line. Returns (poses, true z per source pixel)."""
    cal = cal or small_calibration()
    folder.mkdir(parents=True, exist_ok=True)
    rays = omni_rays(cal)
    t = PLANE_C / (rays @ PLANE_N)
    hits = rays * t[..., None]
    z = hits[..., 2]
    # the widest rays of the model look sideways or back and miss the plane: no surface (0)
    code = np.where((t > 0) & (z > 0), np.clip(np.round(z / 100.0 * 65535), 1, 65535), 0).astype(np.uint16)
    code[HOLE] = 0
    code[CLAMP] = 65535
    rgb = np.full((cal.height, cal.width, 3), 90, np.uint8)
    rgb[np.linalg.norm(hits - MARKER, axis=-1) < MARKER_RADIUS_MM] = (255, 0, 0)
    for i in range(n):
        Image.fromarray(rgb).save(folder / f"{i:04d}_color.png")
        Image.fromarray(code).save(folder / f"{i:04d}_depth.tiff")   # PIL mode I;16: uint16 TIFF
        Image.fromarray(code[:, :, None].repeat(3, 2).astype(np.uint8)).save(folder / f"{i:04d}_occlusion.png")
    poses = truth_poses(n) if poses is None else poses
    # column-major: the 4x4 camera-to-world matrix's columns one after the other
    lines = [",".join(repr(float(x)) for x in P.T.ravel()) for P in poses]
    (folder / "pose.txt").write_text("\n".join(lines) + "\n")
    return poses, z, code


def test_c3vd_pose_line_as_the_dataset_prints_it(tmp_path):
    # A line as C3VD's files print it (6 digits, translation in values 13-15, mm).
    line = ("0.9481,0.31052,-0.068436,0,-0.314613,0.947302,-0.0603197,0,"
            "0.046099,0.0787199,0.99583,0,55.2977,39.3949,-109.741,1")
    (tmp_path / "pose.txt").write_text(line + "\n")
    P = read_c3vd_poses(tmp_path / "pose.txt")[0]
    np.testing.assert_array_equal(P[:3, 3], [55.2977, 39.3949, -109.741])
    np.testing.assert_array_equal(P[3], [0, 0, 0, 1])
    raw = np.array([float(x) for x in line.split(",")]).reshape(4, 4).T[:3, :3]
    assert np.abs(P[:3, :3] - raw).max() < 1e-5               # only the printing's rounding removed
    np.testing.assert_allclose(P[:3, :3] @ P[:3, :3].T, np.eye(3), atol=1e-12)


def test_c3vd_undistorted(tmp_path):
    src, out = tmp_path / "cecum_t1_a", tmp_path / "seq"
    cal = small_calibration()
    poses, _, code = write_c3vd(src, cal=cal)
    import_c3vd(src, out, calibration=cal, progress=False)
    validate(out)
    seq = fmt.read_sequence(out)
    # poses: equal to the truth (this fails if the column-major matrix were not transposed)
    np.testing.assert_allclose(seq.poses, poses, atol=1e-6)
    # K: the model's focal length on the axis, the calibration's centre, OpenCV convention
    K = seq.K
    np.testing.assert_allclose(K, [[cal.a0, 0, cal.cx], [0, cal.a0, cal.cy], [0, 0, 1]], atol=1e-9)
    assert (seq.width, seq.height) == (90, 72)
    # depth: the plane's z through every output pixel centre of the pinhole camera
    u, v = np.meshgrid(np.arange(90.0), np.arange(72.0))
    rays = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    expected = PLANE_C / (rays @ PLANE_N)
    d = seq.depth(0)
    valid = d > 0
    assert valid.mean() > 0.95
    err = np.abs(d - expected)[valid]
    # Nearest source pixel: its centre is at most 0.71 source px from the exact point, so the
    # error is bounded by 0.71 x the steepest depth change per source pixel where the output looks.
    rays_src = omni_rays(cal)
    gy, gx = np.gradient(rays_src[..., 2] * PLANE_C / (rays_src @ PLANE_N))
    seen = ((np.abs(rays_src[..., 0]) < 0.9 * rays_src[..., 2]) & (np.abs(rays_src[..., 1]) < 0.75 * rays_src[..., 2]))
    bound = 0.71 * np.hypot(gx, gy)[seen].max() + 100 / 65535
    assert np.median(err) < 0.05 and err.max() < bound, (np.median(err), err.max(), bound)
    # nearest, never interpolated: every depth is one of the source's
    source_values = (code.astype(np.float64) * (100 / 65535)).astype(np.float32)
    assert np.isin(d[valid], source_values).all()
    # copying the distorted frame unresampled would be far off at the periphery
    assert np.abs(source_values - expected)[code > 0].max() > 1.0
    # the red disc: red stays red (RGB order) and lands where K projects the marker
    rgb = seq.rgb(0)
    redness = np.clip(rgb[..., 0].astype(float) - rgb[..., 1], 0, None)
    assert redness.max() > 150
    centroid = np.array([(redness * u).sum(), (redness * v).sum()]) / redness.sum()
    want = (K @ MARKER)[:2] / MARKER[2]
    assert np.linalg.norm(centroid - want) < 0.5, (centroid, want)
    # where the source marked no surface (0) or clamped (65535), depth is 0 (invalid): look at
    # the pinhole pixel of the middle of each block
    for block in (HOLE, CLAMP):
        r = rays_src[(block[0].start + block[0].stop) // 2, (block[1].start + block[1].stop) // 2]
        pu, pv = np.rint((K @ r)[:2] / r[2]).astype(int)
        assert d[pv, pu] == 0 and (d[pv - 1:pv + 2, pu - 1:pu + 2] == 0).sum() >= 4
    meta = seq.meta
    assert meta["source"]["dataset"].startswith("C3VD")
    assert "omnidirectional" in meta["source"]["intrinsics"]["origin"]
    assert meta["light"]["mode"] == "endoscope"


def test_c3vd_user_intrinsics_copy_and_resize(tmp_path):
    src = tmp_path / "src"
    poses, _, code = write_c3vd(src, n=2)
    given = (50.0, 51.0, 44.2, 35.7)
    out = import_c3vd(src, tmp_path / "seq", intrinsics=given, progress=False)
    validate(out)
    seq = fmt.read_sequence(out)
    np.testing.assert_allclose(seq.K, [[50, 0, 44.2], [0, 51, 35.7], [0, 0, 1]])
    d = seq.depth(1)
    want = (code.astype(np.float64) * (100 / 65535)).astype(np.float32)
    want[(code == 0) | (code == 65535)] = 0
    np.testing.assert_array_equal(d, want)               # mm = v / 65535 * 100, exactly
    assert (d[HOLE] == 0).all() and (d[CLAMP] == 0).all()
    src_rgb = np.asarray(Image.open(src / "0001_color.png"))
    np.testing.assert_array_equal(seq.rgb(1), src_rgb)
    assert seq.meta["source"]["intrinsics"]["origin"] == "user"

    small = import_c3vd(src, tmp_path / "small", intrinsics=given, size=(45, 36), progress=False)
    validate(small)
    s2 = fmt.read_sequence(small)
    # pixel-centre rule: cx' = s (cx + 0.5) - 0.5 with s = 1/2
    np.testing.assert_allclose(s2.K, [[25, 0, (44.2 + 0.5) / 2 - 0.5], [0, 25.5, (35.7 + 0.5) / 2 - 0.5], [0, 0, 1]])
    # depth by nearest: output (x, y) holds the source pixel containing its centre, (2x + 1, 2y + 1)
    np.testing.assert_array_equal(s2.depth(0), want[1::2, 1::2])


def test_c3vd_default_calibration_refuses_other_sizes(tmp_path):
    src = tmp_path / "src"
    write_c3vd(src, n=1)
    with pytest.raises(EndosimError, match=r"0000_color\.png: expected size 1350x1080"):
        import_c3vd(src, tmp_path / "seq", progress=False)


@pytest.mark.parametrize("damage, where", [
    ("no_pose", r"pose\.txt: missing"),
    ("short_line", r"pose\.txt: line 2: expected 16 values, got 15"),
    ("row_major", r"pose\.txt: line 1: values 4, 8, 12 must be 0"),
    ("gap", r"0001_color\.png: missing frame"),
    ("no_depth", r"0002_depth\.tiff: missing"),
    ("depth_8bit", r"0001_depth\.tiff: expected a single-channel 16-bit"),
    ("depth_size", r"0002_depth\.tiff: expected size 90x72"),
    ("pose_count", r"pose\.txt: has 2 poses but the folder has 3 frames"),
])
def test_c3vd_bad_input_names_the_file(tmp_path, damage, where):
    src = tmp_path / "src"
    poses, _, code = write_c3vd(src, n=3)
    pose_txt = src / "pose.txt"
    lines = pose_txt.read_text().splitlines()
    if damage == "no_pose":
        pose_txt.unlink()
    elif damage == "short_line":
        lines[1] = lines[1].rsplit(",", 1)[0]
        pose_txt.write_text("\n".join(lines))
    elif damage == "row_major":
        lines[0] = ",".join(repr(float(x)) for x in poses[0].ravel())
        pose_txt.write_text("\n".join(lines))
    elif damage == "gap":
        (src / "0001_color.png").unlink()
    elif damage == "no_depth":
        (src / "0002_depth.tiff").unlink()
    elif damage == "depth_8bit":
        Image.fromarray((code // 256).astype(np.uint8)).save(src / "0001_depth.tiff")
    elif damage == "depth_size":
        Image.fromarray(code[:-2]).save(src / "0002_depth.tiff")
    elif damage == "pose_count":
        pose_txt.write_text("\n".join(lines[:2]))
    with pytest.raises(EndosimError, match=where):
        import_c3vd(src, tmp_path / "seq", intrinsics=(50, 50, 44.5, 35.5), progress=False)


def test_c3vd_failure_midway_leaves_a_folder_readers_refuse(tmp_path):
    src, out = tmp_path / "src", tmp_path / "seq"
    _, _, code = write_c3vd(src, n=3)
    Image.fromarray(code[:-2]).save(src / "0002_depth.tiff")
    with pytest.raises(EndosimError, match="0002_depth"):
        import_c3vd(src, out, intrinsics=(50, 50, 44.5, 35.5), progress=False)
    assert fmt.is_incomplete(out) and fmt.rgb_path(out, 1).exists()
    with pytest.raises(fmt.FormatError, match="incomplete"):
        validate(out)
    Image.fromarray(code).save(src / "0002_depth.tiff")   # fixed: the same command now completes
    import_c3vd(src, out, intrinsics=(50, 50, 44.5, 35.5), progress=False)
    assert validate(out)["frames"] == 3
    import_c3vd(src, out, intrinsics=(50, 50, 44.5, 35.5), progress=False)   # again: its own, redone
    assert validate(out)["frames"] == 3
    with pytest.raises(EndosimError, match="--overwrite"):  # another import's sequence is not replaced silently
        import_c3vd(src, out, intrinsics=(51, 50, 44.5, 35.5), progress=False)
    import_c3vd(src, out, intrinsics=(51, 50, 44.5, 35.5), overwrite=True, progress=False)


def test_c3vd_all_zero_depth_is_refused(tmp_path):
    """Depth that is 0 (no surface) in every frame is no ground truth: the import fails, and
    the folder it leaves is one readers refuse (issue 27, finding 13)."""
    src, out = tmp_path / "src", tmp_path / "seq"
    _, _, code = write_c3vd(src, n=2)
    for i in range(2):
        Image.fromarray(np.zeros_like(code)).save(src / f"{i:04d}_depth.tiff")
    with pytest.raises(EndosimError, match=r"src: every depth map is 0 \(no valid depth in any of the 2 frames\)"):
        import_c3vd(src, out, intrinsics=(50, 50, 44.5, 35.5), progress=False)
    with pytest.raises(fmt.FormatError, match="incomplete"):
        validate(out)


def test_cli_import_c3vd_then_info(tmp_path, capsys):
    src, out = tmp_path / "src", tmp_path / "seq"
    write_c3vd(src, n=2)
    assert cli.main(["import", "c3vd", str(src), "--out", str(out), "--intrinsics", "50,50,44.5,35.5",
                     "--quiet"]) == 0
    assert "wrote 2 frames 90x72" in capsys.readouterr().out
    assert cli.main(["info", str(out)]) == 0
    assert f"{out}: valid" in capsys.readouterr().out
    # bad input: one line naming the file, exit code 1
    (src / "pose.txt").unlink()
    assert cli.main(["import", "c3vd", str(src), "--out", str(tmp_path / "b"), "--quiet",
                     "--intrinsics", "50,50,44.5,35.5"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("endosim: error:") and "pose.txt: missing" in err[0]


# --------------------------------------------------------------------------------------------
# SimCol3D

FLIP_Y = np.diag([1.0, -1.0, 1.0])   # mirrors the right-handed world into Unity's (y up, left-handed)


def unity_from_truth(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unity's transform of a camera whose OpenCV camera-to-world pose (right-handed world) is P.

    Unity's world is the truth's mirrored in y. The camera's Unity basis in that world: right =
    OpenCV x, up = minus OpenCV y (OpenCV's y points down), forward = OpenCV z, each mirrored.
    transform.rotation is the matrix with those columns; position is the mirrored centre, in cm.
    """
    R, t = P[:3, :3], P[:3, 3]
    right, up, forward = FLIP_Y @ R[:, 0], FLIP_Y @ -R[:, 1], FLIP_Y @ R[:, 2]
    R_unity = np.stack([right, up, forward], axis=1)
    assert np.linalg.det(R_unity) > 0          # a rotation, as a Unity quaternion must be
    return FLIP_Y @ t / 10.0, Rotation.from_matrix(R_unity).as_quat()   # cm; x y z w


def write_simcol(root, n=3, W=48, scene="S1"):
    root.mkdir(parents=True, exist_ok=True)
    frames = root / f"Frames_{scene}"
    frames.mkdir()
    # cam.txt in SimCol3D's layout (one line "fx 0 fy 0 cx cy 0 0 1", no newline), scaled to W:
    # fx = (W/2) * 23/24, cx = cy = W/2
    f, c = W / 2 * 23 / 24, W / 2
    (root / "cam.txt").write_bytes(f"{f:g} 0 {f:g} 0 {c:g} {c:g} 0 0 1".encode())
    poses = truth_poses(n, seed=1)
    unity = [unity_from_truth(P) for P in poses]
    (root / f"SavedPosition_{scene}.txt").write_text(
        "".join(" ".join(repr(float(x)) for x in p) + "\n" for p, _ in unity))
    (root / f"SavedRotationQuaternion_{scene}.txt").write_text(
        "".join(" ".join(repr(float(x)) for x in q) + "\n" for _, q in unity))
    yy, xx = np.mgrid[0:W, 0:W]
    depth_mm = 30.0 + 1.5 * xx + 0.7 * yy                      # 30-130 mm
    code = np.round(depth_mm / 200.0 * 65280).astype(np.uint16)
    rgba = np.zeros((W, W, 4), np.uint8)
    rgba[..., :3], rgba[..., 3] = 60, 255
    rgba[7, 5] = (255, 0, 0, 255)
    for i in range(n):
        Image.fromarray(rgba, "RGBA").save(frames / f"FrameBuffer_{i:04d}.png")
        Image.fromarray(code).save(frames / f"Depth_{i:04d}.png")   # mode I;16: a 16-bit PNG
    return frames, poses, unity, depth_mm


def test_simcol3d_poses_depth_rgb_K(tmp_path):
    frames, poses, unity, depth_mm = write_simcol(tmp_path / "SyntheticColon_I")
    out = import_simcol3d(frames, tmp_path / "seq", progress=False)
    validate(out)
    seq = fmt.read_sequence(out)
    np.testing.assert_allclose(seq.poses, poses, atol=1e-6)
    # cam.txt's centre W/2 = 24 (from the image corner) is (W - 1)/2 = 23.5 in OpenCV pixels
    np.testing.assert_allclose(seq.K, [[23, 0, 23.5], [0, 23, 23.5], [0, 0, 1]])
    d = seq.depth(2)
    assert np.abs(d - depth_mm).max() <= 200 / 65280 / 2 + 1e-5   # within half a quantisation step
    rgb = seq.rgb(0)
    assert rgb[7, 5].tolist() == [255, 0, 0] and rgb[0, 0].tolist() == [60, 60, 60]
    meta = seq.meta
    assert meta["light"] == {"mode": "unknown", "description": meta["light"]["description"]}
    assert any("diag(1, -1, 1, 1)" in c for c in meta["source"]["conversions"])
    # the anatomy folder works too, and 'centre' takes cam.txt as OpenCV pixels
    out2 = import_simcol3d(tmp_path / "SyntheticColon_I", tmp_path / "seq2", cam_pixels="centre", progress=False)
    np.testing.assert_allclose(fmt.read_sequence(out2).K[:2, 2], [24, 24])


def test_simcol3d_handedness_right_is_right_and_up_is_up(tmp_path):
    """A point right of and in front of the Unity camera (its local +x, +z) must land right of
    the image centre with positive depth; one above it (Unity +y) above the centre. Fails for a
    missing or wrong flip (e.g. flipping z, or only the camera, or only the world)."""
    frames, poses, unity, _ = write_simcol(tmp_path / "col", n=2)
    seq = fmt.read_sequence(import_simcol3d(frames, tmp_path / "seq", progress=False))
    for i, (pos_cm, q) in enumerate(unity):
        R_u = Rotation.from_quat(q).as_matrix()
        for local, check in (([2.0, 0.0, 5.0], "right"), ([0.0, 2.0, 5.0], "up")):
            world_unity_cm = pos_cm + R_u @ local            # Unity: world = R local + position
            world_mm = FLIP_Y @ world_unity_cm * 10.0        # the right-handed world the truth lives in
            X = np.linalg.inv(seq.poses[i]) @ np.append(world_mm, 1.0)
            assert X[2] > 0                                  # in front: positive depth
            u, v = (seq.K @ X[:3])[:2] / X[2]
            if check == "right":
                assert u > seq.K[0, 2] + 5 and abs(v - seq.K[1, 2]) < 1e-6
            else:
                assert v < seq.K[1, 2] - 5 and abs(u - seq.K[0, 2]) < 1e-6


def test_simcol3d_resize(tmp_path):
    frames, _, _, depth_mm = write_simcol(tmp_path / "col", n=1, W=48)
    seq = fmt.read_sequence(import_simcol3d(frames, tmp_path / "seq", size=(24, 24), progress=False))
    np.testing.assert_allclose(seq.K, [[11.5, 0, 11.5], [0, 11.5, 11.5], [0, 0, 1]])   # 0.5 (23.5 + 0.5) - 0.5
    code = np.round(depth_mm / 200.0 * 65280).astype(np.uint16)
    np.testing.assert_array_equal(seq.depth(0), (code * (200 / 65280)).astype(np.float32)[1::2, 1::2])


@pytest.mark.parametrize("damage, where", [
    ("no_cam", r"cam\.txt: missing"),
    ("positions_short", r"SavedPosition_S1\.txt: has 2 lines but .* has 3 frames"),
    ("quat_values", r"SavedRotationQuaternion_S1\.txt: line 2: expected 4 values, got 3"),
    ("quat_norm", r"SavedRotationQuaternion_S1\.txt: line 3: quaternion norm"),
    ("gap", r"FrameBuffer_0001\.png: missing frame"),
    ("depth_8bit", r"Depth_0001\.png: expected a single-channel 16-bit"),
    ("rgb_gray", r"FrameBuffer_0002\.png: expected an 8-bit RGB or RGBA image"),
])
def test_simcol3d_bad_input_names_the_file(tmp_path, damage, where):
    root = tmp_path / "col"
    frames, *_ = write_simcol(root, n=3)
    pos, rot = root / "SavedPosition_S1.txt", root / "SavedRotationQuaternion_S1.txt"
    if damage == "no_cam":
        (root / "cam.txt").unlink()
    elif damage == "positions_short":
        pos.write_text("".join(pos.read_text().splitlines(keepends=True)[:2]))
    elif damage == "quat_values":
        lines = rot.read_text().splitlines()
        lines[1] = lines[1].rsplit(" ", 1)[0]
        rot.write_text("\n".join(lines))
    elif damage == "quat_norm":
        lines = rot.read_text().splitlines()
        lines[2] = " ".join(str(2 * float(x)) for x in lines[2].split())
        rot.write_text("\n".join(lines))
    elif damage == "gap":
        (frames / "FrameBuffer_0001.png").unlink()
    elif damage == "depth_8bit":
        Image.fromarray(np.zeros((48, 48), np.uint8)).save(frames / "Depth_0001.png")
    elif damage == "rgb_gray":
        Image.fromarray(np.zeros((48, 48), np.uint8)).save(frames / "FrameBuffer_0002.png")
    with pytest.raises(EndosimError, match=where):
        import_simcol3d(frames, tmp_path / "seq", progress=False)


def test_cli_import_simcol3d_then_info(tmp_path, capsys):
    frames, *_ = write_simcol(tmp_path / "col", n=2)
    out = tmp_path / "seq"
    assert cli.main(["import", "simcol3d", str(frames), "--out", str(out), "--quiet"]) == 0
    capsys.readouterr()
    assert cli.main(["info", str(out)]) == 0
    assert f"{out}: valid" in capsys.readouterr().out


def test_c3vd_undistorted_and_downscaled_colour_is_area_averaged(tmp_path):
    """--size after undistortion: undistort at the source resolution, then area-average. A
    one-pixel checkerboard (mean 127.5) must come out a flat grey; point-sampling it bilinearly
    at the output resolution (as before) aliases into blobs of black and white."""
    src = tmp_path / "src"
    cal = small_calibration()
    write_c3vd(src, n=1, cal=cal)
    v, u = np.mgrid[0:cal.height, 0:cal.width]
    checker = np.where((u + v) % 2 == 0, 255, 0).astype(np.uint8)
    Image.fromarray(np.repeat(checker[..., None], 3, axis=2)).save(src / "0000_color.png")
    seq = fmt.read_sequence(import_c3vd(src, tmp_path / "seq", calibration=cal, size=(45, 36), progress=False))
    grey = seq.rgb(0)[..., 0].astype(float)
    inner = np.zeros_like(grey, bool)
    inner[3:-3, 3:-3] = True
    inner &= seq.depth(0) > 0
    assert inner.mean() > 0.5
    assert abs(grey[inner].mean() - 127.5) < 10 and grey[inner].std() < 20, (grey[inner].mean(), grey[inner].std())
    assert any("then resized to 45x36: colour area-averaged" in c for c in seq.meta["source"]["conversions"])


def test_simcol3d_top_depth_code_is_kept_valid_and_recorded(tmp_path):
    """65535 (200.8 mm) is not documented as saturated by SimCol3D's code (its evaluation scores
    every ground-truth pixel): it stays a depth, and meta.json says so."""
    frames, *_ = write_simcol(tmp_path / "col", n=1)
    code = np.asarray(Image.open(frames / "Depth_0000.png")).copy()
    code[:2, :3] = 65535
    Image.fromarray(code).save(frames / "Depth_0000.png")
    seq = fmt.read_sequence(import_simcol3d(frames, tmp_path / "seq", progress=False))
    np.testing.assert_allclose(seq.depth(0)[:2, :3], 65535 * 200 / 65280, rtol=1e-6)
    assert any("65535" in c and "valid" in c for c in seq.meta["source"]["conversions"])


# --------------------------------------------------------------------------------------------
# SimCol3D as its real files are (issue 12)

# SyntheticColon_I's cam.txt, byte for byte: one line of 41 bytes, no trailing newline.
REAL_CAM_TXT = b"227.60416 0 227.60416 0 237.5 237.5 0 0 1"
# What this importer used to make of it (row by row, centre shifted by -0.5): fx 227.604,
# fy 237.5, cx 227.10, cy 237.0.
FORMER_K = np.array([[227.60416, 0, 227.10416], [0, 237.5, 237.0], [0, 0, 1]])


def test_real_cam_txt_line_is_read_as_fx_fy_cx_cy_pairs(tmp_path):
    assert len(REAL_CAM_TXT) == 41 and not REAL_CAM_TXT.endswith(b"\n")
    path = tmp_path / "cam.txt"
    path.write_bytes(REAL_CAM_TXT)
    K, layout = simcol3d.read_cam(path, "corner", (475, 475))
    assert layout == simcol3d.SIMCOL_PAIRS
    # fx = fy = value 1 = value 3; cx = cy = 237.5 from the corner = (475 - 1) / 2 in OpenCV pixels
    np.testing.assert_array_equal(K, [[227.60416, 0, 237.0], [0, 227.60416, 237.0], [0, 0, 1]])
    K, _ = simcol3d.read_cam(path, "centre", (475, 475))
    np.testing.assert_array_equal(K[:2, 2], [237.5, 237.5])


def test_row_major_cam_txt_stays_readable(tmp_path):
    path = tmp_path / "cam.txt"
    path.write_text("230 0 240\n0 231 236\n0 0 1\n")
    K, layout = simcol3d.read_cam(path, "corner", (475, 475))
    assert layout == simcol3d.ROW_MAJOR
    np.testing.assert_array_equal(K, [[230, 0, 239.5], [0, 231, 235.5], [0, 0, 1]])


@pytest.mark.parametrize("text, where", [
    ("100 0 237.5 0 300 237.5 0 0 1", r"cam\.txt: read as row-major, fx = 100 and fy = 300 are not a camera"),
    ("227 0 227 0 600 600 0 0 1",
     r"cam\.txt: read as simcol-pairs, the principal point \(599\.5, 599\.5\).* outside the 475x475"),
    ("227 0 237.5 0 227 -3 0 0 1", r"cam\.txt: read as row-major, the principal point \(237, -3\.5\)"),
    ("1 2 3 4 5 6 7 8 9", r"cam\.txt: neither SimCol3D's"),
    ("227 0 227 0 237.5 237.5 0 0", r"cam\.txt: expected 9 numbers, got 8"),
    ("227 0 227 0 237.5 x 0 0 1", r"cam\.txt: not a number"),
])
def test_cam_txt_that_is_no_camera_is_refused_in_one_line(tmp_path, text, where):
    path = tmp_path / "cam.txt"
    path.write_text(text)
    with pytest.raises(EndosimError, match=where) as e:
        simcol3d.read_cam(path, "corner", (475, 475))
    assert "\n" not in str(e.value)


def test_bad_cam_txt_is_refused_before_any_output(tmp_path):
    frames, *_ = write_simcol(tmp_path / "col", n=2)
    (tmp_path / "col" / "cam.txt").write_text("227 0 227 0 600 600 0 0 1")
    with pytest.raises(EndosimError, match="principal point"):
        import_simcol3d(frames, tmp_path / "seq", progress=False)
    assert not (tmp_path / "seq").exists()


def test_depth_codes_are_multiples_of_256_up_to_65280(tmp_path):
    """The real Depth_NNNN.png hold 8-bit values times 256: code k * 256 is k * 200 / 255 mm, 65280
    exactly 200 mm (eval_synthetic_depth.py: v / 255 / 256 is 1.0 at 20 cm)."""
    frames, *_ = write_simcol(tmp_path / "col", n=1)
    k = (np.arange(48 * 48) % 256).reshape(48, 48).astype(np.uint16)
    Image.fromarray(k * 256).save(frames / "Depth_0000.png")
    assert np.asarray(Image.open(frames / "Depth_0000.png")).max() == 65280
    d = fmt.read_sequence(import_simcol3d(frames, tmp_path / "seq", progress=False)).depth(0)
    np.testing.assert_allclose(d, k * (200.0 / 255.0), rtol=1e-6, atol=0)
    assert d.max() == np.float32(200.0) and d[k == 0].max() == 0
    steps = np.unique(np.diff(np.unique(d)))
    np.testing.assert_allclose(steps, 200 / 255, rtol=1e-4)       # 0.78 mm steps


def test_quaternion_sign_flips_do_not_change_the_poses(tmp_path):
    """Consecutive quaternions in the real files can flip sign; q and -q are one rotation and the
    importer converts each line on its own, so flipping every other line changes nothing."""
    frames, poses, *_ = write_simcol(tmp_path / "col", n=4)
    rot = tmp_path / "col" / "SavedRotationQuaternion_S1.txt"
    plain = fmt.read_sequence(import_simcol3d(frames, tmp_path / "a", progress=False)).poses
    lines = rot.read_text().splitlines()
    flipped = [" ".join(repr(-float(x)) for x in line.split()) if i % 2 else line for i, line in enumerate(lines)]
    assert flipped != lines
    rot.write_text("\n".join(flipped) + "\n")
    q = np.loadtxt(rot)
    assert (np.sum(q[1:] * q[:-1], axis=1) < 0).all()   # neighbours now on opposite hemispheres
    again = fmt.read_sequence(import_simcol3d(frames, tmp_path / "b", progress=False)).poses
    np.testing.assert_allclose(again, plain, atol=1e-12)
    np.testing.assert_allclose(again, poses, atol=1e-6)


def test_values_printed_with_capital_e_exponents_parse(tmp_path):
    frames, poses, unity, _ = write_simcol(tmp_path / "col", n=2)
    pos, rot = tmp_path / "col" / "SavedPosition_S1.txt", tmp_path / "col" / "SavedRotationQuaternion_S1.txt"
    pos.write_text("".join(" ".join(f"{x:.6E}" for x in p) + "\n" for p, _ in unity))
    rot.write_text("".join(" ".join(f"{x:.6E}" for x in q) + "\n" for _, q in unity))
    assert "E-0" in rot.read_text() or "E+0" in rot.read_text()
    (tmp_path / "col" / "one.txt").write_text("1.905216E-05 0 0\n")
    from real.adapters import read_number_rows
    assert read_number_rows(tmp_path / "col" / "one.txt", 3)[0, 0] == 1.905216e-05
    seq = fmt.read_sequence(import_simcol3d(frames, tmp_path / "seq", progress=False))
    np.testing.assert_allclose(seq.poses, poses, atol=1e-4)


# --- depth consistency: frames rendered with SimCol3D's camera, written in its layout

SIMCOL_W = 475
SIMCOL_FOV_DEG = float(np.degrees(2 * np.arctan(237.5 / 227.60416)))   # f = 237.5 / tan(fov / 2)


def write_simcol_layout(root, seq, scene="S1"):
    """Write a rendered sequence the way SimCol3D stores one: the real cam.txt line, Unity positions
    (cm) and x y z w quaternions, RGBA frames and depth codes that are multiples of 256 (k * 256,
    k = round(mm / 200 * 255), as the real files)."""
    frames = root / f"Frames_{scene}"
    frames.mkdir(parents=True)
    (root / "cam.txt").write_bytes(REAL_CAM_TXT)
    unity = [unity_from_truth(P) for P in seq.poses]
    (root / f"SavedPosition_{scene}.txt").write_text("".join(" ".join(f"{x:.7g}" for x in p) + "\n" for p, _ in unity))
    (root / f"SavedRotationQuaternion_{scene}.txt").write_text(
        "".join(" ".join(f"{x:.7g}" for x in q) + "\n" for _, q in unity))
    for i in range(len(seq)):
        rgba = np.concatenate([seq.rgb(i), np.full((seq.height, seq.width, 1), 255, np.uint8)], axis=2)
        Image.fromarray(rgba, "RGBA").save(frames / f"FrameBuffer_{i:04d}.png")
        k = np.clip(np.round(seq.depth(i) / 200.0 * 255), 0, 255).astype(np.uint16)
        Image.fromarray(k * 256).save(frames / f"Depth_{i:04d}.png")
    return frames


@pytest.fixture(scope="module")
def simcol_like(tmp_path_factory):
    """10 frames rendered at 475 x 475 with SimCol3D's camera (f = 227.60416, centred), stored in
    SimCol3D's layout and imported back."""
    from conftest import small_config
    from endosim import config
    from sim.generate import generate_sequence
    base = tmp_path_factory.mktemp("simcol_like")
    cfg = small_config("stomach_flat", SIMCOL_W, SIMCOL_W, spp=1)
    cfg = config.replace(cfg, "camera", fov_deg=SIMCOL_FOV_DEG)
    # more motion between frames, more parallax: 4 fps, a steady 20 mm/s without pauses
    cfg = config.replace(cfg, "trajectory", fps=4.0, speed_mm_s=(20.0, 20.0), pause=0.0)
    rendered = fmt.read_sequence(generate_sequence(cfg, 2, base / "rendered", 10, progress=False).path)
    frames = write_simcol_layout(base / "SyntheticColon_I", rendered)
    return rendered, fmt.read_sequence(import_simcol3d(frames, base / "imported", progress=False))


def test_simcol_like_fixture_has_the_real_camera(simcol_like):
    rendered, seq = simcol_like
    np.testing.assert_allclose(rendered.K, [[227.60416, 0, 237], [0, 227.60416, 237], [0, 0, 1]], atol=1e-9)
    np.testing.assert_allclose(seq.K, rendered.K, atol=1e-9)    # the fixed reading gives the render's K back
    np.testing.assert_allclose(seq.poses, rendered.poses, atol=1e-4)


def test_depth_consistency_prefers_the_fixed_cam_txt_reading(simcol_like):
    """Frame 0 against frames 9, 6, 3 as for the real SyntheticColon_I: the fixed reading agrees
    with the frames to the depth codes' quantisation (0.78 mm steps), the former one clearly not."""
    rendered, seq = simcol_like
    pairs = [(0, 9), (0, 6), (0, 3)]
    exact = depth_consistency(rendered, pairs)                     # float depth, the render's K
    fixed = depth_consistency(seq, pairs)
    former = depth_consistency(seq, pairs, K=FORMER_K)
    loader = depth_consistency(seq, pairs, K=[[227.60416, 0, 227.60416], [0, 237.5, 237.5], [0, 0, 1]])
    assert exact < 0.01, exact
    assert fixed < 0.35, fixed                                      # quantisation: 0.78 mm steps
    # measured: fixed 0.30, former 0.53, loader 0.50 (the real SyntheticColon_I: 0.32, 0.51, 0.50)
    assert former > 1.5 * fixed and loader > 1.5 * fixed, (fixed, former, loader)


def test_depth_consistency_is_zero_for_a_flat_wall_and_grows_with_a_wrong_focal_length(tmp_path):
    """Without rendering: two views of a plane z = 50 mm, the second moved 5 mm sideways."""
    K = np.array([[60.0, 0, 31.5], [0, 60.0, 23.5], [0, 0, 1]])
    P1 = np.eye(4)
    P1[0, 3] = 5.0
    depth = np.full((48, 64), 50.0, np.float32)
    meta = fmt.make_meta(frames=2, width=64, height=48, K=K, fps=10.0, light={}, source={})
    rgb = np.zeros((48, 64, 3), np.uint8)
    write_sequence(tmp_path / "s", rgbs=[rgb, rgb], depths=[depth, depth], timestamps=np.array([0, 0.1]),
                   poses=np.stack([np.eye(4), P1]), meta=meta)
    assert depth_consistency(tmp_path / "s", [(0, 1)]) < 1e-4
    # a tilted wall: a wrong focal length bends it
    v, u = np.mgrid[0:48, 0:64]
    X = (u - 31.5) / 60.0
    tilted = (50.0 / (1 + 0.5 * X)).astype(np.float32)                # plane z = 50 - 0.5 x
    tilted_b = np.empty_like(tilted)
    # frame b sees the plane z + 0.5 x = 50 in world coordinates, camera shifted by +5 in x:
    # in camera b, x_w = x_b + 5, so z + 0.5 x_b = 47.5
    tilted_b[:] = 47.5 / (1 + 0.5 * X)
    write_sequence(tmp_path / "t", rgbs=[rgb, rgb], depths=[tilted, tilted_b.astype(np.float32)],
                   timestamps=np.array([0, 0.1]), poses=np.stack([np.eye(4), P1]), meta=meta)
    good = depth_consistency(tmp_path / "t", [(0, 1)])
    bad = depth_consistency(tmp_path / "t", [(0, 1)], K=[[45.0, 0, 31.5], [0, 45.0, 23.5], [0, 0, 1]])
    assert good < 1e-3 and bad > 0.1, (good, bad)


def test_c3vd_centre_is_the_loaders_0_based_value():
    """The importer keeps exampleDataLoader.py's centre, the calibration values file's (MATLAB,
    1-based) minus 1 on both axes: Render.cu casts pixel (ix, iy) at its integer index (0-based)."""
    values_file_cx, values_file_cy = 679.544839263292, 543.975887548343   # cfhq190l_omnidirectional_params
    assert C3VD_CALIBRATION.cx == pytest.approx(values_file_cx - 1, abs=1e-9)
    assert C3VD_CALIBRATION.cy == pytest.approx(values_file_cy - 1, abs=1e-9)


def test_c3vd_keep_lens(tmp_path):
    """--keep-lens: the frames as recorded, the omnidirectional model in meta.json, and depth as
    range along each pixel's ray of that model (the test's own reading, omni_rays)."""
    from endosim import lens as L
    src, out = tmp_path / "cecum_t1_a", tmp_path / "seq"
    cal = small_calibration()
    poses, z, code = write_c3vd(src, cal=cal)
    import_c3vd(src, out, calibration=cal, progress=False, keep_lens=True)
    seq = fmt.read_sequence(out)
    assert seq.depth_kind == "range" and seq.meta["camera"]["model"] == "OMNIDIRECTIONAL"
    np.testing.assert_array_equal(seq.rgb(0), np.asarray(Image.open(src / "0000_color.png").convert("RGB")))
    rays = omni_rays(cal)
    unit = rays / np.linalg.norm(rays, axis=-1, keepdims=True)
    ok = (code > 0) & (code < 65535)
    want = (code.astype(np.float64) * (100.0 / 65535)).astype(np.float32) / unit[..., 2]
    np.testing.assert_allclose(seq.depth(0)[ok], want[ok], rtol=1e-5)
    assert (seq.depth(0)[~ok] == 0).all()
    lens = L.lens_from_camera_meta(seq.meta["camera"])
    np.testing.assert_allclose(L.pixel_ray_grid(seq.K, lens, (seq.width, seq.height)), unit, atol=1e-12)
    with pytest.raises(EndosimError, match="keep-lens"):
        import_c3vd(src, tmp_path / "other", calibration=cal, size=(45, 36), keep_lens=True, progress=False)
