"""COLMAP text models and `endosim reference`: conventions pinned by hand, and the round trip
sequence -> COLMAP model + mesh -> sequence giving back the same poses and depth."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from PIL import Image as PILImage

import cli
from endosim import EndosimError, format as fmt, lens as L
from endosim.validate import validate
from real import colmap
from real.reference import import_reference, natural_key

SQ = np.sqrt(0.5)


def write_text(path, text):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


# --------------------------------------------------------------------------------------------
# Conventions, by hand


def test_pixel_centre_shift_cx_ours_is_cx_colmap_minus_half(tmp_path):
    """COLMAP puts the centre of the top-left pixel at (0.5, 0.5): a camera centred in COLMAP's
    convention (cx = W / 2) is centred in ours at (W - 1) / 2."""
    write_text(tmp_path / "cameras.txt", "# comment\n1 PINHOLE 100 80 90 95 50 40\n2 SIMPLE_PINHOLE 64 48 70 32 24\n")
    cams = colmap.read_cameras(tmp_path / "cameras.txt")
    np.testing.assert_array_equal(cams[1].K(), [[90, 0, 49.5], [0, 95, 39.5], [0, 0, 1]])
    np.testing.assert_array_equal(cams[2].K(), [[70, 0, 31.5], [0, 70, 23.5], [0, 0, 1]])


def test_writer_adds_the_half_pixel_back():
    K = np.array([[200.0, 0, 143.5], [0, 210.0, 127.5], [0, 0, 1]])
    cam = colmap.camera_from_K(1, K, 288, 256)
    assert cam.model == "PINHOLE" and cam.params == (200.0, 210.0, 144.0, 128.0)
    np.testing.assert_array_equal(cam.K(), K)


def test_quaternion_is_read_qw_first(tmp_path):
    """qw qx qy qz = (cos 45, 0, 0, sin 45) is 90 degrees about z; read qx-first it would be
    a rotation about x."""
    write_text(tmp_path / "images.txt", f"1 {SQ} 0 0 {SQ} 0 0 0 1 a.png\n\n")
    (im,) = colmap.read_images(tmp_path / "images.txt")
    np.testing.assert_allclose(im.world_to_camera()[:3, :3], [[0, -1, 0], [1, 0, 0], [0, 0, 1]], atol=1e-12)


def test_colmap_pose_is_world_to_camera_and_is_inverted(tmp_path):
    """X_cam = R X_world + t, so the camera centre is -R^T t, not t."""
    write_text(tmp_path / "images.txt", f"1 {SQ} 0 0 {SQ} 1 2 3 1 a.png\n\n")
    (im,) = colmap.read_images(tmp_path / "images.txt")
    P = im.camera_to_world()
    np.testing.assert_allclose(P[:3, 3], [-2.0, 1.0, -3.0], atol=1e-12)
    np.testing.assert_allclose(P[:3, :3], [[0, 1, 0], [-1, 0, 0], [0, 0, 1]], atol=1e-12)
    X_world = np.array([4.0, -5.0, 6.0, 1.0])
    np.testing.assert_allclose(im.world_to_camera() @ P @ X_world, X_world, atol=1e-12)


def test_writer_puts_qw_first_and_world_to_camera(tmp_path):
    P = np.eye(4)
    P[:3, :3] = [[0, 1, 0], [-1, 0, 0], [0, 0, 1]]
    P[:3, 3] = [-2.0, 1.0, -3.0]
    colmap.write_model(tmp_path, [colmap.camera_from_K(1, np.eye(3), 4, 4)],
                       [colmap.image_from_pose(1, P, 1, "a.png")])
    line = [ln for ln in (tmp_path / "images.txt").read_text().splitlines() if ln and not ln.startswith("#")][0]
    values = [float(v) for v in line.split()[1:8]]
    np.testing.assert_allclose(values, [SQ, 0, 0, SQ, 1, 2, 3], atol=1e-12)
    assert (tmp_path / "points3D.txt").exists()


def test_lens_models_map_to_endosim_lens(tmp_path):
    write_text(tmp_path / "cameras.txt", "1 OPENCV 10 10 5 6 5 5 -0.1 0.01 0.001 0.002\n"
               "2 OPENCV_FISHEYE 10 10 5 5 5 5 0.1 0.2 0.3 0.4\n3 SIMPLE_RADIAL 10 10 5 5 5 0.05\n")
    cams = colmap.read_cameras(tmp_path / "cameras.txt")
    assert cams[1].lens() == L.Lens("OPENCV", (-0.1, 0.01, 0.001, 0.002))
    assert cams[2].lens() == L.Lens("OPENCV_FISHEYE", (0.1, 0.2, 0.3, 0.4))
    assert cams[3].lens() == L.Lens("OPENCV", (0.05, 0, 0, 0))
    np.testing.assert_array_equal(cams[1].K()[:2], [[5, 0, 4.5], [0, 6, 4.5]])


def test_radial_models_take_k1_k2_from_params_3_and_4(tmp_path):
    """RADIAL is f cx cy k1 k2: p[3] -> k1, p[4] -> k2, tangential 0; SIMPLE_RADIAL f cx cy k."""
    write_text(tmp_path / "cameras.txt",
               "7 RADIAL 64 48 55.5 32 24 -0.125 0.0375\n8 SIMPLE_RADIAL 64 48 60 31 25 0.02\n")
    cams = colmap.read_cameras(tmp_path / "cameras.txt")
    assert cams[7].lens() == L.Lens("OPENCV", (-0.125, 0.0375, 0.0, 0.0))
    np.testing.assert_array_equal(cams[7].K(), [[55.5, 0, 31.5], [0, 55.5, 23.5], [0, 0, 1]])
    assert cams[8].lens() == L.Lens("OPENCV", (0.02, 0.0, 0.0, 0.0))
    np.testing.assert_array_equal(cams[8].K(), [[60, 0, 30.5], [0, 60, 24.5], [0, 0, 1]])
    # and a point: x = 0.4, y = 0.2 -> r^2 = 0.2, radial = 1 - 0.125 * 0.2 + 0.0375 * 0.04 = 0.9765
    np.testing.assert_allclose(L.project_points(np.array([0.4, 0.2, 1.0]), cams[7].K(), cams[7].lens()),
                               [55.5 * 0.4 * 0.9765 + 31.5, 55.5 * 0.2 * 0.9765 + 23.5], rtol=1e-12)


IMG = "1 1 0 0 0 0 0 0 1 a.png"


def test_images_txt_with_one_line_per_image_keeps_every_image(tmp_path):
    """Before, the line after an image line was always taken as its POINTS2D line: a file with
    one line per image lost every second image, silently."""
    write_text(tmp_path / "images.txt", "# one line per image\n1 1 0 0 0 0 0 0 1 a.png\n"
               "2 1 0 0 0 0 0 1 1 b.png\n3 1 0 0 0 0 0 2 1 c.png\n")
    assert [im.name for im in colmap.read_images(tmp_path / "images.txt")] == ["a.png", "b.png", "c.png"]
    # the two-line form, POINTS2D lines empty or with triples (integer-looking coordinates too)
    write_text(tmp_path / "images.txt", "1 1 0 0 0 0 0 0 1 a.png\n10.5 20 -1 30 40 7\n"
               "2 1 0 0 0 0 0 1 1 b.png\n\n3 1 0 0 0 0 0 2 1 c.png\n1 2 3\n")
    images = colmap.read_images(tmp_path / "images.txt")
    assert [im.name for im in images] == ["a.png", "b.png", "c.png"] and images[2].line == 5


def test_images_txt_line_that_is_neither_points2d_nor_an_image_is_an_error(tmp_path):
    write_text(tmp_path / "images.txt", f"{IMG}\n12.5 30.25\n2 1 0 0 0 0 0 1 1 b.png\n\n")
    with pytest.raises(colmap.ColmapError, match=r"images\.txt:2: expected the POINTS2D line"):
        colmap.read_images(tmp_path / "images.txt")


def test_image_name_is_the_rest_of_the_line_verbatim(tmp_path):
    write_text(tmp_path / "images.txt", "1 1 0 0 0 0 0 0 1 case 1/frame  007.png\n\n"
               "2  1 0 0 0 0 0 1 1   b.png\r\n\r\n")
    names = [im.name for im in colmap.read_images(tmp_path / "images.txt")]
    assert names == ["case 1/frame  007.png", "b.png"]


@pytest.mark.parametrize("second, what", [
    ("1 1 0 0 0 0 0 1 1 b.png", "image id 1 is listed twice"),
    ("2 1 0 0 0 0 0 1 1 a.png", "image name 'a.png' is listed twice"),
])
def test_image_listed_twice(tmp_path, second, what):
    write_text(tmp_path / "images.txt", f"{IMG}\n\n{second}\n\n")
    with pytest.raises(colmap.ColmapError, match=rf"images\.txt:3: {what}"):
        colmap.read_images(tmp_path / "images.txt")




def test_natural_order_of_names():
    assert sorted(["img_10.png", "img_2.png", "img_1.png"], key=natural_key) == ["img_1.png", "img_2.png", "img_10.png"]


# --------------------------------------------------------------------------------------------
# Round trips through a rendered sequence


@pytest.fixture(scope="module")
def exported(flat_sequence, tmp_path_factory):
    sparse = tmp_path_factory.mktemp("colmap") / "sparse"
    colmap.export_sequence(flat_sequence, sparse)
    return sparse


def assert_same_depth(a, b):
    valid = (a > 0) & (b > 0)
    assert valid.mean() > 0.9
    assert ((a > 0) != (b > 0)).mean() < 1e-3
    np.testing.assert_allclose(b[valid], a[valid], rtol=1e-4)


def test_export_then_import_gives_the_same_sequence(flat_sequence, exported, tmp_path):
    out = tmp_path / "ref"
    report = import_reference(exported, flat_sequence / "mesh.ply", flat_sequence / "rgb", out)
    assert report.parts == [out] and report.unregistered == []
    validate(out)
    a, b = fmt.read_sequence(flat_sequence), fmt.read_sequence(out)
    assert len(b) == len(a) == 16
    np.testing.assert_allclose(b.poses, a.poses, atol=1e-6)
    np.testing.assert_array_equal(b.K, a.K)
    np.testing.assert_allclose(b.timestamps, np.arange(16) / 30.0)
    for i in (0, 7, 15):
        np.testing.assert_array_equal(b.rgb(i), a.rgb(i))     # a pinhole camera: pixels copied
        assert_same_depth(a.depth(i), b.depth(i))
    src = b.meta["source"]
    assert src["colmap"]["model"] == "PINHOLE" and src["images"][3] == "000003.png"
    assert src["unregistered"] == [] and src["mesh"].endswith("mesh.ply")


def test_unregistered_image_in_the_middle_splits_into_two_parts(flat_sequence, exported, tmp_path):
    model = colmap.read_model(exported)
    sparse = colmap.write_model(tmp_path / "sparse", list(model.cameras.values()),
                                [im for im in model.images if im.name != "000005.png"])
    out = tmp_path / "ref"
    report = import_reference(sparse, flat_sequence / "mesh.ply", flat_sequence / "rgb", out)
    assert report.unregistered == ["000005.png"]
    assert report.parts == [out / "part_01", out / "part_02"]
    summary = validate(out)
    assert summary["kind"] == "dataset" and summary["frames"] == 15
    a = fmt.read_sequence(flat_sequence)
    p1, p2 = fmt.read_sequence(out / "part_01"), fmt.read_sequence(out / "part_02")
    assert len(p1) == 5 and len(p2) == 10
    np.testing.assert_allclose(p2.poses, a.poses[6:], atol=1e-6)
    np.testing.assert_allclose(p2.timestamps, np.arange(6, 16) / 30.0)   # time in the video kept
    assert_same_depth(a.depth(6), p2.depth(0))
    assert p2.meta["source"]["unregistered"] == ["000005.png"] and p2.meta["source"]["part"] == 2


def test_scale_applies_to_poses_and_mesh_and_trailing_gaps_do_not_split(flat_sequence, exported, tmp_path):
    """A reconstruction in half-millimetre units with --scale 0.5 gives the same mm sequence;
    only the first 3 images are registered, the unregistered rest ends the video and splits nothing."""
    import trimesh
    model = colmap.read_model(exported)
    halved = [colmap.Image(im.image_id, im.q_wxyz, tuple(2 * np.array(im.t)), im.camera_id, im.name)
              for im in model.images[:3]]
    sparse = colmap.write_model(tmp_path / "sparse", list(model.cameras.values()), halved)
    mesh = trimesh.load(flat_sequence / "mesh.ply", process=False)
    obj = tmp_path / "mesh.obj"
    trimesh.Trimesh(np.asarray(mesh.vertices) * 2, mesh.faces, process=False).export(obj)
    report = import_reference(sparse, obj, flat_sequence / "rgb", tmp_path / "ref", scale=0.5, fps=10)
    assert report.parts == [tmp_path / "ref"] and len(report.unregistered) == 13
    a, b = fmt.read_sequence(flat_sequence), fmt.read_sequence(tmp_path / "ref")
    np.testing.assert_allclose(b.poses, a.poses[:3], atol=1e-6)
    np.testing.assert_allclose(b.timestamps, [0.0, 0.1, 0.2])
    assert_same_depth(a.depth(2), b.depth(2))


def test_opencv_camera_is_undistorted_to_its_own_K(flat_sequence, exported, tmp_path):
    """Frames distorted with lens.py's forward model and declared as OPENCV come back close to
    the originals, with the depth of the original pinhole (same K: same depth, no resampling)."""
    a = fmt.read_sequence(flat_sequence)
    lens = L.Lens("OPENCV", (-0.25, 0.06, 0.001, -0.0015))
    images = tmp_path / "images"
    images.mkdir()
    model = colmap.read_model(exported)
    for im in model.images[:4]:
        i = int(im.name[:6])
        PILImage.fromarray(L.distort_image(a.rgb(i), a.K, lens, a.K, (a.width, a.height))).save(images / im.name)
    sparse = colmap.write_model(tmp_path / "sparse", [colmap.camera_from_K(1, a.K, a.width, a.height, lens)],
                                model.images[:4])
    assert " OPENCV " in (sparse / "cameras.txt").read_text()
    b = fmt.read_sequence(import_reference(sparse, flat_sequence / "mesh.ply", images, tmp_path / "ref").out)
    np.testing.assert_array_equal(b.K, a.K)
    interior = np.zeros((a.height, a.width), bool)
    interior[20:-20, 20:-20] = True
    for i in range(4):
        raw = np.asarray(PILImage.open(images / f"{i:06d}.png")).astype(int)
        err = np.abs(b.rgb(i).astype(int) - a.rgb(i))[interior].mean()
        assert err < 0.3 * np.abs(raw - a.rgb(i))[interior].mean()
        assert_same_depth(a.depth(i), b.depth(i))
    assert b.meta["source"]["lens"] == lens.to_dict()


FISHEYE = L.Lens("OPENCV_FISHEYE", (0.08, -0.03, 0.01, -0.002))


def pinhole_view(img, K_from, K_to, size, interpolation="linear"):
    """What a pinhole camera K_to sees, resampled from the same camera's pinhole image K_from."""
    v, u = np.mgrid[0:size[1], 0:size[0]].astype(np.float64)
    mx = (u - K_to[0, 2]) / K_to[0, 0] * K_from[0, 0] + K_from[0, 2]
    my = (v - K_to[1, 2]) / K_to[1, 1] * K_from[1, 1] + K_from[1, 2]
    return L.remap(img, mx.astype(np.float32), my.astype(np.float32), interpolation)


