"""EndoSLAM's Unity sequences (UnityCam) -> sequence format v1 (a converted copy; the source is only read).

EndoSLAM (Ozyoruk et al., "EndoSLAM dataset and an unsupervised monocular visual odometry and
depth estimation approach for endoscopic videos", Medical Image Analysis 2021, arXiv 2006.16670;
github.com/CapsuleEndoscope/EndoSLAM, data https://data.mendeley.com/datasets/cd2rtzm23r/1): its
synthetic part, UnityCam, was rendered in the VR-Caps simulator
(github.com/CapsuleEndoscope/VirtualCapsuleEndoscopy): 320 x 320 frames at 30 fps (EndoSLAM
README, table "Parts"). One organ is a folder (``UnityCam/Colon``, ``UnityCam/Stomach``, ...)::

    Frames/image_NNNN.png                colour (PNG or JPEG)
    Pixelwise Depths/aov_image_NNNN.png  depth, 8-bit (R channel) or 16-bit, 0..1 of its maximum
    *position_rotation*.csv              the camera's poses (in the folder or its Poses/ folder)
    ../Calibration/cam.txt               K: nine numbers, row by row (commas or spaces)

Sources of each rule. The pose file is written by VR-Caps' own recorder
(``VR-Caps-Unity/Assets/Scripts/RecordMotion.cs``): the header ``tX,tY,tZ,rX,rY,rZ,rW,time(s)``,
then per line ``transform.position`` (x, y, z, Unity world units) and ``transform.rotation``
(a quaternion, x y z w) of the camera, and the time. The depth's meaning is the VR-Caps
maintainers' (VirtualCapsuleEndoscopy issue 5: Unity's AOV recorder, "depth values interpret the
relative distances from 0 to 1"; "to get actual depth values in cm ... use ray casting"), so the
depth is NOT metric, and EndoSLAM issue 22 asks the same (no scale from depth to mm). The folder
names and cam.txt are not documented by the dataset (its README shows the tree only as an
image); they are those the community's loaders read, and are checked here, not assumed: a
missing folder or file is an error naming it.

Poses. RecordMotion.cs runs in ``FixedUpdate`` (the physics step), not once per rendered frame,
so the CSV's rows are paired with the frames only when there are as many rows as frames;
otherwise the import is refused with both counts. Unity is left-handed (camera x right, y up,
z forward); the change to OpenCV's right-handed axes is SimCol3D's (same engine, derived in
real/simcol3d.py): ``P = T [R(q) | t] T``, ``T = diag(1, -1, 1, 1)``, q read x y z w.

Scale. Two numbers the files do not hold decide what the output is:

- ``depth_far``: the Unity units a depth value of 1 stands for (the recording camera's range).
  Without it the depth is only relative to itself, in no known relation to the positions, so
  the sequence gets ``"depth_unit": "relative"`` (depth = v / v_max) and ``"poses": "none"``:
  the format's relative unit is one unknown factor shared by depth and translations, which
  positions in Unity units would break.
- ``unit_mm``: millimetres per Unity unit. With ``depth_far`` alone the sequence is relative
  (depth and translations both in Unity units: one unknown factor); with both it is metric
  (``"depth_unit": "mm"``) and every ``endosim check`` can test it (a relative import gets
  its RGB/depth alignment only).

That the AOV depth is z-depth growing linearly to its maximum is not documented; on a metric
import ``endosim check``'s depth consistency tells (a non-linear code bends the back-projected
surface between frames). Depth v = 0 is "no depth" (0 in the format).
"""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from PIL import Image

from endosim import ParameterError, format as fmt, lens as lenses
from endosim.rotations import quat_to_rotation
from real.adapters import DatasetError, output_size, read_rgb8, read_text, resize_frame, versions, write_converted
from real.simcol3d import FLIP

__all__ = [
    "numbered", "paired", "find_pose_file", "read_poses_csv", "unity_poses", "read_cam", "read_depth01",
    "import_endoslam",
]

