"""A sequence in C3VD's layout (the inverse of ``real/c3vd.py``, which is the reference for it).

One registered C3VD video folder::

    NNNN_color.png      8-bit RGB frame
    NNNN_depth.tiff     16-bit z-depth, v = round(mm / 100 * 65535); 0 = no surface, 65535 = "at
                        least 100 mm" (Render.cu MAX_DEPTH; the importer and C3VD's loader drop both)
    pose.txt            per frame 16 comma-separated values: the camera-to-world matrix (OpenCV
                        axes, mm) flattened COLUMN-major, translation in values 13-15
    pinhole_intrinsics.txt   fx,fy,cx,cy (OpenCV pixels) -- not a C3VD file, see below

C3VD ships its camera as the omnidirectional calibration of the Olympus CF-HQ190L, which no
endosim pinhole is; the importer reads a pinhole C3VD-layout folder with ``--intrinsics
fx,fy,cx,cy``, so the K is written where that flag can take it from. Only pinhole sequences
are exported (a lens sequence is refused).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from endosim import format as fmt
from real import c3vd as reader
from real.exporters.common import Quantiser, Report, number, require, write_image, write_text

__all__ = ["number", "INTRINSICS_FILE", "depth_quantiser", "pose_line", "export"]

INTRINSICS_FILE = "pinhole_intrinsics.txt"


def depth_quantiser() -> Quantiser:
    """C3VD's 16-bit code: the top code is the renderer's clamp, so valid depth ends one below."""
    return Quantiser(codes_per_mm=reader.DEPTH_CODE_MAX / reader.DEPTH_MAX_MM, top=reader.DEPTH_CODE_MAX - 1,
                     beyond=reader.DEPTH_CODE_MAX)


def pose_line(P: np.ndarray) -> str:
    """One pose.txt line: the 4x4 flattened column-major (``P.T`` row by row)."""
    return ",".join(number(v) for v in np.asarray(P, np.float64).T.ravel())


def export(seq: fmt.Sequence, out: Path, report: Report) -> None:
    require(seq, "c3vd")
    q = depth_quantiser()
    for i in range(len(seq)):
        write_image(out / f"{i:04d}_color.png", seq.rgb(i))
        write_image(out / f"{i:04d}_depth.tiff", q(seq.depth(i), f"{i:04d}_depth.tiff"))
    write_text(out / reader.POSE_FILE, [pose_line(P) for P in seq.poses])
    K = seq.K
    intr = ",".join(number(v) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2]))
    write_text(out / INTRINSICS_FILE, [intr])
    q.report(report, "65535, C3VD's clamp code, which reads back as no depth")
    n = len(seq)
    report.files += [f"`NNNN_color.png` (0000-{n - 1:04d}): 8-bit RGB frames",
                     "`NNNN_depth.tiff`: 16-bit z-depth, mm = v / 65535 * 100; 0 no surface, 65535 clamped",
                     f"`{reader.POSE_FILE}`: {n} lines of 16 comma-separated values, camera-to-world, mm",
                     f"`{INTRINSICS_FILE}`: fx,fy,cx,cy of the pinhole (not a C3VD file: C3VD ships an "
                     "omnidirectional calibration; this is what `--intrinsics` takes)"]
    report.conventions += ["pose.txt: camera-to-world, flattened column-major (C3VD README: \"homogenous pose "
                           "in column-major form\"), OpenCV axes (C3VD's renderer casts x along columns, y along "
                           "rows, z forward), mm, 17 significant digits",
                           "depth: v = round(mm * 65535 / 100), half a code = 0.00076 mm",
                           "K: OpenCV pixels (centre of pixel (u, v) at (u, v)), as C3VD's renderer indexes pixels",
                           f"timestamps: none in C3VD's files (the sequence's fps was {seq.fps:g})"]
    report.import_hint = (f"`endosim import c3vd OUT --intrinsics $(cat OUT/{INTRINSICS_FILE}) --fps {seq.fps:g} "
                          "--out SEQ` (the default, undistorting through the CF-HQ190L calibration, is for "
                          "C3VD's own frames)")
