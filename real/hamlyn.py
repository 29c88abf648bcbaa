"""Hamlyn (rectified split) -> sequence format v1 (a converted copy; the source is only read).

The split followed is the **rectified Hamlyn dataset of Recasens et al.** ("Endo-Depth-and-Motion:
Reconstruction and Tracking in Endoscopic Videos Using Depth Networks and Photometric
Constraints", IEEE RA-L 2021, arXiv 2103.16525; github.com/UZ-SLAMLab/Endo-Depth-and-Motion,
README "Data"): the in-vivo stereo videos of the Hamlyn Centre (http://hamlyn.doc.ic.ac.uk/vision/)
rectified, with depth from stereo, as the recent self-supervised endoscopic depth papers evaluate
on it (e.g. github.com/BeileiCui/EndoDAC ``datasets/hamlyn_dataset.py``). One sequence is a
folder ``rectifiedNN`` holding::

    image01/NNNNNNNNNN.jpg   left rectified frames (image02/: right, not read)
    depth01/NNNNNNNNNN.png   left depth, uint16, millimetres (depth02/: right, not read)
    intrinsics.txt           the rectified pinhole K, 3 rows (a 3x4 projection's first 3 columns
                             are read too)

Sources of each rule: the folders and the frame pairing (a depth01 PNG with the image01 JPEG's
stem) from EndoDAC's loader (``image01/*.jpg``, ``depth01/<stem>.png``, frame index =
``int(stem)``); the depth unit from the Endo-Depth-and-Motion README ("The depth was computed
using the stereo Endo-Depth models and it is in [mm] and in image format uint16. The saturation
depth is 300 [mm]") and its loader (``apps/tracking_ours/__main__.py``: ``cv.imread(...,
cv.IMREAD_ANYDEPTH) / 1000`` to metres); the K file from the same README ("rectified images and
the rectified calibration"). The rectified images are OpenCV's ``stereoRectify`` output, so K is
in OpenCV pixels (centre of pixel (u, v) at (u, v)), taken as it is.

Depth. ``v`` mm; 0 is no depth; ``v >= 300`` is the saturation ("at least 300 mm", not a
measurement) and becomes 0, as C3VD's clamped code does. The depth is a stereo network's
estimate, not a measurement: meta.json says so (``source.depth_origin``).

Poses. The split has none: meta.json declares ``"poses": "none"`` (docs/design.md, "meta.json"), so
``endosim check`` runs only its RGB/depth alignment, direct training refuses it, and
self-supervised training and depth evaluation use it.

Frames. Numbered by their stem; the numbers must run without a gap (a gap is an error, never
skipped) but may start anywhere (frame 0 of the output is the smallest). ``--fps`` is assumed
(30; the files carry no timestamps).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from endosim import lens as lenses
from real.adapters import (
    DatasetError,
    output_size,
    read_rgb8,
    read_text,
    read_u16,
    resize_frame,
    versions,
    write_converted,
)

__all__ = ["read_intrinsics", "paired", "depth_mm", "import_hamlyn"]

IMAGE_DIR, DEPTH_DIR, K_FILE = "image01", "depth01", "intrinsics.txt"
SATURATION_MM = 300     # Endo-Depth-and-Motion README: "The saturation depth is 300 [mm]"


def read_intrinsics(path: Path, size: tuple[int, int]) -> np.ndarray:
    """intrinsics.txt (3 rows of 3, or of 4: a projection matrix) -> K (3, 3)."""
    rows = [line.split() for line in read_text(path, "missing (the rectified calibration)").splitlines()
            if line.strip()]
    if len(rows) != 3 or {len(r) for r in rows} - {3, 4} or len({len(r) for r in rows}) != 1:
        raise DatasetError(f"{path}: expected 3 rows of 3 (K) or 4 (a projection matrix) numbers")
    try:
        K = np.array([[float(x) for x in r[:3]] for r in rows])
    except ValueError:
        raise DatasetError(f"{path}: not a number in {rows}") from None
    w, h = size
    if not (np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0, 0, 1])
            and K[1, 0] == 0 and -0.5 <= K[0, 2] <= w - 0.5 and -0.5 <= K[1, 2] <= h - 0.5):
        raise DatasetError(f"{path}: not a pinhole K [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with the centre "
                           f"inside the {w}x{h} frames: {K.tolist()}")
    return K


def paired(src: Path) -> list[tuple[int, Path, Path]]:
    """[(frame number, image01 JPEG, depth01 PNG)] in number order; a gap or a missing depth is an error."""
    folder = src / IMAGE_DIR
    if not folder.is_dir():
        raise DatasetError(f"{folder}: no such folder (the rectified split keeps the left frames there)")
    images = {int(p.stem): p for p in folder.iterdir() if re.fullmatch(r"\d+\.jpe?g", p.name, re.I)}
    if not images:
        raise DatasetError(f"{folder}: no NNNNNNNNNN.jpg frames")
    numbers = sorted(images)
    gaps = sorted(set(range(numbers[0], numbers[-1] + 1)) - set(numbers))
    if gaps:
        raise DatasetError(f"{folder}: frame {gaps[0]:010d} is missing ({len(gaps)} gaps in "
                           f"{numbers[0]}..{numbers[-1]})")
    out = []
    for k in numbers:
        depth = src / DEPTH_DIR / f"{images[k].stem}.png"
        if not depth.is_file():
            raise DatasetError(f"{depth}: missing (frame {images[k].name} has no depth)")
        out.append((k, images[k], depth))
    return out


def depth_mm(code: np.ndarray) -> np.ndarray:
    """uint16 mm -> float32 mm; 0 and the saturation (>= 300 mm) -> 0."""
    d = code.astype(np.float32)
    d[code >= SATURATION_MM] = 0.0
    return d


def import_hamlyn(src: str | Path, out: str | Path, *, size: tuple[int, int] | None = None, fps: float = 30.0,
                  overwrite: bool = False, progress: bool = True) -> Path:
    """Convert one rectified Hamlyn folder ``src`` (``rectifiedNN``) into the sequence ``out``
    (depth, no poses); returns ``out``."""
    src, out = Path(src), Path(out)
    if not src.is_dir():
        raise DatasetError(f"{src}: no such folder")
    frames = paired(src)
    first = read_rgb8(frames[0][1])
    src_size = (first.shape[1], first.shape[0])
    K = read_intrinsics(src / K_FILE, src_size)
    out_size = output_size(size, src_size, frames[0][1])

    def frame(i: int) -> tuple[np.ndarray, np.ndarray]:
        _, image, depth = frames[i]
        rgb = read_rgb8(image)
        if (rgb.shape[1], rgb.shape[0]) != src_size:
            raise DatasetError(f"{image}: size {rgb.shape[1]}x{rgb.shape[0]}, frame 0 is {src_size[0]}x{src_size[1]}")
        return resize_frame(rgb, depth_mm(read_u16(depth, (src_size[1], src_size[0]))), out_size)

    conversions = ["depth: depth01 uint16 = mm; 0 and the saturation v >= 300 mm -> 0 (no depth)",
                   "colour: image01 JPEG decoded in RGB order",
                   "no poses: the split has none; meta.json declares \"poses\": \"none\"; timestamps i / fps"]
    if out_size != src_size:
        conversions.append(f"resized to {out_size[0]}x{out_size[1]}: colour area-averaged, depth nearest; "
                           "K scaled with u' = s (u + 0.5) - 0.5")
    source = {"dataset": "Hamlyn, rectified split of Recasens et al. (Endo-Depth-and-Motion, RA-L 2021)",
              "adapter": "real.hamlyn.import_hamlyn", "source_folder": str(src.resolve()), "sequence": src.name,
              "first_frame_number": frames[0][0], "conversions": conversions,
              "depth_origin": "stereo depth from the Endo-Depth stereo models (an estimate, not a measurement)",
              "intrinsics": {"origin": K_FILE, "model": "pinhole (rectified)", "K": K.tolist(),
                             "at_size": list(src_size)},
              "fps_origin": "assumed (the files carry no timestamps)", "versions": versions()}
    fingerprint = {"importer": "hamlyn", "source": str(src.resolve()), "size": list(out_size), "fps": fps}
    return write_converted(out, fingerprint=fingerprint, n=len(frames), frame=frame,
                           K=lenses.resize_intrinsics(K, src_size, out_size), poses=None, fps=fps,
                           light={"mode": "endoscope", "description": "in-vivo endoscope light; not recorded"},
                           source=source, overwrite=overwrite, progress=progress, desc=f"import {src.name}")
