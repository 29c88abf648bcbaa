"""Run a trained checkpoint on new frames and write what it sees as a sequence (format v1; v2 for a wide-angle lens).

``predict(ckpt, src, out)``: SRC is a video file (anything OpenCV decodes: mp4, avi, ...), a
folder of images (png/jpg, natural name order, as ``endosim import frames`` lists them) or a
sequence folder. OUT becomes a sequence folder holding, for every kept frame (every N-th):

- ``rgb/``: the input frame as the network saw it: centre-cropped to the aspect of the network
  size when that differs, area-resized (antialiased bilinear, the trainer's ``load_image``) to
  it, rounded to 8 bits. The camera follows: the crop shifts the principal point, the resize
  uses ``endosim.lens.resize_camera`` (pixel centres kept; a lens model keeps its distortion);
- ``depth/``: the depth network's output times the checkpoint's ``depth_scale``, in mm for a
  model trained with ground truth (direct, generalized); a self-supervised model's depth (and
  translation) is only known up to one factor, so meta.json then says ``"depth_unit":
  "relative"`` (docs/design.md, "meta.json"). It is z-depth for a pinhole, and for a wide-angle lens
  (OPENCV_FISHEYE, OMNIDIRECTIONAL: a sequence's meta.json "camera", a meta.json or a COLMAP
  OPENCV_FISHEYE camera as --intrinsics) range along each pixel's ray, as a network trained on
  such frames learnt it (meta.json "camera" and ``"depth_kind": "range"``; 0 where the lens has
  no ray). A checkpoint meets only the kind of camera it was trained on: a pinhole network's
  z-depth has no meaning beyond 90 degrees, a fisheye network's range is not z-depth;
- ``poses.txt``: a pose for every kept frame, from the pose network at its training stride s:
  it is chained over the nodes 0, s, 2s, ... (as ``train.evaluate.predict_trajectory``); frames
  between two nodes get the rotation interpolated on the geodesic (slerp) and the camera centre
  linearly; frames after the last node get the network's motion over (j - s, j) applied to the
  interpolated pose of j - s. meta.json ``source.predicted_by.poses`` says so;
- ``preview.png``: the contact sheet of ``endosim preview`` (frames beside colour-mapped depth).

meta.json ``source.predicted_by`` records the checkpoint, its method and config, the input and
which of its frames were kept. For a sequence input that has ground truth it also names it as
``reference``, which ``endosim fuse`` uses for the Sim(3) alignment.

Channels: the checkpoint's input (red, gray or rgb) is computed from the colour frames as in
training. A grayscale source (every pixel of the first frame has R = G = B: a gray PNG, a mono
sensor's video) carries no colour, so it can feed only a ``gray`` checkpoint; a red or rgb
checkpoint would see channels unlike any it was trained on, and is refused.

Every check (checkpoint, input readable, intrinsics, channels, size, enough frames) runs before
anything is written; the output carries the format's incomplete marker until its last file is
written, so an interruption never leaves a folder that looks complete.
"""

from __future__ import annotations

import collections
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator

import numpy as np
import torch
import torch.nn.functional as F

from endosim import EndosimError, ParameterError, format as fmt, lens as lenses, resources
from endosim.progress import progress_bar
from endosim.writer import SequenceWriter
from train.config import config_to_dict
from train.data import select_channels
from train.geometry import pose_vec_to_mat
from train.inference import load_checkpoint
from train.methods import BY_NAME as METHODS_BY_NAME
from train.networks import disp_to_depth, normalise_input
from train.options import network_size

__all__ = [
    "check_camera", "Source", "PredictReport", "open_source", "read_intrinsics_file", "resolve_intrinsics", "crop_for",
    "interpolate_poses", "predict",
]

PREVIEW_FILE = "preview.png"
VIDEO_FPS_DEFAULT = 30.0


