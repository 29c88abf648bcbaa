"""The endosim sequence format, version 1 (and 2 for wide-angle lenses): its names, the codec of
each file, meta.json's schema and the reader.

The reference is docs/design.md ("Sequence format v1", "meta.json", "Compatibility", "Reading
and checking"); comments here name its sections. Checking a whole folder is endosim.validate;
the write protocol (incomplete marker, SequenceWriter, write_sequence) is endosim.writer, which
writes every file through the codecs here. Only numpy, Pillow and the standard library are
imported at module level: both ``sim`` and ``train`` import this module.
"""

from __future__ import annotations

import io
import json
import math
import operator
import os
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from endosim import EndosimError, lens as lenses
from endosim.atomic import atomic_path, atomic_write_bytes, json_default
from endosim.outputs import MADE_BY_FILE
from endosim.rotations import quat_to_rotation, rotation_to_quat

__all__ = [
    "Image", "FORMAT_VERSION", "LENS_FORMAT_VERSION", "INCOMPLETE_MARKER", "META_FILE", "POSES_FILE", "MESH_FILE",
    "RGB_DIR", "DEPTH_DIR", "FLOW", "NORMALS", "OCCLUSION", "CHANNELS", "CHANNELS_KEY", "CHANNEL_SUFFIX",
    "OCC_NO_SURFACE", "OCC_OCCLUDED", "OCC_OUT_OF_VIEW", "OCC_VALID", "FORMAT_DIRS", "EXPOSURES_PROGRESS_FILE",
    "FORMAT_FILES", "EXPOSURES_KEY", "TONE_KEY", "MASK_KEY", "SURFACES_KEY", "DEPTH_UNIT_MM", "DEPTH_UNIT_RELATIVE",
    "DEPTH_KIND_RANGE", "DEPTH_KIND_Z", "DEPTH_KINDS", "NO_GROUND_TRUTH", "DEPTH_RANGE_KEY", "DEFAULT_MAX_DEPTH_MM",
    "FormatError", "write_json_object", "frame_name", "rgb_path", "depth_path", "write_rgb", "write_depth",
    "channel_path", "channel_frames", "write_channel", "write_normals", "write_flow", "write_occlusion", "read_depth",
    "write_poses", "read_poses", "required_version", "make_meta", "write_meta", "read_json_object", "read_meta",
    "frame_exposures", "tone_meta", "tone_params", "mask_meta", "image_mask", "surfaces_meta", "surface_ranges",
    "require_pinhole_z", "declared_channels", "declares_no_depth", "declares_no_poses", "write_mesh", "is_incomplete",
    "Sequence", "is_sequence", "require_folder", "read_sequence", "plausible_depth_range",
]

FORMAT_NAME = "endosim-sequence"
FORMAT_VERSION = 1            # what every pinhole, z-depth sequence is written as
LENS_FORMAT_VERSION = 2       # a sequence with a "camera" model or range depth (docs/design.md, "Compatibility")
READ_VERSIONS = (FORMAT_VERSION, LENS_FORMAT_VERSION)
INCOMPLETE_MARKER = ".incomplete.json"

META_FILE = "meta.json"
POSES_FILE = "poses.txt"
MESH_FILE = "mesh.ply"
RGB_DIR = "rgb"
DEPTH_DIR = "depth"
# Optional ground-truth channels (docs/design.md, "Sequence format v1"; docs/channels.md): the
# folder of each is its name.
NORMALS, FLOW, OCCLUSION = "normals", "flow", "occlusion"
CHANNELS = (NORMALS, FLOW, OCCLUSION)        # the order meta.json lists them in
CHANNELS_KEY = "channels"
CHANNEL_SUFFIX = {NORMALS: ".npy", FLOW: ".npy", OCCLUSION: ".png"}
# occlusion/NNNNNN.png codes: why the flow of a pixel is (not) a correspondence
OCC_VALID, OCC_NO_SURFACE, OCC_OUT_OF_VIEW, OCC_OCCLUDED = 0, 1, 2, 3
# |n| of a stored normal is 1 to this (float32 of a float64 unit vector: ~1e-7)
NORMAL_NORM_TOL = 1e-4
# Every name the format owns inside a sequence folder: replacing a sequence deletes these and
# nothing else (a user's notes next to them survive).
FORMAT_DIRS = (RGB_DIR, DEPTH_DIR, *CHANNELS)
# While a render runs: the metered exposures of the frames written so far (meta.json gets the
# applied ones, the auto-exposure loop over them, at the end)
EXPOSURES_PROGRESS_FILE = ".exposures.json"
# A finished import or prediction: the fingerprint it was written with (endosim.writer), so that
# running it again is known to be the same job (a render's meta.json says so itself).
FORMAT_FILES = (META_FILE, POSES_FILE, MESH_FILE, INCOMPLETE_MARKER, EXPOSURES_PROGRESS_FILE, MADE_BY_FILE)

# Optional camera response and lens mask (docs/design.md, "meta.json").
EXPOSURES_KEY = "exposures"
TONE_KEY, TONE_SHOULDER, TONE_ENCODING = "tone", "shoulder", "sRGB"
MASK_KEY = "mask"
MASK_SHAPES = ("round", "octagon")
# Optional mesh components (docs/design.md, "meta.json", surfaces): the wall, then these, in mesh.ply's face order.
SURFACES_KEY = "surfaces"
SURFACE_NAMES = ("wall", "fluid", "bubbles")

# Keys read_sequence and validate insist on; "light" and "source" are written by make_meta but
# not required, so adapters for real data (no known light, no generator) can still comply.
REQUIRED_META_KEYS = (
    "format", "version", "frames", "width", "height", "fps", "K",
    "depth_unit", "camera_axes", "pose",
)
FIXED_META_VALUES = {"depth_unit": "mm", "camera_axes": "opencv", "pose": "camera-to-world"}
# depth_unit may also be "relative" (mm up to one unknown per-sequence factor; docs/design.md, "meta.json").
DEPTH_UNIT_MM, DEPTH_UNIT_RELATIVE = "mm", "relative"
DEPTH_UNITS = (DEPTH_UNIT_MM, DEPTH_UNIT_RELATIVE)
# Optional "depth_kind" (docs/design.md, "meta.json"): z-depth, the default, or range along the ray.
DEPTH_KIND_Z, DEPTH_KIND_RANGE = "z", "range"
DEPTH_KINDS = (DEPTH_KIND_Z, DEPTH_KIND_RANGE)
# Optional keys declaring missing ground truth (docs/design.md, "meta.json"); "none" is the only value.
NO_GROUND_TRUTH = "none"
GROUND_TRUTH_KEYS = ("depth", "poses")

