"""Tests for endosim.format: the sequence format, version 1."""

import json
import math
import os

import numpy as np
import pytest

from endosim import EndosimError, atomic, format as fmt, rotations
from endosim.format import FormatError
from endosim.validate import validate
from endosim.writer import remove_incomplete_marker, write_incomplete_marker, write_sequence

H, W, N = 6, 8, 3
K = [[10.0, 0.0, (W - 1) / 2], [0.0, 10.0, (H - 1) / 2], [0.0, 0.0, 1.0]]


def axis_angle(axis, angle):
    """Rodrigues' formula, written independently of the module under test."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)


def random_poses(rng, n):
    poses = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        poses[i, :3, :3] = axis_angle(rng.normal(size=3), rng.uniform(0, math.pi))
        poses[i, :3, 3] = rng.normal(scale=50.0, size=3)
    return poses


def make_sequence(seq, n=N, seed=0):
    """Build a tiny complete sequence (n frames, W x H) in ``seq``; return what was written."""
    rng = np.random.default_rng(seed)
    rgbs = rng.integers(0, 256, size=(n, H, W, 3), dtype=np.uint8)
    depths = rng.uniform(10.0, 50.0, size=(n, H, W)).astype(np.float32)
    depths[:, 0, 0] = 0.0  # a pixel with no surface
    timestamps = np.arange(n) / 30.0
    poses = np.tile(np.eye(4), (n, 1, 1))
    poses[:, 2, 3] = np.arange(n) * 2.0  # 2 mm forward per frame
    meta = fmt.make_meta(frames=n, width=W, height=H, K=K, fps=30, light={"type": "spot"},
                         source={"generator": "test", "seed": seed})
    write_sequence(seq, rgbs=rgbs, depths=depths, timestamps=timestamps, poses=poses, meta=meta)
    return {"rgbs": rgbs, "depths": depths, "timestamps": timestamps, "poses": poses, "meta": meta}


@pytest.fixture
def seq(tmp_path):
    path = tmp_path / "seq"
    make_sequence(path)
    return path


def assert_error_names(path, fragment, deep=True):
    with pytest.raises(FormatError) as info:
        validate(path, deep=deep)
    msg = str(info.value)
    assert fragment in msg, msg
    assert "\n" not in msg
    return msg


# --- quaternions --------------------------------------------------------------------------


def test_format_error_is_endosim_error():
    assert issubclass(FormatError, EndosimError)


def test_quat_identity():
    np.testing.assert_array_equal(rotations.rotation_to_quat(np.eye(3)), [0, 0, 0, 1])
    np.testing.assert_array_equal(rotations.quat_to_rotation([0, 0, 0, 1]), np.eye(3))


def test_quat_hand_computed_z90():
    # Hamilton: q = (0, 0, sin 45, cos 45) turns x onto y.
    s = math.sqrt(0.5)
    R = rotations.quat_to_rotation([0, 0, s, s])
    np.testing.assert_allclose(R, [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-15)
    np.testing.assert_allclose(rotations.rotation_to_quat(R), [0, 0, s, s], atol=1e-15)


@pytest.mark.parametrize("angle", [0.0, 1e-12, 0.3, 2.0, math.pi - 1e-6, math.pi - 1e-12, math.pi])
def test_quat_round_trip(angle):
    rng = np.random.default_rng(1)
    axes = np.concatenate([np.eye(3), rng.normal(size=(20, 3))])
    Rs = np.stack([axis_angle(a, angle) for a in axes])
    q = rotations.rotation_to_quat(Rs)
    assert q.shape == (len(axes), 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-15)
    assert (q[:, 3] >= 0).all()
    # Expected from axis-angle; equal up to sign only where qw is (numerically) zero.
    unit = axes / np.linalg.norm(axes, axis=1, keepdims=True)
    expected = np.concatenate([unit * math.sin(angle / 2), np.full((len(axes), 1), math.cos(angle / 2))], 1)
    err = np.minimum(np.abs(q - expected).max(1), np.abs(q + expected).max(1))
    assert err.max() < 1e-12
    np.testing.assert_allclose(rotations.quat_to_rotation(q), Rs, atol=1e-12)


def test_quat_random_rotations_single_and_batch_agree():
    rng = np.random.default_rng(2)
    Rs = random_poses(rng, 200)[:, :3, :3]
    q = rotations.rotation_to_quat(Rs)
    np.testing.assert_allclose(rotations.quat_to_rotation(q), Rs, atol=1e-13)
    np.testing.assert_array_equal(rotations.rotation_to_quat(Rs[7]), q[7])
    # quat_to_rotation normalises its input
    np.testing.assert_allclose(rotations.quat_to_rotation(3.0 * q[:5]), Rs[:5], atol=1e-13)


# --- poses.txt ----------------------------------------------------------------------------


def test_tum_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    poses = random_poses(rng, 50)
    poses[:, :3, 3] *= 1e3  # large translations still come back exactly-ish
    t = 1.7e9 + np.arange(50) / 30.0  # Unix-time stamps need all 17 digits
    fmt.write_poses(tmp_path, t, poses)
    t2, poses2 = fmt.read_poses(tmp_path / "poses.txt")
    np.testing.assert_array_equal(t2, t)
    np.testing.assert_allclose(poses2, poses, rtol=0, atol=1e-9)
    assert len((tmp_path / "poses.txt").read_text().splitlines()) == 50


def test_tum_hand_computed_line(tmp_path):
    pose = np.eye(4)
    pose[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]  # 90 degrees about z
    pose[:3, 3] = [1, 2, 3]
    fmt.write_poses(tmp_path, np.array([0.5]), pose[None])
    line = (tmp_path / "poses.txt").read_text()
    assert line.endswith("\n") and line.count("\n") == 1
    fields = line.split()
    assert fields[:6] == ["0.5", "1", "2", "3", "0", "0"]
    s = math.sqrt(0.5)
    assert abs(float(fields[6]) - s) < 1e-15 and abs(float(fields[7]) - s) < 1e-15


def test_read_poses_skips_comments_and_names_bad_line(tmp_path):
    p = tmp_path / "poses.txt"
    p.write_text("# timestamp tx ty tz qx qy qz qw\n0 1 2 3 0 0 0 1\n\n1 1 2 3 0 0 1\n")
    with pytest.raises(FormatError) as info:
        fmt.read_poses(p)
    assert str(p) in str(info.value) and "line 4" in str(info.value)
    p.write_text("0 1 2 3 0 0 0 1\n1 1 2 x 0 0 0 1\n")
    with pytest.raises(FormatError, match="line 2"):
        fmt.read_poses(p)
    p.write_text("0 1 2 3 0 0 0 2\n")
    with pytest.raises(FormatError, match="line 1: quaternion norm"):
        fmt.read_poses(p)
    p.write_text("# only a comment\n0 1 2 3 0 0 0 1\n")
    t, poses = fmt.read_poses(p)
    assert t.tolist() == [0.0] and poses.shape == (1, 4, 4)


def test_write_poses_rejects_non_rotation(tmp_path):
    bad = np.eye(4)[None].copy()
    bad[0, 0, 0] = -1.0  # a reflection, det -1
    with pytest.raises(FormatError, match="poses.txt"):
        fmt.write_poses(tmp_path, np.zeros(1), bad)
    with pytest.raises(FormatError, match="timestamps"):
        fmt.write_poses(tmp_path, np.zeros(2), np.eye(4)[None])
    assert not (tmp_path / "poses.txt").exists()


# --- frames -------------------------------------------------------------------------------


def test_frame_names():
    assert fmt.frame_name(0) == "000000" and fmt.frame_name(123456) == "123456"
    assert fmt.rgb_path("s", 3).as_posix() == "s/rgb/000003.png"
    assert fmt.depth_path("s", 3).as_posix() == "s/depth/000003.npy"


def test_rgb_depth_round_trip_bit_exact(tmp_path):
    rng = np.random.default_rng(4)
    rgb = rng.integers(0, 256, size=(H, W, 3), dtype=np.uint8)
    depth = rng.uniform(0, 100, size=(H, W)).astype(np.float32)
    fmt.write_rgb(tmp_path, 2, rgb)
    fmt.write_depth(tmp_path, 2, depth)
    got_rgb = fmt._load_rgb(fmt.rgb_path(tmp_path, 2), H, W)
    got_depth = np.load(fmt.depth_path(tmp_path, 2))
    assert got_rgb.dtype == np.uint8 and got_depth.dtype == np.float32
    np.testing.assert_array_equal(got_rgb, rgb)
    np.testing.assert_array_equal(got_depth, depth)


def test_writers_reject_wrong_arrays(tmp_path):
    with pytest.raises(FormatError, match="000000.png"):
        fmt.write_rgb(tmp_path, 0, np.zeros((H, W, 3), np.float32))
    with pytest.raises(FormatError, match="000000.png"):
        fmt.write_rgb(tmp_path, 0, np.zeros((H, W), np.uint8))
    with pytest.raises(FormatError, match="000000.npy"):
        fmt.write_depth(tmp_path, 0, np.zeros((H, W), np.float64))
    with pytest.raises(FormatError, match="000000.npy"):
        fmt.write_depth(tmp_path, 0, np.zeros((1, H, W), np.float32))
    with pytest.raises(FormatError, match="negative"):
        fmt.write_depth(tmp_path, 0, np.full((H, W), -1.0, np.float32))
    with pytest.raises(FormatError, match="non-finite"):
        fmt.write_depth(tmp_path, 0, np.full((H, W), np.nan, np.float32))
    assert not list(tmp_path.rglob("*.png")) and not list(tmp_path.rglob("*.npy"))


# --- atomic writes ------------------------------------------------------------------------


def test_atomic_write_leaves_no_temp(tmp_path):
    target = tmp_path / "sub" / "a.bin"
    atomic.atomic_write_bytes(target, b"hello")
    assert target.read_bytes() == b"hello"
    assert [p.name for p in target.parent.iterdir()] == ["a.bin"]


def test_atomic_failed_writer_keeps_old_file(tmp_path):
    target = tmp_path / "a.npy"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError):
        with atomic.atomic_path(target) as tmp:
            assert tmp.parent == tmp_path and tmp.suffix == ".npy" and tmp.name.startswith(".")
            assert str(os.getpid()) in tmp.name
            tmp.write_bytes(b"half")
            raise RuntimeError("writer crashed")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.npy"]


def test_atomic_np_save_without_npy_suffix(tmp_path):
    # np.save appends ".npy" to a name that lacks it; atomic_path must still move that file.
    target = tmp_path / "array"
    with atomic.atomic_path(target) as tmp:
        np.save(tmp, np.arange(3))
    np.testing.assert_array_equal(np.load(target), np.arange(3))
    assert [p.name for p in tmp_path.iterdir()] == ["array"]


def test_meta_round_trip_with_numpy_values(tmp_path):
    meta = fmt.make_meta(frames=2, width=W, height=H, K=np.array(K), fps=30,
                         light={"angle": np.float64(0.5)}, source={"seed": np.int64(7)}, note="x")
    fmt.write_meta(tmp_path, meta)
    back = fmt.read_meta(tmp_path)
    assert back == json.loads(json.dumps(meta, default=lambda o: o.item()))
    assert back["format"] == "endosim-sequence" and back["version"] == 1
    assert back["depth_unit"] == "mm" and back["camera_axes"] == "opencv"
    assert back["pose"] == "camera-to-world" and back["note"] == "x" and back["source"]["seed"] == 7


# --- read_sequence ------------------------------------------------------------------------


def test_read_sequence(tmp_path):
    written = make_sequence(tmp_path / "s")
    s = fmt.read_sequence(tmp_path / "s")
    assert len(s) == N and (s.width, s.height, s.fps) == (W, H, 30)
    assert s.K.dtype == np.float64 and s.K.shape == (3, 3)
    np.testing.assert_array_equal(s.K, K)
    np.testing.assert_allclose(s.poses, written["poses"], atol=1e-12)
    np.testing.assert_array_equal(s.timestamps, written["timestamps"])
    for i in range(N):
        np.testing.assert_array_equal(s.rgb(i), written["rgbs"][i])
        np.testing.assert_array_equal(s.depth(i), written["depths"][i])
    assert not s.has_mesh and s.mesh_path == tmp_path / "s" / "mesh.ply"
    (tmp_path / "s" / "mesh.ply").write_text("ply\n")
    assert s.has_mesh


def test_read_sequence_is_lazy_and_checks_index(seq):
    fmt.depth_path(seq, 1).unlink()
    s = fmt.read_sequence(seq)  # does not open frames, so the missing one goes unnoticed
    assert s.depth(0).shape == (H, W)
    with pytest.raises(FormatError, match="000001.npy"):
        s.depth(1)
    for i in (-1, N, 100):
        with pytest.raises(IndexError):
            s.rgb(i)
        with pytest.raises(IndexError):
            s.depth(i)


def test_read_sequence_refuses_incomplete(seq):
    write_incomplete_marker(seq, {"seed": 0})
    with pytest.raises(FormatError, match="incomplete sequence"):
        fmt.read_sequence(seq)
    remove_incomplete_marker(seq)
    assert len(fmt.read_sequence(seq)) == N


def test_write_sequence_leaves_marker_when_interrupted(tmp_path):
    def frames():
        yield np.zeros((H, W, 3), np.uint8)
        raise RuntimeError("renderer died")

    meta = fmt.make_meta(frames=2, width=W, height=H, K=K, fps=30, light={}, source={})
    with pytest.raises(RuntimeError):
        write_sequence(tmp_path, rgbs=frames(), depths=[np.zeros((H, W), np.float32)] * 2,
                       timestamps=np.arange(2.0), poses=np.tile(np.eye(4), (2, 1, 1)), meta=meta)
    assert json.loads((tmp_path / fmt.INCOMPLETE_MARKER).read_text())["frames"] == 2
    assert_error_names(tmp_path, "incomplete sequence")


# --- validate -----------------------------------------------------------------------------


def test_validate_good_sequence(seq):
    summary = validate(seq)
    assert summary["kind"] == "sequence" and summary["frames"] == N
    assert (summary["width"], summary["height"]) == (W, H)
    assert summary["K"] == K and summary["fps"] == 30
    assert summary["duration_s"] == pytest.approx(N / 30)
    assert summary["path_length_mm"] == pytest.approx(2.0 * (N - 1))
    assert 10.0 <= summary["depth_min_mm"] <= summary["depth_median_mm"] <= summary["depth_max_mm"] <= 50.0
    assert summary["has_mesh"] is False
    shallow = validate(seq, deep=False)
    assert shallow["frames"] == N and shallow["depth_min_mm"] is None


def test_validate_ignores_leftover_temp_file(seq):
    (seq / "rgb" / ".000001.png.tmp-99.png").write_bytes(b"half")
    assert validate(seq)["frames"] == N


def test_validate_missing_frame(seq):
    fmt.rgb_path(seq, 1).unlink()
    assert_error_names(seq, str(fmt.rgb_path(seq, 1)), deep=False)


def test_validate_extra_frame(seq):
    fmt.write_depth(seq, N, np.ones((H, W), np.float32))
    assert_error_names(seq, str(fmt.depth_path(seq, N)))


def test_validate_truncated_npy(seq):
    p = fmt.depth_path(seq, 2)
    p.write_bytes(p.read_bytes()[:-10])
    msg = assert_error_names(seq, str(p))
    assert "truncated" in msg
    validate(seq, deep=False)  # shallow validation does not open frames


def test_validate_truncated_png(seq):
    p = fmt.rgb_path(seq, 0)
    p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2])
    assert "truncated" in assert_error_names(seq, str(p))


def test_validate_wrong_shape_depth(seq):
    fmt.write_depth(seq, 1, np.ones((H, W + 1), np.float32))
    msg = assert_error_names(seq, str(fmt.depth_path(seq, 1)))
    assert "shape" in msg


def test_validate_wrong_poses_line_count(seq):
    p = seq / "poses.txt"
    p.write_text("".join(p.read_text().splitlines(keepends=True)[:-1]))
    msg = assert_error_names(seq, str(p), deep=False)
    assert "frames = 3" in msg


def test_validate_bad_quaternion(seq):
    p = seq / "poses.txt"
    lines = p.read_text().splitlines()
    lines[1] = "0.1 0 0 0 0 0 0.5 0.5"
    p.write_text("\n".join(lines) + "\n")
    assert "line 2" in assert_error_names(seq, str(p))


def test_validate_bad_meta_version(seq):
    meta = fmt.read_meta(seq)
    meta["version"] = 3
    fmt.write_meta(seq, meta)
    msg = assert_error_names(seq, str(seq / "meta.json"))
    assert "version 3" in msg


@pytest.mark.parametrize("key,value", [
    ("format", "other"), ("frames", 0), ("width", 8.5), ("depth_unit", "m"),
    ("camera_axes", "opengl"), ("pose", "world-to-camera"),
    ("K", [[10, 0, 3], [0, 10, 2], [0, 1, 1]]), ("K", [[-1, 0, 3], [0, 10, 2], [0, 0, 1]]),
])
def test_validate_bad_meta_values(seq, key, value):
    meta = fmt.read_meta(seq)
    meta[key] = value
    fmt.write_meta(seq, meta)
    assert key in assert_error_names(seq, str(seq / "meta.json"), deep=False)


def test_validate_incomplete_marker(seq):
    write_incomplete_marker(seq, {"seed": 0})
    msg = assert_error_names(seq, str(seq))
    assert "incomplete sequence" in msg and "re-run" in msg


def test_validate_dataset(tmp_path):
    make_sequence(tmp_path / "subject_1", n=3, seed=1)
    make_sequence(tmp_path / "subject_2", n=2, seed=2)
    (tmp_path / "notes").mkdir()  # a folder that is not a sequence is ignored
    summary = validate(tmp_path)
    assert summary["kind"] == "dataset" and summary["count"] == 2 and summary["frames"] == 5
    assert sorted(summary["sequences"]) == ["subject_1", "subject_2"]
    assert summary["sequences"]["subject_2"]["frames"] == 2
    fmt.rgb_path(tmp_path / "subject_2", 1).unlink()
    assert_error_names(tmp_path, str(fmt.rgb_path(tmp_path / "subject_2", 1)))


def test_validate_empty_and_missing(tmp_path):
    assert "empty folder" in assert_error_names(tmp_path, str(tmp_path))
    assert "does not exist" in assert_error_names(tmp_path / "nope", str(tmp_path / "nope"))
    (tmp_path / "x.txt").write_text("x")
    assert "no meta.json" in assert_error_names(tmp_path, str(tmp_path))
    with pytest.raises(FormatError, match="does not exist"):
        fmt.read_sequence(tmp_path / "nope")


def test_is_sequence(seq, tmp_path):
    assert fmt.is_sequence(seq)
    assert not fmt.is_sequence(tmp_path)
    assert not fmt.is_sequence(tmp_path / "nope")


# --------------------------------------------------------------------------------------------
# Sequences declaring no ground truth ("depth": "none", "poses": "none")


def _no_truth_sequence(path, n=3, w=16, h=12, **keys):
    rng = np.random.default_rng(0)
    for i in range(n):
        fmt.write_rgb(path, i, rng.integers(0, 256, (h, w, 3), dtype=np.uint8))
    K = [[20.0, 0, (w - 1) / 2], [0, 20.0, (h - 1) / 2], [0, 0, 1]]
    meta = fmt.make_meta(frames=n, width=w, height=h, K=K, fps=25.0, light={"mode": "unknown"}, source={},
                         **(keys or {"depth": "none", "poses": "none"}))
    fmt.write_meta(path, meta)
    return path


def test_sequence_without_depth_and_poses_reads_and_validates(tmp_path):
    seq_path = _no_truth_sequence(tmp_path / "s")
    assert not (seq_path / fmt.DEPTH_DIR).exists() and not (seq_path / fmt.POSES_FILE).exists()
    s = fmt.read_sequence(seq_path)
    assert not s.has_depth and not s.has_poses
    np.testing.assert_array_equal(s.depth(2), np.zeros((12, 16), np.float32))
    np.testing.assert_array_equal(s.poses, np.tile(np.eye(4), (3, 1, 1)))
    np.testing.assert_allclose(s.timestamps, [0, 0.04, 0.08])
    with pytest.raises(IndexError):
        s.depth(3)
    summary = validate(seq_path, deep=True)
    assert summary["has_depth"] is False and summary["has_poses"] is False
    assert summary["path_length_mm"] is None and summary["depth_median_mm"] is None
    # only depth declared none: poses are read from poses.txt
    d = _no_truth_sequence(tmp_path / "d", depth="none")
    fmt.write_poses(d, np.arange(3) / 25.0, np.tile(np.eye(4), (3, 1, 1)))
    s = fmt.read_sequence(d)
    assert s.has_poses and not s.has_depth and validate(d)["path_length_mm"] == 0.0


def test_old_readers_refuse_rather_than_misread(tmp_path):
    """A reader that predates the keys looks for poses.txt and depth/: both are absent, so it
    stops with 'missing' instead of reading identity poses or empty depth as data."""
    seq_path = _no_truth_sequence(tmp_path / "s")
    meta = fmt.read_meta(seq_path)
    assert meta["version"] == 1
    with pytest.raises(fmt.FormatError, match=r"poses\.txt: missing"):
        fmt.read_poses(seq_path / fmt.POSES_FILE)


@pytest.mark.parametrize("keys, where", [
    ({"depth": "yes"}, r"meta\.json: depth is 'yes'; the only value this key takes is 'none'"),
    ({"poses": None}, r"meta\.json: poses is None"),
])
def test_ground_truth_keys_take_only_none(tmp_path, keys, where):
    seq_path = _no_truth_sequence(tmp_path / "s", **keys)
    with pytest.raises(fmt.FormatError, match=where):
        fmt.read_sequence(seq_path)


def test_declared_none_but_present_is_an_error(tmp_path):
    seq_path = _no_truth_sequence(tmp_path / "s")
    fmt.write_poses(seq_path, np.arange(3) / 25.0, np.tile(np.eye(4), (3, 1, 1)))
    with pytest.raises(fmt.FormatError, match=r"poses\.txt: present, but meta\.json declares"):
        fmt.read_sequence(seq_path)
    (seq_path / fmt.POSES_FILE).unlink()
    fmt.write_depth(seq_path, 0, np.zeros((12, 16), np.float32))
    with pytest.raises(fmt.FormatError, match=r"depth: present, but meta\.json declares"):
        validate(seq_path)


def test_relative_depth_unit_is_read_and_other_units_refused(seq):
    """"depth_unit": "relative" (predicted up to scale) is valid; the Sequence reports it."""
    assert fmt.read_sequence(seq).depth_unit == "mm"
    meta = fmt.read_meta(seq)
    meta["depth_unit"] = "relative"
    fmt.write_meta(seq, meta)
    validate(seq, deep=False)
    assert fmt.read_sequence(seq).depth_unit == "relative"
    built = fmt.make_meta(frames=1, width=8, height=8, K=np.eye(3), fps=30.0, light={}, source={},
                          depth_unit="relative")
    assert built["depth_unit"] == "relative"
    with pytest.raises(ValueError):
        fmt.make_meta(frames=1, width=8, height=8, K=np.eye(3), fps=30.0, light={}, source={}, depth_unit="m")


def test_lens_keys_make_version_2_and_version_1_cannot_declare_them(seq):
    """A camera model or range depth is version 2, so an older (version-1) reader refuses it
    instead of reading range as a pinhole's z-depth; a pinhole sequence stays version 1."""
    meta = fmt.read_meta(seq)
    assert meta["version"] == 1 == fmt.required_version(meta)
    base = {k: meta[k] for k in ("frames", "width", "height", "K", "fps", "light", "source")}
    assert fmt.make_meta(**base, depth_kind="range")["version"] == 2
    assert fmt.make_meta(**base, camera={"model": "OPENCV_FISHEYE"})["version"] == 2
    assert fmt.make_meta(**base, depth_kind="z")["version"] == 1
    fmt.write_meta(seq, {**meta, "depth_kind": "range"})          # still version 1: refused
    msg = assert_error_names(seq, str(seq / "meta.json"))
    assert "version 1 cannot declare" in msg and "expected version 2" in msg
    fmt.write_meta(seq, {**meta, "depth_kind": "range", "version": 2})
    assert fmt.read_sequence(seq).depth_kind == "range"