def check_camera(trained: str, lens: lenses.Lens, where: str, ckpt: str | Path) -> None:
    """Refuse frames of another kind of camera than the checkpoint was trained on (pinhole, or
    wide-angle): its depth is z-depth of a pinhole or range along a lens's rays, and means
    nothing as the other. A checkpoint that does not record its camera and whose training data
    does not tell ("unknown": checkpoints from before wide-angle training) is taken for a pinhole one."""
    trained_wide = trained in lenses.RADIAL_MODELS
    if trained_wide != (not lens.is_pinhole):
        depth = "range along a lens's rays" if trained_wide else "z-depth of a pinhole"
        raise EndosimError(f"{where}: {lens.model} frames, but {ckpt} was trained on {trained} frames, so its depth "
                           f"is {depth}: use a checkpoint trained on this kind of camera")


@dataclass
class Source:
    """An opened input: ``frames()`` yields (H, W, 3) uint8 RGB frames at ``size`` (W, H)."""
    kind: str                        # "video", "images" or "sequence"
    path: Path
    size: tuple[int, int]
    gray: bool                       # the first frame has R = G = B everywhere
    fps: float
    count: int | None                # frames, where known before decoding
    frames: Callable[[], Iterator[np.ndarray]]
    sequence: fmt.Sequence | None = None
    timestamps: np.ndarray | None = None


@dataclass
class PredictReport:
    out: Path
    frames: int          # frames written
    read: int            # frames decoded
    seconds: float
    depth_unit: str
    preview: Path


def _is_gray(rgb: np.ndarray) -> bool:
    return bool((rgb[..., 0] == rgb[..., 1]).all() and (rgb[..., 1] == rgb[..., 2]).all())


def _read_image(path: Path) -> np.ndarray:
    """An 8-bit RGB, RGBA, L or LA image -> (H, W, 3) uint8 RGB (gray replicated)."""
    from PIL import Image
    try:
        with Image.open(path) as im:
            im.load()
            if im.mode not in ("RGB", "RGBA", "L", "LA"):
                raise EndosimError(f"{path}: expected an 8-bit RGB or grayscale image, got mode {im.mode!r}")
            return np.asarray(im.convert("RGB"))
    except EndosimError:
        raise
    except Exception as e:   # noqa: BLE001  (Pillow raises many kinds on damaged files)
        raise EndosimError(f"{path}: unreadable image ({type(e).__name__}: {e})") from None


def open_source(src: str | Path, fps: float | None = None) -> Source:
    """Open SRC (video file, image folder or sequence folder) and read its first frame."""
    src = Path(src)
    if not src.exists():
        raise EndosimError(f"{src}: does not exist")
    if src.is_dir() and (fmt.is_sequence(src) or fmt.is_incomplete(src)):
        seq = fmt.read_sequence(src)
        first = seq.rgb(0)
        return Source("sequence", src, (seq.width, seq.height), _is_gray(first), float(seq.fps), len(seq),
                      lambda: (seq.rgb(i) for i in range(len(seq))), seq, seq.timestamps)
    if src.is_dir():
        from PIL import Image

        from real.frames import list_frames
        files = list_frames(src)
        first = _read_image(files[0])
        size = (first.shape[1], first.shape[0])
        for p in files[1:]:          # sizes first: a mismatch is refused before any output exists
            try:
                with Image.open(p) as im:
                    got = im.size
            except Exception as e:   # noqa: BLE001
                raise EndosimError(f"{p}: unreadable image ({type(e).__name__}: {e})") from None
            if got != size:
                raise EndosimError(f"{p}: size {got[0]}x{got[1]}, but {files[0].name} is {size[0]}x{size[1]}")
        rate = float(fps or VIDEO_FPS_DEFAULT)
        return Source("images", src, size, _is_gray(first), rate, len(files),
                      lambda: (_read_image(p) for p in files))
    import cv2
    cap = cv2.VideoCapture(str(src))
    ok, frame = cap.read() if cap.isOpened() else (False, None)
    if not ok or frame is None:
        cap.release()
        raise EndosimError(f"{src}: unreadable video (OpenCV could not open or decode it)")
    rate = float(fps or cap.get(cv2.CAP_PROP_FPS) or VIDEO_FPS_DEFAULT)
    count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) or None
    cap.release()
    first = cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)

    def frames() -> Iterator[np.ndarray]:
        cap = cv2.VideoCapture(str(src))
        try:
            while True:
                ok, bgr = cap.read()
                if not ok:
                    return
                yield cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        finally:
            cap.release()
    return Source("video", src, (first.shape[1], first.shape[0]), _is_gray(first), rate, count, frames)