FRAMES_DIR, DEPTH_DIR = "Frames", "Pixelwise Depths"
POSE_HEADER = ["tX", "tY", "tZ", "rX", "rY", "rZ", "rW", "time(s)"]   # RecordMotion.cs


def numbered(folder: Path, prefix: str, suffixes: tuple[str, ...]) -> dict[int, Path]:
    if not folder.is_dir():
        raise DatasetError(f"{folder}: no such folder")
    rx = re.compile(re.escape(prefix) + r"(\d+)\.(" + "|".join(suffixes) + ")", re.I)
    return {int(m.group(1)): p for p in folder.iterdir() if (m := rx.fullmatch(p.name))}


def paired(src: Path) -> list[tuple[Path, Path]]:
    """[(colour, depth)] by frame number; the numbers run without a gap; each frame has its depth."""
    colours = numbered(src / FRAMES_DIR, "image_", ("png", "jpg", "jpeg"))
    if not colours:
        raise DatasetError(f"{src / FRAMES_DIR}: no image_NNNN.png frames")
    depths = numbered(src / DEPTH_DIR, "aov_image_", ("png",))
    lo, hi = min(colours), max(colours)
    gaps = sorted(set(range(lo, hi + 1)) - set(colours))
    if gaps:
        raise DatasetError(f"{src / FRAMES_DIR}: image_{gaps[0]:04d} is missing ({len(gaps)} gaps in {lo}..{hi})")
    for k in range(lo, hi + 1):
        if k not in depths:
            raise DatasetError(f"{src / DEPTH_DIR / f'aov_image_{k:04d}.png'}: missing (frame {colours[k].name} "
                               "has no depth)")
    return [(colours[k], depths[k]) for k in range(lo, hi + 1)]


def find_pose_file(src: Path) -> Path:
    found = sorted(p for d in (src, src / "Poses") if d.is_dir() for p in d.iterdir()
                   if p.is_file() and p.name.lower().endswith("position_rotation.csv"))
    if len(found) != 1:
        what = f"several ({', '.join(p.name for p in found)})" if found else "none"
        raise DatasetError(f"{src}: expected one *position_rotation.csv (VR-Caps' pose file) in it or in "
                           f"Poses/, found {what}; pass poses= to name it")
    return found[0]


def read_poses_csv(path: Path) -> np.ndarray:
    """A RecordMotion.cs file -> (N, 8): tX tY tZ rX rY rZ rW time; the header is required."""
    lines = [ln for ln in read_text(path).splitlines() if ln.strip()]
    header = [h.strip() for h in lines[0].split(",")] if lines else []
    if header != POSE_HEADER:
        raise DatasetError(f"{path}: line 1 must be the header {','.join(POSE_HEADER)} (VR-Caps RecordMotion.cs), "
                           f"got {','.join(header)!r}")
    rows = []
    for lineno, line in enumerate(lines[1:], start=2):
        fields = [f.strip() for f in line.split(",")]
        if len(fields) != 8:
            raise DatasetError(f"{path}: line {lineno}: expected 8 values, got {len(fields)}")
        try:
            rows.append([float(f) for f in fields])
        except ValueError:
            raise DatasetError(f"{path}: line {lineno}: not a number in {line.strip()!r}") from None
    if not rows:
        raise DatasetError(f"{path}: no pose lines after the header")
    rows = np.asarray(rows)
    if not np.isfinite(rows).all():
        raise DatasetError(f"{path}: non-finite value")
    norms = np.linalg.norm(rows[:, 3:7], axis=1)
    if (np.abs(norms - 1) > 1e-3).any():
        k = int(np.flatnonzero(np.abs(norms - 1) > 1e-3)[0])
        raise DatasetError(f"{path}: line {k + 2}: quaternion norm {norms[k]:.6g} is not 1")
    return rows


