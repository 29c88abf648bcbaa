"""C3VD -> sequence format v1 (a converted copy; the source folder is only read).

C3VD, the Colonoscopy 3D Video Dataset (Bobrow et al., "Colonoscopy 3D video dataset with
paired depth from 2D-3D registration", Medical Image Analysis 2023, https://durrlab.github.io/C3VD/):
an Olympus CF-HQ190L colonoscope filming silicone colon phantoms, each frame registered to the
phantom's 3D model, which is then rendered for ground truth. One registered video is a folder::

    NNNN_color.png    8-bit colour frame, 1350 x 1080
    NNNN_depth.tiff   16-bit z-depth, mm = v / 65535 * 100 (clamped to 0-100 mm)
    pose.txt          one line per frame: 16 comma-separated values, camera-to-world, mm
    (normals, flow, occlusion, coverage mesh: not read)

What the dataset's own code establishes (github.com/DurrLab/C3VD):

- Camera model: Scaramuzza's omnidirectional model (IROS 2006), as MATLAB's fisheye calibration
  parameterises it: a pixel (u, v) minus the centre (cx, cy), times the inverse of a stretch
  matrix, gives (u'', v''); its ray is (u'', v'', a0 + a2 rho^2 + a3 rho^3 + a4 rho^4), rho =
  |(u'', v'')| (render/Render.cu, pixel2Ray). No pinhole K describes it: near the centre it acts
  like focal length a0, at rho = 500 px the polynomial has fallen by ~26%.
- Pixel convention: the renderer casts the ray of pixel (ix, iy) at the integer launch index,
  so (cx, cy) are in the OpenCV convention (centre of pixel (u, v) at (u, v)).
- Stretch matrix: Intrinsics.h builds ``glm::mat2(c, d, e, 1)``; glm is column-major, so the
  renderer's matrix is [[c, e], [d, 1]] (python/exampleDataLoader.py writes [[c, d], [e, 1]]; the
  depth maps come from the renderer, so its matrix is used; the two differ by ~0.006 shear).
- Camera axes: the ray's x grows with the column, y with the row, z (= a0 > 0 near the centre) is
  forward: OpenCV axes already, no flip. Depth is z of the hit point in that frame (Render.cu,
  ``prd.depth``); 0 = no surface, 65535 = clamped at 100 mm: both are invalid here, as in the
  dataset's loader (``load_depth_map`` sets them to NaN).
- Poses: the renderer's ``t_curr`` is camera-to-world (ray origin = its 4th column, directions
  rotated by it). pose.txt stores it flattened column-major (the repository README: "homogenous
  pose in column-major form"; the web page's "row-major" contradicts the files): reshaped 4 x 4
  row by row, the translation lands in the last ROW, and the loader applies it as
  ``points @ M``. So P_world_cam = reshape(line, 4, 4).T. Values are mm (translations of tens of
  mm beside depths of 0-100 mm).
- Calibration: the published omnidirectional parameters of the CF-HQ190L at 1350 x 1080
  (python/exampleDataLoader.py, the same for every registered video) are the default below.
- Principal point: (678.5448, 542.9759), the example loader's, not the calibration values
  file's (679.5448, 543.9759, from cfhq190l_omnidirectional_params.zip on the dataset's page),
  which is exactly +1 on both axes. Evidence: the renderer that made the depth maps casts the ray
  of pixel (ix, iy) at its integer launch index, ``uvp = px - intrinsics.center`` with ``px =
  optixGetLaunchIndex()`` (render/Render.cu, pixel2Ray); ``center`` is cx, cy as given
  (render/Intrinsics.h), read unchanged from the working folder's config.ini
  (RenderingModule.cpp, loadParams). So the renderer's centre is in 0-based pixel indices, the
  OpenCV convention, and so is the example loader's, which builds its rays the same way from
  ``np.meshgrid(np.arange(width), ...)`` (python/exampleDataLoader.py). The values file comes from
  Scaramuzza's MATLAB toolbox, whose image coordinates put the top-left pixel's centre at (1, 1):
  +1 is that 1-based origin, and 678.5448 is the same point 0-based. Not verified: the config.ini
  of the registered videos is not in the repository, and no C3VD frames are at hand to run
  endosim.consistency.depth_consistency on imports with both centres (a synthetic fixture would
  only give back the centre it was rendered with). The importer is unchanged; docs/real-data.md
  says how to run that check on real data.

Two ways to get a pinhole sequence, both written down in meta.json's "source":

- default: undistort. Every output pixel's pinhole ray is projected through the omnidirectional
  model into the source frame; colour is sampled bilinearly, depth takes the nearest source pixel
  (z-depth needs no conversion: both cameras share one frame, so z of a surface point is the same
  number). This happens at the source resolution; ``size`` then downscales the undistorted
  frame like any other (colour area-averaged, so fine texture does not alias).
  K = [[f, 0, cx], [0, f, cy]] with f = a0 (the model's focal length on the axis) and the
  calibration's centre: the centre of the image looks the same, the wide periphery (beyond
  ~41 deg horizontally at full size) is cropped, as any pinhole view of a fisheye must be.
- ``intrinsics=(fx, fy, cx, cy)``: frames are copied as they are and K is what the user gives,
  OpenCV convention, at the source resolution (e.g. from C3VD's own pinhole calibration, or for
  frames undistorted elsewhere). This keeps every pixel but states a pinhole model the depth maps
  were not rendered with: the user's choice, recorded as "user" in meta.json.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from endosim import ParameterError, lens as lenses
from real.adapters import (
    DatasetError,
    orthonormalize,
    output_size,
    paired_frames,
    read_number_rows,
    read_rgb8,
    read_u16,
    resize_frame,
    versions,
    write_converted,
)
from sim import camera

__all__ = [
    "POSE_FILE", "DEPTH_MAX_MM", "DEPTH_CODE_MAX", "OmniCalibration", "C3VD_CALIBRATION", "read_c3vd_poses", "depth_mm",
    "omni_to_pinhole_maps", "import_c3vd",
]

POSE_FILE = "pose.txt"
DEPTH_MAX_MM = 100.0     # Render.cu MAX_DEPTH: depth / 100 mm is scaled to 0..65535
DEPTH_CODE_MAX = 65535   # also the clamped value: "at least 100 mm", not a depth
# Rotations are printed with ~6 significant digits; more than this change by the SVD means the
# 16 values are not a rigid transform at all.
ROTATION_SLACK = 1e-3


@dataclass(frozen=True)
class OmniCalibration:
    """Scaramuzza omnidirectional intrinsics as C3VD ships them (a1 = 0 is left out of the model)."""
    width: int
    height: int
    cx: float
    cy: float
    a0: float
    a2: float
    a3: float
    a4: float
    c: float
    d: float
    e: float

    def stretch(self) -> np.ndarray:
        """The renderer's stretch matrix: glm::mat2(c, d, e, 1) has columns (c, d) and (e, 1)."""
        return np.array([[self.c, self.e], [self.d, 1.0]])

    def camera(self) -> tuple[np.ndarray, "lenses.Lens"]:
        """(K, lens) of endosim.lens's OMNIDIRECTIONAL model: K = [[a0, 0, cx], [0, a0, cy]] and
        the renderer's stretch [[c, e], [d, 1]] as the lens's [[s11, s12], [s21, 1]]."""
        K = np.array([[self.a0, 0.0, self.cx], [0.0, self.a0, self.cy], [0.0, 0.0, 1.0]])
        return K, lenses.Lens("OMNIDIRECTIONAL", (self.a2, self.a3, self.a4, self.c, self.e, self.d))

    def project(self, X: np.ndarray) -> np.ndarray:
        """Camera-frame points (N, 3), OpenCV axes -> pixels (N, 2); NaN where the model has no
        pixel for them (beyond its fold; Render.cu's forwardProjectVertex solves the same
        quartic f(rho) = m rho). The model lives in endosim.lens (project_rays)."""
        return lenses.project_rays(X, *self.camera())