def read_intrinsics_file(path: str | Path, size: tuple[int, int]) -> tuple[np.ndarray, lenses.Lens]:
    """(K in OpenCV pixels, lens) from a COLMAP cameras.txt (one PINHOLE or OPENCV_FISHEYE
    camera) or a sequence's meta.json (its "camera" model), for frames of ``size``; the file's
    image size must be ``size``."""
    path = Path(path)
    if path.is_dir():
        path = path / fmt.META_FILE
    if path.suffix.lower() == ".json":
        meta = fmt.read_json_object(path)
        try:
            K = np.asarray(meta["K"], dtype=np.float64)
            file_size = (int(meta["width"]), int(meta["height"]))
        except (KeyError, TypeError, ValueError):
            raise EndosimError(f"{path}: needs K (3x3), width and height (a sequence's meta.json)") from None
        if K.shape != (3, 3):
            raise EndosimError(f"{path}: K must be 3x3, got {meta['K']!r}")
        try:
            lens = lenses.lens_from_camera_meta(meta.get("camera"))
        except lenses.LensError as e:
            raise EndosimError(f"{path}: {e}") from None
    else:
        from real.colmap import read_cameras
        cameras = read_cameras(path)
        if len(cameras) != 1:
            raise EndosimError(f"{path}: holds {len(cameras)} cameras; predict needs exactly one")
        cam = next(iter(cameras.values()))
        K, file_size, lens = cam.K(), cam.size, cam.lens()
    if tuple(file_size) != tuple(size):
        raise EndosimError(f"{path}: intrinsics are for {file_size[0]}x{file_size[1]} images, "
                           f"but the frames are {size[0]}x{size[1]}")
    return K, lens


def resolve_intrinsics(source: Source, K: tuple | None,
                       intrinsics: str | Path | None) -> tuple[np.ndarray, lenses.Lens]:
    """(K, lens) of the source frames: a sequence's own, --K's pinhole, or --intrinsics'; the
    lens must be one the networks train through (a pinhole or a radial wide-angle model)."""
    K_lens, where = _intrinsics_of(source, K, intrinsics)
    lens = K_lens[1]
    if not (lens.is_pinhole or lens.model in lenses.RADIAL_MODELS):
        raise EndosimError(f"{where}: camera model {lens.model} has lens distortion the networks are not trained "
                           "through; undistort the frames first (endosim reference) or give a PINHOLE, "
                           "OPENCV_FISHEYE or (meta.json) OMNIDIRECTIONAL camera (docs/optics.md)")
    return K_lens


def _intrinsics_of(source: Source, K: tuple | None,
                   intrinsics: str | Path | None) -> tuple[tuple[np.ndarray, lenses.Lens], Path]:
    """((K, lens), the file or folder they came from) for :func:`resolve_intrinsics`."""
    if source.kind == "sequence":
        if K is not None or intrinsics is not None:
            raise EndosimError(f"{source.path}: a sequence brings its own K (meta.json); "
                               "leave out --K and --intrinsics")
        return (source.sequence.K, source.sequence.lens), source.path
    if K is not None and intrinsics is not None:
        raise EndosimError("pass --K or --intrinsics, not both")
    if K is not None:
        from real.frames import check_intrinsics
        return (check_intrinsics(K, source.size), lenses.Lens()), source.path
    if intrinsics is not None:
        return read_intrinsics_file(intrinsics, source.size), Path(intrinsics)
    raise EndosimError(f"{source.path}: {'a video' if source.kind == 'video' else 'an image folder'} "
                       "has no intrinsics: pass --K fx,fy,cx,cy or --intrinsics cameras.txt|meta.json")


