"""COLMAP sparse models: read the text (cameras.txt, images.txt) and the binary (cameras.bin,
images.bin) format; write the text format (cameras.txt, images.txt, points3D.txt).

The file format is COLMAP's "Output Format" page (https://colmap.github.io/format.html):

- ``cameras.txt``: ``CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]`` per line;
- ``images.txt``: two lines per image, ``IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME`` and then
  ``POINTS2D[] as (X, Y, POINT3D_ID)`` (that second line may be empty; a file with one line per
  image is read too, see :func:`read_images`). The pose "is specified as
  the projection from world to the camera coordinate system of an image using a quaternion (QW,
  QX, QY, QZ) and a translation vector (TX, TY, TZ)", Hamilton convention, and the camera axes
  are x right, y down, z forward: OpenCV's, so only the direction of the transform differs from
  our camera-to-world poses (docs/design.md, "Conventions");
- lines starting with ``#`` are comments.

Pixel centres: COLMAP "uses the convention that the upper left image corner has coordinate
(0, 0) and the center of the upper left most pixel has coordinate (0.5, 0.5)" (COLMAP docs,
"Database Format", section "Keypoints and Descriptors", https://colmap.github.io/database.html).
endosim puts that centre at (0, 0) (docs/design.md, "Conventions"), so ``cx_ours = cx_colmap - 0.5``
(and ``cy`` likewise); focal lengths and distortion act on normalised coordinates and do not change.

Binary models (what COLMAP writes by default) follow the layout of COLMAP's writer
(src/colmap/scene/reconstruction_io.cc, WriteCamerasBinary / WriteImagesBinary; the docs'
"Output Format" page; scripts/python/read_write_model.py reads the same layout), all little-endian,
with COLMAP's id types camera_t = image_t = uint32, point3D_t = uint64 (src/colmap/util/types.h):

- ``cameras.bin``: uint64 count; per camera uint32 camera_id, int32 model_id, uint64 width,
  uint64 height, float64 params[n] (n fixed by the model);
- ``images.bin``: uint64 count; per image uint32 image_id, float64 qw qx qy qz tx ty tz, uint32
  camera_id, the name as UTF-8 bytes ending in a NUL, uint64 num_points2D, then per point float64
  x, float64 y, uint64 point3D_id (skipped here).

The values mean exactly what the text format's do (same quaternion order and direction, same
pixel convention); only the encoding differs. ``points3D.bin``, like points3D.txt, is not read.
A folder holding cameras.txt is read as text, otherwise as binary.

Camera models read (parameter order as COLMAP's ``camera_models.h``): SIMPLE_PINHOLE
``f cx cy``, PINHOLE ``fx fy cx cy``, SIMPLE_RADIAL ``f cx cy k``, RADIAL ``f cx cy k1 k2``,
OPENCV ``fx fy cx cy k1 k2 p1 p2``, OPENCV_FISHEYE ``fx fy cx cy k1 k2 k3 k4``. SIMPLE_RADIAL
and RADIAL are OPENCV with the missing coefficients zero.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from endosim import EndosimError
from endosim.atomic import atomic_write_bytes
from endosim.lens import Lens
from endosim.rotations import quat_to_rotation, rigid_inverse, rotation_to_quat
from real.adapters import read_text

__all__ = [
    "CAMERAS_FILE", "IMAGES_FILE", "POINTS_FILE", "COLMAP_PIXEL_OFFSET", "ColmapError", "Camera", "Image", "Model",
    "camera_from_K", "image_from_pose", "read_cameras", "read_images", "read_cameras_binary", "read_images_binary",
    "model_files", "read_model", "write_model", "export_sequence",
]

CAMERAS_FILE, IMAGES_FILE, POINTS_FILE = "cameras.txt", "images.txt", "points3D.txt"

# model -> number of parameters; how the intrinsics and the lens are taken from them below
MODEL_PARAMS = {"SIMPLE_PINHOLE": 3, "PINHOLE": 4, "SIMPLE_RADIAL": 4, "RADIAL": 5,
                "OPENCV": 8, "OPENCV_FISHEYE": 8}
# model_id of cameras.bin -> name (COLMAP's camera_models.h, kModelId of each model)
MODEL_IDS = {0: "SIMPLE_PINHOLE", 1: "PINHOLE", 2: "SIMPLE_RADIAL", 3: "RADIAL", 4: "OPENCV",
             5: "OPENCV_FISHEYE", 6: "FULL_OPENCV", 7: "FOV", 8: "SIMPLE_RADIAL_FISHEYE",
             9: "RADIAL_FISHEYE", 10: "THIN_PRISM_FISHEYE"}
CAMERAS_BIN, IMAGES_BIN = "cameras.bin", "images.bin"
COLMAP_PIXEL_OFFSET = 0.5   # cx_colmap = cx_ours + 0.5 (see the module docstring)


class ColmapError(EndosimError):
    """A COLMAP model that cannot be read; the message names the file (and line)."""


@dataclass(frozen=True)
class Camera:
    """One line of cameras.txt; ``params`` exactly as in the file (COLMAP's pixel convention)."""
    camera_id: int
    model: str
    width: int
    height: int
    params: tuple[float, ...]

    def K(self) -> np.ndarray:
        """3x3 intrinsics in endosim's pixel convention (centre of pixel (u, v) at (u, v))."""
        p = self.params
        one_focal = self.model in ("SIMPLE_PINHOLE", "SIMPLE_RADIAL", "RADIAL")
        fx, fy, cx, cy = (p[0], p[0], p[1], p[2]) if one_focal else p[:4]
        return np.array([[fx, 0.0, cx - COLMAP_PIXEL_OFFSET],
                         [0.0, fy, cy - COLMAP_PIXEL_OFFSET],
                         [0.0, 0.0, 1.0]])

    def lens(self) -> Lens:
        p = self.params
        if self.model == "SIMPLE_RADIAL":
            return Lens("OPENCV", (p[3], 0.0, 0.0, 0.0))
        if self.model == "RADIAL":
            return Lens("OPENCV", (p[3], p[4], 0.0, 0.0))
        if self.model in ("OPENCV", "OPENCV_FISHEYE"):
            return Lens(self.model, p[4:8])
        return Lens()

    @property
    def size(self) -> tuple[int, int]:
        return self.width, self.height


@dataclass(frozen=True)
class Image:
    """One image of images.txt: world-to-camera rotation ``q_wxyz`` (QW first) and ``t``."""
    image_id: int
    q_wxyz: tuple[float, float, float, float]
    t: tuple[float, float, float]
    camera_id: int
    name: str
    line: int = 0   # where it was read, for messages

    def world_to_camera(self) -> np.ndarray:
        """4x4 ``T_cam_world``: X_cam = R X_world + t."""
        qw, qx, qy, qz = self.q_wxyz
        T = np.eye(4)
        T[:3, :3] = quat_to_rotation(np.array([qx, qy, qz, qw]))   # endosim's order is qw last
        T[:3, 3] = self.t
        return T

    def camera_to_world(self) -> np.ndarray:
        """4x4 ``P_world_cam``, endosim's pose: the inverse of :meth:`world_to_camera`."""
        return rigid_inverse(self.world_to_camera())


@dataclass(frozen=True)
class Model:
    cameras: dict[int, Camera]
    images: list[Image]


def camera_from_K(camera_id: int, K: np.ndarray, width: int, height: int, lens: Lens = Lens()) -> Camera:
    """A COLMAP camera (PINHOLE, OPENCV or OPENCV_FISHEYE) from endosim's K (0.5 px shift added)."""
    K = np.asarray(K, dtype=np.float64)
    if K[0, 1] != 0:
        raise ColmapError("COLMAP camera models have no skew: K[0, 1] must be 0")
    base = (K[0, 0], K[1, 1], K[0, 2] + COLMAP_PIXEL_OFFSET, K[1, 2] + COLMAP_PIXEL_OFFSET)
    return Camera(camera_id, lens.model, int(width), int(height), tuple(float(v) for v in base) + lens.params)


def image_from_pose(image_id: int, pose_world_cam: np.ndarray, camera_id: int, name: str) -> Image:
    """A COLMAP image from endosim's camera-to-world pose (inverted to world-to-camera)."""
    T = rigid_inverse(pose_world_cam)               # world-to-camera, COLMAP's
    R, t = T[:3, :3], T[:3, 3]
    qx, qy, qz, qw = rotation_to_quat(R)
    return Image(image_id, (qw, qx, qy, qz), tuple(t), camera_id, name)


# --------------------------------------------------------------------------------------------
# Reading


def _data_lines(path: Path):
    """(line number, text) of every line, with only the line end removed; comments as None."""
    text = read_text(path, "missing (a COLMAP text model needs cameras.txt and images.txt)", ColmapError)
    for number, line in enumerate(text.split("\n"), start=1):
        line = line.removesuffix("\r")
        yield number, (None if line.lstrip().startswith("#") else line)


def read_cameras(path: str | Path) -> dict[int, Camera]:
    path = Path(path)
    cameras = {}
    for number, line in _data_lines(path):
        if not line or not line.strip():
            continue
        where = f"{path}:{number}"
        f = line.split()
        if len(f) < 4:
            raise ColmapError(f"{where}: expected 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS[]', got {line!r}")
        model = f[1]
        if model not in MODEL_PARAMS:
            raise ColmapError(f"{where}: unsupported camera model {model} "
                              f"(supported: {', '.join(MODEL_PARAMS)})")
        try:
            camera_id, width, height = int(f[0]), int(f[2]), int(f[3])
            params = tuple(float(v) for v in f[4:])
        except ValueError:
            raise ColmapError(f"{where}: a number does not parse in {line!r}") from None
        if len(params) != MODEL_PARAMS[model]:
            raise ColmapError(f"{where}: {model} takes {MODEL_PARAMS[model]} parameters, got {len(params)}")
        if width <= 0 or height <= 0 or not np.isfinite(params).all():
            raise ColmapError(f"{where}: size must be positive and parameters finite, got {line!r}")
        if camera_id in cameras:
            raise ColmapError(f"{where}: camera {camera_id} is defined twice")
        cameras[camera_id] = Camera(camera_id, model, width, height, params)
    return cameras


# IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID, then NAME: the rest of the line as it is
_HEADER = re.compile(r"\s*((?:\S+\s+){9})(.*)", re.DOTALL)


def _is_points2d(line: str) -> bool:
    """A POINTS2D line: empty, or triples ``X Y POINT3D_ID`` (two numbers and an integer)."""
    f = line.split()
    if len(f) % 3:
        return False
    try:
        for k in range(0, len(f), 3):
            float(f[k]), float(f[k + 1]), int(f[k + 2])
    except ValueError:
        return False
    return True


def _looks_like_header(line: str) -> bool:
    """An image line: an integer, 7 numbers, an integer, then a name that is not a number."""
    m = _HEADER.fullmatch(line)
    if not m or not m.group(2).strip():
        return False
    f = m.group(1).split()
    try:
        int(f[0]), int(f[8])
        [float(v) for v in f[1:8]]
    except ValueError:
        return False
    return True


def _parse_header(line: str, where: str) -> tuple[int, tuple, tuple, int, str]:
    m = _HEADER.fullmatch(line)
    if not m or not m.group(2):
        raise ColmapError(f"{where}: expected 'IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME', got {line!r}")
    f = m.group(1).split()
    try:
        image_id, camera_id = int(f[0]), int(f[8])
        q, t = tuple(float(v) for v in f[1:5]), tuple(float(v) for v in f[5:8])
    except ValueError:
        raise ColmapError(f"{where}: a number does not parse in {line!r}") from None
    norm = float(np.linalg.norm(q))
    if not (np.isfinite(q + t).all() and abs(norm - 1.0) < 1e-3):
        raise ColmapError(f"{where}: QW QX QY QZ must be a unit quaternion and T finite, got {line!r}")
    return image_id, tuple(v / norm for v in q), t, camera_id, m.group(2)


def read_images(path: str | Path) -> list[Image]:
    """The images of images.txt in file order.

    COLMAP writes two lines per image: the image line, then its POINTS2D line (possibly empty;
    not parsed further here). The line after an image line is taken as its POINTS2D line when it
    is one (empty, or triples of two numbers and an integer); when it is instead another image
    line (an integer, 7 numbers, an integer and a name), the file has one line per image and it
    is read as the next image. Anything else is an error naming file:line, never silently skipped.

    NAME is the rest of the line after CAMERA_ID, verbatim (inner and trailing spaces kept): the
    file name relative to the image folder. (COLMAP's own reader stops at the first space; a
    name with spaces would then not match its file, so this reader takes all of it.)
    """
    path = Path(path)
    images, names, ids = [], set(), set()
    expect_points = False
    for number, line in _data_lines(path):
        if line is None:   # a comment
            continue
        where = f"{path}:{number}"
        if expect_points:
            expect_points = False
            if _is_points2d(line):
                continue
            if not _looks_like_header(line):
                raise ColmapError(f"{where}: expected the POINTS2D line of the image above (triples "
                                  f"'X Y POINT3D_ID', or empty) or the next image line, got {line[:80]!r}")
        elif not line.strip():
            continue
        image_id, q, t, camera_id, name = _parse_header(line, where)
        if name in names or image_id in ids:
            what = f"image id {image_id}" if image_id in ids else f"image name {name!r}"
            raise ColmapError(f"{where}: {what} is listed twice")
        names.add(name)
        ids.add(image_id)
        images.append(Image(image_id, q, t, camera_id, name, number))
        expect_points = True
    return images


class _Bytes:
    """A binary file read front to back; a short read is a ColmapError naming the file and offset."""

    def __init__(self, path: Path):
        self.path = path
        try:
            self.data = path.read_bytes()
        except FileNotFoundError:
            raise ColmapError(f"{path}: missing (a COLMAP binary model needs cameras.bin and images.bin)") from None
        except OSError as e:
            raise ColmapError(f"{path}: unreadable ({e.strerror})") from e
        self.at = 0

    def take(self, fmt: str):
        size = struct.calcsize(fmt)
        if self.at + size > len(self.data):
            raise ColmapError(f"{self.path}: truncated at byte {self.at} (file has {len(self.data)} bytes)")
        values = struct.unpack_from(fmt, self.data, self.at)
        self.at += size
        return values

    def name(self) -> str:
        end = self.data.find(b"\0", self.at)
        if end < 0:
            raise ColmapError(f"{self.path}: truncated at byte {self.at} (an image name without its NUL)")
        raw, self.at = self.data[self.at:end], end + 1
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError:
            raise ColmapError(f"{self.path}: image name at byte {end - len(raw)} is not UTF-8") from None

    def done(self) -> None:
        if self.at != len(self.data):
            raise ColmapError(f"{self.path}: {len(self.data) - self.at} bytes after the last record")


def read_cameras_binary(path: str | Path) -> dict[int, Camera]:
    """cameras.bin -> {camera_id: Camera} (layout in the module docstring)."""
    f = _Bytes(Path(path))
    (count,) = f.take("<Q")
    cameras = {}
    for k in range(count):
        camera_id, model_id, width, height = f.take("<IiQQ")
        model = MODEL_IDS.get(model_id)
        if model not in MODEL_PARAMS:
            raise ColmapError(f"{path}: camera {camera_id}: unsupported camera model "
                              f"{model or f'id {model_id}'} (supported: {', '.join(MODEL_PARAMS)})")
        params = f.take(f"<{MODEL_PARAMS[model]}d")
        if width <= 0 or height <= 0 or not np.isfinite(params).all():
            raise ColmapError(f"{path}: camera {camera_id}: size must be positive and parameters finite")
        if camera_id in cameras:
            raise ColmapError(f"{path}: camera {camera_id} is defined twice")
        cameras[camera_id] = Camera(camera_id, model, int(width), int(height), tuple(params))
    f.done()
    return cameras


def read_images_binary(path: str | Path) -> list[Image]:
    """images.bin -> the images in file order (layout in the module docstring; 2D points skipped)."""
    path = Path(path)
    f = _Bytes(path)
    (count,) = f.take("<Q")
    images, names, ids = [], set(), set()
    for k in range(count):
        image_id, qw, qx, qy, qz, tx, ty, tz, camera_id = f.take("<I7dI")
        name = f.name()
        (n_points,) = f.take("<Q")
        f.take(f"<{24 * n_points}x")   # x, y float64 and point3D_id uint64 per point
        q, t = (qw, qx, qy, qz), (tx, ty, tz)
        norm = float(np.linalg.norm(q))
        if not (np.isfinite(q + t).all() and abs(norm - 1.0) < 1e-3):
            raise ColmapError(f"{path}: image {image_id} ({name!r}): QW QX QY QZ must be a unit quaternion "
                              "and T finite")
        if name in names or image_id in ids:
            what = f"image id {image_id}" if image_id in ids else f"image name {name!r}"
            raise ColmapError(f"{path}: {what} is listed twice")
        names.add(name)
        ids.add(image_id)
        images.append(Image(image_id, tuple(v / norm for v in q), t, camera_id, name))
    f.done()
    return images


def model_files(sparse_dir: Path) -> tuple[Path, Path]:
    """(cameras file, images file) of a model folder: text when cameras.txt is there, else binary."""
    if (sparse_dir / CAMERAS_FILE).exists() or not (sparse_dir / CAMERAS_BIN).exists():
        return sparse_dir / CAMERAS_FILE, sparse_dir / IMAGES_FILE
    return sparse_dir / CAMERAS_BIN, sparse_dir / IMAGES_BIN


def read_model(sparse_dir: str | Path) -> Model:
    """Read the cameras and images of a COLMAP model folder, text (cameras.txt, images.txt) or
    binary (cameras.bin, images.bin; read when there is no cameras.txt). Points are ignored."""
    sparse_dir = Path(sparse_dir)
    if not sparse_dir.is_dir():
        raise ColmapError(f"{sparse_dir}: not a folder (expected a COLMAP model: cameras.txt and images.txt, "
                          "or cameras.bin and images.bin)")
    cameras_path, images_path = model_files(sparse_dir)
    if cameras_path.suffix == ".bin":
        cameras, images = read_cameras_binary(cameras_path), read_images_binary(images_path)
    else:
        cameras, images = read_cameras(cameras_path), read_images(images_path)
    for im in images:
        if im.camera_id not in cameras:
            where = f"{images_path}:{im.line}" if im.line else f"{images_path} (image {im.image_id})"
            raise ColmapError(f"{where}: image {im.name!r} uses camera "
                              f"{im.camera_id}, which {cameras_path.name} does not define")
    return Model(cameras, images)


# --------------------------------------------------------------------------------------------
# Writing


def _num(v: float) -> str:
    return f"{float(v):.17g}"   # 17 significant digits: a float64 survives the round trip


def write_model(sparse_dir: str | Path, cameras: list[Camera], images: list[Image]) -> Path:
    """Write a COLMAP text model: cameras.txt, images.txt (empty POINTS2D lines), empty points3D.txt."""
    sparse_dir = Path(sparse_dir)
    cam_lines = ["# Camera list with one line of data per camera:",
                 "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
                 f"# Number of cameras: {len(cameras)}"]
    cam_lines += [" ".join([str(c.camera_id), c.model, str(c.width), str(c.height), *map(_num, c.params)])
                  for c in cameras]
    img_lines = ["# Image list with two lines of data per image:",
                 "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
                 "#   POINTS2D[] as (X, Y, POINT3D_ID)",
                 f"# Number of images: {len(images)}, mean observations per image: 0"]
    for im in images:
        img_lines.append(" ".join([str(im.image_id), *map(_num, im.q_wxyz), *map(_num, im.t),
                                   str(im.camera_id), im.name]))
        img_lines.append("")
    points = ["# 3D point list with one line of data per point:",
              "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
              "# Number of points: 0, mean track length: 0"]
    for name, lines in ((CAMERAS_FILE, cam_lines), (IMAGES_FILE, img_lines), (POINTS_FILE, points)):
        atomic_write_bytes(sparse_dir / name, ("\n".join(lines) + "\n").encode("utf-8"))
    return sparse_dir


# endosim lens models that are exactly a COLMAP camera model of the same name and parameters
EXPORTED_LENSES = ("PINHOLE", "OPENCV", "OPENCV_FISHEYE")


def export_sequence(seq: str | Path, sparse_dir: str | Path) -> Path:
    """Write sequence ``seq`` as a COLMAP text model in ``sparse_dir``: one camera of the
    sequence's own model (PINHOLE, OPENCV or OPENCV_FISHEYE: the same parameters, so exact), one
    image per frame named as its file in ``seq/rgb`` (so COLMAP's image path is ``seq/rgb``),
    poses inverted to world-to-camera. Translations stay in mm. A sequence without poses, or
    with a lens COLMAP has no exact model for (OMNIDIRECTIONAL), is refused before anything is
    written: identity poses or a PINHOLE in its place would be made-up ground truth."""
    from endosim.format import POSES_FILE, read_sequence, rgb_path
    s = read_sequence(seq)
    if not s.has_poses:
        raise ColmapError(f"{Path(seq) / POSES_FILE}: the sequence has no poses (meta.json \"poses\": \"none\"); "
                          "a COLMAP model needs them (export-colmap would write made-up identity poses)")
    lens = s.lens
    if lens.model not in EXPORTED_LENSES:
        raise ColmapError(f"{Path(seq)}: its camera model {lens.model} has no exact COLMAP camera model "
                          f"(export-colmap writes {', '.join(EXPORTED_LENSES)}); undistort it to a pinhole first")
    camera = camera_from_K(1, s.K, s.width, s.height, Lens() if lens.is_pinhole else lens)
    images = [image_from_pose(i + 1, P, 1, rgb_path(seq, i).name) for i, P in enumerate(s.poses)]
    return write_model(sparse_dir, [camera], images)
