"""A sequence as a COLMAP text model: ``real.colmap.export_sequence`` (the code behind
``endosim export-colmap``), with EXPORT.md beside it. Its conventions are real/colmap.py's: the
pose inverted to world-to-camera ``QW QX QY QZ TX TY TZ``, the principal point + 0.5 (COLMAP puts
the top-left pixel's centre at (0.5, 0.5)), one camera of the sequence's own model (PINHOLE,
OPENCV or OPENCV_FISHEYE), image names those of SEQ/rgb (the images are not copied)."""

from __future__ import annotations

from pathlib import Path

from endosim import format as fmt
from real import colmap as reader
from real.exporters.common import ExportError, Report

__all__ = ["export"]


def export(seq: fmt.Sequence, out: Path, report: Report) -> None:
    try:
        reader.export_sequence(seq.path, out)
    except reader.ColmapError as e:
        raise ExportError(str(e)) from None
    report.files += [f"`{reader.CAMERAS_FILE}`: one camera, {seq.lens.model if not seq.lens.is_pinhole else 'PINHOLE'}",
                     f"`{reader.IMAGES_FILE}`: {len(seq)} images named as in `{seq.path / fmt.RGB_DIR}`, "
                     "empty POINTS2D lines",
                     f"`{reader.POINTS_FILE}`: empty"]
    report.conventions += ["images.txt: world-to-camera (the inverse of the sequence's pose), QW first, mm",
                           "cameras.txt: cx, cy + 0.5 (COLMAP's pixel centres), params as the lens's",
                           "depth: none (COLMAP's text model has no depth maps; `reference` renders them from a mesh)"]
    report.lost += ["depth maps and timestamps (a COLMAP model holds neither)",
                    f"the images themselves: COLMAP's image path is `{seq.path / fmt.RGB_DIR}`"]
    report.import_hint = (f"`endosim reference --colmap OUT --mesh {seq.path / fmt.MESH_FILE} --images "
                          f"{seq.path / fmt.RGB_DIR} --fps {seq.fps:g} --out SEQ`")
