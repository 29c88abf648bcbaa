"""generate_sequence(cfg, seed, out_dir, frames): anatomy -> trajectory -> render -> format.

The lumen (of the scene's anatomy kind), texture and path are drawn from one numpy Generator
seeded with `seed`, in a fixed order; domain randomisation draws from its own stream (sim/randomize.py),
the optional fluid and bubbles from theirs (FLUID_STREAM), and every frame's
samplers and noise are seeded by (seed, stream, frame) (`frame_seed`, `subframe_seed`), so the
same seed and config give the same lumen, path and images. The folder is written through
endosim.writer.SequenceWriter: locked against a second writer, marked incomplete (the marker
holds the fingerprint) until the last file is written, each file atomic; so an interrupted
render resumes where it stopped and a reader never mistakes a partial sequence for a whole one.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import endosim
from endosim import EndosimError, ParameterError, config, format as fmt, interrupts
from endosim.atomic import atomic_write_bytes
from endosim.channels import write_motion_channels
from endosim.lens import Lens, LensError, camera_meta
from endosim.progress import progress_bar
from endosim.writer import SequenceWriter
from sim import camera, fluid as fluids, randomize, sensor
from sim.lumen import Lumen, make_lumen
from sim.texture import make_albedo
from sim.trajectory import make_trajectory, motion_stats

__all__ = [
    "NOISE_STREAM", "SUBFRAME_STREAM", "RenderReport", "srgb_encode", "frame_seed", "subframe_seed", "fingerprint",
    "fingerprint_of_meta", "Subject", "build_subject", "fluid_parts", "make_renderer", "blur_samples", "render_frame",
    "centre_region", "luminance", "clip_headroom", "meter_exposure", "auto_exposure", "ExposureLoop",
    "read_exposure_progress", "write_exposure_progress", "tone_params", "make_optics", "make_renderers", "light_meta",
    "generate_sequence", "depth_range",
]

CHUNK = 8   # frames rendered before their depth pass and writes (see Renderer.depths)
# Seed streams: SeedSequence([seed, stream, frame]) (frame_seed), [seed, SUBFRAME_STREAM, frame,
# k] (subframe_seed); randomize.py draws its per-sequence values from [seed, RANDOMIZE_STREAM],
# sim/fluid.py's bubbles from [seed, FLUID_STREAM]. A stream's number is part of every value
# drawn from it, so numbers are never reused or moved (a seed's sequence stays byte for byte the
# same); PROBE_STREAM is reserved and nothing draws from it. A new stream takes the next free number.
FRAME_STREAM, PROBE_STREAM, NOISE_STREAM, SUBFRAME_STREAM = 0, 1, 3, 4
FLUID_STREAM = 5


@dataclass(frozen=True)
class RenderReport:
    path: Path
    frames: int
    rendered: int            # frames rendered by this call (the rest existed already)
    seconds: float
    render_seconds: float    # time spent inside mi.render for the RGB images
    variant: str


def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Linear [0, 1] -> 8-bit sRGB (IEC 61966-2-1 transfer curve), rounded, clipped."""
    x = np.clip(linear, 0.0, 1.0)
    encoded = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)
    return np.round(encoded * 255.0).astype(np.uint8)


def frame_seed(seed: int, i: int, stream: int = FRAME_STREAM) -> int:
    """Seed of frame i in one stream (FRAME_STREAM: the frames' sampler, NOISE_STREAM: sensor
    noise); it does not depend on which frames were rendered
    before, so a resumed render gives the same images."""
    return int(np.random.SeedSequence([seed, stream, i]).generate_state(1)[0])


def subframe_seed(seed: int, i: int, k: int) -> int:
    """Sampler seed of sub-frame k of motion-blurred frame i: SeedSequence([seed,
    SUBFRAME_STREAM, i, k]), its own stream whatever the number of sub-frames."""
    return int(np.random.SeedSequence([seed, SUBFRAME_STREAM, i, k]).generate_state(1)[0])