# Optional key: the range non-zero depth values lie in, [lo, hi] mm (docs/design.md, "meta.json").
DEPTH_RANGE_KEY = "depth_range_mm"
# Without that key: 10 m is farther than any endoscope sees; more is a wrong unit or garbage.
DEFAULT_MAX_DEPTH_MM = 10_000.0

# A quaternion read from poses.txt must have unit norm to this tolerance. Our writer prints 17
# significant digits (norm error ~1e-16); the slack admits files from tools printing ~6 digits.
QUAT_NORM_TOL = 1e-4
# Rotation blocks handed to write_poses must be orthonormal to this tolerance.
ROTATION_TOL = 1e-6
# The last 12 bytes of every complete PNG: an empty IEND chunk with its CRC. Checking it catches
# truncation even if some other module set PIL.ImageFile.LOAD_TRUNCATED_IMAGES = True.
_PNG_IEND = b"\x00\x00\x00\x00IEND\xaeB`\x82"


class FormatError(EndosimError):
    """A file does not follow the sequence format; the message is one line naming the file."""


def _one_line(exc: BaseException) -> str:
    """``TypeName: message`` of an exception, squeezed onto one line."""
    return f"{type(exc).__name__}: {' '.join(str(exc).split())}"


def write_json_object(path: Path, obj: Any) -> None:
    """Write ``obj`` to ``path`` atomically as JSON (indent 2, sorted keys); one FormatError line
    naming the file when it cannot be written as JSON."""
    try:
        text = json.dumps(obj, indent=2, sort_keys=True, default=json_default, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise FormatError(f"{path}: cannot be written as JSON ({_one_line(e)})") from e
    atomic_write_bytes(path, (text + "\n").encode("utf-8"))


# --------------------------------------------------------------------------------------------
# Frame files


def frame_name(i: int) -> str:
    """The 6-digit stem of frame ``i``: ``frame_name(3) == "000003"``."""
    i = operator.index(i)
    if i < 0:
        raise ValueError(f"frame index must be >= 0, got {i}")
    return f"{i:06d}"


def rgb_path(seq: str | os.PathLike, i: int) -> Path:
    """``<seq>/rgb/NNNNNN.png``."""
    return Path(seq) / RGB_DIR / f"{frame_name(i)}.png"


def depth_path(seq: str | os.PathLike, i: int) -> Path:
    """``<seq>/depth/NNNNNN.npy``."""
    return Path(seq) / DEPTH_DIR / f"{frame_name(i)}.npy"


def write_rgb(seq: str | os.PathLike, i: int, rgb: np.ndarray) -> Path:
    """Write frame ``i``'s image, ``rgb`` (H, W, 3) uint8 in RGB order, as an 8-bit PNG."""
    path = rgb_path(seq, i)
    if not isinstance(rgb, np.ndarray) or rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise FormatError(f"{path}: rgb must be an (H, W, 3) uint8 array, got {_describe(rgb)}")
    with atomic_path(path, durable=False) as tmp:
        _write_png(tmp, rgb[..., ::-1])          # OpenCV takes BGR
    return path


def _write_png(path: Path, pixels: np.ndarray) -> None:
    """An 8-bit PNG of (H, W, 3) BGR or (H, W) grey uint8 pixels, made for speed: libpng's
    adaptive row filters, then zlib Huffman coding without string matching (Z_HUFFMAN_ONLY).
    Measured on default frames (docs/benchmarks.md): 3.4 ms and 72 kB a frame, against 4.9 ms and
    84 kB for Pillow at zlib level 1 (the writer runs beside the renderer, on the same cores)."""
    import cv2  # here: importing it costs ~0.13 s, and reading frames never needs it
    ok, data = cv2.imencode(".png", np.ascontiguousarray(pixels),
                            [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY,
                             cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY])
    if not ok:
        raise FormatError(f"{path}: OpenCV could not encode a PNG of {_describe(pixels)}")
    path.write_bytes(data.tobytes())


def write_depth(seq: str | os.PathLike, i: int, depth: np.ndarray) -> Path:
    """Write frame ``i``'s depth, ``depth`` (H, W) float32 z-depth in mm (0 = no surface)."""
    path = depth_path(seq, i)
    if not isinstance(depth, np.ndarray) or depth.dtype != np.float32 or depth.ndim != 2:
        raise FormatError(f"{path}: depth must be an (H, W) float32 array, got {_describe(depth)}")
    _check_depth_values(path, depth)
    with atomic_path(path, durable=False) as tmp:
        np.save(tmp, depth, allow_pickle=False)
    return path


def channel_path(seq: str | os.PathLike, name: str, i: int) -> Path:
    """``<seq>/<name>/NNNNNN.npy`` (normals, flow) or ``.png`` (occlusion)."""
    return Path(seq) / name / f"{frame_name(i)}{CHANNEL_SUFFIX[name]}"


def channel_frames(name: str, frames: int) -> int:
    """How many files channel ``name`` has in a sequence of ``frames``: normals one per frame;
    flow and occlusion one fewer (they look at the next frame, which the last one lacks)."""
    return frames if name == NORMALS else max(frames - 1, 0)


def write_channel(seq: str | os.PathLike, name: str, i: int, values: np.ndarray) -> Path:
    """Frame ``i``'s file of channel ``name``: normals (H, W, 3) float32 camera-frame unit
    vectors, 0 where there is no surface; flow (H, W, 2) float32 pixels to frame i + 1 (u, then
    v); occlusion (H, W) uint8 codes (OCC_*) as an 8-bit greyscale PNG."""
    path = channel_path(seq, name, i)
    _check_channel_array(path, name, values)
    with atomic_path(path, durable=False) as tmp:
        if name == OCCLUSION:
            _write_png(tmp, values)
        else:
            np.save(tmp, values, allow_pickle=False)
    return path


def write_normals(seq: str | os.PathLike, i: int, normals: np.ndarray) -> Path:
    return write_channel(seq, NORMALS, i, normals)


def write_flow(seq: str | os.PathLike, i: int, flow: np.ndarray) -> Path:
    return write_channel(seq, FLOW, i, flow)


def write_occlusion(seq: str | os.PathLike, i: int, codes: np.ndarray) -> Path:
    return write_channel(seq, OCCLUSION, i, codes)


def _check_channel_array(path: Path, name: str, a: Any, shape: tuple[int, int] | None = None) -> None:
    """FormatError naming ``path`` unless ``a`` is channel ``name`` of an image of ``shape`` (H, W)."""
    dtype, tail = {NORMALS: (np.float32, (3,)), FLOW: (np.float32, (2,)), OCCLUSION: (np.uint8, ())}[name]
    if not isinstance(a, np.ndarray) or a.dtype != dtype or a.ndim != 2 + len(tail) or a.shape[2:] != tail:
        want = f"(H, W{', ' if tail else ''}{', '.join(map(str, tail))}) {np.dtype(dtype).name}"
        raise FormatError(f"{path}: {name} must be an {want} array, got {_describe(a)}")
    if shape is not None and a.shape[:2] != tuple(shape):
        raise FormatError(f"{path}: expected shape {tuple(shape) + tail}, got {a.shape}")
    if name == OCCLUSION:
        if a.size and a.max() > OCC_OCCLUDED:
            raise FormatError(f"{path}: occlusion codes are 0 to {OCC_OCCLUDED}, got {int(a.max())}")
        return
    if not np.isfinite(a).all():
        raise FormatError(f"{path}: {name} has {int((~np.isfinite(a)).sum())} non-finite values")
    if name == NORMALS:
        norm = np.linalg.norm(a.astype(np.float64), axis=-1)
        bad = (norm != 0) & (np.abs(norm - 1) > NORMAL_NORM_TOL)
        if bad.any():
            raise FormatError(f"{path}: {int(bad.sum())} normals are neither unit length nor 0 (no surface)")


def _load_channel(path: Path, name: str, height: int, width: int) -> np.ndarray:
    """Read and check one channel file; FormatError names the file."""
    if name == OCCLUSION:
        a = _read_png(path, "L", "an 8-bit greyscale PNG")
    else:
        a = _read_npy(path)
    _check_channel_array(path, name, a, (height, width))
    return a


def _describe(a: Any) -> str:
    if isinstance(a, np.ndarray):
        return f"shape {a.shape} dtype {a.dtype}"
    return type(a).__name__


def _check_depth_values(path: Path, depth: np.ndarray) -> None:
    finite = np.isfinite(depth)
    if not finite.all():
        raise FormatError(f"{path}: depth has {int((~finite).sum())} non-finite values")
    if (depth < 0).any():
        raise FormatError(f"{path}: depth has negative values (min {float(depth.min())})")


def _read_npy(path: Path) -> Any:
    """The array of a .npy frame file (no pickles); FormatError names the file when it is
    missing, truncated or unreadable."""
    try:
        return np.load(path, allow_pickle=False)
    except FileNotFoundError:
        raise FormatError(f"{path}: missing frame file") from None
    except Exception as e:  # truncation shows up as ValueError or EOFError
        raise FormatError(f"{path}: truncated or unreadable ({_one_line(e)})") from e


def _read_png(path: Path, mode: str, what: str) -> np.ndarray:
    """The pixels of a PNG of Pillow mode ``mode`` (``what`` in words); FormatError names the
    file when it is missing, truncated, unreadable or of another mode."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise FormatError(f"{path}: missing frame file") from None
    except OSError as e:
        raise FormatError(f"{path}: unreadable ({_one_line(e)})") from e
    if not data.endswith(_PNG_IEND):
        raise FormatError(f"{path}: truncated or not a PNG (no IEND chunk at the end)")
    try:
        with Image.open(io.BytesIO(data)) as im:
            im.load()
            found, pixels = im.mode, np.asarray(im)
    except Exception as e:  # Pillow raises OSError, SyntaxError, ValueError, ... on bad data
        raise FormatError(f"{path}: truncated or unreadable ({_one_line(e)})") from e
    if found != mode:
        raise FormatError(f"{path}: expected {what}, got mode {found!r}")
    return pixels


def _load_rgb(path: Path, height: int, width: int) -> np.ndarray:
    """Read and check one frame image -> (H, W, 3) uint8; FormatError names the file."""
    rgb = _read_png(path, "RGB", "an 8-bit RGB PNG")
    if rgb.shape != (height, width, 3):
        raise FormatError(f"{path}: expected shape {(height, width, 3)}, got {rgb.shape}")
    return rgb


def read_depth(seq: str | os.PathLike, i: int, height: int, width: int) -> np.ndarray:
    """Frame ``i``'s depth file, checked, from a folder that may still be being written (the
    channel pass of a render reads back the depth it wrote; ``Sequence.depth`` otherwise)."""
    return _load_depth(depth_path(seq, i), height, width)


def _load_depth(path: Path, height: int, width: int) -> np.ndarray:
    """Read and check one depth map -> (H, W) float32 mm; FormatError names the file."""
    depth = _read_npy(path)
    if not isinstance(depth, np.ndarray) or depth.dtype != np.float32:
        raise FormatError(f"{path}: expected float32 depth, got {_describe(depth)}")
    if depth.shape != (height, width):
        raise FormatError(f"{path}: expected shape {(height, width)}, got {depth.shape}")
    _check_depth_values(path, depth)
    return depth


# --------------------------------------------------------------------------------------------
# Poses (TUM text)


def write_poses(seq: str | os.PathLike, timestamps: np.ndarray, poses: np.ndarray) -> Path:
    """Write ``<seq>/poses.txt``: ``timestamps`` (N,) seconds, ``poses`` (N, 4, 4) camera-to-world, mm.

    One line per frame, ``timestamp tx ty tz qx qy qz qw``, no header, every number with 17
    significant digits so that a float64 survives the round trip.
    """
    path = Path(seq) / POSES_FILE
    t = np.asarray(timestamps, dtype=np.float64)
    P = np.asarray(poses, dtype=np.float64)
    if P.ndim != 3 or P.shape[1:] != (4, 4):
        raise FormatError(f"{path}: poses must be (N, 4, 4), got shape {P.shape}")
    if t.shape != (P.shape[0],):
        raise FormatError(f"{path}: timestamps must be ({P.shape[0]},), got shape {t.shape}")
    if not (np.isfinite(P).all() and np.isfinite(t).all()):
        raise FormatError(f"{path}: poses and timestamps must be finite")
    if np.abs(P[:, 3] - [0.0, 0.0, 0.0, 1.0]).max(initial=0.0) > 1e-12:
        raise FormatError(f"{path}: last row of every pose must be [0, 0, 0, 1]")
    R = P[:, :3, :3]
    q = np.zeros((0, 4))
    if len(P):
        err = np.abs(R @ np.swapaxes(R, 1, 2) - np.eye(3)).max(axis=(1, 2))
        bad = np.flatnonzero((err > ROTATION_TOL) | (np.linalg.det(R) <= 0))
        if bad.size:
            raise FormatError(f"{path}: pose {bad[0]} has a rotation block that is not a proper rotation")
        q = rotation_to_quat(R)
    rows = np.concatenate([t[:, None], P[:, :3, 3], q], axis=1)
    text = "".join(" ".join(f"{v:.17g}" for v in row) + "\n" for row in rows)
    atomic_write_bytes(path, text.encode("ascii"))
    return path


def _parse_tum(path: Path) -> tuple[np.ndarray, list[int]]:
    """``poses.txt`` -> rows (N, 8) and the 1-based line number of each row.

    Blank lines and ``#`` comments are skipped (TUM tools allow them); anything else must be 8
    finite numbers with a unit-norm quaternion.
    """
    try:
        lines = path.read_text(encoding="ascii").splitlines()
    except FileNotFoundError:
        raise FormatError(f"{path}: missing") from None
    except (OSError, UnicodeDecodeError) as e:
        raise FormatError(f"{path}: unreadable ({_one_line(e)})") from e
    rows, numbers = [], []
    for lineno, line in enumerate(lines, start=1):
        fields = line.split()
        if not fields or fields[0].startswith("#"):
            continue
        if len(fields) != 8:
            raise FormatError(
                f"{path}: line {lineno}: expected 8 numbers 'timestamp tx ty tz qx qy qz qw', "
                f"got {len(fields)} fields"
            )
        try:
            row = [float(f) for f in fields]
        except ValueError:
            raise FormatError(f"{path}: line {lineno}: not a number in {line.strip()!r}") from None
        if not all(math.isfinite(v) for v in row):
            raise FormatError(f"{path}: line {lineno}: non-finite value")
        norm = math.sqrt(sum(v * v for v in row[4:]))
        if abs(norm - 1.0) > QUAT_NORM_TOL:
            raise FormatError(f"{path}: line {lineno}: quaternion norm {norm:.6g} is not 1")
        rows.append(row)
        numbers.append(lineno)
    return np.asarray(rows, dtype=np.float64).reshape(-1, 8), numbers


def read_poses(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """Read a TUM file -> ``timestamps`` (N,) seconds, ``poses`` (N, 4, 4) float64 camera-to-world."""
    rows, _ = _parse_tum(Path(path))
    poses = np.tile(np.eye(4), (rows.shape[0], 1, 1))
    if rows.shape[0]:
        poses[:, :3, :3] = quat_to_rotation(rows[:, 4:8])
        poses[:, :3, 3] = rows[:, 1:4]
    return rows[:, 0].copy(), poses


# --------------------------------------------------------------------------------------------
# Metadata


def required_version(meta: dict) -> int:
    """The format version a meta.json with these keys must have: 2 when it declares a "camera"
    model or ``depth_kind`` "range" (which a version-1 reader would misread), else 1."""
    wide = "camera" in meta or meta.get("depth_kind", DEPTH_KIND_Z) != DEPTH_KIND_Z
    return LENS_FORMAT_VERSION if wide else FORMAT_VERSION


def make_meta(
    *, frames: int, width: int, height: int, K: Any, fps: float, light: dict, source: dict,
    depth_unit: str = DEPTH_UNIT_MM, **extra: Any
) -> dict:
    """Build a ``meta.json`` dict (version 1, or 2 with a lens: :func:`required_version`); ``K`` is
    3x3 in pixels, ``light``/``source`` are dicts.

    ``depth_unit``: "mm" (default) or "relative" (predicted up to scale: docs/design.md, "meta.json").
    ``extra`` keys are added as they are (they may not override the fixed keys).
    """
    if depth_unit not in DEPTH_UNITS:
        raise ValueError(f"make_meta: depth_unit must be one of {DEPTH_UNITS}, got {depth_unit!r}")
    fixed = {"format": FORMAT_NAME, "version": required_version(extra), **FIXED_META_VALUES,
             "depth_unit": depth_unit}
    clash = sorted(set(extra) & (set(fixed) | {"frames", "width", "height", "K", "fps", "light", "source"}))
    if clash:
        raise ValueError(f"make_meta: extra keys may not override {clash}")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3):
        raise ValueError(f"make_meta: K must be 3x3, got shape {K.shape}")
    return {
        **fixed,
        "frames": int(frames),
        "width": int(width),
        "height": int(height),
        "fps": fps,
        "K": K.tolist(),
        "light": light,
        "source": source,
        **extra,
    }


def write_meta(seq: str | os.PathLike, meta: dict) -> Path:
    """Write ``<seq>/meta.json`` atomically (indent 2, sorted keys)."""
    path = Path(seq) / META_FILE
    write_json_object(path, meta)
    return path


def read_json_object(path: Path) -> dict:
    """A JSON file that must hold one object; one FormatError line naming it otherwise."""
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FormatError(f"{path}: missing") from None
    except (OSError, ValueError) as e:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise FormatError(f"{path}: unreadable ({_one_line(e)})") from e
    if not isinstance(obj, dict):
        raise FormatError(f"{path}: expected a JSON object, got {type(obj).__name__}")
    return obj


def read_meta(seq: str | os.PathLike) -> dict:
    """Read ``<seq>/meta.json`` as a dict (no checks beyond being a JSON object)."""
    return read_json_object(Path(seq) / META_FILE)


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _check_meta(meta: dict, path: Path) -> None:
    """Raise FormatError (naming ``path``, the meta.json) at the first thing wrong in ``meta``."""
    _check_identity(meta, path)
    _check_size(meta, path)
    _check_fixed_values(meta, path)
    _check_depth_keys(meta, path)
    _check_channel_list(meta, path)
    _check_response(meta, path)
    _check_surfaces(meta, path)
    _check_ground_truth_keys(meta, path)


def _check_identity(meta: dict, path: Path) -> None:
    """The required keys are there; format and version are ones this reader reads."""
    missing = [k for k in REQUIRED_META_KEYS if k not in meta]
    if missing:
        raise FormatError(f"{path}: missing keys {missing}")
    if meta["format"] != FORMAT_NAME:
        raise FormatError(f"{path}: format is {meta['format']!r}, expected {FORMAT_NAME!r}")
    if not _is_int(meta["version"]) or meta["version"] not in READ_VERSIONS:
        raise FormatError(f"{path}: unsupported format version {meta['version']!r} (this endosim reads "
                          f"versions {', '.join(map(str, READ_VERSIONS))})")
    if meta["version"] < required_version(meta):
        raise FormatError(f"{path}: version {meta['version']} cannot declare a \"camera\" model or range depth "
                          f"(older readers would read them as a pinhole's z-depth); expected version "
                          f"{required_version(meta)}")


def _check_size(meta: dict, path: Path) -> None:
    """frames, width, height positive integers, fps a positive number, K a pinhole's matrix."""
    for key in ("frames", "width", "height"):
        if not _is_int(meta[key]) or meta[key] <= 0:
            raise FormatError(f"{path}: {key} must be a positive integer, got {meta[key]!r}")
    if not _is_number(meta["fps"]) or meta["fps"] <= 0:
        raise FormatError(f"{path}: fps must be a positive number, got {meta['fps']!r}")
    try:
        K = np.asarray(meta["K"], dtype=np.float64)
    except (TypeError, ValueError):
        K = None
    if K is None or K.shape != (3, 3) or not np.isfinite(K).all():
        raise FormatError(f"{path}: K must be a finite 3x3 matrix, got {meta['K']!r}")
    if K[2].tolist() != [0.0, 0.0, 1.0] or K[1, 0] != 0 or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise FormatError(f"{path}: K must be [[fx,s,cx],[0,fy,cy],[0,0,1]] with fx, fy > 0, got {K.tolist()}")