def unity_poses(rows: np.ndarray, unit: float) -> np.ndarray:
    """(N, 8) CSV rows -> (N, 4, 4) OpenCV camera-to-world; translations x ``unit``."""
    P = np.tile(np.eye(4), (len(rows), 1, 1))
    P[:, :3, :3] = quat_to_rotation(rows[:, 3:7])     # x y z w
    P[:, :3, 3] = rows[:, :3] * unit
    return FLIP @ P @ FLIP


def read_cam(path: Path, size: tuple[int, int]) -> np.ndarray:
    tokens = [t for t in re.split(r"[,\s]+", read_text(path, "missing (pass intrinsics= or put cam.txt there)"))
              if t]
    try:
        v = [float(t) for t in tokens]
    except ValueError:
        raise DatasetError(f"{path}: not a number among {tokens}") from None
    w, h = size
    K = np.asarray(v).reshape(3, 3) if len(v) == 9 else None
    if K is None or not (np.isfinite(K).all() and K[0, 0] > 0 and K[1, 1] > 0 and np.allclose(K[2], [0, 0, 1])
                         and K[1, 0] == 0 and -0.5 <= K[0, 2] <= w - 0.5 and -0.5 <= K[1, 2] <= h - 0.5):
        raise DatasetError(f"{path}: expected a 3x3 K row by row ([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], centre "
                           f"inside the {w}x{h} frames), got {tokens}")
    return K


def read_depth01(path: Path, shape: tuple[int, int]) -> np.ndarray:
    """An AOV depth PNG -> (H, W) float64 in [0, 1]: 8-bit (first channel) / 255, or 16-bit / 65535."""
    try:
        with Image.open(path) as im:
            im.load()
            a = np.asarray(im)
            mode = im.mode
    except FileNotFoundError:
        raise DatasetError(f"{path}: missing") from None
    except Exception as e:
        raise DatasetError(f"{path}: unreadable image ({type(e).__name__}: {e})") from e
    if mode in ("L", "RGB", "RGBA"):
        v = (a if a.ndim == 2 else a[..., 0]).astype(np.float64) / 255.0
    elif mode.startswith("I;16") or mode == "I":
        v = a.astype(np.float64) / 65535.0
    else:
        raise DatasetError(f"{path}: expected an 8-bit or 16-bit depth image, got mode {mode!r}")
    if v.shape != shape:
        raise DatasetError(f"{path}: size {v.shape[1]}x{v.shape[0]}, frames are {shape[1]}x{shape[0]}")
    return v


def _positive(name: str, value: float | None) -> None:
    if value is not None and not (np.isfinite(value) and value > 0):
        raise ParameterError(name, f"must be a positive number, got {value}")