def fingerprint(cfg: config.SceneConfig, seed: int, frames: int, drawn: dict | None = None,
                channels: tuple[str, ...] = ()) -> dict:
    """What must match for an existing folder to be this sequence (or a resumable part of it).
    The randomised values are in it too (`drawn`, from randomize.draw), so a change in how they
    are drawn is caught, not only a change of their ranges; so are the optional `channels`
    (only when there are some: a render without them keeps its fingerprint)."""
    if drawn is None:
        drawn = randomize.draw(cfg, seed, frames)[1]
    fp = {"config": config.to_dict(cfg), "seed": int(seed), "frames": int(frames),
          "format_version": fmt.FORMAT_VERSION if cfg.camera.model == "pinhole" else fmt.LENS_FORMAT_VERSION,
          "randomization": drawn}
    if channels:
        fp["channels"] = list(channels)
    return fp


def fingerprint_of_meta(meta: dict) -> dict:
    """The fingerprint a finished render's meta.json records (so a re-run knows it is done)."""
    src = meta.get("source", {})
    fp = {"config": src.get("config"), "seed": src.get("seed"), "frames": meta.get("frames"),
          "format_version": meta.get("version"), "randomization": src.get("randomization")}
    if fmt.CHANNELS_KEY in meta:
        fp["channels"] = meta[fmt.CHANNELS_KEY]
    return fp


@dataclass(frozen=True)
class Subject:
    """Everything drawn from one seed: the lumen, its albedo, the endoscope path, K."""
    lumen: Lumen
    albedo: np.ndarray
    timestamps: np.ndarray
    poses: np.ndarray
    K: np.ndarray
    motion: dict             # the path's drawn values (speed, start, ...), for meta.json
    lens: Lens = Lens()      # the camera model with K (a pinhole unless [camera] model says)
    fluid: fluids.Fluid | None = None   # the optional pool and bubbles ([fluid])

    @functools.cached_property     # mesh.ply, the depth renderer and meta.json read it: one concatenation
    def surfaces(self) -> fluids.Surfaces:
        """The union mesh of the wall and the fluid's components (mesh.ply, the depth casts)."""
        return fluids.union(self.lumen, self.fluid)


def build_subject(cfg: config.SceneConfig, seed: int, frames: int) -> Subject:
    """Lumen (of the scene's anatomy kind), texture and trajectory, drawn in this fixed order
    from one Generator; the optional fluid (after the texture, before the path, which keeps
    clear of it) from its own stream, so the other draws are the same with it or without."""
    rng = np.random.default_rng(seed)
    lumen = make_lumen(cfg.anatomy, rng)
    # texel size on the wall, so that texture features come out in millimetres
    circumference = 2 * np.pi * float(np.median(lumen.wall_min))
    length = float(lumen.arc[-1] - lumen.arc[0])
    albedo = make_albedo(cfg.texture, rng, (circumference / cfg.texture.height, length / cfg.texture.width))
    fluid = fluids.make_fluid(cfg.fluid, lumen, np.random.default_rng([seed, FLUID_STREAM]), cfg.texture.mucosa_rgb)
    path = make_trajectory(cfg.trajectory, lumen, frames, rng, fluid)
    cam = cfg.camera
    K, lens = camera.model_camera(cam.width, cam.height, cam.fov_deg, cam.model, cam.fov_axis, cam.lens_params)
    return Subject(lumen, albedo, path.timestamps, path.poses, K, path.drawn, lens, fluid)


def fluid_parts(fluid: fluids.Fluid | None) -> tuple:
    """The render.Parts of the pool (a glossy water film of its colour) and the bubbles (a clear
    film: the mucosa's colour, lightened, under a sharper highlight)."""
    from sim import render
    if fluid is None:
        return ()
    looks = {"fluid": (fluid.rgb, fluids.FLUID_SPECULAR, fluids.FLUID_ROUGHNESS),
             "bubbles": (fluid.bubble_rgb, fluids.BUBBLE_SPECULAR, fluids.BUBBLE_ROUGHNESS)}
    return tuple(render.Part(name, v, f, *looks[name], ior=fluids.WATER_IOR) for name, v, f in fluid.parts())


def make_renderer(cfg: config.SceneConfig, subject: Subject, K: np.ndarray | None = None,
                  size: tuple[int, int] | None = None):
    """The subject's renderer, for its own K and the camera size unless K and size (W, H) say
    otherwise (the wide pinhole of a lens, sim/sensor.py)."""
    from sim import render
    st, cam = subject.lumen, cfg.camera
    w, h = size or (cam.width, cam.height)
    return render.Renderer(render.MeshData(st.vertices, st.faces, st.uv), subject.albedo,
                           subject.K if K is None else K, w, h, cfg.light, cfg.render,
                           lens=subject.lens if K is None else None, parts=fluid_parts(subject.fluid))