def _check_fixed_values(meta: dict, path: Path) -> None:
    """The keys of FIXED_META_VALUES hold their value (depth_unit one of DEPTH_UNITS)."""
    for key, expected in FIXED_META_VALUES.items():
        if key == "depth_unit":
            if meta[key] not in DEPTH_UNITS:
                raise FormatError(f"{path}: depth_unit is {meta[key]!r}, expected one of "
                                  f"{', '.join(map(repr, DEPTH_UNITS))}")
            continue
        if meta[key] != expected:
            raise FormatError(f"{path}: {key} is {meta[key]!r}, expected {expected!r}")


def _check_depth_keys(meta: dict, path: Path) -> None:
    """The optional "depth_range_mm", "depth_kind" and "camera" keys."""
    if DEPTH_RANGE_KEY in meta:
        r = meta[DEPTH_RANGE_KEY]
        if not (isinstance(r, list) and len(r) == 2 and all(_is_number(v) for v in r) and 0 <= r[0] < r[1]):
            raise FormatError(f"{path}: {DEPTH_RANGE_KEY} must be [lo, hi] mm with 0 <= lo < hi, got {r!r}")
    if meta.get("depth_kind", DEPTH_KIND_Z) not in DEPTH_KINDS:
        raise FormatError(f"{path}: depth_kind is {meta['depth_kind']!r}, expected one of "
                          f"{', '.join(map(repr, DEPTH_KINDS))}")
    if "camera" in meta and not (isinstance(meta["camera"], dict) and isinstance(meta["camera"].get("model"), str)):
        raise FormatError(f"{path}: camera must be an object with a \"model\", got {meta['camera']!r}")


