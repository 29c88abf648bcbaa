"""What the public-dataset adapters (``real/c3vd.py``, ``real/simcol3d.py``) share.

An adapter reads a dataset's own files and WRITES A COPY in sequence format v1; the source is
only read. Here: finding numbered frame files (a gap is an error, never skipped), reading 8-bit
colour and 16-bit depth images with checks that name the file, the optional downscale (``--size``)
with the pixel-centre rule (docs/design.md: pixel (u, v) has its centre at (u, v)), and writing the
converted frames through ``endosim.writer.SequenceWriter`` with a progress bar.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path
from typing import Callable

import numpy as np
from PIL import Image

from endosim import EndosimError, ParameterError, __version__, format as fmt
from endosim.progress import progress_bar
from endosim.writer import SequenceWriter

__all__ = [
    "DatasetError", "numbered_files", "check_numbering", "paired_frames", "read_rgb8", "read_u16", "read_text",
    "read_number_rows", "nearest_indices", "output_size", "resize_frame", "orthonormalize", "versions",
    "write_converted",
]


class DatasetError(EndosimError):
    """A source dataset file is missing or malformed; the message is one line naming the file."""


def numbered_files(folder: Path, pattern: str) -> dict[int, Path]:
    """Files of ``folder`` whose name matches ``pattern`` (one group: the frame number) -> {n: path}."""
    if not folder.is_dir():
        raise DatasetError(f"{folder}: no such folder")
    rx = re.compile(pattern)
    found: dict[int, Path] = {}
    for p in folder.iterdir():
        m = rx.fullmatch(p.name)
        if m:
            found[int(m.group(1))] = p
    return found


def check_numbering(found: dict[int, Path], folder: Path, name_of: Callable[[int], str], what: str) -> int:
    """The frame numbers must be exactly 0..N-1; returns N. A gap is reported, not skipped."""
    if not found:
        raise DatasetError(f"{folder}: no {what} files ({name_of(0)}, ...)")
    n = max(found) + 1
    missing = [i for i in range(n) if i not in found]
    if missing:
        raise DatasetError(f"{folder / name_of(missing[0])}: missing frame ({len(missing)} gaps in the "
                           f"numbering 0..{n - 1} of the {what} files)")
    return n


def paired_frames(folder: Path, colour: str, depth: str) -> tuple[int, dict[int, Path], dict[int, Path]]:
    """Colour and depth files numbered 0..N-1 in pairs -> (N, {i: colour}, {i: depth}).

    colour, depth: file name patterns with one ``{}`` for the frame number, e.g.
    ``"{}_color.png"`` (any number of digits matches; messages name files with four, as both
    datasets do). A missing depth, a depth without its colour frame or a gap in the numbering
    is an error naming the file."""
    def regex(name: str) -> str:
        return re.escape(name).replace(r"\{\}", r"(\d+)")
    colours = numbered_files(folder, regex(colour))
    n = check_numbering(colours, folder, lambda i: colour.format(f"{i:04d}"), colour.format("NNNN"))
    depths = numbered_files(folder, regex(depth))
    for i in range(n):
        if i not in depths:
            raise DatasetError(f"{folder / depth.format(f'{i:04d}')}: missing (frame {i} has a colour image)")
    if depths and max(depths) >= n:
        raise DatasetError(f"{depths[max(depths)]}: depth without a colour frame "
                           f"({colour.format('NNNN')} has {n} frames)")
    return n, colours, depths


def read_rgb8(path: Path) -> np.ndarray:
    """An 8-bit colour image -> (H, W, 3) uint8 in RGB order (an alpha channel is dropped).

    Pillow decodes PNG in RGB order, so no BGR conversion can slip in here.
    """
    try:
        with Image.open(path) as im:
            im.load()
            mode = im.mode
            if mode not in ("RGB", "RGBA"):
                raise DatasetError(f"{path}: expected an 8-bit RGB or RGBA image, got mode {mode!r}")
            return np.asarray(im.convert("RGB"))
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing") from None
    except DatasetError:
        raise
    except Exception as e:  # Pillow raises OSError, SyntaxError, ValueError on damaged files
        raise DatasetError(f"{path}: unreadable image ({type(e).__name__}: {e})") from e


def read_u16(path: Path, shape: tuple[int, int] | None = None) -> np.ndarray:
    """A single-channel 16-bit image (PNG or TIFF) -> (H, W) uint16; ``shape`` (H, W) is checked."""
    import cv2  # imported here: opencv is only needed once a conversion runs
    if not path.is_file():
        raise DatasetError(f"{path}: missing")
    a = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)  # keeps 16 bits, unlike the default flags
    if a is None:
        raise DatasetError(f"{path}: unreadable image")
    if a.dtype != np.uint16 or a.ndim != 2:
        chans = 1 if a.ndim == 2 else a.shape[2]
        raise DatasetError(f"{path}: expected a single-channel 16-bit depth image, got {a.dtype} "
                           f"with {chans} channel(s)")
    if shape is not None and a.shape != tuple(shape):
        raise DatasetError(f"{path}: expected size {shape[1]}x{shape[0]} (WxH), got {a.shape[1]}x{a.shape[0]}")
    return a


def read_text(path: Path, missing: str = "missing", error: type[Exception] = DatasetError) -> str:
    """A UTF-8 text file's contents; a missing or unreadable file is one `error` naming it
    (`missing` is the message for the first case)."""
    try:
        return path.read_text(encoding="utf-8", errors="strict")
    except FileNotFoundError:
        raise error(f"{path}: {missing}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise error(f"{path}: unreadable ({type(e).__name__}: {e})") from e


def read_number_rows(path: Path, count: int, sep: str | None = None, comment: str | None = None) -> np.ndarray:
    """A text file of numeric rows, ``count`` values each (blank lines, and lines starting with
    ``comment`` when given, skipped) -> (N, count) float64."""
    lines = read_text(path).splitlines()
    rows = []
    for lineno, line in enumerate(lines, start=1):
        if not line.strip() or (comment and line.lstrip().startswith(comment)):
            continue
        if sep:
            fields = [f.strip() for f in line.strip().split(sep)]
            if fields and fields[-1] == "":   # a trailing separator ends the line, adds no value
                fields.pop()
        else:
            fields = line.split()
        if len(fields) != count:
            raise DatasetError(f"{path}: line {lineno}: expected {count} values, got {len(fields)}")
        try:
            row = [float(f) for f in fields]
        except ValueError:
            raise DatasetError(f"{path}: line {lineno}: not a number in {line.strip()!r}") from None
        if not np.isfinite(row).all():
            raise DatasetError(f"{path}: line {lineno}: non-finite value")
        rows.append(row)
    if not rows:
        raise DatasetError(f"{path}: empty")
    return np.asarray(rows, dtype=np.float64)


# --------------------------------------------------------------------------------------------
# Downscaling with the pixel-centre rule


def nearest_indices(n_src: int, n_dst: int) -> np.ndarray:
    """For each destination pixel, the source pixel containing its centre: floor((i + 0.5) n_src / n_dst).

    Nearest, never interpolated: a depth edge (surface against background, or a fold against
    the wall behind it) must not produce depths of surfaces that are not there.
    """
    idx = np.floor((np.arange(n_dst) + 0.5) * (n_src / n_dst)).astype(np.int64)
    return np.minimum(idx, n_src - 1)


def output_size(size: tuple[int, int] | None, src_size: tuple[int, int], source) -> tuple[int, int]:
    """The converted frames' (W, H): ``--size`` when given, else the source's. Importers only
    downscale (an enlarged copy would invent detail the camera never saw), so a size larger than
    the source in either side is refused before anything is written."""
    if size is None:
        return tuple(src_size)
    if size[0] > src_size[0] or size[1] > src_size[1]:
        raise DatasetError(f"{source}: --size {size[0]}x{size[1]} is larger than the source frames "
                           f"({src_size[0]}x{src_size[1]}); import only downscales")
    return tuple(size)


def resize_frame(rgb: np.ndarray, depth: np.ndarray, size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Resize a frame to ``size`` (W, H): colour by area averaging, depth by nearest pixel centre."""
    import cv2
    w, h = size
    if rgb.shape[1] == w and rgb.shape[0] == h:
        return rgb, depth
    # INTER_AREA (box filter) for shrinking, bilinear for enlarging; both align pixel centres
    # with the same half-pixel rule as endosim.lens.resize_intrinsics.
    shrink = w <= rgb.shape[1] and h <= rgb.shape[0]
    rgb2 = cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
    rows = nearest_indices(depth.shape[0], h)
    cols = nearest_indices(depth.shape[1], w)
    return np.ascontiguousarray(rgb2), np.ascontiguousarray(depth[rows[:, None], cols[None, :]])


