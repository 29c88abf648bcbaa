"""Structure from motion on a sequence's own frames with pycolmap (the optional extra ``[sfm]``).

``reconstruct(seq, work, settings)`` runs COLMAP's sparse pipeline on ``SEQ/rgb``: SIFT features,
sequential matching (each frame against the next ``overlap``), then incremental (COLMAP) or
global (GLOMAP) mapping, and returns the largest model as numpy arrays (:class:`SfmModel`) in
the reconstruction's own units and world frame. The camera is the sequence's: K from meta.json
(plus its ``camera`` lens model when COLMAP has that model), held fixed unless
``refine_intrinsics``. Every frame left out gets a reason (:func:`unregistered_reasons`).

Conventions: COLMAP's images hold world-to-camera poses and pixel centres at +0.5
(real/colmap.py); the model returned here is in endosim's: camera-to-world poses and pixel
(u, v) centred at (u, v).

Why the defaults differ from COLMAP's (docs/sfm.md has the measurements): an endoscope mostly
moves along its axis in small steps, so two frames rarely see a point under COLMAP's
``init_min_tri_angle`` of 16 degrees; with it, mapping of 40 default frames (144 x 128) and of
80 (288 x 256) found no initial pair. 2 degrees registered all frames of both.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import asdict, dataclass, field
from pathlib import Path
from time import perf_counter

import numpy as np

from endosim import EndosimError, format as fmt
from endosim.lens import Lens
from endosim.progress import progress_bar
from real import colmap
from real.options import SFM_INIT_MIN_TRI_ANGLE_DEG, SFM_INSTALL_HINT, SFM_MAPPERS, SFM_PEAK_THRESHOLD

__all__ = [
    "SFM_MAPPERS", "MASK_MARGIN_PX", "SfmSettings", "SfmModel", "load_pycolmap", "colmap_camera", "check_input",
    "reconstruct", "feature_mask", "write_feature_mask", "unregistered_reasons", "feature_counts",
    "low_registration_hint", "settings_record",
]

# Reasons need thresholds: the mapper's own (IncrementalPipelineOptions.min_num_matches = 15;
# a frame with fewer SIFT features than that cannot reach it with any neighbour).
MIN_MATCHES = 15
# Fewer than this many features a frame (median) is what left 528 of 600 frames of a smooth 160 x 128
# subject unregistered (median 41; 358 at --peak-threshold 0.002, all registered): the hint's trigger.
LOW_FEATURES = 150
EXTRACT_CHUNK = 10        # frames per extraction call: the progress bar's step
# A lens mask is shrunk by this much before it goes to SIFT (COLMAP's camera mask: no keypoint
# where it is black), so that no keypoint sits on the black border's edge, whose gradient belongs
# to the scope, not the scene. Chosen (about the finest octave's keypoint localisation), not measured.
MASK_MARGIN_PX = 2
FEATURE_MASK = "feature_mask.png"


@dataclass(frozen=True)
class SfmSettings:
    """Every choice of the pipeline that changes its output (recorded in meta.json's source)."""
    mapper: str = "incremental"
    refine_intrinsics: bool = False
    init_min_tri_angle_deg: float = SFM_INIT_MIN_TRI_ANGLE_DEG   # COLMAP: 16; see the module docstring
    overlap: int = 10                       # sequential matching: frames matched ahead (COLMAP's default)
    max_features: int = 8192                # SIFT features per frame (COLMAP's default)
    peak_threshold: float = SFM_PEAK_THRESHOLD   # SIFT's contrast threshold: lower finds more in smooth tissue
    seed: int = 0                           # COLMAP's random seed: the same frames give the same model
    threads: int = 1                        # determinism and a shared machine: one thread by default

    def __post_init__(self):
        if self.mapper not in SFM_MAPPERS:
            raise ValueError(f"mapper must be one of {SFM_MAPPERS}, got {self.mapper!r}")
        if not self.peak_threshold > 0:
            raise ValueError(f"peak_threshold must be positive, got {self.peak_threshold}")


@dataclass
class SfmModel:
    """The largest reconstruction, in its own units and world frame, endosim's conventions."""
    frames: list[int]                 # source frame indices registered, increasing
    poses: np.ndarray                 # (M, 4, 4) camera-to-world of those frames
    K: np.ndarray                     # (3, 3) the camera used (refined or the input's)
    lens: Lens                        # the lens model used (the input's)
    points: np.ndarray                # (P, 3) triangulated points
    observations: list[np.ndarray]    # per registered frame (k, 3): u, v (pixels), point index
    unregistered: dict[int, str]      # source frame -> why it is not in the model
    stats: dict = field(default_factory=dict)


def load_pycolmap():
    """The pycolmap module, or one line saying how to install it."""
    try:
        import pycolmap
    except ImportError:
        raise EndosimError(f"endosim sfm needs pycolmap, which is not installed: {SFM_INSTALL_HINT}") from None
    return pycolmap


def colmap_camera(seq: fmt.Sequence) -> colmap.Camera:
    """The sequence's camera as a COLMAP camera, or one line saying why COLMAP cannot hold it."""
    lens = seq.lens
    if lens.model not in ("PINHOLE", "OPENCV", "OPENCV_FISHEYE"):
        raise EndosimError(f"{seq.path}: camera model {lens.model} has no COLMAP equivalent "
                           "(COLMAP has PINHOLE, OPENCV, OPENCV_FISHEYE); endosim sfm cannot use it")
    if seq.K[0, 1] != 0:
        raise EndosimError(f"{seq.path}: K has skew {seq.K[0, 1]}, which COLMAP's camera models cannot hold")
    return colmap.camera_from_K(1, seq.K, seq.width, seq.height, lens if lens.model != "PINHOLE" else Lens())


def check_input(seq: fmt.Sequence) -> colmap.Camera:
    """Refuse, before any work, a sequence the pipeline cannot use."""
    if len(seq) < 3:
        raise EndosimError(f"{seq.path}: {len(seq)} frame(s); structure from motion needs at least 3")
    return colmap_camera(seq)


def reconstruct(seq: fmt.Sequence, work: Path, settings: SfmSettings, progress: bool = True) -> SfmModel:
    """Run the pipeline in ``work`` (a scratch folder, emptied first) and read back the largest model."""
    pycolmap = load_pycolmap()
    camera = check_input(seq)
    pycolmap.logging.minloglevel = 2          # COLMAP's INFO lines would drown the progress bars
    if work.exists():
        shutil.rmtree(work)
    work.mkdir(parents=True)
    db, images = work / "database.db", seq.path / fmt.RGB_DIR
    names = [fmt.frame_name(i) + ".png" for i in range(len(seq))]
    seconds = {}

    t = perf_counter()
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = camera.model
    reader.camera_params = ",".join(repr(float(v)) for v in camera.params)
    if seq.image_mask is not None:
        reader.camera_mask_path = str(write_feature_mask(seq.image_mask, work / FEATURE_MASK))
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = settings.threads
    extraction.sift.max_num_features = settings.max_features
    extraction.sift.peak_threshold = settings.peak_threshold
    with progress_bar(len(names), progress, "sfm: SIFT features", "frame") as bar:
        for a in range(0, len(names), EXTRACT_CHUNK):
            chunk = names[a:a + EXTRACT_CHUNK]
            pycolmap.extract_features(db, images, image_names=chunk, camera_mode=pycolmap.CameraMode.SINGLE,
                                      reader_options=reader, extraction_options=extraction,
                                      device=pycolmap.Device.cpu)
            bar.update(len(chunk))
    seconds["features"] = perf_counter() - t

    t = perf_counter()
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = settings.threads
    pairing = pycolmap.SequentialPairingOptions()
    pairing.overlap = settings.overlap
    with progress_bar(1, progress, "sfm: sequential matching", "stage") as bar:
        pycolmap.match_sequential(db, matching_options=matching, pairing_options=pairing, device=pycolmap.Device.cpu)
        bar.update(1)
    seconds["matching"] = perf_counter() - t

    t = perf_counter()
    sparse = work / "sparse"
    sparse.mkdir()
    with progress_bar(len(names), progress, f"sfm: {settings.mapper} mapping", "frame") as bar:
        recs = _map(pycolmap, db, images, sparse, settings, bar)
    seconds["mapping"] = perf_counter() - t

    models = sorted(recs.values(), key=lambda r: r.num_reg_images(), reverse=True)
    if not models:
        raise EndosimError(f"{seq.path}: COLMAP's {settings.mapper} mapper made no model from the "
                           f"{len(seq)} frames ({_no_model_hint(settings)})")
    rec = models[0]
    model = _to_arrays(rec, names, camera)
    stats = {"models": len(models), "model_sizes": [int(r.num_reg_images()) for r in models],
             "points": int(rec.num_points3D()),
             "mean_reprojection_error_px": float(rec.compute_mean_reprojection_error()),
             "mean_track_length": float(rec.compute_mean_track_length()), "seconds": seconds,
             "colmap": f"pycolmap {pycolmap.__version__} ({pycolmap.COLMAP_version})",
             "cuda": bool(pycolmap.has_cuda)}
    in_other = {names.index(r.images[i].name): len(r.reg_image_ids()) for r in models[1:] for i in r.reg_image_ids()}
    keypoints = feature_counts(db, names, pycolmap)
    stats["median_features"] = float(np.median(keypoints))
    model.unregistered = unregistered_reasons(db, names, set(model.frames), in_other, pycolmap, keypoints)
    model.stats = stats
    return model


def feature_mask(inside: np.ndarray) -> np.ndarray:
    """(H, W) uint8 for COLMAP: 255 where SIFT may find keypoints (the lens mask shrunk by
    MASK_MARGIN_PX), 0 elsewhere."""
    from scipy import ndimage
    return np.where(ndimage.binary_erosion(inside, iterations=MASK_MARGIN_PX), 255, 0).astype(np.uint8)


def write_feature_mask(inside: np.ndarray, path: Path) -> Path:
    from PIL import Image
    Image.fromarray(feature_mask(inside)).save(path)
    return path


def _no_model_hint(settings: SfmSettings) -> str:
    if settings.mapper == "incremental":
        return (f"no initial pair with a triangulation angle of {settings.init_min_tri_angle_deg} degrees "
                "or more: try --init-min-tri-angle 1, or more frames, or --mapper global")
    return "too few verified matches between frames: see the reasons with --mapper incremental"


def _map(pycolmap, db: Path, images: Path, sparse: Path, settings: SfmSettings, bar):
    if settings.mapper == "incremental":
        o = pycolmap.IncrementalPipelineOptions()
        o.mapper.init_min_tri_angle = settings.init_min_tri_angle_deg
        o.ba_refine_focal_length = o.ba_refine_principal_point = settings.refine_intrinsics
        o.ba_refine_extra_params = settings.refine_intrinsics
        o.num_threads, o.random_seed = settings.threads, settings.seed
        return pycolmap.incremental_mapping(db, images, sparse, o, next_image_callback=lambda: bar.update(1))
    o = pycolmap.GlobalPipelineOptions()
    ba = o.mapper.bundle_adjustment
    ba.refine_focal_length = ba.refine_principal_point = ba.refine_extra_params = settings.refine_intrinsics
    o.num_threads, o.random_seed = settings.threads, settings.seed
    recs = pycolmap.global_mapping(db, images, sparse, o)
    bar.update(bar.total)
    return recs


def _to_arrays(rec, names: list[str], camera: colmap.Camera) -> SfmModel:
    point_index = {pid: k for k, pid in enumerate(rec.point3D_ids())}
    points = np.array([rec.points3D[pid].xyz for pid in rec.point3D_ids()], dtype=np.float64).reshape(-1, 3)
    registered = sorted(((names.index(rec.images[i].name), i) for i in rec.reg_image_ids()))
    poses, observations = [], []
    for _, image_id in registered:
        im = rec.images[image_id]
        T = np.eye(4)
        T[:3] = im.cam_from_world().matrix()
        poses.append(np.linalg.inv(T))
        obs = [(p.xy[0] - colmap.COLMAP_PIXEL_OFFSET, p.xy[1] - colmap.COLMAP_PIXEL_OFFSET, point_index[p.point3D_id])
               for p in im.points2D if p.has_point3D()]
        observations.append(np.array(obs, dtype=np.float64).reshape(-1, 3))
    cam = rec.cameras[rec.images[registered[0][1]].camera_id]
    used = colmap.Camera(1, camera.model, camera.width, camera.height, tuple(float(v) for v in cam.params))
    return SfmModel(frames=[f for f, _ in registered], poses=np.array(poses).reshape(-1, 4, 4), K=used.K(),
                    lens=used.lens() if camera.model != "PINHOLE" else Lens(), points=points,
                    observations=observations, unregistered={})


def feature_counts(db: Path, names: list[str], pycolmap) -> list[int]:
    """SIFT keypoints the database holds for each frame (0 for a frame it has none for)."""
    database = pycolmap.Database.open(db)
    try:
        ids = {im.name: im.image_id for im in database.read_all_images()}
        return [database.num_keypoints_for_image(ids[name]) if name in ids else 0 for name in names]
    finally:
        database.close()


def low_registration_hint(registered: int, frames: int, median_features: float) -> str | None:
    """What to try when fewer than half the frames registered for want of features, else None."""
    if registered >= 0.5 * frames or median_features >= LOW_FEATURES:
        return None
    return (f"only {registered} of {frames} frames registered, with a median of {median_features:.0f} SIFT features "
            f"a frame: smooth or small frames want a lower --peak-threshold (0.002 registered all 600 frames of a "
            f"160 x 128 subject that COLMAP's {SFM_PEAK_THRESHOLD:.4f} left at 72; docs/sfm.md)")


def unregistered_reasons(db: Path, names: list[str], registered: set[int], in_other: dict[int, int],
                         pycolmap, keypoints: list[int]) -> dict[int, str]:
    """Why each frame outside the model is outside it, from what the database holds about it
    (keypoints: feature_counts)."""
    database = pycolmap.Database.open(db)
    try:
        ids = {im.name: im.image_id for im in database.read_all_images()}
        pair_ids, inliers = database.read_two_view_geometry_num_inliers()
        best = {}
        for pair_id, n in zip(pair_ids, inliers):
            for image_id in pycolmap.pair_id_to_image_pair(pair_id):
                best[image_id] = max(best.get(image_id, 0), int(n))
        reasons = {}
        for i, name in enumerate(names):
            if i in registered:
                continue
            if i in in_other:
                reasons[i] = f"registered in a separate model of {in_other[i]} frames that did not join the largest"
                continue
            if keypoints[i] < MIN_MATCHES:
                reasons[i] = f"{keypoints[i]} SIFT features (fewer than the {MIN_MATCHES} matches a frame needs)"
            elif best.get(ids[name], 0) < MIN_MATCHES:
                reasons[i] = (f"{keypoints[i]} SIFT features but at most {best.get(ids[name], 0)} geometrically "
                              f"verified matches with a neighbour (needs {MIN_MATCHES})")
            else:
                reasons[i] = (f"{best[ids[name]]} verified matches with a neighbour, but the mapper could not "
                              "estimate its pose from the model's points")
        return reasons
    finally:
        database.close()


def settings_record(settings: SfmSettings) -> dict:
    return json.loads(json.dumps(asdict(settings)))