@pytest.mark.parametrize("balance", [None, 1.0])
def test_opencv_fisheye_camera_end_to_end(flat_sequence, exported, tmp_path, capsys, balance):
    """Fisheye frames (lens.py's forward model) declared OPENCV_FISHEYE: by default undistorted
    to choose_pinhole(balance=0), every pixel seeing the raw image; with --balance 1 (through the
    CLI) to the wider pinhole, whose corners are black with depth 0. Colour and depth match the
    original sequence seen through the output pinhole."""
    a = fmt.read_sequence(flat_sequence)
    size = (a.width, a.height)
    K_raw = a.K.copy()     # a longer focal length than the pinhole's: the fisheye's rim stays < 60 deg
    K_raw[0, 0] = K_raw[1, 1] = 1.5 * a.K[0, 0]
    images = tmp_path / "images"
    images.mkdir()
    model = colmap.read_model(exported)
    for im in model.images[:3]:
        raw = L.distort_image(a.rgb(int(im.name[:6])), a.K, FISHEYE, K_raw, size)
        PILImage.fromarray(raw).save(images / im.name)
    sparse = colmap.write_model(tmp_path / "sparse", [colmap.camera_from_K(1, K_raw, *size, FISHEYE)],
                                model.images[:3])
    assert " OPENCV_FISHEYE " in (sparse / "cameras.txt").read_text()
    out = tmp_path / "ref"
    if balance is None:
        import_reference(sparse, flat_sequence / "mesh.ply", images, out)
    else:
        assert cli.main(["reference", "--colmap", str(sparse), "--mesh", str(flat_sequence / "mesh.ply"),
                         "--images", str(images), "--out", str(out), "--balance", str(balance)]) == 0, \
            capsys.readouterr().err
    b = fmt.read_sequence(out)
    K_out = L.choose_pinhole(K_raw, FISHEYE, size, balance=balance or 0.0)
    np.testing.assert_allclose(b.K, K_out, rtol=1e-12)
    assert b.meta["source"]["pinhole"] == f"lens.choose_pinhole(balance={balance or 0:g})"
    assert b.meta["source"]["lens"] == FISHEYE.to_dict()
    seen = L.sampled_inside(*L.undistort_maps(K_raw, FISHEYE, K_out, size), size)
    assert seen.all() if balance is None else 0.05 < (~seen).mean() < 0.5
    # where the original pinhole also sees it (K_out is wider or narrower than a.K)
    v, u = np.mgrid[0:size[1], 0:size[0]]
    ua = (u - K_out[0, 2]) / K_out[0, 0] * a.K[0, 0] + a.K[0, 2]
    va = (v - K_out[1, 2]) / K_out[1, 1] * a.K[1, 1] + a.K[1, 2]
    both = seen & (ua > 3) & (ua < size[0] - 4) & (va > 3) & (va < size[1] - 4)
    assert both.mean() > 0.3
    for i in range(3):
        rgb, depth = b.rgb(i).astype(int), b.depth(i)
        want_rgb = pinhole_view(a.rgb(i), a.K, K_out, size).astype(int)
        assert np.abs(rgb - want_rgb)[both].mean() < 4
        want_depth = pinhole_view(a.depth(i), a.K, K_out, size, "nearest")
        ok = both & (want_depth > 0) & (depth > 0)
        assert ok.mean() > 0.25
        assert np.median(np.abs(depth[ok] / want_depth[ok] - 1)) < 0.01
        assert (depth[~seen] == 0).all() and (rgb[~seen] == 0).all()


