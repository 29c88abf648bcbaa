"""SCARED, Hamlyn and EndoSLAM importers: fixtures written in each dataset's documented layout from
one known scene (a textured tilted plane seen by a moving camera), conversions checked against
hand-computed values, bad input refused in one line before any output, and `endosim check` run
on every import (verdicts asserted where the import has metric depth and poses, the refusal
where it has not)."""

from __future__ import annotations

import json
import tarfile

import cv2
import numpy as np
import pytest
from PIL import Image

from cli import main
from endosim import EndosimError, format as fmt
from endosim.check import check_sequence
from endosim.rotations import rotation_to_quat

W, H = 96, 80
K = np.array([[90.0, 0.0, 47.5], [0.0, 92.0, 39.5], [0.0, 0.0, 1.0]])
PLANE_Z0, PLANE_SLOPE = 40.0, 0.3          # world plane z = 40 + 0.3 x (mm)
N = 6


def rot_y(deg):
    a = np.radians(deg)
    return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])


def camera_poses(n=N):
    """OpenCV camera-to-world, mm: frame 0 is the world (a keyframe), then a slow push and turn."""
    P = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        P[i, :3, :3] = rot_y(0.8 * i)
        P[i, :3, 3] = [0.4 * i, -0.2 * i, 0.8 * i]
    return P


def height(x, y):
    """The surface: world z = 40 + 0.3 x + a relief of folds (mm), so depth has edges to align."""
    return PLANE_Z0 + PLANE_SLOPE * x + 1.5 * np.sin(0.6 * x) * np.cos(0.45 * y)


def texture(X):
    x, y = X[..., 0], X[..., 1]
    return np.stack([0.8 + 0.2 * np.sin(x * 0.9) * np.cos(y * 0.7), 0.7 + 0.2 * np.cos(x * 0.6 + y * 0.5),
                     0.6 + 0.2 * np.sin(y * 0.8 - x * 0.3)], -1)


def hit_plane(rays_cam, P):
    """Camera-frame rays (..., 3) of the camera P -> world points on the surface, camera z, shading."""
    d = rays_cam @ P[:3, :3].T
    o = P[:3, 3]
    t = (PLANE_Z0 - o[2]) / d[..., 2]
    for _ in range(60):        # fixed point on t: o_z + t d_z = height(o_xy + t d_xy)
        X = o + t[..., None] * d
        t = t + 0.5 * (height(X[..., 0], X[..., 1]) - X[..., 2]) / d[..., 2]
    X = o + t[..., None] * d
    e = 1e-4
    gx = (height(X[..., 0] + e, X[..., 1]) - height(X[..., 0] - e, X[..., 1])) / (2 * e)
    gy = (height(X[..., 0], X[..., 1] + e) - height(X[..., 0], X[..., 1] - e)) / (2 * e)
    n = np.stack([-gx, -gy, np.ones_like(gx)], -1)
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    to_light = -X              # a light fixed at the world origin: brightness does not change with the view
    r = np.linalg.norm(to_light, axis=-1)
    shade = np.abs(np.sum(n * to_light, -1)) / r / (r / PLANE_Z0) ** 2    # Lambert, cos / r^2
    return X, t * rays_cam[..., 2], shade


def pixel_rays(K, dist=None, w=W, h=H):
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    uv = np.stack([u, v], -1).reshape(-1, 1, 2)
    if dist is None:
        xy = (uv.reshape(-1, 2) - K[:2, 2]) / np.diag(K)[:2]
    else:
        xy = cv2.undistortPointsIter(uv, K, dist, None, None,
                                     (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)).reshape(-1, 2)
    return np.concatenate([xy, np.ones((len(xy), 1))], 1).reshape(h, w, 3)


def render(P, K, dist=None, w=W, h=H):
    X, z, shade = hit_plane(pixel_rays(K, dist, w, h), P)
    return np.clip(200 * texture(X) * shade[..., None], 0, 255).astype(np.uint8), z


def statuses(result):
    return {k: result[k]["verdict"].status for k in ("photometric", "depth", "alignment")}