def _check_channel_list(meta: dict, path: Path) -> None:
    """The optional "channels" key: a list of known channel names, each once."""
    if CHANNELS_KEY not in meta:
        return
    listed = meta[CHANNELS_KEY]
    if not (isinstance(listed, list) and all(isinstance(c, str) for c in listed)):
        raise FormatError(f"{path}: {CHANNELS_KEY} must be a list of channel names, got {listed!r}")
    unknown = [c for c in listed if c not in CHANNELS]
    if unknown:
        raise FormatError(f"{path}: unknown channel {unknown[0]!r} in {CHANNELS_KEY} (this endosim "
                          f"knows {', '.join(CHANNELS)})")
    if len(set(listed)) != len(listed):
        raise FormatError(f"{path}: {CHANNELS_KEY} lists a channel twice: {listed!r}")


def _check_ground_truth_keys(meta: dict, path: Path) -> None:
    """The optional "depth" and "poses" keys take only the value "none"."""
    for key in GROUND_TRUTH_KEYS:
        if key in meta and meta[key] != NO_GROUND_TRUTH:
            raise FormatError(f"{path}: {key} is {meta[key]!r}; the only value this key takes is "
                              f"{NO_GROUND_TRUTH!r} (leave it out when the sequence has {key})")


def frame_exposures(meta: dict) -> np.ndarray | None:
    """(frames,) float64 per-frame exposures of meta.json's "exposures"; None without the key."""
    e = meta.get(EXPOSURES_KEY)
    return None if e is None else np.asarray(e, dtype=np.float64)


