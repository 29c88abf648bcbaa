"""A sequence in SimCol3D's layout (the inverse of ``real/simcol3d.py``, the reference for it).

One anatomy folder (OUT) holding one trajectory ``<scene>`` (default S1)::

    cam.txt                              "fx 0 fy 0 cx cy 0 0 1", cx, cy from the image corner
    SavedPosition_<scene>.txt            per frame "x y z": the camera's Unity position, cm
    SavedRotationQuaternion_<scene>.txt  per frame "x y z w": its Unity rotation
    Frames_<scene>/FrameBuffer_NNNN.png  8-bit RGB frames
    Frames_<scene>/Depth_NNNN.png        16-bit depth, v = 256 round(mm / 200 * 255): the dataset's
                                         8-bit codes, 0.78 mm steps up to 200 mm (65280)

Unity is left-handed (camera x right, y up, z forward; world y up): the importer's
``P = T [R(q) | t] T`` with ``T = diag(1, -1, 1, 1)`` is its own inverse, so the Unity pose is
``T P T`` (real/simcol3d.py derives it). cam.txt's centre is measured from the image corner, so
``cx + 0.5`` is written (the importer's default ``--cam-pixels corner`` takes 0.5 off). A K whose
fx != fy or cx != cy does not fit SimCol3D's line and is written row by row (the importer reads
that too; noted in EXPORT.md). Depth beyond 200 mm has no code: it is written as 0 (no depth).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from endosim import format as fmt
from endosim.rotations import rotation_to_quat
from real import simcol3d as reader
from real.exporters.common import ExportError, Quantiser, Report, number, require, write_image, write_text
from real.options import SIMCOL3D_SCENE

__all__ = ["rotation_to_quat", "depth_quantiser", "opencv_to_unity", "cam_line", "export"]

CORNER_SHIFT = 0.5      # cam.txt's principal point is measured from the image corner


def depth_quantiser() -> Quantiser:
    return Quantiser(codes_per_mm=1.0 / reader.DEPTH_MM_PER_CODE, top=255 * 256, beyond=0, step=256)


def opencv_to_unity(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """OpenCV camera-to-world mm (N, 4, 4) -> Unity positions (N, 3) cm and quaternions (N, 4) x y z w."""
    U = reader.FLIP @ np.asarray(poses, np.float64) @ reader.FLIP     # T is its own inverse
    return U[:, :3, 3] / reader.CM_TO_MM, rotation_to_quat(U[:, :3, :3])


def cam_line(K: np.ndarray) -> tuple[str, str]:
    """cam.txt's nine values and the layout they are in (real.simcol3d.cam_layout decides the same)."""
    fx, fy = K[0, 0], K[1, 1]
    cx, cy = K[0, 2] + CORNER_SHIFT, K[1, 2] + CORNER_SHIFT
    if fx == fy and cx == cy:
        values, layout = (fx, 0, fy, 0, cx, cy, 0, 0, 1), reader.SIMCOL_PAIRS
    else:
        values, layout = (fx, 0, cx, 0, fy, cy, 0, 0, 1), reader.ROW_MAJOR
    if reader.cam_layout([float(v) for v in values]) != layout:    # fx = cx and fy = cy: read as the pairs
        raise ExportError(f"K {K.tolist()}: its row-major cam.txt would be read as SimCol3D's pair layout")
    return " ".join(map(number, values)), layout


def export(seq: fmt.Sequence, out: Path, report: Report, scene: str = SIMCOL3D_SCENE) -> None:
    require(seq, "simcol3d")
    frames = out / f"Frames_{scene}"
    q = depth_quantiser()
    for i in range(len(seq)):
        write_image(frames / f"FrameBuffer_{i:04d}.png", seq.rgb(i))
        write_image(frames / f"Depth_{i:04d}.png", q(seq.depth(i), f"{frames.name}/Depth_{i:04d}.png"))
    positions, quats = opencv_to_unity(seq.poses)
    write_text(out / f"SavedPosition_{scene}.txt", [" ".join(map(number, p)) for p in positions])
    write_text(out / f"SavedRotationQuaternion_{scene}.txt", [" ".join(map(number, r)) for r in quats])
    line, layout = cam_line(seq.K)
    write_text(out / reader.CAM_FILE, [line])
    q.report(report, "0 (no depth: SimCol3D has no code for it)")
    if layout == reader.ROW_MAJOR:
        report.warn(f"{reader.CAM_FILE}: K has fx != fy or cx != cy, which SimCol3D's one-line layout cannot "
                    "hold: written as the 3x3 K row by row (endosim's importer reads it; SimCol3D's own files never "
                    "are)")
    n = len(seq)
    report.files += [f"`{reader.CAM_FILE}`: {layout} (`{line}`)",
                     f"`SavedPosition_{scene}.txt`: {n} lines `x y z`, Unity position, cm",
                     f"`SavedRotationQuaternion_{scene}.txt`: {n} lines `x y z w`, Unity rotation",
                     f"`Frames_{scene}/FrameBuffer_NNNN.png` (0000-{n - 1:04d}): 8-bit RGB frames",
                     f"`Frames_{scene}/Depth_NNNN.png`: 16-bit depth, mm = v / 65280 * 200, multiples of 256"]
    report.conventions += ["poses: OpenCV camera-to-world -> Unity left-handed (camera x right, y up, z forward; "
                           "world y up) by T P T, T = diag(1, -1, 1, 1); mm -> cm (/ 10); quaternion x y z w, "
                           "w >= 0; 17 significant digits",
                           "depth: 256 round(mm * 255 / 200), as the dataset's 8-bit codes (eval_synthetic_depth.py "
                           "reads v / 255 / 256 * 20 cm); half a code = 0.39 mm",
                           f"cam.txt: cx, cy + {CORNER_SHIFT} (Unity's centre from the image corner; the importer's "
                           "--cam-pixels corner takes it off)",
                           f"timestamps: none in SimCol3D's files (the sequence's fps was {seq.fps:g})"]
    report.import_hint = f"`endosim import simcol3d OUT/Frames_{scene} --fps {seq.fps:g} --out SEQ`"
