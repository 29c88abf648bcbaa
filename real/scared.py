"""SCARED -> sequence format v1 (a converted copy of one keyframe's video; the source is only read).

SCARED (Allan et al., "Stereo Correspondence and Reconstruction of Endoscopic Data Challenge",
MICCAI 2019 EndoVis, arXiv 2101.01133; data from https://endovissub2019-scared.grand-challenge.org):
a da Vinci Xi stereo endoscope on porcine cadavers, ground truth from structured light at one
keyframe per video. The release is not public code, so the layout and conventions are read from
the community toolkit that the challenge's users share, github.com/dimitrisPs/scared_toolkit
(README "Initial file structure", ``scaredtk/io.py``, ``scaredtk/calibrator.py``,
``scaredtk/convertions.py``, ``scripts/generate_sequence_dataset.py``). One keyframe is a folder
``dataset_<d>/keyframe_<k>`` holding::

    endoscope_calibration.yaml   OpenCV FileStorage: M1 (or K1), D1 left camera; M2, D2, R, T
    point_cloud.obj              "v x y z" per pixel of the left keyframe image, mm, left camera
                                 frame; unknown points are nan (README "Pointclouds")
    Left_Image.png, left_depth_map.tiff, ...   (not read here)
    data/rgb.mp4                 the stereo video, left on TOP of right (io.py StereoVideoCapture,
                                 "vertical" by default; the left is the first / top half)
    data/frame_data.tar.gz       frame_dataNNNNNN.json per video frame: "camera-pose" (4x4) and
                                 "camera-calibration" (io.py load_pose_sequence reads
                                 "camera-pose", the frame number from the member name's digits)
    data/scene_points.tar.gz     the challenge's own interpolated ground truth (not read here)

``data/frame_data/`` (the same JSON files extracted, as e.g. github.com/Ruyi-Zha/endosurf
``data/scared2019/preprocess.py`` reads them) is read when there is no tarball.

Poses. ``camera-pose`` maps points of the keyframe's left camera to the frame's camera:
``scripts/generate_sequence_dataset.py`` moves the keyframe cloud into frame i by
``transform_pts(point_cloud, camera_pose_i)`` (X_i = M_i X_kf, ``convertions.py``), and endosurf
inverts it to a camera-to-world matrix (``c2w = inv(camera-pose)``). So here the world is the
keyframe's left camera (OpenCV axes: the cloud projects through K as ``u = fx x / z + cx``) and
the pose of frame i is ``inv(camera-pose_i)``, millimetres as the cloud.

Depth. The ground truth is the keyframe's point cloud; the depth of frame i is that cloud moved
into frame i by its pose and projected through the pinhole K (each point to the pixel its
projection rounds to, the nearest surface kept where several land), as the toolkit's
``generate_sequence_dataset.py`` does (it notes its result is not bit-equal to the challenge's
``scene_points`` files, "possibly due to numerical precision"). So every frame's depth comes
from the keyframe; only the keyframe itself (frame 0) is a measurement. The known weakness of
SCARED's interpolated ground truth (it drifts from the images as the kinematic poses do) is
therefore in these depth maps too, and ``endosim check`` is how to see it.

Camera. K = M1 and the distortion D1 (OpenCV's k1 k2 p1 p2 [k3 ...]) of the left camera. The
frames are undistorted to the pinhole K (same K; OpenCV's ``initUndistortRectifyMap``, colour
bilinear), the depth is projected through that pinhole, so frames and depth agree. Pixels that
see no raw pixel are black and have no depth.

Known-bad data. Datasets 4 and 5 have a wrong calibration (the challenge's documentation, as
quoted in github.com/BeileiCui/SurgicalDINO issue 10: "there are issues with the intrinsic
parameters in datasets 4 and 5"; the toolkit keeps a notebook to repair them,
``notebooks/fix_ds4_5.ipynb``). Their imports are flagged in meta.json (``source.known_issue``)
and the import prints a warning; the dataset number is read from the ``dataset_<d>`` folder name.
"""

from __future__ import annotations

import json
import re
import sys
import tarfile
from pathlib import Path

import numpy as np

from endosim import lens as lenses
from endosim.rotations import rigid_inverse
from real.adapters import DatasetError, orthonormalize, output_size, read_text, resize_frame, versions, write_converted

__all__ = [
    "CALIBRATION_FILE", "CLOUD_FILE", "VIDEO_FILE", "FRAME_DATA_TAR", "POSE_KEY", "read_calibration", "read_cloud",
    "read_frame_poses", "splat_depth", "dataset_number", "import_scared",
]