def blur_samples(spp: int, drawn: dict, frames: int, sampler: str = "independent") -> tuple[int, int]:
    """(sub-frames, spp of each) that render_frame takes per frame: (1, spp) without motion
    blur, else the spp split among the sub-frames (so a frame costs about one render), rounded
    up to a count the sampler takes (config.sampler_count)."""
    if not drawn.get("motion_blur", 0.0) or frames < 2:
        return 1, spp
    subframes = drawn["blur_subframes"]
    return subframes, config.sampler_count(sampler, max(1, round(spp / subframes)))


def render_frame(renderer, poses: np.ndarray, i: int, seed: int, drawn: dict) -> np.ndarray:
    """Linear RGB of frame i. With motion blur: the mean of sub-frame renders along the path
    around the frame's pose (sensor.subframe_poses), the spp split among them (blur_samples)."""
    subframes, spp = blur_samples(renderer.spp, drawn, len(poses), renderer.sampler)
    if subframes == 1:
        renderer.set_pose(poses[i])
        return renderer.rgb(seed=frame_seed(seed, i, FRAME_STREAM))
    total = None
    for k, pose in enumerate(sensor.subframe_poses(poses, i, drawn["motion_blur"], subframes)):
        renderer.set_pose(pose)
        img = renderer.rgb(seed=subframe_seed(seed, i, k), spp=spp)
        total = img if total is None else total + img
    return total / np.float32(subframes)


CENTRE_FRACTION = 0.5     # the metered centre: a disc of this x half the shorter side


@functools.lru_cache(maxsize=8)    # one size per sequence
def centre_region(width: int, height: int) -> np.ndarray:
    """(H, W) bool: the disc of radius CENTRE_FRACTION x half the shorter side at the image
    centre, where a scope's auto-exposure meters."""
    du = np.arange(width) - (width - 1) / 2
    dv = np.arange(height) - (height - 1) / 2
    r = CENTRE_FRACTION * min(width, height) / 2
    disc = du[None, :] ** 2 + dv[:, None] ** 2 <= r * r
    disc.flags.writeable = False     # shared by the cache
    return disc


def luminance(linear: np.ndarray) -> np.ndarray:
    """Rec. 709 / sRGB relative luminance of linear RGB (..., 3)."""
    return linear @ np.array([0.2126, 0.7152, 0.0722], dtype=linear.dtype)


CLIP_PERCENTILE = 99.5    # the red-clip guard: at most (100 - this) % of the pixels reach 255


def clip_headroom(knee: float, gamma: float) -> float:
    """The largest linear signal whose tone-mapped value still encodes below 255 (as 254): the
    inverse of sensor.tone_curve at sRGB 254 / 255 (IEC 61966-2-1's decoding). 254/255
    decoded is 0.991; a shoulder at 0.6 raises it to about 2.4 (before the gamma)."""
    y = ((254 / 255 + 0.055) / 1.055) ** 2.4
    if knee < 1 and y > knee:
        y = knee - (1 - knee) * np.log(1 - (y - knee) / (1 - knee))
    return float(y ** (1 / gamma))


def meter_exposure(linear: np.ndarray, cfg: config.SceneConfig) -> float:
    """A frame's exposure, as a scope's auto-exposure sets it, from the frame's own linear
    render (exposure 1):

    - keyed on the centre: the exposure_percentile of the linear luminance over the centre disc
      (centre_region) maps to exposure_level;
    - guarded against clipping: lowered, where needed, until the CLIP_PERCENTILE of the
      brightest channel (the mucosa's red) stays below 255 through the tone curve
      (clip_headroom); luminance alone would clip the red channel of a near wall off-centre,
      which the shoulder only softens.

    A function of the frame alone: the target the auto-exposure loop (auto_exposure) steers
    towards. Flat lighting shows the albedo itself (always < 1): exposure 1."""
    if cfg.light.mode == "flat":
        return 1.0
    h, w = linear.shape[:2]
    centre = np.percentile(luminance(linear[centre_region(w, h)]), cfg.render.exposure_percentile)
    # the brightest channel per pixel; channel by channel: the same values as max(axis=2), which
    # reduces the short last axis ~10x slower (2.6 ms of every frame's 3.5 ms of metering)
    brightest = np.percentile(np.maximum(np.maximum(linear[..., 0], linear[..., 1]), linear[..., 2]),
                              CLIP_PERCENTILE)
    keyed = cfg.render.exposure_level / max(float(centre), 1e-6)
    limit = clip_headroom(*tone_params(cfg)) / max(float(brightest), 1e-6)
    return float(min(keyed, limit))


