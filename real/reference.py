"""Reference data from a reconstruction: COLMAP poses + a mesh -> sequences in format v1.

``import_reference`` reads a COLMAP text model (``real/colmap.py``), orders the registered images
by name, undistorts every image to one pinhole (``endosim/lens.py``), renders the z-depth of that
pinhole through each pixel centre from the mesh (``sim.render.Renderer.depth_only``; no
resampling of depth), and writes the frames through ``endosim.writer.SequenceWriter`` (incomplete
marker first, so a crash leaves a folder readers refuse; re-running the same command redoes it).

Images of IMAGES_DIR that COLMAP did not register break the sequence where they lie: without
breaks OUT is one sequence, with breaks OUT is a dataset folder OUT/part_01, OUT/part_02, ...
Unregistered images before the first or after the last registered one break nothing; all of
them are reported and recorded in every part's meta.json.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import endosim
from endosim import EndosimError, ParameterError, format as fmt, lens as lenses
from endosim.writer import SequenceFolder, SequenceWriter
from real import colmap

__all__ = [
    "ReferenceInputError", "ReferenceReport", "natural_key", "list_images", "split_at_gaps", "load_mesh", "read_rgb",
    "output_pinhole", "import_reference",
]

IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff"}
DEPTH_BATCH = 8   # poses per ray cast (one drjit kernel for several frames)


class ReferenceInputError(EndosimError):
    """Input to the reference importer that cannot be used; the message names the file."""


@dataclass(frozen=True)
class ReferenceReport:
    out: Path
    parts: list[Path]          # the sequence folders written (one: out itself)
    frames: int                # frames written in all parts
    unregistered: list[str]    # image names in IMAGES_DIR that COLMAP did not register
    K: np.ndarray              # the output pinhole (endosim's pixel convention, docs/design.md)


def natural_key(name: str) -> tuple:
    """Sort key comparing digit runs as numbers: img_2 < img_10 (and 000009 < 000010)."""
    return tuple(int(p) if p.isdigit() else p for p in re.split(r"(\d+)", name))


def list_images(images_dir: Path) -> list[str]:
    """Image files under images_dir (recursively), as COLMAP names them: relative, '/'-separated."""
    if not images_dir.is_dir():
        raise ReferenceInputError(f"{images_dir}: not a folder (images must be COLMAP's image folder)")
    return sorted((p.relative_to(images_dir).as_posix() for p in images_dir.rglob("*")
                   if p.suffix.lower() in IMAGE_SUFFIXES and not p.name.startswith(".") and p.is_file()),
                  key=natural_key)


def split_at_gaps(all_names: list[str], registered: set[str]) -> list[list[str]]:
    """Runs of consecutive registered names in all_names' order (unregistered ones split them)."""
    parts, run = [], []
    for name in all_names:
        if name in registered:
            run.append(name)
        elif run:
            parts.append(run)
            run = []
    return parts + ([run] if run else [])


