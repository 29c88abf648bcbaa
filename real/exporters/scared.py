"""A sequence in SCARED's keyframe layout (the inverse of ``real/scared.py``, the reference for
it, which follows github.com/dimitrisPs/scared_toolkit). OUT is one ``keyframe_<k>`` folder::

    endoscope_calibration.yaml   OpenCV FileStorage: M1 = K, D1 = 0 (the frames are a pinhole's)
    point_cloud.obj              "v x y z" per pixel of frame 0 (the keyframe), row by row, mm, in
                                 its camera frame; "v nan nan nan" where it has no depth
    data/rgb.mp4                 the stereo video, left on top of right: the frames on top, black
                                 below (there is no right camera); mp4v, so colour is lossy
    data/frame_data.tar.gz       frame_dataNNNNNN.json, {"camera-pose": inv(pose_0^-1 pose_i)}: the
                                 map from the keyframe's camera to frame i's camera

What SCARED cannot hold is lost and said so in EXPORT.md: the depth of frames 1..N-1 (SCARED
ships the keyframe's cloud; the importer re-projects it through the poses), the world frame
(SCARED's is the keyframe's camera: poses become pose_0^-1 pose_i), exact colour (the video).
M2, D2, R, T (the right camera) are not written: there is none to describe.
"""

from __future__ import annotations

import io
import json
import tarfile
from pathlib import Path

import numpy as np

from endosim import format as fmt
from endosim.atomic import atomic_path, atomic_write_bytes
from endosim.rotations import relative_pose
from real import scared as reader
from real.exporters.common import ExportError, Report, number, require, write_text

__all__ = ["keyframe_cloud", "camera_poses", "write_calibration", "write_video", "write_frame_data", "export"]

FOURCC = "mp4v"     # what OpenCV's bundled FFmpeg writes everywhere; lossy


def keyframe_cloud(seq: fmt.Sequence) -> list[str]:
    """point_cloud.obj lines: frame 0's depth back-projected through K, one vertex per pixel."""
    K, z = seq.K, seq.depth(0).astype(np.float64)
    u, v = np.meshgrid(np.arange(seq.width, dtype=np.float64), np.arange(seq.height, dtype=np.float64))
    y = (v - K[1, 2]) / K[1, 1]
    x = (u - K[0, 2] - K[0, 1] * y) / K[0, 0]
    X = np.stack([x * z, y * z, z], -1).reshape(-1, 3)
    X[(z <= 0).ravel()] = np.nan
    return ["v " + " ".join(number(c) for c in p) if np.isfinite(p).all() else "v nan nan nan" for p in X]


def camera_poses(seq: fmt.Sequence) -> np.ndarray:
    """Each frame's "camera-pose": keyframe camera -> frame camera, inv(pose_0^-1 pose_i) = pose_i^-1 pose_0."""
    return relative_pose(seq.poses, seq.poses[0])


def write_calibration(path: Path, K: np.ndarray) -> None:
    import cv2
    with atomic_path(path) as tmp:
        fs = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
        fs.write("M1", np.asarray(K, np.float64))
        fs.write("D1", np.zeros((1, 5)))
        fs.release()


def write_video(path: Path, seq: fmt.Sequence) -> None:
    import cv2
    with atomic_path(path) as tmp:
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*FOURCC), float(seq.fps),
                                 (seq.width, 2 * seq.height))
        if not writer.isOpened():
            raise ExportError(f"{path}: OpenCV cannot write {FOURCC} video of {seq.width}x{2 * seq.height}")
        try:
            for i in range(len(seq)):
                left = seq.rgb(i)
                writer.write(np.ascontiguousarray(np.concatenate([left, np.zeros_like(left)])[..., ::-1]))  # BGR
        finally:
            writer.release()


def write_frame_data(path: Path, M: np.ndarray) -> None:
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w:gz") as tar:
        for i, pose in enumerate(M):
            data = json.dumps({reader.POSE_KEY: pose.tolist()}).encode()   # repr floats: exact
            info = tarfile.TarInfo(f"frame_data{i:06d}.json")
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    atomic_write_bytes(path, buf.getvalue())


def export(seq: fmt.Sequence, out: Path, report: Report) -> None:
    require(seq, "scared")
    write_calibration(out / reader.CALIBRATION_FILE, seq.K)
    write_text(out / reader.CLOUD_FILE, keyframe_cloud(seq))
    write_video(out / reader.VIDEO_FILE, seq)
    write_frame_data(out / reader.FRAME_DATA_TAR, camera_poses(seq))
    n = len(seq)
    report.files += [f"`{reader.CALIBRATION_FILE}`: M1 = K, D1 = 0 (OpenCV FileStorage)",
                     f"`{reader.CLOUD_FILE}`: frame 0's depth as one vertex per pixel, mm, its camera frame",
                     f"`{reader.VIDEO_FILE}`: {n} frames, left on top, black below ({FOURCC})",
                     f"`{reader.FRAME_DATA_TAR}`: frame_data000000-{n - 1:06d}.json with \"{reader.POSE_KEY}\""]
    report.conventions += [f"\"{reader.POSE_KEY}\": the keyframe's camera -> frame i's camera, pose_i^-1 pose_0 "
                           "(scared_toolkit moves the keyframe cloud by it), full float precision",
                           "K: OpenCV pixels, M1 as the toolkit's calibration reads it; no distortion",
                           f"timestamps: none in SCARED's files; the video is at the sequence's {seq.fps:g} fps"]
    if n > 1:
        report.warn(f"{seq.path}: the depth of frames 1-{n - 1} is not written: SCARED ships the keyframe's point "
                    "cloud only (the importer re-projects it into every frame through the poses)")
    report.warn(f"{reader.VIDEO_FILE}: colour is {FOURCC}-compressed (lossy), as SCARED's video is")
    report.lost.append("the world frame: SCARED's is the keyframe's camera, so poses read back as pose_0^-1 pose_i")
    report.import_hint = f"`endosim import scared OUT --fps {seq.fps:g} --out SEQ`"