# The CF-HQ190L calibration published with C3VD (DurrLab/C3VD, python/exampleDataLoader.py).
C3VD_CALIBRATION = OmniCalibration(
    width=1350, height=1080, cx=678.544839263292, cy=542.975887548343,
    a0=769.243600037458, a2=-0.000812770624150226, a3=6.25674244578925e-07, a4=-1.19662182144280e-09,
    c=0.999986882249990, d=0.00288273829525059, e=-0.00296316513429569,
)


def read_c3vd_poses(path: Path) -> np.ndarray:
    """pose.txt -> (N, 4, 4) camera-to-world, mm. Column-major lines: the reshaped matrix is transposed."""
    rows = read_number_rows(path, 16, sep=",")
    M = rows.reshape(-1, 4, 4)
    # Column-major: values 4, 8, 12 (M[:, :3, 3]) are the zeros of the bottom row, value 16 is 1.
    bad = np.flatnonzero((np.abs(M[:, :3, 3]).max(axis=1) > 1e-6) | (np.abs(M[:, 3, 3] - 1) > 1e-6))
    if bad.size:
        raise DatasetError(
            f"{path}: line {bad[0] + 1}: values 4, 8, 12 must be 0 and value 16 must be 1 (C3VD writes the "
            f"camera-to-world matrix column-major, translation in values 13-15); got {rows[bad[0]].tolist()}")
    P = np.transpose(M, (0, 2, 1)).copy()
    R, _ = orthonormalize(P[:, :3, :3])
    # a rotation: orthonormal up to the printing's rounding, and not a reflection
    not_rotation = (np.abs(R - P[:, :3, :3]).max(axis=(1, 2)) > ROTATION_SLACK) | (np.linalg.det(P[:, :3, :3]) <= 0)
    if not_rotation.any():
        line = int(np.flatnonzero(not_rotation)[0]) + 1
        raise DatasetError(f"{path}: line {line}: the rotation part is not a rotation")
    P[:, :3, :3] = R
    P[:, 3] = [0.0, 0.0, 0.0, 1.0]
    return P