def auto_exposure(metered: list[float], fps: float, time_constant: float) -> list[float]:
    """The exposures applied to frames 0..n-1 from their metered targets (meter_exposure), as a
    scope's auto-exposure loop sets them: a first-order causal filter in log space,

        log e_k = log e_{k-1} + a (log m_k - log e_{k-1}),  a = 1 - exp(-dt / time_constant),

    dt = 1 / fps, e_0 = m_0. Frame k's exposure depends on frames 0..k alone, so it does not
    change with how many frames come after it. time_constant 0: e_k = m_k, each frame on itself.
    Exponential smoothing in log space moves by the same fraction of a brightness *ratio*
    per frame, whichever way the scene changes."""
    loop = ExposureLoop(fps, time_constant)
    loop.extend(metered)
    return loop.applied


class ExposureLoop:
    """auto_exposure one frame at a time (a render's chunks arrive in frame order): `applied`
    holds the exposures of the frames pushed so far, the same numbers auto_exposure gives."""

    def __init__(self, fps: float, time_constant: float):
        self.a = 1.0 if time_constant == 0 else 1.0 - math.exp(-1.0 / (fps * time_constant))
        self.smoothing = time_constant != 0
        self.log_e = 0.0
        self.applied: list[float] = []

    def push(self, m: float) -> None:
        if not self.smoothing or not self.applied:     # e_k = m_k exactly, not exp(log m_k)
            self.log_e = math.log(m) if self.smoothing else 0.0
            self.applied.append(float(m))
            return
        self.log_e += self.a * (math.log(m) - self.log_e)
        self.applied.append(math.exp(self.log_e))

    def extend(self, metered) -> None:
        for m in metered:
            self.push(m)


def read_exposure_progress(out: Path) -> dict[int, float]:
    """The metered exposures (meter_exposure, before auto_exposure's smoothing) of the frames
    an interrupted render wrote (format.EXPOSURES_PROGRESS_FILE). The smoothed exposure of a
    frame needs the metering of every frame before it, so the record keeps the metered ones;
    with time constant 0 they are the applied ones, so a record of applied exposures (same
    fingerprint) resumes right."""
    path = out / fmt.EXPOSURES_PROGRESS_FILE
    if not path.is_file():
        return {}
    try:
        return {int(k): float(v) for k, v in json.loads(path.read_text()).items()}
    except (ValueError, AttributeError, OSError):
        return {}        # unreadable: the frames it lacks are metered again (below)


def write_exposure_progress(out: Path, metered: dict[int, float]) -> None:
    atomic_write_bytes(out / fmt.EXPOSURES_PROGRESS_FILE,
                       json.dumps({str(k): v for k, v in sorted(metered.items())}).encode())


def tone_params(cfg: config.SceneConfig) -> tuple[float, float]:
    """(knee, gamma) of the sequence's tone curve: the scene's, or (1, 1) (none) under flat
    light, whose frames are the albedo itself."""
    return (1.0, 1.0) if cfg.light.mode == "flat" else (cfg.render.tone_knee, cfg.render.tone_gamma)


def make_optics(cfg_drawn: config.SceneConfig, drawn: dict) -> sensor.Optics | None:
    """The drawn lens around the (drawn) camera, or None without one. A lens that folds over
    inside the sensor is an EndosimError here."""
    if "lens" not in drawn:
        return None
    cam = cfg_drawn.camera
    if cam.model != "pinhole":
        raise EndosimError(f"randomize.lens_* distorts a pinhole render into a raw sensor; camera.model "
                           f"{cam.model!r} renders its own lens: leave the lens_* ranges empty")
    return sensor.make_optics(camera.intrinsics(cam.width, cam.height, cam.fov_deg),
                              (cam.width, cam.height), Lens.from_dict(drawn["lens"]))