def test_pixels_beyond_the_lens_fold_are_black_with_depth_0(tmp_path):
    """OPENCV k1 = -0.35 with f = 20 px at 40 x 30: the corners' rays are beyond the radius
    where r_d = r (1 - 0.35 r^2) turns back (0.976). The polynomial puts them back inside the
    raw image; before, they took that (mirrored) colour and the depth of their own ray."""
    images = tmp_path / "images"
    images.mkdir()
    PILImage.fromarray(np.full((30, 40, 3), 200, np.uint8)).save(images / "a.png")
    sparse = tmp_path / "sparse"
    write_text(sparse / "cameras.txt", "1 OPENCV 40 30 20 20 20 15 -0.35 0 0 0\n")
    write_text(sparse / "images.txt", "1 1 0 0 0 0 0 0 1 a.png\n\n")
    mesh = write_text(tmp_path / "mesh.obj", "v -500 -500 20\nv 500 -500 20\nv 500 500 20\nv -500 500 20\n"
                                            "f 1 2 3\nf 1 3 4\n")
    s = fmt.read_sequence(import_reference(sparse, mesh, images, tmp_path / "out").out)
    v, u = np.mgrid[0:30, 0:40]
    r = np.hypot(u - 19.5, v - 14.5) / 20.0
    beyond = r >= 1 / np.sqrt(1.05)
    assert beyond.sum() > 50
    rgb, depth = s.rgb(0), s.depth(0)
    assert (depth[beyond] == 0).all() and (rgb[beyond] == 0).all()
    inner = r < 0.85
    assert (depth[inner] == pytest.approx(20.0, rel=1e-5)) and (rgb[inner] == 200).all()