def tone_meta(knee: float, gamma: float) -> dict:
    """meta.json's "tone": gamma, then a shoulder at ``knee`` (docs/design.md, "meta.json")."""
    return {"curve": TONE_SHOULDER, "gamma": float(gamma), "knee": float(knee), "encoding": TONE_ENCODING}


def tone_params(meta: dict) -> tuple[float, float]:
    """(knee, gamma) of meta.json's tone curve; (1.0, 1.0) (a hard clip at 1) without one."""
    tone = meta.get(TONE_KEY)
    return (1.0, 1.0) if tone is None else (float(tone["knee"]), float(tone["gamma"]))


def mask_meta(shape: str, width: int, height: int) -> dict | None:
    """meta.json's "mask" of a lens mask ``shape`` ("none", "round", "octagon") on a width x
    height image: centred, radius (apothem) half the shorter side; None for "none"."""
    if shape == "none":
        return None
    if shape not in MASK_SHAPES:
        raise ValueError(f"mask shape must be none or one of {', '.join(MASK_SHAPES)}, got {shape!r}")
    return {"shape": shape, "centre": [(width - 1) / 2, (height - 1) / 2], "radius": min(width, height) / 2}


def image_mask(meta: dict) -> np.ndarray | None:
    """(H, W) bool, True inside meta.json's lens mask (docs/design.md, "meta.json"); None without one."""
    m = meta.get(MASK_KEY)
    if m is None:
        return None
    du = np.abs(np.arange(int(meta["width"])) - float(m["centre"][0]))[None, :]
    dv = np.abs(np.arange(int(meta["height"])) - float(m["centre"][1]))[:, None]
    r = float(m["radius"])
    if m["shape"] == "round":
        return du * du + dv * dv <= r * r
    return (du <= r) & (dv <= r) & (du + dv <= math.sqrt(2) * r)