CALIBRATION_FILE = "endoscope_calibration.yaml"
CLOUD_FILE = "point_cloud.obj"
VIDEO_FILE = Path("data") / "rgb.mp4"
FRAME_DATA_TAR = Path("data") / "frame_data.tar.gz"
FRAME_DATA_DIR = Path("data") / "frame_data"
POSE_KEY = "camera-pose"
KNOWN_BAD_DATASETS = (4, 5)
KNOWN_ISSUE = ("SCARED datasets 4 and 5 have a wrong calibration (the challenge's documentation; "
               "scared_toolkit notebooks/fix_ds4_5.ipynb): their depth and poses do not agree with the images")
ROTATION_SLACK = 1e-3   # JSON rotations are printed in full; more than this is no rotation


def read_calibration(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """endoscope_calibration.yaml -> (K (3, 3), D (n,)) of the left camera (M1 or K1, D1)."""
    import cv2
    if not path.is_file():
        raise DatasetError(f"{path}: missing (SCARED keeps the calibration in each keyframe folder)")
    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
        try:
            K = fs.getNode("M1").mat()
            if K is None:
                K = fs.getNode("K1").mat()
            D = fs.getNode("D1").mat()
        finally:
            fs.release()
    except cv2.error as e:
        raise DatasetError(f"{path}: unreadable OpenCV YAML ({' '.join(str(e).split())[:120]})") from None
    if K is None or K.shape != (3, 3):
        raise DatasetError(f"{path}: no 3x3 left camera matrix M1 (or K1)")
    if D is None or D.size not in (4, 5, 8, 12, 14):
        raise DatasetError(f"{path}: no left distortion D1 with 4, 5, 8, 12 or 14 coefficients")
    K = K.astype(np.float64)
    if not (np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0, 0, 1])
            and K[1, 0] == 0):
        raise DatasetError(f"{path}: M1 is not a camera matrix [[fx, s, cx], [0, fy, cy], [0, 0, 1]]: {K.tolist()}")
    D = D.astype(np.float64).ravel()
    if not np.isfinite(D).all():
        raise DatasetError(f"{path}: D1 has non-finite values")
    return K, D


def read_cloud(path: Path) -> np.ndarray:
    """point_cloud.obj -> (N, 3) float64 mm, the points with all coordinates known (nan skipped)."""
    text = read_text(path, "missing (SCARED's keyframe point cloud)")
    pts = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        fields = line.split()
        if not fields or fields[0] != "v":
            continue
        try:
            xyz = [float(f) for f in fields[1:4]]
        except ValueError:
            raise DatasetError(f"{path}: line {lineno}: not a number in {line.strip()!r}") from None
        if len(fields) < 4:
            raise DatasetError(f"{path}: line {lineno}: a vertex needs x y z, got {line.strip()!r}")
        if np.isfinite(xyz).all():
            pts.append(xyz)
    if not pts:
        raise DatasetError(f"{path}: no vertex with known coordinates")
    X = np.asarray(pts, dtype=np.float64)
    if not (X[:, 2] > 0).any():
        raise DatasetError(f"{path}: no point in front of the camera (z > 0); not a left-camera cloud in mm")
    return X


def _frame_number(name: str) -> int | None:
    m = re.fullmatch(r"(?:.*/)?\D*?(\d+)\.json", name)
    return int(m.group(1)) if m else None


def _json_members(keyframe: Path) -> tuple[str, list[tuple[int, str, bytes]]]:
    """(where, [(frame number, name, JSON bytes)]) from data/frame_data.tar.gz or data/frame_data/."""
    tar_path, folder = keyframe / FRAME_DATA_TAR, keyframe / FRAME_DATA_DIR
    found = []
    if tar_path.is_file():
        try:
            with tarfile.open(tar_path, "r:gz") as tar:
                for m in tar.getmembers():
                    k = _frame_number(m.name)
                    if m.isfile() and k is not None:
                        found.append((k, m.name, tar.extractfile(m).read()))
        except (tarfile.TarError, OSError, EOFError) as e:
            raise DatasetError(f"{tar_path}: unreadable tar.gz ({type(e).__name__}: {e})") from None
        where = str(tar_path)
    elif folder.is_dir():
        for p in folder.iterdir():
            k = _frame_number(p.name)
            if p.is_file() and k is not None:
                found.append((k, str(p), p.read_bytes()))
        where = str(folder)
    else:
        raise DatasetError(f"{tar_path}: missing (and no extracted {folder}); SCARED keeps the per-frame "
                           "poses there")
    if not found:
        raise DatasetError(f"{where}: no frame_dataNNNNNN.json files")
    return where, sorted(found)