def load_mesh(path: Path, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) vertices times scale (mm) and (F, 3) triangles of a PLY/OBJ mesh."""
    import trimesh
    if not path.is_file():
        raise ReferenceInputError(f"{path}: mesh file not found")
    try:
        mesh = trimesh.load(path, force="mesh", process=False)
        vertices, faces = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
    except Exception as e:   # noqa: BLE001  trimesh raises many kinds on bad files
        raise ReferenceInputError(f"{path}: mesh does not load ({type(e).__name__}: {' '.join(str(e).split())})") from e
    if faces.ndim != 2 or faces.shape[1:] != (3,) or len(faces) == 0:
        raise ReferenceInputError(f"{path}: mesh has no triangles (a point cloud cannot give depth)")
    if not np.isfinite(vertices).all():
        raise ReferenceInputError(f"{path}: mesh has non-finite vertex coordinates")
    return vertices * scale, faces


def read_rgb(path: Path, size: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) uint8 RGB of an image file whose size must be ``size`` (W, H)."""
    import cv2
    # COLMAP reads the pixels as stored, so the EXIF orientation is ignored here too.
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION)
    if bgr is None:
        raise ReferenceInputError(f"{path}: not a readable image")
    if (bgr.shape[1], bgr.shape[0]) != tuple(size):
        raise ReferenceInputError(f"{path}: image is {bgr.shape[1]}x{bgr.shape[0]}, "
                             f"but its COLMAP camera is {size[0]}x{size[1]}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def output_pinhole(camera: colmap.Camera, balance: float | None) -> tuple[np.ndarray, str]:
    """The pinhole K to undistort into, and how it was chosen (for meta.json).

    balance None: a distortion-free or OPENCV-family camera keeps its own K (same focal lengths,
    principal point and size: a pinhole image is copied untouched); a fisheye gets
    ``lens.choose_pinhole(balance=0)`` (no empty border), since at its own focal length a pinhole
    would crop most of the fisheye's field. A number: ``lens.choose_pinhole(balance=...)``.
    """
    lens, K_raw = camera.lens(), camera.K()
    if balance is None and lens.model != "OPENCV_FISHEYE":
        return K_raw, "the COLMAP camera's own K"
    b = 0.0 if balance is None else float(balance)
    return lenses.choose_pinhole(K_raw, lens, camera.size, balance=b), f"lens.choose_pinhole(balance={b:g})"


def _one_camera(model: colmap.Model, names: set[str], sparse_dir: Path) -> colmap.Camera:
    used = {model.cameras[im.camera_id] for im in model.images if im.name in names}
    distinct = {(c.model, c.width, c.height, c.params) for c in used}
    if len(distinct) != 1:
        raise ReferenceInputError(f"{colmap.model_files(sparse_dir)[0]}: the images use {len(distinct)} different "
                             "cameras; a sequence has one K (reconstruct with one shared camera)")
    return min(used, key=lambda c: c.camera_id)


@dataclass(frozen=True)
class _Registered:
    """Which images of IMAGES_DIR COLMAP registered, and how they split into parts."""
    all_names: list[str]               # every image of IMAGES_DIR, in name order
    by_name: dict[str, colmap.Image]   # the registered ones
    unregistered: list[str]
    parts: list[list[str]]             # runs of registered names


def _registered(model: colmap.Model, sparse_dir: Path, images_dir: Path) -> _Registered:
    if not model.images:
        raise ReferenceInputError(f"{colmap.model_files(sparse_dir)[1]}: no registered images")
    all_names = list_images(images_dir)
    present = set(all_names)
    for im in model.images:
        if im.name not in present:
            where = (f"{sparse_dir / colmap.IMAGES_FILE}:{im.line}" if im.line
                     else f"{colmap.model_files(sparse_dir)[1]} (image {im.image_id})")
            raise ReferenceInputError(f"{where}: image {im.name!r} is not in {images_dir}")
    by_name = {im.name: im for im in model.images}
    return _Registered(all_names, by_name, [n for n in all_names if n not in by_name],
                       split_at_gaps(all_names, set(by_name)))


@dataclass(frozen=True)
class _Pixels:
    """How raw images become output images: the output pinhole and the undistortion maps."""
    K_out: np.ndarray
    rule: str                    # how K_out was chosen, for meta.json
    maps: tuple | None           # None: the raw pixels are copied untouched
    seen: np.ndarray             # (H, W) bool: output pixels that see a raw pixel (else depth 0)

    def rgb(self, raw: np.ndarray) -> np.ndarray:
        if self.maps is None:
            return raw
        # black where depth is 0 too: not a half-blend with remap's zero border at the rim
        return np.where(self.seen[..., None], lenses.remap(raw, *self.maps), 0).astype(raw.dtype)


def _pixels(camera: colmap.Camera, balance: float | None) -> _Pixels:
    lens, K_raw, size = camera.lens(), camera.K(), camera.size
    try:
        K_out, rule = output_pinhole(camera, balance)
    except lenses.LensError as e:
        raise ReferenceInputError(f"camera {camera.camera_id} ({camera.model}): {e}") from None
    if lens.is_pinhole and np.array_equal(K_out, K_raw):
        return _Pixels(K_out, rule, None, np.ones((size[1], size[0]), bool))
    maps = lenses.undistort_maps(K_raw, lens, K_out, size)
    # sampled_inside is also False where the lens folds back (undistort_maps marks those)
    return _Pixels(K_out, rule, maps, lenses.sampled_inside(*maps, size))


def _write_part(part: SequenceFolder, names: list[str], meta: dict, poses: np.ndarray, timestamps: np.ndarray,
                renderer, pixels: _Pixels, images_dir: Path, size: tuple[int, int],
                vertices: np.ndarray, faces: np.ndarray) -> None:
    """Frames, poses, mesh and meta of one part (its incomplete marker goes last)."""
    for start in range(0, len(names), DEPTH_BATCH):
        chunk = names[start:start + DEPTH_BATCH]
        depths = renderer.depths(poses[start:start + len(chunk)])
        for i, name, depth in zip(range(start, start + len(chunk)), chunk, depths):
            part.write_frame(i, pixels.rgb(read_rgb(images_dir / name, size)),
                             np.where(pixels.seen, depth, 0).astype(np.float32))
    part.write_poses(timestamps, poses)
    part.write_mesh(vertices, faces)
    part.finish(meta)


def _check_options(scale: float, fps: float, balance: float | None) -> None:
    if not (np.isfinite(scale) and scale > 0):
        raise ParameterError("scale", f"must be a positive number of mm per unit, got {scale}")
    if not (np.isfinite(fps) and fps > 0):
        raise ParameterError("fps", f"must be positive, got {fps}")
    if balance is not None and not 0.0 <= balance <= 1.0:
        raise ParameterError("balance", f"must be in [0, 1], got {balance}")


def import_reference(sparse_dir: str | Path, mesh_path: str | Path, images_dir: str | Path,
                     out: str | Path, *, scale: float = 1.0, fps: float = 30.0,
                     balance: float | None = None, overwrite: bool = False,
                     keep_lens: bool = False) -> ReferenceReport:
    """Write reference sequences (format v1) from a COLMAP text model and a mesh.

    scale: mm per reconstruction unit (applied to the poses' translations and to the mesh).
    fps: timestamps are (position of the image in IMAGES_DIR's name order) / fps, so frames
    keep their time in the video across breaks. balance: how the output pinhole is chosen
    (see :func:`output_pinhole`). Hits on both sides of the mesh count (a reconstructed mesh's
    winding is arbitrary). Pixels of the undistorted image that see no raw pixel (outside the
    raw image, or beyond the radius where the lens folds back) are black and have depth 0.

    OUT is prepared by ``endosim.writer.SequenceWriter``: a finished OUT is replaced only with
    ``overwrite`` (deleting only the format's own files), an interrupted run of the same
    command is redone without it.

    keep_lens: an OPENCV_FISHEYE camera's images are copied as they are, the lens is meta.json's
    "camera" and depth is range along each raw pixel's ray (docs/optics.md); no balance.
    """
    from sim.render import Renderer  # mitsuba is imported here, not with the package
    sparse_dir, mesh_path, images_dir, out = map(Path, (sparse_dir, mesh_path, images_dir, out))
    _check_options(scale, fps, balance)
    model = colmap.read_model(sparse_dir)
    reg = _registered(model, sparse_dir, images_dir)
    camera = _one_camera(model, set(reg.by_name), sparse_dir)
    size = camera.size
    extra, kept = {}, None
    if keep_lens:
        kept = camera.lens()
        if kept.model != "OPENCV_FISHEYE" or balance is not None:
            raise ReferenceInputError(f"--keep-lens keeps an OPENCV_FISHEYE camera as it is (no --balance); camera "
                                 f"{camera.camera_id} is {camera.model}")
        has_ray = np.isfinite(lenses.pixel_ray_grid(camera.K(), kept, size)).all(axis=-1)
        pixels = _Pixels(camera.K(), "kept as recorded (--keep-lens)", None, has_ray)
        extra = {"camera": lenses.camera_meta(kept, camera.K()), "depth_kind": "range"}
    else:
        pixels = _pixels(camera, balance)
    vertices, faces = load_mesh(mesh_path, scale)
    renderer = Renderer.depth_only(vertices, faces, pixels.K_out, size[0], size[1], two_sided=True, lens=kept)

    fingerprint = {"importer": "reference", "colmap": str(sparse_dir.resolve()),
                   "mesh": str(mesh_path.resolve()), "images": str(images_dir.resolve()),
                   "scale": float(scale), "fps": float(fps), "balance": balance,
                   **({"keep_lens": True} if keep_lens else {})}
    common = {"generator": f"endosim {endosim.__version__} reference",
              "colmap": {"sparse_dir": str(sparse_dir.resolve()), "camera_id": camera.camera_id,
                         "model_files": colmap.model_files(sparse_dir)[0].suffix[1:],
                         "model": camera.model, "width": camera.width, "height": camera.height,
                         "params": list(camera.params), "pixel_convention": "centre of top-left pixel at (0.5, 0.5)"},
              "lens": camera.lens().to_dict(), "K_raw": camera.K().tolist(), "pinhole": pixels.rule,
              "images_dir": str(images_dir.resolve()), "unregistered": reg.unregistered,
              "mesh": str(mesh_path.resolve()), "scale_mm_per_unit": float(scale),
              "depth": "rendered from the mesh for the output pinhole, both faces count; 0 where "
                       "no surface or no raw pixel"}
    light = {"mode": "unknown", "description": "real endoscope light; not modelled"}
    position = {n: k for k, n in enumerate(reg.all_names)}
    with SequenceWriter(out, fingerprint, overwrite=overwrite, parts=len(reg.parts)) as writer:
        for k, (names, part) in enumerate(zip(reg.parts, writer.parts), start=1):
            source = {**common, "part": k, "parts": len(reg.parts), "images": names}
            poses = np.stack([reg.by_name[n].camera_to_world() for n in names])
            poses[:, :3, 3] *= scale
            timestamps = np.array([position[n] / fps for n in names])
            meta = fmt.make_meta(frames=len(names), width=size[0], height=size[1], K=pixels.K_out, fps=fps,
                                 light=light, source=source, **extra)
            _write_part(part, names, meta, poses, timestamps, renderer, pixels, images_dir, size, vertices, faces)
    return ReferenceReport(out, [p.path for p in writer.parts], sum(map(len, reg.parts)), reg.unregistered,
                           pixels.K_out)