def _check_response(meta: dict, path: Path) -> None:
    """The optional "exposures", "tone" and "mask" keys (docs/design.md, "meta.json")."""
    if EXPOSURES_KEY in meta:
        e = meta[EXPOSURES_KEY]
        if not (isinstance(e, list) and len(e) == meta["frames"] and all(_is_number(v) and v > 0 for v in e)):
            raise FormatError(f"{path}: {EXPOSURES_KEY} must be a list of {meta['frames']} positive numbers "
                              f"(one per frame), got {str(e)[:80]}")
    if TONE_KEY in meta:
        t = meta[TONE_KEY]
        if not (isinstance(t, dict) and t.get("curve") == TONE_SHOULDER and t.get("encoding") == TONE_ENCODING
                and _is_number(t.get("knee")) and 0 < t["knee"] <= 1 and _is_number(t.get("gamma"))
                and t["gamma"] > 0):
            raise FormatError(f"{path}: {TONE_KEY} must be {{\"curve\": \"{TONE_SHOULDER}\", \"gamma\": g, "
                              f"\"knee\": k, \"encoding\": \"{TONE_ENCODING}\"}} with g > 0, 0 < k <= 1, got {t!r}")
    if MASK_KEY in meta:
        m = meta[MASK_KEY]
        ok = (isinstance(m, dict) and m.get("shape") in MASK_SHAPES and isinstance(m.get("centre"), list)
              and len(m["centre"]) == 2 and all(_is_number(v) for v in m["centre"])
              and _is_number(m.get("radius")) and m["radius"] > 0)
        if not ok:
            raise FormatError(f"{path}: {MASK_KEY} must be {{\"shape\": {' or '.join(map(repr, MASK_SHAPES))}, "
                              f"\"centre\": [cx, cy], \"radius\": r > 0}}, got {m!r}")


def surfaces_meta(ranges: dict, plane: tuple | None = None, spheres: np.ndarray | None = None) -> dict:
    """meta.json's "surfaces": the face ranges ``ranges`` (name -> [first, end)) of the mesh's
    components, with the pool's ``plane`` (unit normal against gravity, offset mm, level mm)
    and the bubbles' ``spheres`` (B, 4) = centre, radius (docs/design.md, "meta.json")."""
    out = {name: {"faces": [int(a), int(b)]} for name, (a, b) in ranges.items()}
    if plane is not None:
        normal, offset, level = plane
        out["fluid"].update(plane={"normal": [float(v) for v in normal], "offset_mm": float(offset)},
                            level_mm=float(level))
    if spheres is not None:
        out["bubbles"]["spheres"] = [[float(v) for v in row] for row in np.asarray(spheres)]
    return out


def surface_ranges(meta: dict) -> dict[str, tuple[int, int]]:
    """name -> (first face, end face) of meta.json's "surfaces"; {} without the key (all wall)."""
    return {name: (int(v["faces"][0]), int(v["faces"][1])) for name, v in meta.get(SURFACES_KEY, {}).items()}


def _check_surfaces(meta: dict, path: Path) -> None:
    """The optional "surfaces" key (docs/design.md, "meta.json"): known names in order, each a face range
    following the one before, from 0; the plane a unit normal and an offset; spheres [x, y, z, r > 0]."""
    if SURFACES_KEY not in meta:
        return
    sf = meta[SURFACES_KEY]
    what = (f"{path}: {SURFACES_KEY} must be an object of \"wall\" and optionally {', '.join(SURFACE_NAMES[1:])}, "
            f"each {{\"faces\": [first, end]}}, their ranges following one another from 0 in that order")
    if not (isinstance(sf, dict) and "wall" in sf and set(sf) <= set(SURFACE_NAMES)):
        raise FormatError(f"{what}, got {str(sf)[:120]}")
    end = 0
    for name in (n for n in SURFACE_NAMES if n in sf):      # meta.json's keys are sorted: not this order
        entry = sf[name]
        r = entry.get("faces") if isinstance(entry, dict) else None
        if not (isinstance(r, list) and len(r) == 2 and all(_is_int(v) for v in r) and r[0] == end < r[1]):
            raise FormatError(f"{what}; {name} has {str(entry)[:80]}")
        end = r[1]
    plane = sf.get("fluid", {}).get("plane")
    if plane is not None:
        n = plane.get("normal") if isinstance(plane, dict) else None
        ok = (isinstance(n, list) and len(n) == 3 and all(_is_number(v) for v in n)
              and abs(math.hypot(*n) - 1) < 1e-6 and _is_number(plane.get("offset_mm"))
              and _is_number(sf["fluid"].get("level_mm")) and sf["fluid"]["level_mm"] > 0)
        if not ok:
            raise FormatError(f"{path}: {SURFACES_KEY}.fluid must carry \"plane\": {{\"normal\": a unit "
                              f"3-vector, \"offset_mm\": d}} and \"level_mm\" > 0, got {str(sf['fluid'])[:120]}")
    spheres = sf.get("bubbles", {}).get("spheres")
    if spheres is not None and not (isinstance(spheres, list) and all(
            isinstance(b, list) and len(b) == 4 and all(_is_number(v) for v in b) and b[3] > 0 for b in spheres)):
        raise FormatError(f"{path}: {SURFACES_KEY}.bubbles.spheres must be a list of [x, y, z, r > 0], "
                          f"got {str(spheres)[:80]}")