def test_a_crash_midway_leaves_a_folder_readers_refuse(flat_sequence, exported, tmp_path, monkeypatch):
    real_write = fmt.write_depth
    calls = []

    def failing(seq, i, depth):
        calls.append(i)
        if len(calls) == 3:
            raise OSError("disk full")
        return real_write(seq, i, depth)
    monkeypatch.setattr(fmt, "write_depth", failing)
    with pytest.raises(OSError):
        import_reference(exported, flat_sequence / "mesh.ply", flat_sequence / "rgb", tmp_path / "ref")
    with pytest.raises(fmt.FormatError, match="incomplete"):
        fmt.read_sequence(tmp_path / "ref")
    # re-running the same command redoes it, without --overwrite (before: "pass --overwrite")
    monkeypatch.setattr(fmt, "write_depth", real_write)
    import_reference(exported, flat_sequence / "mesh.ply", flat_sequence / "rgb", tmp_path / "ref")
    assert validate(tmp_path / "ref")["frames"] == 16


def test_a_crash_in_the_second_part_is_redone_by_the_same_command(flat_sequence, exported, tmp_path, monkeypatch):
    """Every part is marked incomplete before any is written, so a crash after part 1 is
    finished still leaves a marker: the same command redoes the dataset, another one may not."""
    model = colmap.read_model(exported)
    sparse = colmap.write_model(tmp_path / "sparse", list(model.cameras.values()),
                                [im for im in model.images[:5] if im.name != "000002.png"])
    out = tmp_path / "ref"
    real_write, calls = fmt.write_depth, []

    def failing(seq, i, depth):
        calls.append(seq)
        if len(calls) == 3:   # part_01 has 2 frames: the first of part_02
            raise OSError("disk full")
        return real_write(seq, i, depth)
    monkeypatch.setattr(fmt, "write_depth", failing)
    args = (sparse, flat_sequence / "mesh.ply", flat_sequence / "rgb", out)
    with pytest.raises(OSError):
        import_reference(*args)
    assert fmt.is_sequence(out / "part_01") and fmt.is_incomplete(out / "part_02")
    monkeypatch.setattr(fmt, "write_depth", real_write)
    with pytest.raises(EndosimError, match=r"interrupted sequence made with a different config \(fps\)"):
        import_reference(*args, fps=10)
    import_reference(*args)
    assert validate(out)["frames"] == 4


