"""Scene configuration: TOML presets -> frozen dataclasses.

`scenes/stomach.toml` is the root preset and names every key; any other scene file is applied
on top of it (or on top of the preset it names with `base = "..."`) and only says what it
changes. Unknown keys are an error that lists the valid ones, so a typo never passes silently.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from endosim import EndosimError, resources

SCENES_DIR = Path(__file__).resolve().parent.parent / "scenes"
ROOT_PRESET = "stomach"


class ConfigError(EndosimError):
    pass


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
class AnatomyConfig:
    centreline_mm: float
    bend_deg: float
    twist_mm: float
    radius_profile: tuple[tuple[float, float], ...]
    radius_jitter: float
    rugae_count: int
    rugae_height_mm: float
    rugae_span: tuple[float, float]
    noise_mm: float
    rings: int
    segments: int


@dataclass(frozen=True)
class TextureConfig:
    width: int
    height: int
    mucosa_rgb: tuple[float, float, float]
    mottle: float
    vessels: float
    feature_scale: float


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
    width: int
    height: int
    fov_deg: float


@dataclass(frozen=True)
class LightConfig:
    mode: str
    intensity: float
    cutoff_deg: float
    beam_width_deg: float


@dataclass(frozen=True)
class RenderConfig:
    spp: int
    specular: float
    roughness: float
    exposure_percentile: float
    exposure_level: float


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
class SceneConfig:
    name: str
    anatomy: AnatomyConfig
    texture: TextureConfig
    trajectory: TrajectoryConfig
    camera: CameraConfig
    light: LightConfig
    render: RenderConfig
    randomize: RandomizeConfig


_SECTION_TYPES = {
    "anatomy": AnatomyConfig,
    "texture": TextureConfig,
    "trajectory": TrajectoryConfig,
    "camera": CameraConfig,
    "light": LightConfig,
    "render": RenderConfig,
    "randomize": RandomizeConfig,
}
LIGHT_MODES = ("spot", "flat")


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


def _read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML ({e})") from None
    except UnicodeDecodeError as e:      # TOML is UTF-8 by definition
        raise ConfigError(f"{path}: not UTF-8 text (byte {e.start}), so not a TOML file") from None


def _merge(base: dict, over: dict) -> dict:
    out = dict(base)
    for k, v in over.items():
        out[k] = _merge(base[k], v) if isinstance(v, dict) and isinstance(base.get(k), dict) else v
    return out


def _resolve(path: Path, seen: tuple[Path, ...] = ()) -> dict:
    """The scene file merged on top of its base chain (default base: the root preset)."""
    if path.resolve() in seen:
        raise ConfigError(f"{path}: 'base' chain loops back to itself")
    data = _read_toml(path)
    base_name = data.pop("base", None)
    root = scene_path(ROOT_PRESET).resolve()
    if base_name is None and path.resolve() == root:
        return data
    if base_name is not None and not isinstance(base_name, str):
        raise ConfigError(f"{path}: 'base' must be a preset name or a .toml path, got {base_name!r}")
    if base_name and base_name.endswith(".toml") and not Path(base_name).is_absolute():
        base_name = str(path.parent / base_name)      # relative to the file that names it
    base = _resolve(scene_path(base_name or ROOT_PRESET), seen + (path.resolve(),))
    return _merge(base, data)


def _as_tuple(v: Any) -> Any:
    return tuple(_as_tuple(x) for x in v) if isinstance(v, list) else v


def _check_type(value: Any, annotation: str, where: str) -> None:
    """TOML values against the dataclass annotations (strings, as `from __future__` keeps them):
    int, float (an int is fine), str, and tuples of those."""
    def fits(v, ann: str) -> bool:
        ann = ann.strip()
        if ann == "int":
            return isinstance(v, int) and not isinstance(v, bool)
        if ann == "float":
            return isinstance(v, (int, float)) and not isinstance(v, bool)
        if ann == "str":
            return isinstance(v, str)
        if ann.startswith("tuple["):
            inner = ann[len("tuple["):-1]
            if not isinstance(v, (list, tuple)):
                return False
            if inner.endswith(", ..."):
                return all(fits(x, inner[:-len(", ...")]) for x in v)
            parts = _split_top(inner)
            return len(v) == len(parts) and all(fits(x, a) for x, a in zip(v, parts))
        return True
    if not fits(value, annotation):
        raise ConfigError(f"{where} must be {annotation}, got {value!r}")


def _split_top(text: str) -> list[str]:
    """'float, tuple[int, int]' -> ['float', 'tuple[int, int]'] (commas at bracket depth 0)."""
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(text):
        depth += ch == "["
        depth -= ch == "]"
        if ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    return parts + [text[start:]]


def from_dict(data: dict, source: str = "<config>", name: str | None = None) -> SceneConfig:
    """Build a SceneConfig from nested dicts; unknown or missing keys are a ConfigError."""
    data = dict(data)
    name = data.pop("name", name or "custom")
    unknown = set(data) - set(_SECTION_TYPES)
    if unknown:
        raise ConfigError(f"{source}: unknown section(s) {sorted(unknown)}; "
                          f"valid sections: {', '.join(_SECTION_TYPES)}")
    sections = {}
    for sec, cls in _SECTION_TYPES.items():
        given = data.get(sec, {})
        if not isinstance(given, dict):
            raise ConfigError(f"{source}: [{sec}] must be a table of keys, got {given!r}")
        valid = [f.name for f in fields(cls)]
        bad = sorted(set(given) - set(valid))
        if bad:
            raise ConfigError(f"{source}: unknown key(s) {', '.join(sec + '.' + k for k in bad)}; "
                              f"valid keys in [{sec}]: {', '.join(valid)}")
        missing = [k for k in valid if k not in given]
        if missing:
            raise ConfigError(f"{source}: missing key(s) in [{sec}]: {', '.join(missing)}")
        for f in fields(cls):
            _check_type(given[f.name], f.type, f"{source}: {sec}.{f.name}")
        sections[sec] = cls(**{k: _as_tuple(given[k]) for k in valid})
    cfg = SceneConfig(name=name, **sections)
    check(cfg, source)
    return cfg


def load(scene: str | Path = ROOT_PRESET) -> SceneConfig:
    """Load a preset by name or a scene file by path, resolved on top of its base."""
    path = scene_path(scene)
    return from_dict(_resolve(path), source=str(path), name=path.stem)


def to_dict(cfg: SceneConfig) -> dict:
    """Plain JSON-able dict (tuples become lists), the inverse of from_dict."""
    def plain(v):
        return [plain(x) for x in v] if isinstance(v, (tuple, list)) else v
    d = dataclasses.asdict(cfg)
    return {k: ({kk: plain(vv) for kk, vv in v.items()} if isinstance(v, dict) else v)
            for k, v in d.items()}


def replace(cfg: SceneConfig, section: str, **changes) -> SceneConfig:
    """Return cfg with some keys of one section changed (validated like a loaded file: types
    against the annotations, lists turned into tuples as from_dict does, then `check`)."""
    source = "<command line>"
    cls = _SECTION_TYPES.get(section)
    if cls is None:
        raise ConfigError(f"{source}: unknown section '{section}'; valid sections: {', '.join(_SECTION_TYPES)}")
    types = {f.name: f.type for f in fields(cls)}
    bad = sorted(set(changes) - set(types))
    if bad:
        raise ConfigError(f"{source}: unknown key(s) {', '.join(section + '.' + k for k in bad)}; "
                          f"valid keys in [{section}]: {', '.join(types)}")
    for key, value in changes.items():
        _check_type(value, types[key], f"{source}: {section}.{key}")
    changes = {key: _as_tuple(value) for key, value in changes.items()}
    new = dataclasses.replace(cfg, **{section: dataclasses.replace(getattr(cfg, section), **changes)})
    check(new, source)
    return new


def check(cfg: SceneConfig, source: str) -> None:
    """Value checks that a wrong file would otherwise only reveal deep inside the renderer."""
    def need(ok: bool, what: str):
        if not ok:
            raise ConfigError(f"{source}: {what}")
    _check_finite(cfg, need)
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
    need(r.specular >= 0, f"render.specular must be >= 0, got {r.specular}")
    need(0 < r.roughness <= 1, f"render.roughness must be in (0, 1], got {r.roughness}")
    need(lt.intensity > 0, f"light.intensity must be > 0, got {lt.intensity}")
    tx = cfg.texture
    need(all(0 < v <= 1 for v in tx.mucosa_rgb), f"texture.mucosa_rgb values must be in (0, 1], got {list(tx.mucosa_rgb)}")
    need(tx.mottle >= 0 and tx.vessels >= 0, "texture.mottle and texture.vessels must be >= 0")
    need(8 <= tx.width <= MAX_TEXTURE_SIDE and 8 <= tx.height <= MAX_TEXTURE_SIDE,
         f"texture size must be in [8, {MAX_TEXTURE_SIDE}] per side, got {tx.width} x {tx.height}")
    need(a.rings <= MAX_MESH_SIDE and a.segments <= MAX_MESH_SIDE,
         f"anatomy.rings and anatomy.segments must be <= {MAX_MESH_SIDE}, got {a.rings} and {a.segments}")
    need(a.centreline_mm > 0, f"anatomy.centreline_mm must be > 0, got {a.centreline_mm}")
    need(a.radius_jitter >= 0 and a.noise_mm >= 0 and a.rugae_height_mm >= 0 and a.twist_mm >= 0,
         "anatomy.radius_jitter, noise_mm, rugae_height_mm and twist_mm must be >= 0")
    need(0 <= a.rugae_count <= 1000, f"anatomy.rugae_count must be in [0, 1000], got {a.rugae_count}")
    need(0 < c.fov_deg < 170, f"camera.fov_deg must be in (0, 170), got {c.fov_deg}")
    need(r.spp >= 1, f"render.spp must be >= 1, got {r.spp}")
    need(lt.mode in LIGHT_MODES, f"light.mode must be one of {', '.join(LIGHT_MODES)}, got '{lt.mode}'")
    need(0 < lt.beam_width_deg <= lt.cutoff_deg < 90, "light needs 0 < beam_width_deg <= cutoff_deg < 90")
    need(a.rings >= 16 and a.segments >= 16, "anatomy.rings and anatomy.segments must be >= 16")
    need(len(a.radius_profile) >= 2 and all(len(p) == 2 and p[1] > 0 for p in a.radius_profile),
         "anatomy.radius_profile must be >= 2 pairs [fraction, radius_mm > 0]")
    need(0 <= t.span[0] < t.span[1] <= 1, f"trajectory.span must be 0 <= a < b <= 1, got {list(t.span)}")
    need(t.fps > 0, f"trajectory.fps must be > 0, got {t.fps}")
    for key in ("speed_mm_s", "stroke_s", "glance_s"):
        lo_hi = getattr(t, key)
        need(len(lo_hi) == 2 and 0 < lo_hi[0] <= lo_hi[1],
             f"trajectory.{key} must be [lo, hi] with 0 < lo <= hi, got {list(lo_hi)}")
    need(0 <= t.pause < 1, f"trajectory.pause must be in [0, 1), got {t.pause}")
    need(0 <= t.burst <= 1, f"trajectory.burst must be in [0, 1], got {t.burst}")
    need(t.burst_deg > 0, f"trajectory.burst_deg must be > 0, got {t.burst_deg}")
    need(t.look_deg >= 0 and t.roll_deg >= 0, "trajectory.look_deg and roll_deg must be >= 0")
    need(t.wall_margin_mm > 0, "trajectory.wall_margin_mm must be > 0")
    need(0 <= t.offset < 1, "trajectory.offset must be in [0, 1)")
    need(cfg.texture.feature_scale > 0, "texture.feature_scale must be > 0")
    _check_randomize(cfg, need)


# Upper bounds no real scene comes near; they keep sizes and counts from overflowing int64 or
# Mitsuba's 32-bit sample counter before the memory estimate is even made.
MAX_IMAGE_SIDE = 16384
MAX_TEXTURE_SIDE = 32768
MAX_MESH_SIDE = 100_000
MAX_SPP = 65536
MAX_SAMPLES_PER_RENDER = 2 ** 32


def _check_finite(cfg: SceneConfig, need) -> None:
    """Every number of every section is finite (TOML allows inf and nan)."""
    def numbers(v):
        if isinstance(v, (tuple, list)):
            for x in v:
                yield from numbers(x)
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            yield v
    for sec in _SECTION_TYPES:
        for f in fields(_SECTION_TYPES[sec]):
            bad = [x for x in numbers(getattr(getattr(cfg, sec), f.name)) if not math.isfinite(x)]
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
