"""A sequence in the TUM RGB-D layout (Sturm et al., IROS 2012; the file formats page of the
dataset, https://cvg.cit.tum.de/data/datasets/rgbd-dataset/file_formats). Read back by
``real/tum.py``::

    rgb/<t>.png        8-bit RGB ("640x480 8-bit RGB images in PNG format"; here the sequence's size)
    depth/<t>.png      16-bit, "scaled by a factor of 5000": 5000 = 1 m, i.e. 5 codes per mm;
                       "a pixel value of 0 means missing value/no data"
    rgb.txt, depth.txt "timestamp filename" per line, after three '#' comment lines
    groundtruth.txt    "timestamp tx ty tz qx qy qz qw": the optical centre's position (m) and
                       orientation (unit quaternion) "with respect to the world origin", i.e.
                       camera-to-world, with the camera frame of TUM's own tools (x right, y down,
                       z forward: generate_pointcloud.py back-projects X = (u - cx) Z / fx)
    intrinsics.txt     "fx fy cx cy" (not a TUM file: TUM lists each sensor's calibration on its
                       web page in that order; OpenCV pixels, as generate_pointcloud.py indexes them)

Timestamps are the sequence's own (seconds from its frame 0, not since the Unix epoch), 6
decimals as TUM prints them. Depth beyond 65535 codes (13.107 m) cannot be coded: written as 0.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from endosim import format as fmt
from endosim.rotations import rotation_to_quat
from real import tum as reader
from real.exporters.common import Quantiser, Report, number, require, write_image, write_text

__all__ = ["depth_quantiser", "stamp", "groundtruth_line", "export"]


def depth_quantiser() -> Quantiser:
    return Quantiser(codes_per_mm=reader.CODES_PER_MM, top=65535, beyond=0)


def stamp(t: float) -> str:
    return f"{t:.6f}"


def groundtruth_line(t: float, P: np.ndarray) -> str:
    """One groundtruth.txt line: camera-to-world in metres, quaternion x y z w."""
    q = rotation_to_quat(P[:3, :3])
    return " ".join([stamp(t), *(number(v / reader.MM_PER_M) for v in P[:3, 3]), *map(number, q)])


def export(seq: fmt.Sequence, out: Path, report: Report) -> None:
    require(seq, "tum")
    q = depth_quantiser()
    rgb_lines, depth_lines = ["# color images", f"# file: '{seq.path.name}'", "# timestamp filename"], \
                             ["# depth maps", f"# file: '{seq.path.name}'", "# timestamp filename"]
    names = [stamp(t) for t in seq.timestamps]
    if len(set(names)) != len(names):
        raise reader.TumError(f"{seq.path / fmt.POSES_FILE}: two timestamps print alike with 6 decimals; "
                              "TUM names files by them")
    for i, name in enumerate(names):
        write_image(out / reader.RGB_DIR / f"{name}.png", seq.rgb(i))
        write_image(out / reader.DEPTH_DIR / f"{name}.png", q(seq.depth(i), f"{reader.DEPTH_DIR}/{name}.png"))
        rgb_lines.append(f"{name} {reader.RGB_DIR}/{name}.png")
        depth_lines.append(f"{name} {reader.DEPTH_DIR}/{name}.png")
    write_text(out / reader.RGB_LIST, rgb_lines)
    write_text(out / reader.DEPTH_LIST, depth_lines)
    write_text(out / reader.GROUNDTRUTH, ["# ground truth trajectory", f"# file: '{seq.path.name}'",
                                          "# timestamp tx ty tz qx qy qz qw",
                                          *(groundtruth_line(t, P) for t, P in zip(seq.timestamps, seq.poses))])
    K = seq.K
    write_text(out / reader.INTRINSICS, ["# fx fy cx cy (pixels; centre of pixel (u, v) at (u, v))",
                                         " ".join(number(v) for v in (K[0, 0], K[1, 1], K[0, 2], K[1, 2]))])
    q.report(report, "0 (missing)")
    report.files += [f"`{reader.RGB_DIR}/<timestamp>.png`, `{reader.RGB_LIST}`: {len(seq)} 8-bit RGB frames",
                     f"`{reader.DEPTH_DIR}/<timestamp>.png`, `{reader.DEPTH_LIST}`: 16-bit depth, 5000 per metre",
                     f"`{reader.GROUNDTRUTH}`: timestamp tx ty tz (m) qx qy qz qw, camera-to-world",
                     f"`{reader.INTRINSICS}`: fx fy cx cy (not a TUM file: TUM publishes it per sensor on its page)"]
    report.conventions += ["groundtruth: camera-to-world, OpenCV camera axes (as TUM's tools), mm -> m (/ 1000), "
                           "quaternion x y z w, w >= 0, 17 significant digits",
                           "depth: round(mm * 5) (factor 5000 per metre), half a code = 0.1 mm",
                           "timestamps: the sequence's, from its frame 0, 6 decimals; rgb, depth and ground "
                           "truth share them (TUM's own differ and need associate.py)"]
    report.import_hint = "`real.tum.import_tum(OUT, SEQ)` (no CLI verb yet)"