def read_frame_poses(keyframe: Path) -> tuple[np.ndarray, str]:
    """The frames' ``camera-pose`` matrices (N, 4, 4), frame numbers 0..N-1, and where they came from."""
    where, members = _json_members(keyframe)
    numbers = [k for k, _, _ in members]
    if numbers != list(range(len(numbers))):
        missing = sorted(set(range(max(numbers) + 1)) - set(numbers))
        what = f"frame {missing[0]} is missing" if missing else "a frame number occurs twice"
        raise DatasetError(f"{where}: the frame numbers must run 0..{len(numbers) - 1}; {what}")
    M = np.zeros((len(members), 4, 4))
    for k, name, data in members:
        try:
            pose = np.asarray(json.loads(data)[POSE_KEY], dtype=np.float64)
        except (ValueError, KeyError, TypeError) as e:
            raise DatasetError(f"{name}: no 4x4 \"{POSE_KEY}\" ({type(e).__name__}: {e})") from None
        if pose.shape != (4, 4) or not np.isfinite(pose).all() or not np.allclose(pose[3], [0, 0, 0, 1]):
            raise DatasetError(f"{name}: \"{POSE_KEY}\" must be a finite 4x4 with last row 0 0 0 1")
        R, change = orthonormalize(pose[None, :3, :3])
        if change > ROTATION_SLACK or np.linalg.det(pose[:3, :3]) <= 0:
            raise DatasetError(f"{name}: the rotation part of \"{POSE_KEY}\" is not a rotation")
        pose[:3, :3] = R[0]
        M[k] = pose
    return M, where