def test_existing_output_is_refused_without_overwrite_and_user_files_survive(flat_sequence, exported, tmp_path):
    """One rule with the dataset adapters: the same reference again redoes its own OUT; another
    one needs --overwrite, which deletes only the format's own files (before, reference deleted
    the whole folder, notes included)."""
    model = colmap.read_model(exported)
    sparse = colmap.write_model(tmp_path / "sparse", list(model.cameras.values()), model.images[:2])
    args = (sparse, flat_sequence / "mesh.ply", flat_sequence / "rgb", tmp_path / "ref")
    import_reference(*args)
    (tmp_path / "ref" / "notes.txt").write_text("mine")
    import_reference(*args)                                   # the same job: redone
    assert len(fmt.read_sequence(tmp_path / "ref")) == 2
    with pytest.raises(EndosimError, match=r"made with a different config \(fps\); pass --overwrite"):
        import_reference(*args, fps=10)
    import_reference(*args, overwrite=True)
    assert len(fmt.read_sequence(tmp_path / "ref")) == 2
    assert (tmp_path / "ref" / "notes.txt").read_text() == "mine"
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "x.txt").write_text("not a sequence")
    with pytest.raises(EndosimError, match="holds no endosim sequence"):
        import_reference(*args[:3], tmp_path / "other", overwrite=True)
    assert (tmp_path / "other" / "x.txt").exists()