def make_renderers(cfg_drawn: config.SceneConfig, subject: Subject, optics: sensor.Optics | None):
    """(RGB renderer, depth renderer, K of the depth and of meta.json). Without a lens one
    renderer does both at the subject's K; with one, the RGB is rendered wide (optics.K_render)
    and goes through the lens (sensor.py), and depth is cast for the output pinhole by a
    second, depth-only scene of the same mesh."""
    if optics is None:
        renderer = make_renderer(cfg_drawn, subject)
        return renderer, renderer, subject.K
    from sim import render
    if not np.array_equal(optics.K_raw, subject.K):
        raise EndosimError(f"the lens was made for K_raw {optics.K_raw.tolist()}, but the subject's "
                           f"camera is {subject.K.tolist()}")
    cam = cfg_drawn.camera
    renderer = make_renderer(cfg_drawn, subject, optics.K_render, optics.size_render)
    mesh = subject.surfaces
    depth_renderer = render.Renderer.depth_only(mesh.vertices, mesh.faces, optics.K_out, cam.width, cam.height)
    return renderer, depth_renderer, optics.K_out


def light_meta(cfg_drawn: config.SceneConfig, drawn: dict, frames: int) -> dict:
    """meta.json's "light": the (drawn) light and the samples per pixel actually taken (with
    motion blur: blur_subframes renders of spp_per_subframe each). The exposure is per frame,
    in meta.json's "exposures"."""
    lt = cfg_drawn.light
    subframes, spp = blur_samples(cfg_drawn.render.spp, drawn, frames, cfg_drawn.render.sampler)
    light = {"mode": lt.mode, "spp": subframes * spp}
    if subframes > 1:
        light.update(blur_subframes=subframes, spp_per_subframe=spp)
    if lt.mode == "spot":
        light.update(position="camera centre", direction="optical axis (+z)",
                     intensity=lt.intensity, cutoff_deg=lt.cutoff_deg,
                     beam_width_deg=lt.beam_width_deg)
    else:
        light.update(description="the wall emits its own albedo; nothing else lights it")
    return light


def generate_sequence(cfg: config.SceneConfig, seed: int, out_dir: str | Path, frames: int,
                      overwrite: bool = False, progress: bool = True,
                      channels: tuple[str, ...] = ()) -> RenderReport:
    """Render one sequence in format v1 into out_dir (resuming a partial one). Ctrl-C raises
    KeyboardInterrupt between frames, never inside mitsuba (endosim/interrupts.py).
    ``channels``: optional ground truth to write too (format.CHANNELS: normals, flow, occlusion)."""
    with interrupts.deferred():
        return _generate_sequence(cfg, seed, out_dir, frames, overwrite, progress, channels)


def _generate_sequence(cfg: config.SceneConfig, seed: int, out_dir: str | Path, frames: int,
                       overwrite: bool, progress: bool, channels: tuple[str, ...] = ()) -> RenderReport:
    from sim import render  # mitsuba is imported here, not when the package is
    start = time.perf_counter()
    if frames < 1:
        raise ParameterError("frames", f"must be at least 1, got {frames}")
    out = Path(out_dir)
    cfg_drawn, drawn = randomize.draw(cfg, seed, frames)   # cfg itself when nothing is randomised
    optics = make_optics(cfg_drawn, drawn)   # before the folder is touched: a bad lens is refused here
    cam = cfg_drawn.camera
    try:     # ditto; a drawn fov_deg beyond the lens's fold is the scene's value (naming_scene names the file)
        camera.model_camera(cam.width, cam.height, cam.fov_deg, cam.model, cam.fov_axis, cam.lens_params)
    except LensError as e:
        raise config.SceneValueError(str(e)) from None
    unknown = sorted(set(channels) - set(fmt.CHANNELS))
    if unknown:
        raise ParameterError("channels", f": unknown channel {unknown[0]!r} (choose from {', '.join(fmt.CHANNELS)})")
    channels = tuple(c for c in fmt.CHANNELS if c in channels)   # one order, so one fingerprint
    wanted = fingerprint(cfg, seed, frames, drawn, channels)
    # the subject before the folder is touched: a pool the lumen cannot hold or a margin it
    # cannot keep (SceneValueError) is refused with nothing written, nothing replaced
    subject = build_subject(cfg_drawn, seed, frames)
    with SequenceWriter(out, wanted, overwrite=overwrite, resume=True,
                        meta_fingerprint=fingerprint_of_meta) as writer:
        if writer.complete:
            return RenderReport(out, frames, 0, time.perf_counter() - start, 0.0, render.variant())
        rendered, render_seconds = _render_frames(writer, cfg, cfg_drawn, drawn, optics, seed, frames,
                                                  progress, channels, subject)
    return RenderReport(out, frames, rendered, time.perf_counter() - start, render_seconds,
                        render.variant())