def splat_depth(X_cam: np.ndarray, K: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Points (N, 3) in a camera's frame -> (H, W) float32 z-depth: each point at the pixel its
    projection rounds to (OpenCV pixels), the nearest where several land, 0 where none does."""
    w, h = size
    X = X_cam[X_cam[:, 2] > 1e-6]
    u = np.rint(K[0, 0] * X[:, 0] / X[:, 2] + K[0, 1] * X[:, 1] / X[:, 2] + K[0, 2]).astype(np.int64)
    v = np.rint(K[1, 1] * X[:, 1] / X[:, 2] + K[1, 2]).astype(np.int64)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    flat = v[inside] * w + u[inside]
    depth = np.full(w * h, np.inf)
    np.minimum.at(depth, flat, X[inside, 2])
    depth[~np.isfinite(depth)] = 0.0
    return depth.reshape(h, w).astype(np.float32)


def dataset_number(keyframe: Path) -> int | None:
    m = re.fullmatch(r"dataset_?(\d+)", keyframe.resolve().parent.name)
    return int(m.group(1)) if m else None


class _LeftFrames:
    """The left (top) halves of data/rgb.mp4, read in order, RGB."""

    def __init__(self, path: Path):
        import cv2
        if not path.is_file():
            raise DatasetError(f"{path}: missing (SCARED's stereo video)")
        self.path = path
        self.cap = cv2.VideoCapture(str(path))
        if not self.cap.isOpened():
            raise DatasetError(f"{path}: unreadable video")
        self.count = int(self.cap.get(cv2.CAP_PROP_FRAME_COUNT))
        w, h2 = int(self.cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(self.cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        if h2 % 2:
            raise DatasetError(f"{path}: height {h2} is odd; SCARED stacks left over right (even height)")
        self.size = (w, h2 // 2)
        self.next = 0

    def read(self, i: int) -> np.ndarray:
        if i != self.next:
            raise ValueError(f"frames are read in order: expected {self.next}, got {i}")
        ok, bgr = self.cap.read()
        if not ok:
            raise DatasetError(f"{self.path}: ends at frame {i}")
        self.next += 1
        return np.ascontiguousarray(bgr[: self.size[1], :, ::-1])   # top half; BGR -> RGB

    def close(self) -> None:
        self.cap.release()


def import_scared(src: str | Path, out: str | Path, *, size: tuple[int, int] | None = None, fps: float = 30.0,
                  overwrite: bool = False, progress: bool = True) -> Path:
    """Convert one SCARED keyframe folder ``src`` (``dataset_<d>/keyframe_<k>``) into the sequence
    ``out``; returns ``out``. Every file is checked before anything is written. ``fps``: the
    frame_data files carry no timestamps; 30 is assumed, as for the other importers."""
    import cv2
    src, out = Path(src), Path(out)
    if not src.is_dir():
        raise DatasetError(f"{src}: no such folder")
    K, D = read_calibration(src / CALIBRATION_FILE)
    cloud = read_cloud(src / CLOUD_FILE)
    M, pose_source = read_frame_poses(src)
    video = _LeftFrames(src / VIDEO_FILE)
    n = len(M)
    if video.count < n:
        video.close()
        raise DatasetError(f"{video.path}: has {video.count} frames but {pose_source} has {n} poses")
    src_size = video.size
    try:
        out_size = output_size(size, src_size, video.path)
    except DatasetError:
        video.close()
        raise
    if D.any():
        maps = cv2.initUndistortRectifyMap(K, D, None, K, src_size, cv2.CV_32FC1)
    else:   # no distortion: the identity, exactly (OpenCV's float32 maps put row and column 0 a
        # hair outside the image, which sampled_inside would black out)
        u, v = np.meshgrid(np.arange(src_size[0], dtype=np.float32), np.arange(src_size[1], dtype=np.float32))
        maps = (u, v)
    valid = lenses.sampled_inside(*maps, src_size)
    poses = rigid_inverse(M)          # camera-to-world, world = the keyframe's left camera

    def frame(i: int) -> tuple[np.ndarray, np.ndarray]:
        raw = video.read(i)
        rgb = np.where(valid[..., None], lenses.remap(raw, *maps), 0).astype(np.uint8)
        X_i = cloud @ M[i, :3, :3].T + M[i, :3, 3]
        depth = np.where(valid, splat_depth(X_i, K, src_size), 0).astype(np.float32)
        return resize_frame(rgb, depth, out_size)

    number = dataset_number(src)
    conversions = [
        f"poses: camera-to-world = inv(\"{POSE_KEY}\") of each frame_data JSON (it maps the keyframe's left "
        "camera to the frame's camera); world = the keyframe's left camera, OpenCV axes, mm",
        "depth: the keyframe's point_cloud.obj (mm, left camera) moved into each frame by its pose and "
        "projected through the pinhole K, each point to its rounded pixel, nearest kept (as scared_toolkit "
        "generate_sequence_dataset.py); only frame 0, the keyframe, is measured, the rest follow the poses",
        "colour: the top (left) half of data/rgb.mp4, BGR -> RGB, undistorted with M1, D1 to the pinhole M1 "
        "(bilinear); pixels seeing no raw pixel are black with no depth",
    ]
    if video.count > n:
        conversions.append(f"video: {video.count} frames, the first {n} (one per frame_data JSON) kept")
    if out_size != src_size:
        conversions.append(f"resized to {out_size[0]}x{out_size[1]}: colour area-averaged, depth nearest; "
                           "K scaled with u' = s (u + 0.5) - 0.5")
    source = {"dataset": "SCARED (Allan et al., arXiv 2101.01133; MICCAI 2019 EndoVis)",
              "adapter": "real.scared.import_scared", "source_folder": str(src.resolve()),
              "sequence": f"{src.parent.name}/{src.name}", "dataset_number": number,
              "keyframe_depth_frames": [0], "pose_file": pose_source, "conversions": conversions,
              "intrinsics": {"origin": f"{CALIBRATION_FILE} M1 (left camera), undistorted with D1",
                             "M1": K.tolist(), "D1": D.tolist(), "at_size": list(src_size)},
              "fps_origin": "assumed (the frame_data files carry no timestamps)", "versions": versions()}
    if number in KNOWN_BAD_DATASETS:
        source["known_issue"] = KNOWN_ISSUE
        print(f"endosim: warning: {src}: {KNOWN_ISSUE}", file=sys.stderr)
    light = {"mode": "endoscope", "description": "the da Vinci endoscope's own light; not recorded"}
    fingerprint = {"importer": "scared", "source": str(src.resolve()), "size": list(out_size), "fps": fps}
    try:
        return write_converted(out, fingerprint=fingerprint, n=n, frame=frame,
                               K=lenses.resize_intrinsics(K, src_size, out_size), poses=poses, fps=fps,
                               light=light, source=source, overwrite=overwrite, progress=progress,
                               desc=f"import {src.parent.name}/{src.name}")
    finally:
        video.close()