# --------------------------------------------------------------------------------------------
# Bad input: one line naming the file and the problem


@pytest.fixture
def tiny(tmp_path):
    """A valid 2-image model of 8x6 images with a one-triangle mesh."""
    images = tmp_path / "images"
    images.mkdir()
    for name in ("a.png", "b.png"):
        PILImage.fromarray(np.zeros((6, 8, 3), np.uint8)).save(images / name)
    sparse = tmp_path / "sparse"
    write_text(sparse / "cameras.txt", "1 PINHOLE 8 6 10 10 4 3\n")
    write_text(sparse / "images.txt", "1 1 0 0 0 0 0 0 1 a.png\n\n2 1 0 0 0 0 0 1 1 b.png\n\n")
    mesh = write_text(tmp_path / "mesh.obj", "v -50 -50 20\nv 50 -50 20\nv 0 50 20\nf 1 2 3\n")
    return sparse, mesh, images, tmp_path / "out"


def run_cli(capsys, tiny):
    sparse, mesh, images, out = tiny
    code = cli.main(["reference", "--colmap", str(sparse), "--mesh", str(mesh), "--images", str(images),
                     "--out", str(out)])
    err = capsys.readouterr().err.strip()
    return code, err


def test_tiny_model_imports(tiny, capsys):
    code, err = run_cli(capsys, tiny)
    assert code == 0, err
    s = fmt.read_sequence(tiny[3])
    assert len(s) == 2 and (s.depth(0) > 0).any()


def test_missing_cameras_txt(tiny, capsys):
    (tiny[0] / "cameras.txt").unlink()
    code, err = run_cli(capsys, tiny)
    assert code == 1 and len(err.splitlines()) == 1 and "cameras.txt: missing" in err


def test_line_that_does_not_parse(tiny, capsys):
    write_text(tiny[0] / "images.txt", "1 1 0 0 0 0 0 0 1 a.png\n\n2 1 0 0 zero 0 0 1 1 b.png\n\n")
    code, err = run_cli(capsys, tiny)
    assert code == 1 and len(err.splitlines()) == 1 and "images.txt:3: a number does not parse" in err


def test_unsupported_camera_model(tiny, capsys):
    write_text(tiny[0] / "cameras.txt", "1 FOV 8 6 10 10 4 3 0.9\n")
    code, err = run_cli(capsys, tiny)
    assert code == 1 and "cameras.txt:1: unsupported camera model FOV" in err


def test_image_missing_from_images_dir(tiny, capsys):
    (tiny[2] / "b.png").unlink()
    code, err = run_cli(capsys, tiny)
    assert code == 1 and "images.txt:3: image 'b.png' is not in" in err


def test_mesh_that_does_not_load(tiny, capsys):
    write_text(tiny[1].with_suffix(".ply"), "ply\nthis is not a mesh\n")
    code, err = run_cli(capsys, (tiny[0], tiny[1].with_suffix(".ply"), tiny[2], tiny[3]))
    assert code == 1 and len(err.splitlines()) == 1 and "mesh.ply: mesh does not load" in err


def test_images_with_several_cameras(tiny, capsys):
    write_text(tiny[0] / "cameras.txt", "1 PINHOLE 8 6 10 10 4 3\n2 PINHOLE 8 6 11 10 4 3\n")
    write_text(tiny[0] / "images.txt", "1 1 0 0 0 0 0 0 1 a.png\n\n2 1 0 0 0 0 0 1 2 b.png\n\n")
    code, err = run_cli(capsys, tiny)
    assert code == 1 and "cameras.txt: the images use 2 different cameras" in err
    # two ids with the same parameters are one camera
    write_text(tiny[0] / "cameras.txt", "1 PINHOLE 8 6 10 10 4 3\n2 PINHOLE 8 6 10 10 4 3\n")
    code, err = run_cli(capsys, tiny)
    assert code == 0, err