def _render_frames(writer: SequenceWriter, cfg: config.SceneConfig, cfg_drawn: config.SceneConfig,
                   drawn: dict, optics: sensor.Optics | None, seed: int, frames: int,
                   progress: bool, channels: tuple[str, ...], subject: Subject) -> tuple[int, float]:
    """Mesh, poses, the frames not yet written, meta.json of the subject: (frames rendered,
    seconds inside mi.render)."""
    from sim import render
    out, cam = writer.out, cfg_drawn.camera
    poses = subject.poses
    mesh = subject.surfaces
    if not writer.has_mesh:
        writer.write_mesh(mesh.vertices, mesh.faces, mesh.uv)
    writer.write_poses(subject.timestamps, poses)

    interrupts.boundary()
    renderer, depth_renderer, K = make_renderers(cfg_drawn, subject, optics)
    tone = tone_params(cfg_drawn)
    chain = sensor.Sensor.from_drawn(drawn, 1.0, optics, tone)   # exposure: per frame, below
    mask = fmt.mask_meta(cam.mask, cam.width, cam.height)
    outside = None if mask is None else ~fmt.image_mask({"width": cam.width, "height": cam.height, fmt.MASK_KEY: mask})
    normals = fmt.NORMALS in channels
    todo = [i for i in range(frames) if not writer.has_frame(i, normals=normals)]
    # Metered exposures of the frames already on disk (a resumed render): the loop's state at a
    # frame needs them all. Recorded as they were written; one the record lacks (killed between
    # the two) is metered on a re-render.
    recorded = read_exposure_progress(out)
    metered = {i: recorded[i] if i in recorded else
               meter_exposure(render_frame(renderer, poses, i, seed, drawn), cfg_drawn)
               for i in range(frames) if i not in todo}
    loop = ExposureLoop(cfg.trajectory.fps, cfg_drawn.render.exposure_time_constant)
    bar = progress_bar(len(todo), progress, f"render {out.name}", "frame")

    def write(chunk, images, cast):
        depths, faces = cast if normals else (cast, [None] * len(chunk))
        for i, linear in zip(chunk, images):
            metered[i] = meter_exposure(linear, cfg_drawn)
        write_exposure_progress(out, metered)     # before the frames: a frame on disk has its metering
        # chunks go in frame order, so every frame up to this chunk's last one is metered
        loop.extend(metered[j] for j in range(len(loop.applied), int(chunk[-1]) + 1))
        exposures = loop.applied
        for i, linear, depth, face in zip(chunk, images, depths, faces):   # stops at the first failure
            frame_chain = dataclasses.replace(chain, exposure=exposures[i])
            rgb = srgb_encode(frame_chain.apply(linear, i, frame_seed(seed, i, NOISE_STREAM)))
            if outside is not None:      # the lens mask: black, no depth (docs/design.md, meta.json "mask")
                rgb[outside], depth[outside] = 0, 0.0
                if face is not None:
                    face[outside] = 0.0
            writer.write_frame(i, rgb, depth, face)
        return len(chunk)

    render_seconds = _render_chunks(todo, renderer, depth_renderer, subject, seed, drawn, normals, write, bar)
    bar.close()

    if channels:   # flow and occlusion need the next frame's depth: after every frame is on disk
        write_motion_channels(writer, channels, poses, K, subject.lens,
                              depth_renderer.depth_kind, cam.width, cam.height, interrupts.boundary)
    source = _source_meta(writer, seed, drawn, optics, subject, render)
    extra = _extra_meta(subject, K, depth_renderer.depth_kind, channels, tone, mask)
    # the record goes before meta.json: killed in between, a resume meters those frames again
    loop.extend(metered[j] for j in range(len(loop.applied), frames))   # frames after the last one rendered
    (out / fmt.EXPOSURES_PROGRESS_FILE).unlink(missing_ok=True)
    writer.finish(fmt.make_meta(frames=frames, width=cam.width, height=cam.height, K=K.tolist(),
                                fps=cfg.trajectory.fps, light=light_meta(cfg_drawn, drawn, frames),
                                **{fmt.EXPOSURES_KEY: loop.applied},
                                source=source, **{fmt.DEPTH_RANGE_KEY: depth_range(subject.lumen.vertices)},
                                **extra))
    return len(todo), render_seconds