def import_endoslam(src: str | Path, out: str | Path, *, depth_far: float | None = None,
                    unit_mm: float | None = None, poses: str | Path | None = None, cam: str | Path | None = None,
                    size: tuple[int, int] | None = None, fps: float = 30.0, overwrite: bool = False,
                    progress: bool = True) -> Path:
    """Convert one EndoSLAM UnityCam organ folder ``src`` into the sequence ``out``; returns ``out``.

    ``depth_far`` (Unity units at depth 1) and ``unit_mm`` (mm per Unity unit): see the module
    docstring. ``poses``, ``cam``: the pose CSV and cam.txt when not where the layout puts them.
    """
    src, out = Path(src), Path(out)
    _positive("depth_far", depth_far)
    _positive("unit_mm", unit_mm)
    if unit_mm is not None and depth_far is None:
        raise ParameterError("unit_mm", "needs depth_far too: without it the depth has no known scale")
    if not src.is_dir():
        raise DatasetError(f"{src}: no such folder")
    frames = paired(src)
    first = read_rgb8(frames[0][0])
    src_size = (first.shape[1], first.shape[0])
    K = read_cam(Path(cam) if cam else src.parent / "Calibration" / "cam.txt", src_size)
    out_size = output_size(size, src_size, frames[0][0])
    keep_poses = depth_far is not None
    pose_path = Path(poses) if poses else find_pose_file(src)
    rows = read_poses_csv(pose_path)
    if len(rows) != len(frames):
        raise DatasetError(f"{pose_path}: has {len(rows)} poses but {src / FRAMES_DIR} has {len(frames)} frames "
                           "(RecordMotion.cs writes a line per physics step; pairing needs one per frame)")
    metric = unit_mm is not None
    unit = unit_mm if metric else 1.0
    depth_per_unit = (depth_far * unit) if keep_poses else 1.0    # what a depth value of 1 becomes

    def frame(i: int) -> tuple[np.ndarray, np.ndarray]:
        colour, depth = frames[i]
        rgb = read_rgb8(colour)
        if (rgb.shape[1], rgb.shape[0]) != src_size:
            raise DatasetError(f"{colour}: size {rgb.shape[1]}x{rgb.shape[0]}, frame 0 is {src_size[0]}x{src_size[1]}")
        d = (read_depth01(depth, (src_size[1], src_size[0])) * depth_per_unit).astype(np.float32)
        return resize_frame(rgb, d, out_size)

    if metric:
        scale_note = (f"metric: depth mm = v / v_max * {depth_far:g} (depth_far, Unity units) * {unit_mm:g} "
                      f"(unit_mm); positions x {unit_mm:g}")
    elif keep_poses:
        scale_note = (f"relative (one unknown factor, mm per Unity unit): depth = v / v_max * {depth_far:g} "
                      "(depth_far), positions in Unity units")
    else:
        scale_note = ("relative: depth = v / v_max (VR-Caps: relative distances from 0 to 1); poses left out "
                      "(\"poses\": \"none\"): their Unity units have no known relation to this depth; give "
                      "depth_far to keep them")
    conversions = [scale_note, "depth: v = 0 -> 0 (no depth); 8-bit codes from the R channel",
                   "colour: decoded in RGB order, alpha dropped"]
    if keep_poses:
        conversions.insert(0, "poses: Unity left-handed -> OpenCV: P = T [R(q) | t] T, T = diag(1, -1, 1, 1) "
                              "(as real/simcol3d.py); q read x y z w (RecordMotion.cs rX rY rZ rW)")
    if out_size != src_size:
        conversions.append(f"resized to {out_size[0]}x{out_size[1]}: colour area-averaged, depth nearest; "
                           "K scaled with u' = s (u + 0.5) - 0.5")
    source = {"dataset": "EndoSLAM UnityCam (Ozyoruk et al., Medical Image Analysis 2021; VR-Caps renders)",
              "adapter": "real.endoslam.import_endoslam", "source_folder": str(src.resolve()),
              "sequence": src.name, "pose_file": str(pose_path), "depth_far_units": depth_far,
              "mm_per_unity_unit": unit_mm, "conversions": conversions,
              "pose_times_s": rows[:, 7].tolist(),
              "intrinsics": {"origin": "cam.txt (row by row)", "K": K.tolist(), "at_size": list(src_size)},
              "fps_origin": "assumed (EndoSLAM README: UnityCam 30 fps)", "versions": versions()}
    fingerprint = {"importer": "endoslam", "source": str(src.resolve()), "size": list(out_size), "fps": fps,
                   "depth_far": depth_far, "unit_mm": unit_mm}
    return write_converted(out, fingerprint=fingerprint, n=len(frames), frame=frame,
                           K=lenses.resize_intrinsics(K, src_size, out_size),
                           poses=unity_poses(rows, unit) if keep_poses else None, fps=fps,
                           light={"mode": "endoscope", "description": "VR-Caps' capsule light (Unity)"},
                           source=source, overwrite=overwrite, progress=progress, desc=f"import {src.name}",
                           depth_unit=fmt.DEPTH_UNIT_MM if metric else fmt.DEPTH_UNIT_RELATIVE)