def test_image_of_the_wrong_size(tiny, capsys):
    PILImage.fromarray(np.zeros((7, 8, 3), np.uint8)).save(tiny[2] / "b.png")
    code, err = run_cli(capsys, tiny)
    assert code == 1 and "b.png: image is 8x7, but its COLMAP camera is 8x6" in err
    assert not fmt.is_sequence(tiny[3])


def test_export_colmap_command(flat_sequence, tmp_path, capsys):
    assert cli.main(["export-colmap", str(flat_sequence), "--out", str(tmp_path / "sp")]) == 0
    model = colmap.read_model(tmp_path / "sp")
    assert len(model.images) == 16 and model.cameras[1].params[2] == 144.0   # 288 / 2


# --------------------------------------------------------------------------------------------
# Binary models (cameras.bin, images.bin): a writer of the test's own, from COLMAP's layout
# (src/colmap/scene/reconstruction_io.cc, WriteCamerasBinary / WriteImagesBinary)

MODEL_ID = {"SIMPLE_PINHOLE": 0, "PINHOLE": 1, "SIMPLE_RADIAL": 2, "RADIAL": 3, "OPENCV": 4, "OPENCV_FISHEYE": 5}


def write_binary_model(sparse, cameras, images, points2d=2):
    """cameras.bin, images.bin (each image with `points2d` dummy 2D points) and an empty points3D.bin."""
    sparse.mkdir(parents=True, exist_ok=True)
    cams = struct.pack("<Q", len(cameras))
    for c in cameras:
        cams += struct.pack("<IiQQ", c.camera_id, MODEL_ID[c.model], c.width, c.height)
        cams += struct.pack(f"<{len(c.params)}d", *c.params)
    imgs = struct.pack("<Q", len(images))
    for im in images:
        imgs += struct.pack("<I7dI", im.image_id, *im.q_wxyz, *im.t, im.camera_id)
        imgs += im.name.encode("utf-8") + b"\0" + struct.pack("<Q", points2d)
        for k in range(points2d):
            imgs += struct.pack("<ddQ", 1.5 * k, 2.5 * k, 2**64 - 1)   # point3D_id -1: not triangulated
    (sparse / "cameras.bin").write_bytes(cams)
    (sparse / "images.bin").write_bytes(imgs)
    (sparse / "points3D.bin").write_bytes(struct.pack("<Q", 0))
    return sparse


def test_binary_model_reads_as_its_text_twin(tmp_path):
    text = tmp_path / "txt"
    write_text(text / "cameras.txt", "1 PINHOLE 8 6 10 11 4.25 3.5\n2 OPENCV 8 6 9 9 4 3 0.1 -0.02 0.001 0.002\n")
    write_text(text / "images.txt", f"7 {SQ} {SQ} 0 0 1 2 3 2 a b.png\n\n3 1 0 0 0 -1 0 4 1 c.png\n\n")
    m_txt = colmap.read_model(text)
    m_bin = colmap.read_model(write_binary_model(tmp_path / "bin", list(m_txt.cameras.values()), m_txt.images))
    assert m_bin.cameras == m_txt.cameras
    assert [(i.image_id, i.q_wxyz, i.t, i.camera_id, i.name) for i in m_bin.images] == \
        [(i.image_id, i.q_wxyz, i.t, i.camera_id, i.name) for i in m_txt.images]
    assert m_bin.images[0].name == "a b.png"        # names may hold spaces: they end at the NUL


@pytest.mark.parametrize("damage, where", [
    ("truncated", r"images\.bin: truncated at byte"),
    ("model", r"cameras\.bin: camera 1: unsupported camera model FOV"),
    ("extra", r"cameras\.bin: 3 bytes after the last record"),
    ("no_images", r"images\.bin: missing"),
    ("camera", r"images\.bin \(image 2\): image 'b\.png' uses camera 5, which cameras\.bin does not define"),
])
def test_damaged_binary_model_is_one_line_naming_the_file(tiny, capsys, damage, where):
    sparse = tiny[0]
    model = colmap.read_model(sparse)
    for name in ("cameras.txt", "images.txt"):
        (sparse / name).unlink()
    images = model.images
    if damage == "camera":
        images = [images[0], colmap.Image(2, images[1].q_wxyz, images[1].t, 5, "b.png")]
    write_binary_model(sparse, list(model.cameras.values()), images)
    cams, imgs = sparse / "cameras.bin", sparse / "images.bin"
    if damage == "truncated":
        imgs.write_bytes(imgs.read_bytes()[:-5])
    elif damage == "model":
        data = bytearray(cams.read_bytes())
        data[12:16] = struct.pack("<i", 7)
        cams.write_bytes(bytes(data))
    elif damage == "extra":
        cams.write_bytes(cams.read_bytes() + b"abc")
    elif damage == "no_images":
        imgs.unlink()
    code, err = run_cli(capsys, tiny)
    assert code == 1 and len(err.splitlines()) == 1, err
    assert __import__("re").search(where, err), err