def crop_for(src_size: tuple[int, int], size: tuple[int, int]) -> tuple[int, int, int, int]:
    """(x0, y0, w, h): the centred crop of a src_size image with the aspect of size (the whole
    image when the aspects agree to within a pixel)."""
    sw, sh = src_size
    W, H = size
    if abs(sw * H - sh * W) < max(W, H):          # aspects equal to within about a pixel
        return 0, 0, sw, sh
    if sw * H > sh * W:                           # source wider: crop columns
        w = int(round(sh * W / H))
        return (sw - w) // 2, 0, w, sh
    h = int(round(sw * H / W))
    return 0, (sh - h) // 2, sw, h


def _prepare(rgb: np.ndarray, crop: tuple[int, int, int, int], size: tuple[int, int]) -> torch.Tensor:
    """(H, W, 3) uint8 -> (3, H', W') float32 in [0, 1]: cropped, resized as train.data.load_image."""
    x0, y0, w, h = crop
    img = torch.from_numpy(np.array(rgb[y0:y0 + h, x0:x0 + w])).permute(2, 0, 1).float() / 255.0
    if (w, h) != tuple(size):
        img = F.interpolate(img[None], size=(size[1], size[0]), mode="bilinear",
                            align_corners=False, antialias=True)[0]
    return img


def interpolate_poses(nodes: dict[int, np.ndarray], frames: list[int]) -> dict[int, np.ndarray]:
    """Poses of ``frames`` (each within the nodes' range) from poses at node frames: between the
    two nodes a < j < b, rotation R_a exp(f log(R_a^T R_b)) (slerp, f = (j - a) / (b - a)) and the
    camera centre linearly; a frame on a node gets the node's pose."""
    from train.geometry import axis_angle_to_matrix, matrix_to_axis_angle
    keys = np.array(sorted(nodes))
    out = {}
    for j in frames:
        if j in nodes:
            out[j] = nodes[j].copy()
            continue
        b = int(np.searchsorted(keys, j))
        Pa, Pb = nodes[int(keys[b - 1])], nodes[int(keys[b])]
        f = (j - keys[b - 1]) / (keys[b] - keys[b - 1])
        w = matrix_to_axis_angle(torch.from_numpy(Pa[:3, :3].T @ Pb[:3, :3])[None])
        T = np.eye(4)
        T[:3, :3] = Pa[:3, :3] @ axis_angle_to_matrix(w * f)[0].numpy()
        T[:3, 3] = (1 - f) * Pa[:3, 3] + f * Pb[:3, 3]
        out[j] = T
    return out


def _depth_unit(method: str) -> str:
    return fmt.DEPTH_UNIT_MM if METHODS_BY_NAME[method].metric_depth else fmt.DEPTH_UNIT_RELATIVE


def _check_arguments(batch: int, every: int, fps: float | None, device: str) -> None:
    """Refuse a bad --batch, --every, --fps or --device before anything is opened."""
    if batch < 1:
        raise ParameterError("batch", f"must be at least 1, got {batch}")
    if every < 1:
        raise ParameterError("every", f"must be at least 1, got {every}")
    if fps is not None and not (np.isfinite(fps) and fps > 0):
        raise ParameterError("fps", f"must be a positive number, got {fps}")
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ParameterError("device", f"{device}: CUDA is not available on this machine")


def _check_channels(source: Source, channels: str, ckpt: str | Path) -> None:
    """Refuse a grayscale source for a checkpoint that reads colour: it would see channels unlike
    any it was trained on."""
    if source.gray and channels != "gray":
        raise EndosimError(f"{source.path}: the frames are grayscale (R = G = B) but {ckpt} was trained on "
                           f"'{channels}' input; a grayscale source can feed only a gray checkpoint")


def _run_size(source: Source, size: tuple[int, int] | None, batch: int, cfg) -> tuple[int, int]:
    """The (W, H) the networks run at: --size, or the frames' own size when it is one the networks
    take and fits in memory at this batch."""
    if size is not None:
        network_size("--size", size)
        return size
    size = source.size
    try:     # the frames' own size: the same rule and memory check as --size (train.options)
        network_size("frames of", size)
    except EndosimError:
        raise EndosimError(f"{source.path}: frames are {size[0]}x{size[1]}, not a size the networks take "
                           f"(divisible by 32, at least 64x64); pass --size WxH (the checkpoint was "
                           f"trained at {cfg.width}x{cfg.height})") from None
    resources.require_memory(batch * size[0] * size[1] * resources.BYTES_PER_PREDICT_PIXEL,
                             f"{source.path}: predict at the frames' size {size[0]}x{size[1]} with --batch {batch}")
    return size