def orthonormalize(R: np.ndarray) -> tuple[np.ndarray, float]:
    """Nearest rotations (N, 3, 3) by SVD, and the largest entry change it made.

    Datasets print rotations with ~6 significant digits; write_poses wants orthonormality to
    1e-6, and the quaternion it stores would otherwise absorb the rounding silently.
    """
    U, _, Vt = np.linalg.svd(R)
    D = np.ones((R.shape[0], 3))
    D[:, 2] = np.sign(np.linalg.det(U @ Vt))
    Rn = (U * D[:, None, :]) @ Vt
    return Rn, float(np.abs(Rn - R).max(initial=0.0))


def versions() -> dict:
    import cv2
    import PIL
    return {"endosim": __version__, "numpy": np.__version__, "opencv": cv2.__version__,
            "pillow": PIL.__version__, "python": sys.version.split()[0]}


def write_converted(out: Path, *, fingerprint: dict, n: int, frame: Callable[[int], tuple[np.ndarray, np.ndarray]],
                    K: np.ndarray, poses: np.ndarray | None, fps: float, light: dict, source: dict,
                    overwrite: bool, progress: bool, desc: str, depth_unit: str = fmt.DEPTH_UNIT_MM,
                    extra_meta: dict | None = None, timestamps: np.ndarray | None = None) -> Path:
    """Write frames ``frame(i) -> (rgb uint8 (H, W, 3), depth float32 mm (H, W))``, poses and meta
    (with ``extra_meta``'s keys, e.g. a kept lens's "camera" and "depth_kind") through
    ``endosim.writer.SequenceWriter``: a crash or a bad source file midway leaves a folder that
    readers refuse, and re-running the same import redoes it. ``poses`` None: the dataset has
    none (meta.json ``"poses": "none"``); ``depth_unit``: see endosim.format. ``timestamps``
    (s, one per frame) when the dataset has its own; default ``i / fps``."""
    if not (np.isfinite(fps) and fps > 0):
        raise ParameterError("fps", f"must be a positive number, got {fps}")
    with SequenceWriter(out, fingerprint, overwrite=overwrite) as w:
        shape = None
        seen = False           # a valid (non-zero) depth pixel in some frame
        bar = progress_bar(n, progress, desc, "frame")
        try:
            for i in range(n):
                rgb, depth = frame(i)
                if shape is None:
                    shape = depth.shape
                seen = seen or bool((depth > 0).any())
                w.write_frame(i, rgb, depth)
                bar.update(1)
        finally:
            bar.close()
        if not seen:    # endosim info refuses such a folder too: depth that is 0 everywhere is no data
            raise DatasetError(f"{source.get('source_folder', desc)}: every depth map is 0 "
                               f"(no valid depth in any of the {n} frames): nothing to import as ground truth")
        if poses is not None:
            w.write_poses(np.arange(n) / fps if timestamps is None else np.asarray(timestamps, np.float64), poses)
        no_poses = {} if poses is not None else {"poses": fmt.NO_GROUND_TRUTH}
        w.finish(fmt.make_meta(frames=n, width=shape[1], height=shape[0], K=K, fps=fps, light=light,
                               source=source, depth_unit=depth_unit, **no_poses, **(extra_meta or {})))
    return out