def depth_mm(code: np.ndarray) -> np.ndarray:
    """uint16 depth codes -> float32 mm; 0 (no surface) and 65535 (clamped at 100 mm) -> 0."""
    d = (code.astype(np.float64) * (DEPTH_MAX_MM / DEPTH_CODE_MAX)).astype(np.float32)
    d[(code == 0) | (code == DEPTH_CODE_MAX)] = 0.0
    return d


def omni_to_pinhole_maps(cal: OmniCalibration, K: np.ndarray, size: tuple[int, int]
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Maps (map_x, map_y), each (H, W) float32, for ``endosim.lens.remap``: the source-frame
    pixel that each pixel of the pinhole (K, size) samples through the omnidirectional model.
    Where no source pixel sees the ray they hold -1e6 (remap gives 0, ``lens.sampled_inside``
    is False, the same convention as ``lens.undistort_maps``)."""
    w, h = size
    uv = cal.project(camera.pixel_rays(K, w, h).reshape(-1, 3))
    uv[~np.isfinite(uv).all(axis=1)] = -1e6
    return uv[:, 0].reshape(h, w).astype(np.float32), uv[:, 1].reshape(h, w).astype(np.float32)


BASE_CONVERSIONS = [
    "pose.txt: 16 values per line reshaped 4x4 and transposed (C3VD stores column-major), rotation "
    "re-orthonormalised by SVD (6 printed digits); already camera-to-world, OpenCV axes, mm",
    "depth: mm = v / 65535 * 100; v = 0 (no surface) and v = 65535 (clamped at 100 mm) -> 0 (invalid)",
    "colour: PNG decoded in RGB order, alpha dropped if present",
]
RESIZE_NOTE = "colour area-averaged, depth nearest pixel centre; K scaled with u' = s (u + 0.5) - 0.5"


@dataclass(frozen=True)
class _Plan:
    """How source frames become output frames: at the source size either copied (maps None) or
    undistorted through the maps, then resized to ``out_size`` (area colour, nearest depth)."""
    src_size: tuple[int, int]
    out_size: tuple[int, int]
    K: np.ndarray                 # intrinsics of the output frames
    maps: tuple | None            # (map_x, map_y) at the source size, or None
    intrinsics: dict              # meta.json's "intrinsics"
    conversion: str               # what was done to the pixels, for meta.json
    range_per_z: np.ndarray | None = None   # kept lens: z-depth -> range along each pixel's ray
    extra_meta: dict | None = None          # kept lens: meta.json's "camera" and "depth_kind"

    def convert(self, rgb: np.ndarray, depth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        if self.range_per_z is not None:
            return rgb, (depth * self.range_per_z).astype(np.float32)
        if self.maps is not None:
            # Undistort at the source resolution, where bilinear sampling of colour does not
            # alias, then let resize_frame area-average down to out_size.
            valid = lenses.sampled_inside(*self.maps, self.src_size)
            rgb = np.where(valid[..., None], lenses.remap(rgb, *self.maps), 0).astype(np.uint8)
            depth = np.where(valid, lenses.remap(depth, *self.maps, interpolation="nearest"), 0).astype(np.float32)
        return resize_frame(rgb, depth, self.out_size)


def _user_plan(intrinsics, first_frame: Path, size: tuple[int, int] | None) -> _Plan:
    fx, fy, cx, cy = (float(x) for x in intrinsics)
    if not (fx > 0 and fy > 0):
        raise ParameterError("intrinsics", f": fx and fy must be positive, got {intrinsics}")
    first = read_rgb8(first_frame)
    src_size = (first.shape[1], first.shape[0])
    out_size = output_size(size, src_size, first_frame)
    K_src = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    K = lenses.resize_intrinsics(K_src, src_size, out_size)
    intr = {"origin": "user", "model": "pinhole", "convention": "opencv (pixel centre of (u, v) at (u, v))",
            "given": [fx, fy, cx, cy], "at_size": list(src_size),
            "note": "frames copied without undistortion; C3VD's depth maps were rendered through the "
                    "omnidirectional model, so this K is the user's approximation"}
    conversion = ("frames copied without resampling" if out_size == src_size else
                  f"frames resized to {out_size[0]}x{out_size[1]}: {RESIZE_NOTE}")
    return _Plan(src_size, out_size, K, None, intr, conversion)


def _undistort_plan(cal: OmniCalibration, focal: float | None, size: tuple[int, int] | None) -> _Plan:
    src_size = (cal.width, cal.height)
    out_size = output_size(size, src_size, "C3VD calibration")
    f = float(focal) if focal is not None else cal.a0
    if not f > 0:
        raise DatasetError(f"focal must be positive, got {focal}")
    K_full = np.array([[f, 0.0, cal.cx], [0.0, f, cal.cy], [0.0, 0.0, 1.0]])
    K = lenses.resize_intrinsics(K_full, src_size, out_size)
    intr = {"origin": "C3VD calibration (Scaramuzza omnidirectional model), undistorted to pinhole",
            "calibration": asdict(cal), "stretch_matrix": cal.stretch().tolist(),
            "pinhole_focal_px_at_source_size": f,
            "calibration_source": "DurrLab/C3VD python/exampleDataLoader.py (Olympus CF-HQ190L, 1350x1080)"
            if cal == C3VD_CALIBRATION else "given by the caller"}
    conversion = (f"undistorted to a pinhole camera at {src_size[0]}x{src_size[1]} through the omnidirectional "
                  "model: colour bilinear, depth nearest source pixel (z-depth unchanged: same camera frame); "
                  "pixels whose ray leaves the source frame are black with depth 0")
    if out_size != src_size:
        conversion += f"; then resized to {out_size[0]}x{out_size[1]}: {RESIZE_NOTE}"
    return _Plan(src_size, out_size, K, omni_to_pinhole_maps(cal, K_full, src_size), intr, conversion)


def _keep_lens_plan(cal: OmniCalibration) -> _Plan:
    """Frames kept as the scope saw them, with the omnidirectional model in meta.json's "camera";
    depth becomes range along each pixel's ray (z / ray_z, the format's rule for lens cameras)."""
    K, lens = cal.camera()
    rays = lenses.pixel_ray_grid(K, lens, (cal.width, cal.height))
    with np.errstate(invalid="ignore", divide="ignore"):
        per_z = np.where(rays[..., 2] > 0, 1.0 / rays[..., 2], 0.0)   # no forward ray: depth 0
    intr = {"origin": "C3VD calibration (Scaramuzza omnidirectional model), kept", "calibration": asdict(cal),
            "stretch_matrix": cal.stretch().tolist()}
    conversion = ("frames kept as recorded (--keep-lens): the omnidirectional model is meta.json's camera; "
                  "depth converted from z to range along each pixel's ray (z / ray_z)")
    extra = {"camera": lenses.camera_meta(lens, K), "depth_kind": "range"}
    return _Plan((cal.width, cal.height), (cal.width, cal.height), K, None, intr, conversion, per_z, extra)


def import_c3vd(src: str | Path, out: str | Path, *, intrinsics: tuple[float, float, float, float] | None = None,
                calibration: OmniCalibration = C3VD_CALIBRATION, size: tuple[int, int] | None = None,
                fps: float = 30.0, focal: float | None = None, overwrite: bool = False,
                progress: bool = True, keep_lens: bool = False) -> Path:
    """Convert one registered C3VD video folder ``src`` into the sequence ``out``; returns ``out``.

    ``intrinsics`` (fx, fy, cx, cy; OpenCV pixels of the source frames): copy frames as they are
    with that K. Otherwise undistort through ``calibration`` into a pinhole camera of focal length
    ``focal`` px (default a0) at the source resolution. ``size`` (W, H) then resizes the output
    (colour area-averaged, depth nearest; K follows the pixel-centre rule). ``fps`` is not in the
    dataset's files: 30 is assumed. ``keep_lens``: keep the frames as recorded, the
    omnidirectional model in meta.json ("camera"), depth as range (docs/optics.md); it takes
    none of intrinsics, focal and size.
    """
    src, out = Path(src), Path(out)
    if keep_lens and (intrinsics is not None or focal is not None or size is not None):
        raise DatasetError("--keep-lens keeps the frames as recorded: leave out --intrinsics, --focal and --size")
    if not src.is_dir():
        raise DatasetError(f"{src}: no such folder")
    n, colors, depths = paired_frames(src, "{}_color.png", "{}_depth.tiff")
    poses = read_c3vd_poses(src / POSE_FILE)
    if len(poses) != n:
        raise DatasetError(f"{src / POSE_FILE}: has {len(poses)} poses but the folder has {n} frames")
    plan = (_keep_lens_plan(calibration) if keep_lens else _user_plan(intrinsics, colors[0], size)
            if intrinsics is not None else _undistort_plan(calibration, focal, size))

    def frame(i: int) -> tuple[np.ndarray, np.ndarray]:
        rgb = read_rgb8(colors[i])
        if (rgb.shape[1], rgb.shape[0]) != plan.src_size:
            raise DatasetError(f"{colors[i]}: expected size {plan.src_size[0]}x{plan.src_size[1]}, "
                               f"got {rgb.shape[1]}x{rgb.shape[0]}")
        depth = depth_mm(read_u16(depths[i], (plan.src_size[1], plan.src_size[0])))
        return plan.convert(rgb, depth)

    fingerprint = {"importer": "c3vd", "source": str(src.resolve()),
                   "intrinsics": list(intrinsics) if intrinsics is not None else None,
                   "size": list(plan.out_size), "fps": fps, "focal": focal,
                   **({"keep_lens": True} if keep_lens else {})}
    source = {"dataset": "C3VD (Bobrow et al., Medical Image Analysis 2023; https://durrlab.github.io/C3VD/)",
              "adapter": "real.c3vd.import_c3vd", "source_folder": str(src.resolve()),
              "sequence": src.name, "conversions": BASE_CONVERSIONS + [plan.conversion],
              "intrinsics": plan.intrinsics,
              "fps_origin": "assumed (the dataset files carry no timestamps)", "versions": versions()}
    light = {"mode": "endoscope",
             "description": "the colonoscope's own light at its tip (Olympus CF-HQ190L) in a silicone "
                            "phantom; intensity and exposure not recorded"}
    return write_converted(out, fingerprint=fingerprint, n=n, frame=frame, K=plan.K, poses=poses, fps=fps,
                           light=light, source=source, overwrite=overwrite, progress=progress,
                           desc=f"import {src.name}", extra_meta=plan.extra_meta)