def _check_enough_frames(source: Source, count: int | None, stride: int, what: str) -> None:
    """Refuse fewer than stride + 1 frames: the pose network needs one pair at its training stride."""
    if count is not None and count < stride + 1:
        raise EndosimError(f"{source.path}: {count} {what}; the pose network (training stride {stride}) "
                           f"needs at least {stride + 1}")


def _check_frame(source: Source, j: int, rgb: np.ndarray) -> None:
    """Refuse a decoded frame whose size differs from the first one's."""
    if rgb.shape[:2] != (source.size[1], source.size[0]):
        raise EndosimError(f"{source.path}: frame {j} is {rgb.shape[1]}x{rgb.shape[0]}, "
                           f"frame 0 is {source.size[0]}x{source.size[1]}")


def _output_camera(K_src: np.ndarray, lens_src: lenses.Lens, crop: tuple[int, int, int, int],
                   size: tuple[int, int]) -> tuple[np.ndarray, lenses.Lens]:
    """(K, lens) of the frames as the network sees them: the crop shifts the principal point,
    the resize scales about the pixel centres (endosim.lens.resize_camera)."""
    K_crop = K_src.copy()
    K_crop[0, 2] -= crop[0]
    K_crop[1, 2] -= crop[1]
    return lenses.resize_camera(K_crop, lens_src, crop[2:], size)


