"""Scene configuration: the schema of a scene file and how presets combine.

A scene's `[anatomy] kind` ("stomach" when not given) chooses its anatomy: the schema of the
[anatomy] table and the root preset (endosim/anatomy_kinds.py). A root preset (scenes/stomach.toml,
scenes/colon.toml) names every key; any other scene file is applied on top of its kind's root
preset (or on top of the preset it names with `base = "..."`) and only says what it changes.
Unknown keys are an error that lists the valid ones, so a typo never passes silently. The
generic TOML -> dataclass machinery is endosim/tomlconfig.py.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from endosim import resources, tomlconfig
from endosim.anatomy_kinds import DEFAULT_KIND, KINDS, MAX_LENGTH_MM
from endosim.tomlconfig import ConfigError

__all__ = [
    "ConfigError", "SceneConfig", "load", "from_dict", "to_dict", "replace", "override", "check", "preset_names",
    "scene_path", "ROOT_PRESET", "SECTIONS", "SCENES_DIR", "SceneValueError", "naming_scene", "TextureConfig",
    "TrajectoryConfig", "CameraConfig", "LightConfig", "RenderConfig", "RandomizeConfig", "FluidConfig",
    "FLUID_DEFAULTS", "SAMPLERS", "sampler_takes", "sampler_count", "memory_estimate",
]

SCENES_DIR = Path(__file__).resolve().parent.parent / "scenes"
ROOT_PRESET = KINDS[DEFAULT_KIND].preset    # the default scene


class SceneValueError(ConfigError):
    """A scene value that only the renderer finds wrong (a lens that folds over, a margin the
    lumen cannot keep); `naming_scene` puts the scene file in front of its message."""


@contextlib.contextmanager
def naming_scene(scene: str | Path):
    """Re-raise a SceneValueError from the block with the scene file (or preset) named first."""
    try:
        yield
    except SceneValueError as e:
        raise SceneValueError(f"{scene_path(scene)}: {e}") from None


@dataclass(frozen=True)
class TextureConfig:
    width: int
    height: int
    mucosa_rgb: tuple[float, float, float]
    mottle: float
    vessels: float
    feature_scale: float
    vessel_width_mm: float                      # width of the larger vessels (the others: half)
    scatter_mm: tuple[float, float, float]      # subsurface blur per channel (0 0 0: none)


@dataclass(frozen=True)
class TrajectoryConfig:
    fps: float
    span: tuple[float, float]
    speed_mm_s: tuple[float, float]
    stroke_s: tuple[float, float]
    pause: float
    look_deg: float
    roll_deg: float
    glance_s: tuple[float, float]
    burst: float
    burst_deg: float
    offset: float
    wall_margin_mm: float


@dataclass(frozen=True)
class CameraConfig:
    """The camera: its size, field of view and model (docs/optics.md). ``fov_deg`` spans the
    image width (``fov_axis = "x"``) or its diagonal (``"diagonal"``), edge to edge.
    ``model``: "pinhole"; "opencv_fisheye" (``lens_params`` = k1 k2 k3 k4, COLMAP's
    OPENCV_FISHEYE); "omnidirectional" (``lens_params`` = c2 c3 c4, Scaramuzza's polynomial
    ``f(rho) = a0 (1 + c2 (rho/a0)^2 + c3 (rho/a0)^3 + c4 (rho/a0)^4)``, so the shape does not
    depend on the image size; a0 follows from the field of view). ``mask``: the scope's lens
    mask, "none", "round" or "octagon" (endosim.format.mask_meta): outside it the frames are
    black and the depth 0."""
    width: int
    height: int
    fov_deg: float
    model: str = "pinhole"
    fov_axis: str = "x"
    lens_params: tuple[float, ...] = ()
    mask: str = "none"


@dataclass(frozen=True)
class LightConfig:
    mode: str
    intensity: float
    cutoff_deg: float
    beam_width_deg: float


@dataclass(frozen=True)
class RenderConfig:
    """``sampler``: Mitsuba's pixel sampler (SAMPLERS); with the delta spotlight only the
    sub-pixel positions are random, so a stratified one converges much faster
    (docs/benchmarks.md). ``exposure_time_constant``: seconds of the auto-exposure's smoothing
    of the metered exposure (sim/generate.py auto_exposure); 0 meters every frame on itself."""
    spp: int
    specular: float
    roughness: float
    exposure_percentile: float
    exposure_level: float
    tone_knee: float
    tone_gamma: float
    sampler: str = "independent"
    exposure_time_constant: float = 0.0


@dataclass(frozen=True)
class RandomizeConfig:
    """Domain-randomisation ranges (sim/randomize.py). Each range is [lo, hi], drawn uniformly
    once per sequence from its seed, or [] for off (keep the scene's own value, no effect)."""
    mucosa_rgb: tuple[tuple[float, float, float], ...]   # [] or [[lo r, g, b], [hi r, g, b]]
    feature_scale: tuple[float, ...]
    specular: tuple[float, ...]
    roughness: tuple[float, ...]
    exposure_level: tuple[float, ...]
    cutoff_deg: tuple[float, ...]
    beam_width_deg: tuple[float, ...]
    fov_deg: tuple[float, ...]
    vignetting: tuple[float, ...]
    shot_noise: tuple[float, ...]
    read_noise: tuple[float, ...]
    motion_blur: tuple[float, ...]
    blur_subframes: int
    gain: tuple[float, ...]
    gain_step: float
    lens_k1: tuple[float, ...]
    lens_k2: tuple[float, ...]
    lens_p1: tuple[float, ...]
    lens_p2: tuple[float, ...]


@dataclass(frozen=True)
class FluidConfig:
    """Optional fluid pool and bubbles (sim/fluid.py, docs/scenes.md "Fluid and bubbles"), off
    by default. ``level_mm``: depth of the pool at the lumen's lowest point along ``gravity``
    (a world direction, any length but 0); 0 = no pool. ``rgb``: the fluid's linear colour
    (its diffuse base under the spot, its emission under flat light). ``bubbles``: how many
    spherical bubbles sit on the wall, radii drawn uniformly in ``bubble_radius_mm``."""
    level_mm: float = 0.0
    gravity: tuple[float, float, float] = (0.0, -1.0, 0.0)
    rgb: tuple[float, float, float] = (0.40, 0.36, 0.10)
    bubbles: int = 0
    bubble_radius_mm: tuple[float, float] = (0.8, 2.5)

    @property
    def enabled(self) -> bool:
        return self.level_mm > 0 or self.bubbles > 0


@dataclass(frozen=True)
class SceneConfig:
    name: str
    anatomy: Any        # an instance of its kind's schema (endosim.anatomy_kinds.KINDS)
    texture: TextureConfig
    trajectory: TrajectoryConfig
    camera: CameraConfig
    light: LightConfig
    render: RenderConfig
    randomize: RandomizeConfig
    fluid: FluidConfig = FluidConfig()


_SECTION_TYPES = {   # the schema of every section but [anatomy], whose schema depends on its kind
    "texture": TextureConfig,
    "trajectory": TrajectoryConfig,
    "camera": CameraConfig,
    "light": LightConfig,
    "render": RenderConfig,
    "randomize": RandomizeConfig,
    "fluid": FluidConfig,
}
SECTIONS = ("anatomy", *_SECTION_TYPES)
LIGHT_MODES = ("spot", "flat")
# Camera models and how many lens_params each takes.
CAMERA_MODELS = {"pinhole": 0, "opencv_fisheye": 4, "omnidirectional": 3}
FOV_AXES = ("x", "diagonal")
# [camera] keys a scene or a recorded config dict (meta.json's source.config) may leave out;
# to_dict leaves them out at these values, so a pinhole's dict (fingerprint, meta.json) has none.
CAMERA_DEFAULTS = {"model": "pinhole", "fov_axis": "x", "lens_params": [], "mask": "none"}
MASKS = ("none", "round", "octagon")
# Likewise [render] sampler ("independent") and exposure_time_constant (0: each frame exposed on
# its own metering): the values a recorded config without the keys was rendered with.
RENDER_DEFAULTS = {"sampler": "independent", "exposure_time_constant": 0.0}
# [fluid] is optional as a whole (a scene or a recorded config dict may leave it out);
# to_dict leaves the section out while it is all at these values (no fluid, no bubbles), so the
# fingerprint and meta.json of every scene without fluid are unchanged.
FLUID_DEFAULTS = {k: tomlconfig.plain(v) for k, v in dataclasses.asdict(FluidConfig()).items()}


def _is_power_of_four(n: int) -> bool:
    return n >= 4 and n & (n - 1) == 0 and (n.bit_length() - 1) % 2 == 0


def _is_prime(n: int) -> bool:
    return n >= 2 and all(n % k for k in range(2, math.isqrt(n) + 1))


def _multijitter_count(n: int) -> int:
    # Mitsuba 3's MultijitterSampler.set_sample_count: a floor(sqrt(n)) x ceil(n / that) grid
    x = max(1, math.isqrt(n))
    return x * -(-n // x)


# Mitsuba 3 samplers and the sample counts each takes as given (it rounds any other count up,
# with only a log warning): a scene must name one it takes, so meta.json's spp is what was taken.
SAMPLERS = {
    "independent": (lambda n: n >= 1, "any count"),
    "stratified": (lambda n: math.isqrt(n) ** 2 == n, "a square (1, 4, 9, 16, ...)"),
    "multijitter": (lambda n: _multijitter_count(n) == n,
                    "a multiple of floor(sqrt(spp)) (1, 2, 3, 4, 6, 8, 9, 12, 16, ...)"),
    "ldsampler": (lambda n: _is_power_of_four(n), "a power of four (4, 16, 64, ...)"),
    "orthogonal": (lambda n: _is_prime(math.isqrt(n)) and math.isqrt(n) ** 2 == n,
                   "the square of a prime (4, 9, 25, 49, ...)"),
}


def sampler_takes(sampler: str, spp: int) -> bool:
    """Whether Mitsuba's ``sampler`` renders exactly ``spp`` samples per pixel."""
    return SAMPLERS[sampler][0](int(spp))


def _count_below(sampler: str, spp: int) -> str:
    below = [n for n in range(int(spp) - 1, 0, -1) if sampler_takes(sampler, n)][:1]
    return f"; the nearest below is {below[0]}" if below else ""


def sampler_count(sampler: str, spp: int) -> int:
    """The smallest count >= spp that ``sampler`` takes (what it would round spp up to)."""
    n = max(1, int(spp))
    while not sampler_takes(sampler, n):
        n += 1
    return n


def preset_names() -> list[str]:
    return sorted(p.stem for p in SCENES_DIR.glob("*.toml"))


def scene_path(scene: str | Path) -> Path:
    """A preset name ('stomach') or a path to a .toml file -> the file's path."""
    p = Path(scene)
    if p.suffix == ".toml":
        if not p.is_file():
            raise ConfigError(f"{p}: scene file not found")
        return p
    preset = SCENES_DIR / f"{scene}.toml"
    if not preset.is_file():
        raise ConfigError(f"unknown scene '{scene}': presets are {', '.join(preset_names())}, "
                          "or give a path to a .toml file")
    return preset


def _kind_of(data: dict, source: str) -> str:
    """The anatomy kind a (merged or single) scene table names, checked."""
    anatomy = data.get("anatomy", {})
    kind = anatomy.get("kind", DEFAULT_KIND) if isinstance(anatomy, dict) else DEFAULT_KIND
    if not isinstance(kind, str) or kind not in KINDS:
        raise ConfigError(f"{source}: unknown anatomy.kind {kind!r}; valid kinds: {', '.join(KINDS)}")
    return kind


def _default_base(path: Path, data: dict) -> Path | None:
    """A file without `base` goes on top of its kind's root preset; a root preset is complete."""
    root = scene_path(KINDS[_kind_of(data, str(path))].preset)
    return None if path.resolve() == root.resolve() else root


def _combine(path: Path, base: dict, data: dict) -> dict:
    anatomy = data.get("anatomy")
    own, below = anatomy.get("kind") if isinstance(anatomy, dict) else None, _kind_of(base, str(path))
    if own is not None and _kind_of(data, str(path)) != below:
        raise ConfigError(f"{path}: anatomy.kind = '{own}' but its base is a {below} scene; "
                          f"leave 'base' out to start from the {own} preset")
    return tomlconfig.merge(base, data)


def from_dict(data: dict, source: str = "<config>", name: str | None = None,
              memory: bool = True) -> SceneConfig:
    """Build a SceneConfig from nested dicts; unknown or missing keys are a ConfigError.
    ``memory``: also check the memory estimate (False when command-line sizes replace the
    scene's next, so that the refusal quotes the sizes the job would run at)."""
    data = dict(data)
    name = data.pop("name", name or "custom")
    unknown = set(data) - set(SECTIONS)
    if unknown:
        raise ConfigError(f"{source}: unknown section(s) {sorted(unknown)}; "
                          f"valid sections: {', '.join(SECTIONS)}")
    anatomy = data.get("anatomy", {})
    if not isinstance(anatomy, dict):
        raise ConfigError(f"{source}: [anatomy] must be a table of keys, got {anatomy!r}")
    kind = _kind_of(data, source)
    sections = {"anatomy": tomlconfig.build(KINDS[kind].schema,
                                            {k: v for k, v in anatomy.items() if k != "kind"},
                                            source, "anatomy")}
    for sec, cls in _SECTION_TYPES.items():
        given = data.get(sec, {})
        if sec == "camera" and isinstance(given, dict):
            given = {**CAMERA_DEFAULTS, **given}
        if sec == "render" and isinstance(given, dict):
            given = {**RENDER_DEFAULTS, **given}
        if sec == "fluid" and isinstance(given, dict):
            given = {**FLUID_DEFAULTS, **given}
        sections[sec] = tomlconfig.build(cls, given, source, sec)
    cfg = SceneConfig(name=name, **sections)
    check(cfg, source, memory)
    return cfg


def load(scene: str | Path = ROOT_PRESET, memory: bool = True) -> SceneConfig:
    """Load a preset by name or a scene file by path, resolved on top of its base (``memory``:
    see `from_dict`)."""
    path = scene_path(scene)
    return from_dict(tomlconfig.resolve(path, scene_path, _default_base, _combine),
                     source=str(path), name=path.stem, memory=memory)


def to_dict(cfg: SceneConfig) -> dict:
    """Plain JSON-able dict (tuples become lists), the inverse of from_dict. The anatomy's
    kind is written unless it is the default: a stomach's dict is the same as before kinds
    existed, so the fingerprints (and meta.json) of sequences made then still match."""
    d = dataclasses.asdict(cfg)
    out = {k: ({kk: tomlconfig.plain(vv) for kk, vv in v.items()} if isinstance(v, dict) else v)
           for k, v in d.items()}
    if cfg.anatomy.kind != DEFAULT_KIND:
        out["anatomy"] = {"kind": cfg.anatomy.kind, **out["anatomy"]}
    if cfg.camera.model == "pinhole":
        for key, default in CAMERA_DEFAULTS.items():
            if out["camera"].get(key) == default:
                del out["camera"][key]
    for key, default in RENDER_DEFAULTS.items():
        if out["render"].get(key) == default:
            del out["render"][key]
    if out["fluid"] == FLUID_DEFAULTS:
        del out["fluid"]
    return out


def replace(cfg: SceneConfig, section: str, **changes) -> SceneConfig:
    """Return cfg with some keys of one section changed (validated like a loaded file: types
    against the annotations, lists turned into tuples as from_dict does, then `check`). The
    anatomy's kind is the scene file's choice, not a key to replace."""
    return override(cfg, {section: changes})


def override(cfg: SceneConfig, changes: dict[str, dict]) -> SceneConfig:
    """`replace` for several sections at once ({section: {key: value}}), checked once at the end:
    the command line's --size and --spp together, so no check sees one without the other."""
    source = "<command line>"
    for section, keys in changes.items():
        if section not in SECTIONS:
            raise ConfigError(f"{source}: unknown section '{section}'; valid sections: {', '.join(SECTIONS)}")
        cfg = dataclasses.replace(cfg, **{section: tomlconfig.replace(getattr(cfg, section), keys, source, section)})
    check(cfg, source)
    return cfg


def check(cfg: SceneConfig, source: str, memory: bool = True) -> None:
    """Value checks that a wrong file would otherwise only reveal deep inside the renderer
    (``memory``: the memory estimate too)."""
    def need(ok: bool, what: str):
        if not ok:
            raise ConfigError(f"{source}: {what}")
    _check_finite(cfg, need)
    if memory:
        _check_memory(cfg, source)     # before the bounds: a size too big for the machine gets the figure
    a, c, t, lt, r = cfg.anatomy, cfg.camera, cfg.trajectory, cfg.light, cfg.render
    need(c.width >= 8 and c.height >= 8, f"camera size must be at least 8 x 8, got {c.width} x {c.height}")
    need(c.width <= MAX_IMAGE_SIDE and c.height <= MAX_IMAGE_SIDE,
         f"camera size must be at most {MAX_IMAGE_SIDE} x {MAX_IMAGE_SIDE}, got {c.width} x {c.height}")
    need(r.spp <= MAX_SPP, f"render.spp must be <= {MAX_SPP}, got {r.spp}")
    need(c.width * c.height * r.spp < MAX_SAMPLES_PER_RENDER,
         f"camera size x render.spp must be < 2^32 samples (Mitsuba counts one render's samples in "
         f"32 bits), got {c.width} x {c.height} x {r.spp}")
    need(0 < r.exposure_percentile <= 100,
         f"render.exposure_percentile must be in (0, 100], got {r.exposure_percentile}")
    need(r.exposure_level > 0, f"render.exposure_level must be > 0, got {r.exposure_level}")
    need(r.exposure_time_constant >= 0,
         f"render.exposure_time_constant must be >= 0 seconds (0: no smoothing), got {r.exposure_time_constant}")
    need(0 < r.tone_knee <= 1, f"render.tone_knee must be in (0, 1] (1: no shoulder), got {r.tone_knee}")
    need(0 < r.tone_gamma <= 4, f"render.tone_gamma must be in (0, 4] (1: no contrast curve), got {r.tone_gamma}")
    need(c.mask in MASKS, f"camera.mask must be one of {', '.join(MASKS)}, got {c.mask!r}")
    need(r.specular >= 0, f"render.specular must be >= 0, got {r.specular}")
    need(0 < r.roughness <= 1, f"render.roughness must be in (0, 1], got {r.roughness}")
    need(lt.intensity > 0, f"light.intensity must be > 0, got {lt.intensity}")
    tx = cfg.texture
    need(all(0 < v <= 1 for v in tx.mucosa_rgb),
         f"texture.mucosa_rgb values must be in (0, 1], got {list(tx.mucosa_rgb)}")
    need(tx.mottle >= 0 and tx.vessels >= 0, "texture.mottle and texture.vessels must be >= 0")
    need(tx.vessel_width_mm > 0, f"texture.vessel_width_mm must be > 0, got {tx.vessel_width_mm}")
    need(len(tx.scatter_mm) == 3 and all(0 <= v <= 20 for v in tx.scatter_mm),
         f"texture.scatter_mm must be three values (red, green, blue) in [0, 20] mm, got {list(tx.scatter_mm)}")
    need(8 <= tx.width <= MAX_TEXTURE_SIDE and 8 <= tx.height <= MAX_TEXTURE_SIDE,
         f"texture size must be in [8, {MAX_TEXTURE_SIDE}] per side, got {tx.width} x {tx.height}")
    need(a.rings <= MAX_MESH_SIDE and a.segments <= MAX_MESH_SIDE,
         f"anatomy.rings and anatomy.segments must be <= {MAX_MESH_SIDE}, got {a.rings} and {a.segments}")
    need(c.model in CAMERA_MODELS, f"camera.model must be one of {', '.join(CAMERA_MODELS)}, got {c.model!r}")
    need(c.fov_axis in FOV_AXES, f"camera.fov_axis must be one of {', '.join(FOV_AXES)}, got {c.fov_axis!r}")
    need(len(c.lens_params) == CAMERA_MODELS[c.model],
         f"camera.lens_params: model {c.model} takes {CAMERA_MODELS[c.model]} values, got {list(c.lens_params)}")
    if c.model == "pinhole":
        need(0 < c.fov_deg < 170, f"camera.fov_deg must be in (0, 170) for a pinhole, got {c.fov_deg}")
    else:
        need(0 < c.fov_deg <= 170, f"camera.fov_deg must be in (0, 170], got {c.fov_deg}")
    if c.model != "pinhole" and len(c.lens_params) == CAMERA_MODELS[c.model] and 0 < c.fov_deg <= 170:
        _check_lens(c, need)
    need(r.spp >= 1, f"render.spp must be >= 1, got {r.spp}")
    need(r.sampler in SAMPLERS, f"render.sampler must be one of {', '.join(SAMPLERS)}, got {r.sampler!r}")
    need(sampler_takes(r.sampler, r.spp),
         f"render.spp {r.spp}: sampler {r.sampler} takes {SAMPLERS[r.sampler][1]} samples per pixel "
         f"(it would take {sampler_count(r.sampler, r.spp)}{_count_below(r.sampler, r.spp)}); give one of "
         f"those or another sampler")
    need(lt.mode in LIGHT_MODES, f"light.mode must be one of {', '.join(LIGHT_MODES)}, got '{lt.mode}'")
    need(0 < lt.beam_width_deg <= lt.cutoff_deg < 90, "light needs 0 < beam_width_deg <= cutoff_deg < 90")
    for problem in a.problems():
        need(False, problem)
    need(0 <= t.span[0] < t.span[1] <= 1, f"trajectory.span must be 0 <= a < b <= 1, got {list(t.span)}")
    need(MIN_FPS <= t.fps <= MAX_FPS, f"trajectory.fps must be in [{MIN_FPS:g}, {MAX_FPS:g}], got {t.fps}")
    for key, top in (("speed_mm_s", MAX_SPEED_MM_S), ("stroke_s", MAX_SECONDS), ("glance_s", MAX_SECONDS)):
        lo_hi = getattr(t, key)
        need(len(lo_hi) == 2 and 0 < lo_hi[0] <= lo_hi[1] <= top,
             f"trajectory.{key} must be [lo, hi] with 0 < lo <= hi <= {top:g}, got {list(lo_hi)}")
    need(0 <= t.pause < 1, f"trajectory.pause must be in [0, 1), got {t.pause}")
    need(0 <= t.burst <= 1, f"trajectory.burst must be in [0, 1], got {t.burst}")
    need(t.burst_deg > 0, f"trajectory.burst_deg must be > 0, got {t.burst_deg}")
    need(t.look_deg >= 0 and t.roll_deg >= 0, "trajectory.look_deg and roll_deg must be >= 0")
    need(0 < t.wall_margin_mm <= MAX_LENGTH_MM,
         f"trajectory.wall_margin_mm must be in (0, {MAX_LENGTH_MM:g}] mm, got {t.wall_margin_mm}")
    need(t.look_deg <= 180 and t.roll_deg <= 180 and t.burst_deg <= 180,
         "trajectory.look_deg, roll_deg and burst_deg must be <= 180")
    need(0 <= t.offset < 1, "trajectory.offset must be in [0, 1)")
    need(cfg.texture.feature_scale > 0, "texture.feature_scale must be > 0")
    _check_randomize(cfg, need)
    _check_fluid(cfg.fluid, need)


# How much further out than an undistorted (equidistant) fisheye a lens may put the ray at the
# field's edge. A pinhole of 170 degrees does 7.7 x; beyond 100 x the image centre holds almost
# none of the field (lens_params = [1e9, 0, 0, 0]: fx = 5e-8 px, every frame black).
MAX_LENS_STRETCH = 100.0


def _check_lens(c: CameraConfig, need) -> None:
    """A lens model and field of view that make a physical image: the ray at fov_deg / 2 lands
    before the lens's fold, at a radius no more than MAX_LENS_STRETCH times an equidistant
    fisheye's. (sim/camera.model_camera finds the same fold, but without the scene file.)"""
    import numpy as np

    from endosim import lens as lenses
    t = 0.5 * math.radians(c.fov_deg)
    if c.model == "opencv_fisheye":
        unit = lenses.Lens("OPENCV_FISHEYE", tuple(c.lens_params))
    else:
        unit = lenses.Lens("OMNIDIRECTIONAL", (*c.lens_params, 1.0, 0.0, 0.0))
    with np.errstate(all="ignore"):
        s = float(lenses.project_rays(np.array([math.sin(t), 0.0, math.cos(t)]), np.eye(3), unit)[0])
    if not (math.isfinite(s) and s > 0):
        with np.errstate(all="ignore"):
            fold = math.degrees(lenses.fold_angle(unit, np.eye(3)))
        need(False, f"camera.lens_params {list(c.lens_params)} ({c.model}): "
                    f"the ray at fov_deg / 2 = {math.degrees(t):g} degrees is beyond the lens's fold "
                    f"({fold:.4g} degrees): narrow fov_deg or change lens_params")
    need(s <= MAX_LENS_STRETCH * t,
         f"camera.lens_params {list(c.lens_params)} ({c.model}, fov_deg {c.fov_deg:g}) put the field's edge "
         f"{s / t:.3g} times further out than an undistorted fisheye (at most {MAX_LENS_STRETCH:g}): the focal "
         f"length at the image centre would be {t / s:.2g} of that fisheye's and the frames black; "
         "use smaller lens_params")


def _check_fluid(fl: FluidConfig, need) -> None:
    """[fluid]: the values a pool and bubbles can be built from (the lumen's own limits, such as
    a level above its highest point, are sim/fluid.py's SceneValueError)."""
    need(fl.level_mm >= 0, f"fluid.level_mm must be >= 0 (0: no pool), got {fl.level_mm}")
    need(len(fl.gravity) == 3 and math.hypot(*fl.gravity) > 1e-9,
         f"fluid.gravity must be a non-zero 3-vector (a world direction), got {list(fl.gravity)}")
    need(all(0 < v <= 1 for v in fl.rgb), f"fluid.rgb values must be in (0, 1], got {list(fl.rgb)}")
    need(0 <= fl.bubbles <= MAX_BUBBLES, f"fluid.bubbles must be in [0, {MAX_BUBBLES}], got {fl.bubbles}")
    r = fl.bubble_radius_mm
    need(len(r) == 2 and 0 < r[0] <= r[1], f"fluid.bubble_radius_mm must be [lo, hi] with 0 < lo <= hi, got {list(r)}")


# Upper bounds no real scene comes near; they keep sizes and counts from overflowing int64 or
# Mitsuba's 32-bit sample counter before the memory estimate is even made.
MAX_IMAGE_SIDE = 16384
MAX_TEXTURE_SIDE = 32768
MAX_MESH_SIDE = 100_000
MAX_SPP = 65536
MAX_SAMPLES_PER_RENDER = 2 ** 32
MAX_BUBBLES = 1000
# Physical ranges of the trajectory: a frame rate of a real (or high-speed) camera, a speed and
# durations far beyond an endoscope's; beyond them the planner divides by zero or overflows.
MIN_FPS, MAX_FPS = 0.1, 10_000.0
MAX_SPEED_MM_S = 10_000.0
MAX_SECONDS = 3600.0


def _check_finite(cfg: SceneConfig, need) -> None:
    """Every number of every section is finite (TOML allows inf and nan)."""
    def numbers(v):
        if isinstance(v, (tuple, list)):
            for x in v:
                yield from numbers(x)
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            yield v
    for sec in SECTIONS:
        section = getattr(cfg, sec)
        for f in fields(section):
            bad = [x for x in numbers(getattr(section, f.name)) if not math.isfinite(x)]
            need(not bad, f"{sec}.{f.name} must be finite, got {bad[0]}" if bad else "")


def memory_estimate(cfg: SceneConfig) -> int:
    """Bytes a render of this scene holds at once, frames aside (endosim.resources says how)."""
    c, a, tx = cfg.camera, cfg.anatomy, cfg.texture
    pixels = c.width * c.height
    return (pixels * resources.BYTES_PER_PIXEL + pixels * cfg.render.spp * resources.BYTES_PER_SAMPLE
            + a.rings * a.segments * resources.BYTES_PER_VERTEX
            + tx.width * tx.height * resources.BYTES_PER_TEXEL)


def _check_memory(cfg: SceneConfig, source: str) -> None:
    c, a, tx = cfg.camera, cfg.anatomy, cfg.texture
    resources.require_memory(memory_estimate(cfg), (
        f"{source}: the scene (camera {c.width} x {c.height} at spp {cfg.render.spp}, mesh "
        f"{a.rings} x {a.segments}, texture {tx.width} x {tx.height})"))


# [randomize] key -> the rule every end of its range must satisfy (keys not named: any value)
_RANGE_RULES = {
    "mucosa_rgb": (lambda v: 0 < v <= 1, "in (0, 1]"),
    "feature_scale": (lambda v: v > 0, "> 0"),
    "specular": (lambda v: v >= 0, ">= 0"),
    "roughness": (lambda v: 0 < v <= 1, "in (0, 1]"),
    "exposure_level": (lambda v: v > 0, "> 0"),
    "fov_deg": (lambda v: 0 < v < 170, "in (0, 170)"),
    "vignetting": (lambda v: 0 <= v < 1, "in [0, 1)"),
    "shot_noise": (lambda v: v >= 0, ">= 0"),
    "read_noise": (lambda v: v >= 0, ">= 0"),
    "motion_blur": (lambda v: 0 <= v <= 1, "in [0, 1]"),
    "gain": (lambda v: v > 0, "> 0"),
}


def _check_randomize(cfg: SceneConfig, need) -> None:
    rz = cfg.randomize
    for f in fields(RandomizeConfig):
        if not f.type.startswith("tuple["):      # a setting (blur_subframes, gain_step), not a range
            continue
        rng = getattr(rz, f.name)
        need(isinstance(rng, tuple) and len(rng) in (0, 2),
             f"randomize.{f.name} must be [] (off) or [lo, hi] (a tuple), got {rng!r}")
        if not rng:
            continue
        lo, hi = (v if isinstance(v, tuple) else (v,) for v in rng)
        need(all(a <= b for a, b in zip(lo, hi)), f"randomize.{f.name} needs lo <= hi, got {list(rng)}")
        rule, what = _RANGE_RULES.get(f.name, (lambda v: True, ""))
        need(all(rule(v) for v in lo + hi), f"randomize.{f.name} values must be {what}, got {list(rng)}")
    # any drawn beam width must fit inside any drawn cutoff (the light's own rule)
    beam = rz.beam_width_deg or (cfg.light.beam_width_deg,) * 2
    cutoff = rz.cutoff_deg or (cfg.light.cutoff_deg,) * 2
    need(0 < beam[0] and beam[1] <= cutoff[0] and cutoff[1] < 90,
         "randomize needs 0 < beam_width_deg <= cutoff_deg < 90 for every drawn pair "
         f"(beam {list(beam)}, cutoff {list(cutoff)})")
    need(isinstance(rz.blur_subframes, int) and not isinstance(rz.blur_subframes, bool)
         and 1 <= rz.blur_subframes <= 64,
         f"randomize.blur_subframes must be an integer in [1, 64], got {rz.blur_subframes!r}")
    need(rz.gain_step >= 0, f"randomize.gain_step must be >= 0, got {rz.gain_step}")
