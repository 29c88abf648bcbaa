"""A folder of real endoscope images -> sequence format v1 without ground truth.

``endosim import frames DIR --K fx,fy,cx,cy --out SEQ``: the PNG and JPEG files of DIR (not its
subfolders), in natural name order (``img_2`` before ``img_10``, see real.reference.natural_key),
become frames 0..N-1. There is no depth and no pose: meta.json declares ``"depth": "none"`` and
``"poses": "none"`` (docs/design.md, "meta.json") and the folder holds neither depth/ nor poses.txt, so
readers know, and readers older than those keys refuse the sequence instead of misreading it.
Such a sequence serves self-supervised training (``train --method self``), ``info`` and
``preview``; direct and generalized training refuse it.

K is the user's, in OpenCV pixels (centre of pixel (u, v) at (u, v)) of the images as they are;
the frames are copied without undistortion. ``size`` downscales (colour area-averaged, K by the
pixel-centre rule u' = s (u + 0.5) - 0.5).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from endosim import ParameterError, format as fmt, lens as lenses
from endosim.progress import progress_bar
from endosim.writer import SequenceWriter
from real.adapters import DatasetError, output_size, read_rgb8, resize_frame, versions
from real.reference import natural_key

__all__ = ["list_frames", "check_intrinsics", "import_frames"]

FRAME_SUFFIXES = {".png", ".jpg", ".jpeg"}


def list_frames(src: Path) -> list[Path]:
    """The image files of ``src`` in natural name order; none is an error naming the folder."""
    if not src.is_dir():
        raise DatasetError(f"{src}: no such folder")
    files = sorted((p for p in src.iterdir() if p.is_file() and p.suffix.lower() in FRAME_SUFFIXES
                    and not p.name.startswith(".")), key=lambda p: natural_key(p.name))
    if not files:
        raise DatasetError(f"{src}: no .png or .jpg images in this folder")
    return files


def check_intrinsics(K: tuple[float, float, float, float], size: tuple[int, int]) -> np.ndarray:
    fx, fy, cx, cy = (float(x) for x in K)
    w, h = size
    if not (np.isfinite([fx, fy, cx, cy]).all() and fx > 0 and fy > 0):
        raise ParameterError("K", f": fx and fy must be positive numbers, got {fx:g},{fy:g},{cx:g},{cy:g}")
    if not (-0.5 <= cx <= w - 0.5 and -0.5 <= cy <= h - 0.5):
        raise ParameterError("K", f": principal point ({cx:g}, {cy:g}) is outside the {w}x{h} images "
                           "(OpenCV pixels: centre of pixel (u, v) at (u, v))")
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def import_frames(src: str | Path, out: str | Path, *, K: tuple[float, float, float, float],
                  size: tuple[int, int] | None = None, fps: float = 30.0, overwrite: bool = False,
                  progress: bool = True) -> Path:
    """Write the images of ``src`` as the sequence ``out`` (no depth, no poses); returns ``out``.

    Every check (images readable, one size for all, K) runs before anything is written."""
    src, out = Path(src), Path(out)
    files = list_frames(src)
    if not (np.isfinite(fps) and fps > 0):
        raise ParameterError("fps", f"must be a positive number, got {fps}")
    first = read_rgb8(files[0])
    src_size = (first.shape[1], first.shape[0])
    K_src = check_intrinsics(K, src_size)
    for p in files[1:]:   # sizes first: a mismatch is refused before any output exists
        from PIL import Image
        try:
            with Image.open(p) as im:
                got = im.size
        except Exception as e:
            raise DatasetError(f"{p}: unreadable image ({type(e).__name__}: {e})") from e
        if got != src_size:
            raise DatasetError(f"{p}: size {got[0]}x{got[1]}, but {files[0].name} is {src_size[0]}x{src_size[1]}")
    out_size = output_size(size, src_size, files[0])
    K_out = lenses.resize_intrinsics(K_src, src_size, out_size)
    fingerprint = {"importer": "frames", "source": str(src.resolve()), "K": [float(x) for x in K],
                   "size": list(out_size), "fps": fps}
    with SequenceWriter(out, fingerprint, overwrite=overwrite) as w:
        bar = progress_bar(len(files), progress, f"import {src.name}", "frame")
        dummy = np.zeros((src_size[1], src_size[0]), np.float32)
        try:
            for i, p in enumerate(files):
                rgb = read_rgb8(p)
                rgb, _ = resize_frame(rgb, dummy, out_size)
                w.write_frame(i, rgb)
                bar.update(1)
        finally:
            bar.close()
        w.finish(_meta(src, files, K, K_out, src_size, out_size, fps))
    return out


def _meta(src: Path, files: list[Path], K: tuple, K_out: np.ndarray, src_size: tuple[int, int],
          out_size: tuple[int, int], fps: float) -> dict:
    conversions = ["colour: decoded in RGB order (alpha dropped), written as 8-bit PNG",
                   "no depth and no poses: meta.json declares \"depth\": \"none\", \"poses\": \"none\"; "
                   "timestamps are i / fps"]
    if out_size != src_size:
        conversions.append(f"frames resized to {out_size[0]}x{out_size[1]}: colour area-averaged; "
                           "K scaled with u' = s (u + 0.5) - 0.5")
    source = {"dataset": "frames (real images without ground truth)", "adapter": "real.frames.import_frames",
              "source_folder": str(src.resolve()), "sequence": src.name,
              "frame_files": [p.name for p in files], "order": "natural name order (img_2 before img_10)",
              "conversions": conversions,
              "intrinsics": {"origin": "user", "model": "pinhole",
                             "convention": "opencv (pixel centre of (u, v) at (u, v))",
                             "given": [float(x) for x in K], "at_size": list(src_size)},
              "fps_origin": "given" if fps != 30.0 else "assumed (default 30)", "versions": versions()}
    return fmt.make_meta(frames=len(files), width=out_size[0], height=out_size[1], K=K_out, fps=fps,
                         light={"mode": "unknown", "description": "real endoscope images; light not recorded"},
                         source=source, depth=fmt.NO_GROUND_TRUTH, poses=fmt.NO_GROUND_TRUTH)