# ---- SCARED -------------------------------------------------------------------------------------

D1 = np.array([-0.02, 0.01, 0.0, 0.0, 0.0])


def write_scared(root, dataset=1, n=N, tar=True, poses=None):
    kf = root / f"dataset_{dataset}" / "keyframe_1"
    (kf / "data").mkdir(parents=True)
    fs = cv2.FileStorage(str(kf / "endoscope_calibration.yaml"), cv2.FILE_STORAGE_WRITE)
    for name, m in (("M1", K), ("D1", D1[None]), ("M2", K), ("D2", D1[None]), ("R", np.eye(3)),
                    ("T", np.array([[-4.0], [0.0], [0.0]]))):
        fs.write(name, m)
    fs.release()
    P = camera_poses(n) if poses is None else poses
    # the keyframe cloud: one point per raw pixel of frame 0 (left camera frame = world), a nan row
    X0 = hit_plane(pixel_rays(K, D1), P[0])[0]
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in X0.reshape(-1, 3)]
    lines[:W] = ["v nan nan nan"] * W
    (kf / "point_cloud.obj").write_text("\n".join(lines) + "\n")
    writer = cv2.VideoWriter(str(kf / "data" / "rgb.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 25, (W, 2 * H))
    for i in range(n):
        left, _ = render(P[i], K, D1)
        right = np.zeros_like(left)
        writer.write(np.ascontiguousarray(np.concatenate([left, right])[..., ::-1]))   # BGR
    writer.release()
    jsons = {f"frame_data{i:06d}.json": json.dumps({"camera-pose": np.linalg.inv(P[i]).tolist(),
                                                    "camera-calibration": {"KL": K.tolist()}}) for i in range(n)}
    if tar:
        import io
        with tarfile.open(kf / "data" / "frame_data.tar.gz", "w:gz") as t:
            for name, text in jsons.items():
                data = text.encode()
                info = tarfile.TarInfo(f"frame_data/{name}")
                info.size = len(data)
                t.addfile(info, io.BytesIO(data))
    else:
        (kf / "data" / "frame_data").mkdir()
        for name, text in jsons.items():
            (kf / "data" / "frame_data" / name).write_text(text)
    return kf


@pytest.fixture(scope="module")
def scared_import(tmp_path_factory):
    from real.scared import import_scared
    root = tmp_path_factory.mktemp("scared")
    kf = write_scared(root)
    return import_scared(kf, root / "out", progress=False)


def test_scared_conversion(scared_import):
    seq = fmt.read_sequence(scared_import)
    assert len(seq) == N and (seq.width, seq.height) == (W, H)
    np.testing.assert_allclose(seq.K, K)                                 # M1, pinhole after undistortion
    np.testing.assert_allclose(seq.poses, camera_poses(), atol=1e-6)      # inv(camera-pose), mm
    # depth: the plane's z at pixel centres of the pinhole, within what rounding each point to a
    # pixel costs (the plane's z changes by < 0.5 px of slope there); frame 0 is the keyframe itself
    for i in (0, 3, 5):
        _, z = render(camera_poses()[i], K)
        d = seq.depth(i)
        ok = d > 0
        assert ok.mean() > 0.6
        err = np.abs(d[ok] - z[ok])
        assert np.median(err) < 0.1 and err.max() < 1.0, (i, np.median(err), err.max())
    # colour: undistorted frames match the pinhole render (mp4 compression aside)
    rgb0, _ = render(camera_poses()[0], K)
    inner = (slice(8, -8), slice(8, -8))
    got = seq.rgb(0)[inner].astype(float)
    assert np.abs(got - rgb0[inner]).mean() < 8 < np.abs(got[..., ::-1] - rgb0[inner]).mean()   # RGB order
    src = seq.meta["source"]
    assert src["dataset_number"] == 1 and "known_issue" not in src and src["keyframe_depth_frames"] == [0]


def test_scared_passes_endosim_check(scared_import):
    result = check_sequence(scared_import)
    assert statuses(result) == {"photometric": "consistent", "depth": "consistent", "alignment": "consistent"}, \
        {k: result[k]["verdict"].text() for k in ("photometric", "depth", "alignment")}


def test_scared_datasets_4_and_5_are_flagged(tmp_path, capsys):
    from real.scared import import_scared
    kf = write_scared(tmp_path, dataset=4, n=2, tar=False)   # extracted frame_data/ is read too
    meta = fmt.read_meta(import_scared(kf, tmp_path / "out", progress=False))
    assert "datasets 4 and 5" in meta["source"]["known_issue"]
    assert "warning" in capsys.readouterr().err


def test_scared_bad_input(tmp_path, capsys):
    kf = write_scared(tmp_path, n=2)
    out = tmp_path / "out"
    (kf / "data" / "frame_data.tar.gz").unlink()
    assert main(["import", "scared", str(kf), "--out", str(out), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("endosim: error: ") and "frame_data.tar.gz: missing" in err and err.count("\n") == 1
    assert not out.exists()
    kf2 = write_scared(tmp_path / "b", n=2, tar=False)
    (kf2 / "data" / "frame_data" / "frame_data000001.json").write_text('{"camera-pose": [[1, 0], [0, 1]]}')
    assert main(["import", "scared", str(kf2), "--out", str(out), "--quiet"]) == 1
    assert "frame_data000001.json" in capsys.readouterr().err and not out.exists()
    (kf2 / "data" / "frame_data" / "frame_data000001.json").unlink()
    (kf2 / "data" / "frame_data" / "frame_data000002.json").write_text('{}')
    assert main(["import", "scared", str(kf2), "--out", str(out), "--quiet"]) == 1
    assert "frame 1 is missing" in capsys.readouterr().err
    kf3 = write_scared(tmp_path / "c", n=2)
    fs = cv2.FileStorage(str(kf3 / "endoscope_calibration.yaml"), cv2.FILE_STORAGE_WRITE)
    fs.write("D1", D1[None])
    fs.release()
    assert main(["import", "scared", str(kf3), "--out", str(out), "--quiet"]) == 1
    assert "no 3x3 left camera matrix M1" in capsys.readouterr().err and not out.exists()


def test_scared_needs_overwrite(tmp_path, capsys):
    kf = write_scared(tmp_path, n=2)
    out = tmp_path / "out"
    assert main(["import", "scared", str(kf), "--out", str(out), "--quiet"]) == 0
    assert main(["import", "scared", str(kf), "--out", str(out), "--quiet", "--size", "48x40"]) == 1
    assert "--overwrite" in capsys.readouterr().err
    assert main(["import", "scared", str(kf), "--out", str(out), "--quiet", "--size", "48x40",
                 "--overwrite"]) == 0
    assert fmt.read_sequence(out).width == 48


# ---- Hamlyn -------------------------------------------------------------------------------------

def write_hamlyn(root, n=N, start=5):
    seq = root / "rectified01"
    for d in ("image01", "depth01", "image02", "depth02"):
        (seq / d).mkdir(parents=True)
    np.savetxt(seq / "intrinsics.txt", K)
    for i in range(n):
        rgb, z = render(camera_poses(n)[i], K)
        Image.fromarray(rgb).save(seq / "image01" / f"{start + i:010d}.jpg", quality=95)
        code = np.rint(z).astype(np.uint16)
        code[0, :4] = 300           # saturated
        code[1, :4] = 0             # no depth
        cv2.imwrite(str(seq / "depth01" / f"{start + i:010d}.png"), code)
    return seq


def test_hamlyn_conversion_and_check(tmp_path, capsys):
    from real.hamlyn import import_hamlyn
    src = write_hamlyn(tmp_path)
    out = import_hamlyn(src, tmp_path / "out", progress=False)
    seq = fmt.read_sequence(out)
    assert len(seq) == N and not seq.has_poses and seq.depth_unit == "mm"
    np.testing.assert_allclose(seq.K, K)
    _, z = render(camera_poses()[2], K)
    d = seq.depth(2)
    assert (d[0, :4] == 0).all() and (d[1, :4] == 0).all()                # saturation and 0 -> no depth
    np.testing.assert_array_equal(d[2:], np.rint(z[2:]).astype(np.float32))  # uint16 = mm
    assert seq.meta["source"]["first_frame_number"] == 5
    # endosim check on it: no poses, so only the RGB/depth alignment runs, and agrees
    result = check_sequence(out)
    assert result["alignment"]["verdict"].status == "consistent", result["alignment"]["verdict"].text()
    assert [result[k]["verdict"].status for k in ("photometric", "depth")] == ["not checked"] * 2
    assert "no poses" in result["depth"]["verdict"].why
    assert main(["check", str(out), "--out", str(tmp_path / "chk")]) == 0
    # --strict wants every check consistent: the two that need poses were not run
    assert main(["check", str(out), "--out", str(tmp_path / "chk2"), "--strict"]) == 1


def test_hamlyn_bad_input(tmp_path, capsys):
    src = write_hamlyn(tmp_path, n=3)
    out = tmp_path / "out"
    (src / "depth01" / f"{6:010d}.png").unlink()
    assert main(["import", "hamlyn", str(src), "--out", str(out), "--quiet"]) == 1
    assert "0000000006.png: missing" in capsys.readouterr().err and not out.exists()
    src2 = write_hamlyn(tmp_path / "b", n=3)
    (src2 / "image01" / f"{6:010d}.jpg").unlink()
    assert main(["import", "hamlyn", str(src2), "--out", str(out), "--quiet"]) == 1
    assert "frame 0000000006 is missing" in capsys.readouterr().err
    src3 = write_hamlyn(tmp_path / "c", n=2)
    (src3 / "intrinsics.txt").write_text("90 0 47.5\n0 92 39.5\n")
    assert main(["import", "hamlyn", str(src3), "--out", str(out), "--quiet"]) == 1
    assert "intrinsics.txt: expected 3 rows" in capsys.readouterr().err and not out.exists()


# ---- EndoSLAM -----------------------------------------------------------------------------------

FLIP = np.diag([1.0, -1.0, 1.0, 1.0])
UNIT_MM, DEPTH_FAR = 10.0, 8.0        # 1 Unity unit = 10 mm; depth 1.0 = 8 units = 80 mm


def write_endoslam(root, n=N, eight_bit=False, rows=None):
    organ = root / "UnityCam" / "Colon"
    for d in ("Frames", "Pixelwise Depths", "Poses"):
        (organ / d).mkdir(parents=True)
    (root / "UnityCam" / "Calibration").mkdir()
    (root / "UnityCam" / "Calibration" / "cam.txt").write_text(",".join(f"{v:g}" for v in K.ravel()))
    P = camera_poses(n)
    Pu = FLIP @ P @ FLIP                                   # OpenCV -> Unity (T is its own inverse)
    q = rotation_to_quat(Pu[:, :3, :3])
    lines = ["tX,tY,tZ,rX,rY,rZ,rW,time(s)"] + [
        ",".join(f"{v:.9g}" for v in [*(Pu[i, :3, 3] / UNIT_MM), *q[i], i * 0.02]) for i in range(n)]
    if rows is not None:
        lines = lines[:rows + 1]
    (organ / "Poses" / "colon_position_rotation.csv").write_text("\n".join(lines) + "\n")
    for i in range(n):
        rgb, z = render(P[i], K)
        Image.fromarray(rgb).save(organ / "Frames" / f"image_{i + 1:04d}.png")
        v = z / UNIT_MM / DEPTH_FAR
        if eight_bit:
            code = np.rint(v * 255).astype(np.uint8)
            Image.fromarray(np.stack([code, code, code, np.full_like(code, 255)], -1), "RGBA").save(
                organ / "Pixelwise Depths" / f"aov_image_{i + 1:04d}.png")
        else:
            cv2.imwrite(str(organ / "Pixelwise Depths" / f"aov_image_{i + 1:04d}.png"),
                        np.rint(v * 65535).astype(np.uint16))
    return organ


def test_endoslam_metric_conversion_and_check(tmp_path):
    from real.endoslam import import_endoslam
    src = write_endoslam(tmp_path)
    out = import_endoslam(src, tmp_path / "out", depth_far=DEPTH_FAR, unit_mm=UNIT_MM, progress=False)
    seq = fmt.read_sequence(out)
    assert seq.depth_unit == "mm" and seq.has_poses and len(seq) == N
    np.testing.assert_allclose(seq.K, K)
    np.testing.assert_allclose(seq.poses, camera_poses(), atol=1e-6)      # Unity -> OpenCV, units -> mm
    _, z = render(camera_poses()[4], K)
    np.testing.assert_allclose(seq.depth(4), z, atol=DEPTH_FAR * UNIT_MM / 65535)   # 16-bit quantisation
    result = check_sequence(out)
    assert statuses(result) == {"photometric": "consistent", "depth": "consistent", "alignment": "consistent"}, \
        {k: result[k]["verdict"].text() for k in ("photometric", "depth", "alignment")}


def test_endoslam_without_a_scale_is_relative(tmp_path, capsys):
    from real.endoslam import import_endoslam
    src = write_endoslam(tmp_path, n=3, eight_bit=True)
    seq = fmt.read_sequence(import_endoslam(src, tmp_path / "rel", progress=False))
    assert seq.depth_unit == "relative" and not seq.has_poses             # depth 0..1, poses left out
    _, z = render(camera_poses(3)[1], K)
    np.testing.assert_allclose(seq.depth(1), np.rint(z / UNIT_MM / DEPTH_FAR * 255) / 255, atol=1e-6)
    result = check_sequence(tmp_path / "rel")           # relative, no poses: the alignment only
    assert result["alignment"]["verdict"].status == "consistent", result["alignment"]["verdict"].text()
    assert result["photometric"]["verdict"].status == "not checked"
    # depth_far alone: depth and translations in Unity units, one unknown factor, poses kept
    seq = fmt.read_sequence(import_endoslam(src, tmp_path / "units", depth_far=DEPTH_FAR, progress=False))
    assert seq.depth_unit == "relative" and seq.has_poses
    np.testing.assert_allclose(seq.poses[:, :3, 3], camera_poses(3)[:, :3, 3] / UNIT_MM, atol=1e-7)
    result = check_sequence(tmp_path / "units")
    assert "not mm" in result["depth"]["verdict"].why and result["alignment"]["verdict"].status == "consistent"


def test_endoslam_bad_input(tmp_path, capsys):
    src = write_endoslam(tmp_path, n=3, rows=2)
    out = tmp_path / "out"
    assert main(["import", "endoslam", str(src), "--out", str(out), "--quiet", "--depth-far", "8"]) == 1
    err = capsys.readouterr().err
    assert "has 2 poses but" in err and "3 frames" in err and not out.exists()
    assert main(["import", "endoslam", str(src), "--out", str(out), "--quiet", "--unit-mm", "10"]) == 1
    assert "--unit-mm needs --depth-far" in capsys.readouterr().err.replace("depth_far", "--depth-far")
    assert main(["import", "endoslam", str(src), "--out", str(out), "--quiet", "--depth-far", "-1"]) == 1
    assert "--depth-far must be a positive number" in capsys.readouterr().err
    csv = src / "Poses" / "colon_position_rotation.csv"
    csv.write_text("x,y,z\n1,2,3\n")
    assert main(["import", "endoslam", str(src), "--out", str(out), "--quiet"]) == 1
    assert "colon_position_rotation.csv: line 1 must be the header" in capsys.readouterr().err
    assert not out.exists()
    with pytest.raises(EndosimError, match="aov_image_0002.png: missing"):
        from real.endoslam import import_endoslam
        src2 = write_endoslam(tmp_path / "b", n=3)
        (src2 / "Pixelwise Depths" / "aov_image_0002.png").unlink()
        import_endoslam(src2, out, progress=False)