class _Networks:
    """The checkpoint's networks over a stream of prepared frames: each kept frame's depth is
    written as its batch fills, and the pose network's motion between consecutive nodes (frames
    0, s, 2s, ...) is collected, also in batches; a window of the last 2s inputs serves the pairs."""

    def __init__(self, model, cfg, depth_scale: float, device: str, writer: SequenceWriter,
                 has_ray: np.ndarray | None, batch: int, every: int):
        self.model, self.cfg, self.depth_scale, self.device = model, cfg, depth_scale, device
        self.writer, self.has_ray, self.batch, self.every = writer, has_ray, batch, every
        self.stride = cfg.stride
        self.kept: list[int] = []
        self.steps: list[np.ndarray] = []             # T_i_{i+s} of consecutive nodes, mm
        self.written = 0
        self.depth_batch: list[tuple[torch.Tensor, np.ndarray]] = []
        self.pose_batch: list[tuple[torch.Tensor, torch.Tensor]] = []
        self.window: collections.deque = collections.deque(maxlen=2 * self.stride)   # (index, network input)

    def net_input(self, x: torch.Tensor) -> torch.Tensor:
        """A prepared (3, H, W) frame as the networks take it: the checkpoint's channels, normalised."""
        return normalise_input(select_channels(x, self.cfg.channels)[None], self.cfg.channels).to(self.device)

    @torch.no_grad()
    def motion(self, pairs) -> list[np.ndarray]:
        """T_a_b in mm for each pair (a, b) of network inputs, in one pose-network batch."""
        a = torch.cat([p[0] for p in pairs])
        b = torch.cat([p[1] for p in pairs])
        T = pose_vec_to_mat(*self.model.pose(a, b), invert=True).double().cpu().numpy()   # T_a_b
        T[:, :3, 3] *= self.depth_scale
        return list(T)

    @torch.no_grad()
    def flush_depth(self) -> None:
        """Run the depth network on the pending kept frames and write them."""
        x = torch.cat([d[0] for d in self.depth_batch])
        disp = self.model.depth(x)[0]
        depth = disp_to_depth(disp, self.cfg.min_depth, self.cfg.max_depth)[1][:, 0].cpu().numpy() * self.depth_scale
        if self.has_ray is not None:
            depth = np.where(self.has_ray, depth, 0.0)
        for (_, rgb8), d in zip(self.depth_batch, depth):
            self.writer.write_frame(self.written, rgb8, d.astype(np.float32))
            self.written += 1
        self.depth_batch.clear()

    def flush_pose(self) -> None:
        """Run the pose network on the pending node pairs."""
        self.steps.extend(self.motion(self.pose_batch))
        self.pose_batch.clear()

    def feed(self, j: int, img: torch.Tensor) -> None:
        """Take frame j (prepared): queue its depth when it is kept, its pair with frame j - s when
        it is a node, and run a batch that is full."""
        s = self.stride
        x = self.net_input(img)
        self.window.append((j, x))
        if j % self.every == 0:
            self.kept.append(j)
            rgb8 = (img.permute(1, 2, 0).numpy() * 255.0).round().clip(0, 255).astype(np.uint8)
            self.depth_batch.append((x, rgb8))
            if len(self.depth_batch) == self.batch:
                self.flush_depth()
        if j % s == 0 and j > 0:
            previous = next(v for i, v in self.window if i == j - s)
            self.pose_batch.append((previous, x))
            if len(self.pose_batch) == self.batch:
                self.flush_pose()

    def flush(self) -> None:
        """Run the batches still pending after the last frame."""
        if self.depth_batch:
            self.flush_depth()
        if self.pose_batch:
            self.flush_pose()

    def poses(self) -> np.ndarray:
        """(N, 4, 4) poses of the kept frames: chained nodes, interpolated between, the network
        over (j - s, j) after the last node."""
        s = self.stride
        nodes = {0: np.eye(4)}
        for m, T in enumerate(self.steps):
            nodes[(m + 1) * s] = nodes[m * s] @ T
        last = max(nodes)
        inside = interpolate_poses(nodes, [j for j in self.kept if j <= last])
        tail = [j for j in self.kept if j > last]
        if tail:
            frames_at = dict(self.window)
            anchors = interpolate_poses(nodes, [j - s for j in tail])
            for j, T in zip(tail, self.motion([(frames_at[j - s], frames_at[j]) for j in tail])):
                inside[j] = anchors[j - s] @ T
        poses = np.stack([inside[j] for j in self.kept])
        # orthonormalise (float64 products of float32 network rotations drift by ~1e-7)
        U, _, Vt = np.linalg.svd(poses[:, :3, :3])
        poses[:, :3, :3] = U @ Vt
        return poses


def _run_networks(nets: _Networks, source: Source, crop: tuple[int, int, int, int],
                  size: tuple[int, int], progress: bool) -> tuple[np.ndarray, int]:
    """(poses of the kept frames, frames decoded): every frame of the source through the
    networks, under a progress bar."""
    bar = progress_bar(source.count or 0, progress, f"predict {source.path.name}", "frame")
    n_read = 0
    try:
        for j, rgb in enumerate(source.frames()):
            _check_frame(source, j, rgb)
            nets.feed(j, _prepare(rgb, crop, size))
            n_read = j + 1
            bar.update(1)
        nets.flush()
        _check_enough_frames(source, n_read, nets.stride, "frames decoded")
        return nets.poses(), n_read
    finally:
        bar.close()


def _pose_method(s: int) -> str:
    """meta.json's account of how the poses were made at training stride s."""
    return (f"pose network at its training stride {s}, chained over frames 0, {s}, {2 * s}, ... "
            "from the identity at frame 0" +
            ("" if s == 1 else "; frames between two chained frames: rotation slerp and camera "
             f"centre linear between them; frames after the last chained frame: the network's "
             f"motion over (j - {s}, j) applied to the interpolated pose of j - {s}"))