def require_pinhole_z(seq: "Sequence", what: str) -> None:
    """Refuse, in one line, a sequence whose depth is range or whose camera is not the pinhole of
    K, for code (``what``) that reads depth as z-depth of that pinhole."""
    camera = seq.meta.get("camera")
    model = camera.get("model") if isinstance(camera, dict) else "PINHOLE"
    if seq.depth_kind != DEPTH_KIND_Z or model not in ("PINHOLE", None):
        raise FormatError(f"{seq.path}: {what} needs z-depth of a pinhole camera, but this sequence has "
                          f"depth_kind {seq.depth_kind!r} and camera model {model} (docs/optics.md)")


def declared_channels(meta: dict) -> tuple[str, ...]:
    """The optional channels meta.json lists (``"channels"``), in :data:`CHANNELS` order; () without the key."""
    listed = meta.get(CHANNELS_KEY, [])
    return tuple(c for c in CHANNELS if c in listed)


def declares_no_depth(meta: dict) -> bool:
    """meta.json says the sequence has no depth maps (``"depth": "none"``)."""
    return meta.get("depth") == NO_GROUND_TRUTH


def declares_no_poses(meta: dict) -> bool:
    """meta.json says the sequence has no poses (``"poses": "none"``)."""
    return meta.get("poses") == NO_GROUND_TRUTH


# --------------------------------------------------------------------------------------------
# Mesh


