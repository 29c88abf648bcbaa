"""TUM RGB-D layout -> sequence format v1 (a converted copy; the source is only read).

The layout of the TUM RGB-D benchmark (Sturm et al., IROS 2012; file formats page,
https://cvg.cit.tum.de/data/datasets/rgbd-dataset/file_formats): ``rgb.txt`` and ``depth.txt``
list "timestamp filename" per line (``#`` comments), ``groundtruth.txt`` "timestamp tx ty tz qx
qy qz qw" (the colour camera's optical centre in metres and its orientation with respect to
the world: camera-to-world), depth PNGs are 16-bit "scaled by a factor of 5000" (5000 = 1 m),
0 = no data. The camera frame is the one TUM's tools back-project with (x right, y down, z
forward: OpenCV's). TUM ships no intrinsics file; ``intrinsics.txt`` ("fx fy cx cy", what
``endosim export --layout tum`` writes) or ``K=`` gives them.

Pairing: each colour frame takes the depth map and the pose whose timestamps are nearest to
its own, within ``max_difference`` s (0.02, the default of TUM's associate.py); a frame with
none is refused, naming its line (no interpolation of poses). Timestamps are kept, from the
first frame's.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from endosim.rotations import quat_to_rotation
from real.adapters import (
    DatasetError,
    output_size,
    read_number_rows,
    read_rgb8,
    read_text,
    read_u16,
    resize_frame,
    versions,
    write_converted,
)

__all__ = [
    "DEPTH_DIR", "RGB_DIR", "DEPTH_LIST", "GROUNDTRUTH", "INTRINSICS", "RGB_LIST", "MM_PER_M", "CODES_PER_MM",
    "TumError", "read_list", "nearest", "read_intrinsics", "import_tum",
]

RGB_DIR, DEPTH_DIR = "rgb", "depth"
RGB_LIST, DEPTH_LIST, GROUNDTRUTH, INTRINSICS = "rgb.txt", "depth.txt", "groundtruth.txt", "intrinsics.txt"
MM_PER_M = 1000.0
CODES_PER_MM = 5000.0 / MM_PER_M     # "a pixel value of 5000 in the depth image corresponds to ... 1 meter"
MAX_DIFFERENCE_S = 0.02              # associate.py's --max_difference default


class TumError(DatasetError):
    """A TUM-layout file that is missing or malformed."""


def read_list(path: Path) -> list[tuple[float, str, int]]:
    """rgb.txt / depth.txt -> [(timestamp, file name, line)]."""
    out = []
    for lineno, line in enumerate(read_text(path).splitlines(), start=1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        fields = line.split()
        try:
            if len(fields) != 2:
                raise ValueError
            out.append((float(fields[0]), fields[1], lineno))
        except ValueError:
            raise TumError(f"{path}: line {lineno}: expected 'timestamp filename', got {line.strip()!r}") from None
    if not out:
        raise TumError(f"{path}: empty")
    return out


def nearest(times: np.ndarray, t: float, max_difference: float) -> int | None:
    k = int(np.argmin(np.abs(times - t)))
    return k if abs(times[k] - t) <= max_difference else None


def read_intrinsics(path: Path) -> tuple[float, float, float, float]:
    """intrinsics.txt: one line "fx fy cx cy" ('#' comments skipped)."""
    lines = [x for x in read_text(path, "missing (TUM ships no intrinsics file; pass K=)").splitlines()
             if x.strip() and not x.lstrip().startswith("#")]
    try:
        values = [float(v) for v in lines[0].split()] if len(lines) == 1 else []
    except ValueError:
        values = []
    if len(values) != 4 or not (values[0] > 0 and values[1] > 0) or not np.isfinite(values).all():
        raise TumError(f"{path}: expected one line 'fx fy cx cy' with fx, fy > 0")
    return tuple(values)


def import_tum(src: str | Path, out: str | Path, *, K: tuple[float, float, float, float] | None = None,
               size: tuple[int, int] | None = None, max_difference: float = MAX_DIFFERENCE_S,
               overwrite: bool = False, progress: bool = True) -> Path:
    """Convert one TUM RGB-D sequence folder ``src`` into the sequence ``out``; returns ``out``.
    ``K`` (fx, fy, cx, cy; OpenCV pixels): default ``src/intrinsics.txt``."""
    src, out = Path(src), Path(out)
    if not src.is_dir():
        raise TumError(f"{src}: no such folder")
    fx, fy, cx, cy = K if K is not None else read_intrinsics(src / INTRINSICS)
    colours, depths = read_list(src / RGB_LIST), read_list(src / DEPTH_LIST)
    gt = read_number_rows(src / GROUNDTRUTH, 8, comment="#")
    d_times, g_times = np.array([t for t, _, _ in depths]), gt[:, 0]
    frames = []
    for t, name, lineno in colours:
        kd, kg = nearest(d_times, t, max_difference), nearest(g_times, t, max_difference)
        if kd is None or kg is None:
            what = "depth map" if kd is None else "ground-truth pose"
            raise TumError(f"{src / RGB_LIST}: line {lineno}: no {what} within {max_difference} s of {t:.6f}")
        frames.append((t, src / name, src / depths[kd][1], gt[kg]))
    times = np.array([f[0] for f in frames])
    if (np.diff(times) <= 0).any():
        raise TumError(f"{src / RGB_LIST}: timestamps must increase")
    poses = np.tile(np.eye(4), (len(frames), 1, 1))
    rows = np.array([f[3] for f in frames])
    poses[:, :3, :3] = quat_to_rotation(rows[:, 4:8])
    poses[:, :3, 3] = rows[:, 1:4] * MM_PER_M
    first = read_rgb8(frames[0][1])
    src_size = (first.shape[1], first.shape[0])
    out_size = output_size(size, src_size, frames[0][1])
    from endosim.lens import resize_intrinsics
    K_out = resize_intrinsics(np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]), src_size, out_size)

    def frame(i: int) -> tuple[np.ndarray, np.ndarray]:
        _, colour, depth, _ = frames[i]
        code = read_u16(depth, (src_size[1], src_size[0]))
        return resize_frame(read_rgb8(colour), (code / CODES_PER_MM).astype(np.float32), out_size)

    fps = 1.0 / float(np.median(np.diff(times))) if len(times) > 1 else 30.0
    source = {"dataset": "TUM RGB-D layout (Sturm et al., IROS 2012)", "adapter": "real.tum.import_tum",
              "source_folder": str(src.resolve()), "sequence": src.name, "first_timestamp": float(times[0]),
              "conversions": ["groundtruth.txt: camera-to-world, m -> mm (x 1000), quaternion x y z w",
                              "depth: mm = v / 5 (factor 5000 per metre); 0 = no data",
                              f"frames paired with the nearest depth and pose within {max_difference} s",
                              "timestamps from the first frame's"],
              "intrinsics": {"origin": "given" if K is not None else INTRINSICS, "model": "pinhole",
                             "K": [fx, fy, cx, cy], "at_size": list(src_size)},
              "fps_origin": "1 / the median step of rgb.txt's timestamps", "versions": versions()}
    fingerprint = {"importer": "tum", "source": str(src.resolve()), "size": list(out_size),
                   "K": list(K) if K is not None else None, "max_difference": max_difference}
    return write_converted(out, fingerprint=fingerprint, n=len(frames), frame=frame, K=K_out, poses=poses, fps=fps,
                           light={"mode": "unknown"}, source=source, overwrite=overwrite, progress=progress,
                           desc=f"import {src.name}", timestamps=times - times[0])