def _predicted_by(ckpt: str | Path, cfg, depth_scale: float, source: Source, kept: list[int], every: int,
                  crop: tuple[int, int, int, int], size: tuple[int, int], device: str, unit: str,
                  wide: bool) -> dict:
    """meta.json ``source.predicted_by``: the checkpoint, the input, what was kept and how each
    output was made; a sequence input with poses is named as the reference."""
    predicted_by = {
        "checkpoint": str(Path(ckpt).resolve()), "method": cfg.method, "config": config_to_dict(cfg),
        "depth_scale_mm": depth_scale, "input": str(source.path.resolve()), "input_kind": source.kind,
        "source_frames": kept, "every": every, "source_size": list(source.size),
        "crop": list(crop), "size": list(size), "device": device,
        "rgb": "the input frames as the network saw them: centre crop (x0, y0, w, h) = crop, then "
               "area-resized (antialiased bilinear) to size, 8-bit",
        "depth": ("network depth x depth_scale_mm, mm" if unit == fmt.DEPTH_UNIT_MM else
                  "network depth x depth_scale_mm: self-supervised, so mm only up to one unknown factor "
                  "(depth_unit relative); translations share that factor") +
                 ("; range along each pixel's ray (a wide-angle checkpoint's depth), 0 where the lens has "
                  "no ray" if wide else ""),
        "poses": _pose_method(cfg.stride),
    }
    if source.sequence is not None and source.sequence.has_poses:
        predicted_by["reference"] = str(source.path.resolve())
    return predicted_by


def _light_of(source: Source) -> dict:
    """The light of a sequence input, else a record that it is not known."""
    return (source.sequence.meta.get("light") if source.sequence is not None else None) or {
        "mode": "unknown", "description": "predicted from frames; light not recorded"}


def predict(ckpt: str | Path, src: str | Path, out: str | Path, *, K: tuple | None = None,
            intrinsics: str | Path | None = None, size: tuple[int, int] | None = None,
            device: str = "cpu", batch: int = 8, every: int = 1, fps: float | None = None,
            overwrite: bool = False, progress: bool = True) -> PredictReport:
    """Predict depth and poses for the frames of ``src`` into the sequence folder ``out``."""
    t0 = time.perf_counter()
    _check_arguments(batch, every, fps, device)
    model, cfg, depth_scale = load_checkpoint(ckpt, device)
    source = open_source(src, fps)
    K_src, lens_src = resolve_intrinsics(source, K, intrinsics)
    from train.evaluate import trained_camera
    check_camera(trained_camera(ckpt, cfg), lens_src, str(source.path), ckpt)
    _check_channels(source, cfg.channels, ckpt)
    size = _run_size(source, size, batch, cfg)
    _check_enough_frames(source, source.count, cfg.stride, "frames")
    crop = crop_for(source.size, size)
    K_out, lens_out = _output_camera(K_src, lens_src, crop, size)
    wide = not lens_out.is_pinhole
    # a pixel where the lens has no ray has no depth
    has_ray = np.isfinite(lenses.pixel_ray_grid(K_out, lens_out, size)).all(axis=-1) if wide else None
    out = Path(out)
    fingerprint = {"predict": str(Path(ckpt).resolve()), "input": str(source.path.resolve()),
                   "size": list(size), "every": every}
    with SequenceWriter(out, fingerprint, overwrite=overwrite) as writer:
        nets = _Networks(model, cfg, depth_scale, device, writer, has_ray, batch, every)
        poses, n_read = _run_networks(nets, source, crop, size, progress)
        kept = nets.kept
        times = (source.timestamps[kept] if source.timestamps is not None
                 else np.asarray(kept, dtype=np.float64) / source.fps)
        writer.write_poses(times, poses)
        unit = _depth_unit(cfg.method)
        predicted_by = _predicted_by(ckpt, cfg, depth_scale, source, kept, every, crop, size, device, unit, wide)
        camera = ({"camera": lenses.camera_meta(lens_out, K_out), "depth_kind": fmt.DEPTH_KIND_RANGE}
                  if wide else {})
        meta = fmt.make_meta(frames=len(kept), width=size[0], height=size[1], K=K_out,
                             fps=source.fps / every, light=_light_of(source),
                             source={"predicted_by": predicted_by}, depth_unit=unit, **camera)
        writer.finish(meta)
    from endosim.preview import contact_sheet
    sheet = contact_sheet(out, out / PREVIEW_FILE)
    return PredictReport(out, len(kept), n_read, time.perf_counter() - t0, unit, sheet)