def write_mesh(seq: str | os.PathLike, vertices: np.ndarray, faces: np.ndarray,
               uv: np.ndarray | None = None) -> Path:
    """Write ``<seq>/mesh.ply``: binary little-endian PLY, vertices (V, 3) world mm as float32,
    optional per-vertex ``u v`` texture coordinates, triangles (F, 3) as int32 indices.

    PLY is the format of Greg Turk's 1994 specification; Mitsuba, trimesh and Open3D read it.
    """
    path = Path(seq) / MESH_FILE
    vertices = np.asarray(vertices, dtype="<f4")
    faces = np.asarray(faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or faces.ndim != 2 or faces.shape[1] != 3:
        raise FormatError(f"{path}: need vertices (V, 3) and faces (F, 3), got "
                          f"{_describe(vertices)} and {_describe(faces)}")
    if faces.size and (faces.min() < 0 or faces.max() >= len(vertices)):
        raise FormatError(f"{path}: face indices outside 0..{len(vertices) - 1}")
    props = ["x", "y", "z"] + (["u", "v"] if uv is not None else [])
    header = ["ply", "format binary_little_endian 1.0", f"element vertex {len(vertices)}",
              *[f"property float {p}" for p in props],
              f"element face {len(faces)}", "property list uchar int vertex_indices", "end_header"]
    columns = [vertices] + ([np.asarray(uv, dtype="<f4")] if uv is not None else [])
    vertex_block = np.concatenate(columns, axis=1).astype("<f4")
    face_block = np.empty(len(faces), dtype=[("n", "u1"), ("idx", "<i4", (3,))])
    face_block["n"], face_block["idx"] = 3, faces
    atomic_write_bytes(path, ("\n".join(header) + "\n").encode("ascii")
                       + vertex_block.tobytes() + face_block.tobytes())
    return path


# --------------------------------------------------------------------------------------------
# Incomplete marker (written and removed by endosim.writer; readers refuse a folder carrying it)


def is_incomplete(seq: str | os.PathLike) -> bool:
    """True if ``seq`` still carries the marker of an interrupted render."""
    return (Path(seq) / INCOMPLETE_MARKER).exists()


def _refuse_incomplete(seq: Path) -> None:
    if is_incomplete(seq):
        raise FormatError(
            f"{seq}: incomplete sequence (rendering was interrupted); re-run the same render command to resume"
        )


# --------------------------------------------------------------------------------------------
# Reading whole sequences


class Sequence:
    """A sequence on disk. Frames are read on demand (``rgb(i)``, ``depth(i)``), the rest at once.

    Attributes: ``path`` (Path), ``meta`` (dict), ``K`` (3, 3) float64 pixels, ``poses``
    (N, 4, 4) float64 camera-to-world mm, ``timestamps`` (N,) seconds, ``width``, ``height``,
    ``fps``; ``lens`` the camera model (endosim.lens.Lens); ``image_mask`` (H, W) bool inside
    the lens mask, or None; ``mesh_path`` is where
    the optional mesh lives, ``has_mesh`` whether it is there;
    ``has_depth`` / ``has_poses``: False when meta.json declares none (then depth(i) is all zeros
    and poses are identity placeholders).
    """

    def __init__(self, path: Path, meta: dict, timestamps: np.ndarray, poses: np.ndarray):
        self.path = path
        self.meta = meta
        self.timestamps = timestamps
        self.poses = poses
        self.K = np.asarray(meta["K"], dtype=np.float64)
        self.width = int(meta["width"])
        self.height = int(meta["height"])
        self.fps = meta["fps"]
        self.has_depth = not declares_no_depth(meta)
        self.has_poses = not declares_no_poses(meta)
        self.depth_unit = meta["depth_unit"]   # "mm", or "relative" (up to one factor)
        self.depth_kind = meta.get("depth_kind", DEPTH_KIND_Z)   # "z", or "range" along the ray
        self.channels = declared_channels(meta)   # optional ground truth: normals, flow, occlusion
        self.image_mask = image_mask(meta)        # (H, W) bool inside the lens mask, or None

    def __len__(self) -> int:
        return len(self.poses)

    @property
    def lens(self) -> "lenses.Lens":
        """The camera model of meta.json's "camera" (endosim.lens.Lens); the pinhole of K without one."""
        return lenses.lens_from_camera_meta(self.meta.get("camera"))

    def __repr__(self) -> str:
        return f"Sequence({str(self.path)!r}, frames={len(self)}, {self.width}x{self.height})"

    def _index(self, i: int) -> int:
        i = operator.index(i)
        if not 0 <= i < len(self):
            raise IndexError(f"frame {i} out of range for {self.path} with {len(self)} frames")
        return i

    def rgb(self, i: int) -> np.ndarray:
        """Frame ``i`` -> (H, W, 3) uint8, RGB order."""
        return _load_rgb(rgb_path(self.path, self._index(i)), self.height, self.width)

    def depth(self, i: int) -> np.ndarray:
        """Frame ``i`` -> (H, W) float32 depth in mm, 0 = no surface (all 0 without depth maps):
        z-depth, or range along the pixel's ray where ``depth_kind`` is "range"."""
        if not self.has_depth:
            self._index(i)
            return np.zeros((self.height, self.width), np.float32)
        return _load_depth(depth_path(self.path, self._index(i)), self.height, self.width)

    def has_channel(self, name: str) -> bool:
        """meta.json lists the optional channel ``name`` (normals, flow, occlusion)."""
        return name in self.channels

    def channel(self, name: str, i: int) -> np.ndarray:
        """Frame ``i``'s file of the optional channel ``name`` (:meth:`normals`, :meth:`flow`,
        :meth:`occlusion`), checked."""
        i = self._index(i)
        if not self.has_channel(name):
            raise FormatError(f"{self.path / META_FILE}: lists no {name!r} channel "
                              f"(render with --channels {name})")
        if i >= channel_frames(name, len(self)):
            raise IndexError(f"frame {i} of {self.path} is the last one: it has no next frame, so no {name}")
        return _load_channel(channel_path(self.path, name, i), name, self.height, self.width)

    def normals(self, i: int) -> np.ndarray:
        """Frame ``i`` -> (H, W, 3) float32 unit normals of the mesh's face through each pixel
        centre, camera frame (OpenCV axes), facing the camera; 0 where there is no surface."""
        return self.channel(NORMALS, i)

    def flow(self, i: int) -> np.ndarray:
        """Frame ``i`` (not the last) -> (H, W, 2) float32 forward flow to frame i + 1 in pixels,
        u then v: the surface point at pixel (u, v) of frame i is at (u, v) + flow in frame i + 1
        (0 where it has no projection there); :meth:`occlusion` says where that is a correspondence."""
        return self.channel(FLOW, i)

    def occlusion(self, i: int) -> np.ndarray:
        """Frame ``i`` (not the last) -> (H, W) uint8 codes of its flow: OCC_VALID (0), OCC_NO_SURFACE
        (1), OCC_OUT_OF_VIEW (2: outside frame i + 1, behind its camera or beyond its lens's fold),
        OCC_OCCLUDED (3: hidden in frame i + 1 by nearer surface). Valid flow: ``occlusion(i) == 0``."""
        return self.channel(OCCLUSION, i)

    @property
    def mesh_path(self) -> Path:
        return self.path / MESH_FILE

    @property
    def has_mesh(self) -> bool:
        return self.mesh_path.is_file()


def is_sequence(path: str | os.PathLike) -> bool:
    """True if ``path`` is a folder holding ``meta.json``."""
    return (Path(path) / META_FILE).is_file()


def require_folder(path: Path) -> None:
    """FormatError unless ``path`` is an existing folder."""
    if not path.exists():
        raise FormatError(f"{path}: does not exist")
    if not path.is_dir():
        raise FormatError(f"{path}: is not a folder")


def _read_checked(seq: Path) -> Sequence:
    """Meta and poses of ``seq``, checked; frames untouched."""
    _refuse_incomplete(seq)
    if not is_sequence(seq):
        raise FormatError(f"{seq / META_FILE}: missing (not a sequence folder)")
    meta = read_meta(seq)
    _check_meta(meta, seq / META_FILE)
    if declares_no_poses(meta):
        if (seq / POSES_FILE).exists():
            raise FormatError(f"{seq / POSES_FILE}: present, but meta.json declares \"poses\": \"none\"")
        timestamps = np.arange(meta["frames"]) / float(meta["fps"])
        poses = np.tile(np.eye(4), (meta["frames"], 1, 1))
        return Sequence(seq, meta, timestamps, poses)
    timestamps, poses = read_poses(seq / POSES_FILE)
    if len(poses) != meta["frames"]:
        raise FormatError(
            f"{seq / POSES_FILE}: has {len(poses)} poses but meta.json says frames = {meta['frames']}"
        )
    return Sequence(seq, meta, timestamps, poses)


def read_sequence(path: str | os.PathLike) -> Sequence:
    """Open the sequence folder ``path``; checks meta.json and poses.txt, opens no frame."""
    path = Path(path)
    require_folder(path)
    return _read_checked(path)


def plausible_depth_range(meta: dict) -> tuple[float, float] | None:
    """(lo, hi) mm every non-zero depth must lie in: meta.json's depth_range_mm, else (0,
    DEFAULT_MAX_DEPTH_MM) for millimetres, else None (relative depth, nothing declared)."""
    if DEPTH_RANGE_KEY in meta:
        lo, hi = meta[DEPTH_RANGE_KEY]
        return float(lo), float(hi)
    return (0.0, DEFAULT_MAX_DEPTH_MM) if meta.get("depth_unit") == DEPTH_UNIT_MM else None