def test_text_and_binary_models_give_identical_sequences(flat_sequence, exported, tmp_path, capsys):
    """`endosim reference` on the exported text model and on the same model written binary."""
    model = colmap.read_model(exported)
    binary = write_binary_model(tmp_path / "bin", list(model.cameras.values()), model.images)
    outs = {}
    for kind, sparse in (("txt", exported), ("bin", binary)):
        outs[kind] = tmp_path / f"ref_{kind}"
        assert cli.main(["reference", "--colmap", str(sparse), "--mesh", str(flat_sequence / "mesh.ply"),
                         "--images", str(flat_sequence / "rgb"),
                         "--out", str(outs[kind])]) == 0, capsys.readouterr().err
    a, b = fmt.read_sequence(outs["txt"]), fmt.read_sequence(outs["bin"])
    assert len(a) == len(b) == 16
    np.testing.assert_array_equal(a.K, b.K)
    np.testing.assert_array_equal(a.poses, b.poses)
    assert (outs["txt"] / "poses.txt").read_bytes() == (outs["bin"] / "poses.txt").read_bytes()
    for i in range(16):
        np.testing.assert_array_equal(a.rgb(i), b.rgb(i))
        np.testing.assert_array_equal(a.depth(i), b.depth(i))
    ca, cb = a.meta["source"]["colmap"], b.meta["source"]["colmap"]
    assert (ca.pop("model_files"), cb.pop("model_files")) == ("txt", "bin")
    ca.pop("sparse_dir"), cb.pop("sparse_dir")
    assert ca == cb


def test_opencv_fisheye_camera_kept_with_keep_lens(flat_sequence, exported, tmp_path, capsys):
    """--keep-lens: the fisheye images are copied untouched, the lens is meta.json's camera, and
    the depth is range along each raw pixel's ray: the point it gives lies where the original
    pinhole sequence's depth puts it."""
    a = fmt.read_sequence(flat_sequence)
    size = (a.width, a.height)
    K_raw = a.K.copy()
    K_raw[0, 0] = K_raw[1, 1] = 1.5 * a.K[0, 0]
    images = tmp_path / "images"
    images.mkdir()
    model = colmap.read_model(exported)
    raws = []
    for im in model.images[:2]:
        raws.append(L.distort_image(a.rgb(int(im.name[:6])), a.K, FISHEYE, K_raw, size))
        PILImage.fromarray(raws[-1]).save(images / im.name)
    sparse = colmap.write_model(tmp_path / "sparse", [colmap.camera_from_K(1, K_raw, *size, FISHEYE)],
                                model.images[:2])
    out = tmp_path / "ref"
    assert cli.main(["reference", "--colmap", str(sparse), "--mesh", str(flat_sequence / "mesh.ply"),
                     "--images", str(images), "--out", str(out), "--keep-lens"]) == 0, capsys.readouterr().err
    b = fmt.read_sequence(out)
    assert b.depth_kind == "range" and L.lens_from_camera_meta(b.meta["camera"]) == FISHEYE
    np.testing.assert_allclose(b.K, K_raw, rtol=1e-12)
    rays = L.pixel_ray_grid(K_raw, FISHEYE, size)
    for i in range(2):
        np.testing.assert_array_equal(b.rgb(i), raws[i])
        X = rays * b.depth(i)[..., None]                         # camera-frame points, mm
        uv = np.round(L.project_points(X, a.K, L.Lens())).astype(int)
        inside = ((b.depth(i) > 0) & (uv[..., 0] >= 0) & (uv[..., 0] < size[0])
                  & (uv[..., 1] >= 0) & (uv[..., 1] < size[1]))
        assert inside.mean() > 0.5
        z_pinhole = a.depth(i)[uv[..., 1][inside], uv[..., 0][inside]]
        assert np.median(np.abs(X[..., 2][inside] / z_pinhole - 1)) < 0.01
    with pytest.raises(EndosimError, match="keep-lens"):
        import_reference(sparse, flat_sequence / "mesh.ply", images, tmp_path / "x", balance=0.5, keep_lens=True)