def _render_chunks(todo: list[int], renderer, depth_renderer, subject: Subject, seed: int, drawn: dict,
                   normals: bool, write, bar) -> float:
    """Render the frames ``todo`` and hand them to ``write`` (chunk, images, depth cast) in
    chunks of CHUNK: the RGB images of a chunk, then their depth in one ray cast; a second
    thread writes the chunk's files while the next chunk renders. Returns the seconds inside
    mi.render."""
    poses = subject.poses
    render_seconds = 0.0
    with ThreadPoolExecutor(1) as pool:
        pending = None
        for chunk in np.array_split(todo, max(1, -(-len(todo) // CHUNK))):
            images = []
            for i in chunk:
                t0 = time.perf_counter()
                images.append(render_frame(renderer, poses, i, seed, drawn))
                render_seconds += time.perf_counter() - t0
                interrupts.stage("frame")
                interrupts.boundary()
            if pending:
                bar.update(pending.result())      # re-raises a failed write here
            pending = pool.submit(write, chunk, images, depth_renderer.depths(poses[chunk], normals=normals))
        if pending:
            bar.update(pending.result())
    return render_seconds


def _source_meta(writer: SequenceWriter, seed: int, drawn: dict, optics: sensor.Optics | None,
                 subject: Subject, render) -> dict:
    """meta.json's "source" of a render: generator, seed, config, versions, the drawn motion
    and randomisation, and the raw camera behind a drawn lens."""
    source = {"generator": f"endosim {endosim.__version__}", "seed": int(seed),
              "config": writer.fingerprint["config"], "versions": _versions(render),
              "motion": {"drawn": subject.motion, **motion_stats(subject.poses)}, "randomization": drawn}
    if optics is not None:
        source["raw_camera"] = optics.to_dict()
    return source


def _extra_meta(subject: Subject, K: np.ndarray, depth_kind: str, channels: tuple[str, ...],
                tone: tuple[float, float], mask: dict | None) -> dict:
    """meta.json's optional keys of a render: a wide-angle lens's camera and depth kind, the
    channels written, the tone curve, the lens mask and the fluid's surfaces, where they apply."""
    extra = {} if subject.lens.is_pinhole else {"camera": camera_meta(subject.lens, K), "depth_kind": depth_kind}
    if channels:
        extra[fmt.CHANNELS_KEY] = list(channels)
    if tone != (1.0, 1.0):
        extra[fmt.TONE_KEY] = fmt.tone_meta(*tone)
    if mask is not None:
        extra[fmt.MASK_KEY] = mask
    if subject.fluid is not None:
        f = subject.fluid
        extra[fmt.SURFACES_KEY] = fmt.surfaces_meta(
            subject.surfaces.ranges, plane=(f.up, f.height, f.level_mm) if f.level_mm > 0 else None,
            spheres=np.column_stack([f.centres, f.radii]) if len(f.radii) else None)
    return extra


def depth_range(vertices: np.ndarray) -> list[float]:
    """meta.json's depth_range_mm: a camera inside the lumen sees no surface farther than the
    diagonal of the mesh's bounding box (rounded up to whole mm)."""
    diagonal = float(np.linalg.norm(vertices.max(axis=0) - vertices.min(axis=0)))
    return [0.0, float(np.ceil(diagonal))]


def _versions(render) -> dict:
    import platform
    from importlib.metadata import version  # not `import trimesh`: ~0.4 s for its version string
    return {"endosim": endosim.__version__, "python": platform.python_version(),
            "numpy": np.__version__, "trimesh": version("trimesh"), **render.versions()}

