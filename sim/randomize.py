"""Domain randomisation: a scene's [randomize] ranges -> one concrete scene per seed.

`draw(cfg, seed, frames) -> (cfg_drawn, drawn)`. The scene values (mucosa colour, texture
scale, specular strength and roughness, brightness, beam shape, FOV) are drawn once per sequence
and written into an ordinary SceneConfig with `dataclasses.replace`, so the rest of the pipeline
does not know about randomisation. The image effects' strengths (vignetting, noise, motion blur,
auto-gain walk, lens) go into `drawn`, a plain JSON-able dict that generate.py records in
meta.json and hands to sim/sensor.py.

The draws come from their own Generator, seeded by (seed, RANDOMIZE_STREAM), so build_subject's
draws (stomach, texture noise, path) are untouched: with every range off (`[]`) the returned
config is the input object itself and the frames are those of an unrandomised render. Every key
draws its uniform numbers in a fixed order whether it is on or not, so turning one key on does
not change what another one draws; keys added later go at the end of DRAW_ORDER.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from endosim import config

__all__ = ["SCENE_VALUES", "EFFECTS", "LENS_KEYS", "draw", "uniform", "gain_walk"]

RANDOMIZE_STREAM = 2     # SeedSequence([seed, 2]); frame_seed uses ([seed, stream, frame])

# [randomize] key -> (section, key) of the scene value it replaces
SCENE_VALUES = {
    "mucosa_rgb": ("texture", "mucosa_rgb"),
    "feature_scale": ("texture", "feature_scale"),
    "specular": ("render", "specular"),
    "roughness": ("render", "roughness"),
    "exposure_level": ("render", "exposure_level"),
    "cutoff_deg": ("light", "cutoff_deg"),
    "beam_width_deg": ("light", "beam_width_deg"),
    "fov_deg": ("camera", "fov_deg"),
}
EFFECTS = ("vignetting", "shot_noise", "read_noise", "motion_blur")
LENS_KEYS = {"lens_k1": "k1", "lens_k2": "k2", "lens_p1": "p1", "lens_p2": "p2"}
DRAW_ORDER = (*SCENE_VALUES, *EFFECTS, *LENS_KEYS, "gain")

# Correlation of the auto-gain walk's per-frame change from one frame to the next: the gain
# drifts smoothly over ~10 frames (1/3 s at 30 fps) instead of flickering frame to frame.
GAIN_CORRELATION = 0.9


def draw(cfg: config.SceneConfig, seed: int, frames: int) -> tuple[config.SceneConfig, dict]:
    """(cfg with the drawn scene values, {randomize key: drawn value} for the keys that are on).

    `drawn["gain"]` is the per-frame auto-gain multiplier (a list of `frames` floats),
    `drawn["lens"]` the lens as `endosim.lens.Lens.to_dict()` (unset coefficients are 0),
    `drawn["blur_subframes"]` comes with `drawn["motion_blur"]`.
    """
    rz = cfg.randomize
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), RANDOMIZE_STREAM]))
    u = {key: rng.random(3 if key == "mucosa_rgb" else 1) for key in DRAW_ORDER}
    drawn: dict = {}
    for key in (*SCENE_VALUES, *EFFECTS, *LENS_KEYS):
        bounds = getattr(rz, key)
        if bounds:
            drawn[key] = uniform(bounds, u[key])
    if "motion_blur" in drawn:
        drawn["blur_subframes"] = int(rz.blur_subframes)
    if any(key in drawn for key in LENS_KEYS):
        drawn["lens"] = {"model": "OPENCV",
                         **{name: drawn.pop(key, 0.0) for key, name in LENS_KEYS.items()}}
    if rz.gain:
        # drawn last, so the number of frames changes no other value
        drawn["gain"] = gain_walk(rz.gain, rz.gain_step, float(u["gain"][0]),
                                  rng.standard_normal(frames))

    changes: dict[str, dict] = {}
    for key, (section, name) in SCENE_VALUES.items():
        if key in drawn:
            value = drawn[key]
            changes.setdefault(section, {})[name] = tuple(value) if isinstance(value, list) else value
    if not changes:
        return cfg, drawn
    cfg_drawn = dataclasses.replace(cfg, **{sec: dataclasses.replace(getattr(cfg, sec), **kv)
                                            for sec, kv in changes.items()})
    config.check(cfg_drawn, f"{cfg.name} randomised with seed {seed}")
    return cfg_drawn, drawn


def uniform(bounds: tuple, u: np.ndarray):
    """lo + (hi - lo) * u: a float for a scalar range, a list for a vector one ([[lo...], [hi...]]).
    A zero-width range gives lo exactly."""
    lo, hi = bounds
    if isinstance(lo, tuple):
        return [float(a + (b - a) * x) for a, b, x in zip(lo, hi, u)]
    return float(lo + (hi - lo) * u[0])


def gain_walk(bounds: tuple[float, float], step: float, u0: float, normals: np.ndarray) -> list[float]:
    """Per-frame auto-gain multipliers: a smooth random walk of log gain inside log(bounds).

    It starts at a uniform point of the log range (u0 in [0, 1)); its per-frame change is an
    AR(1) process (correlation GAIN_CORRELATION, stationary std `step`) driven by `normals`, one
    per frame; at a bound the walk is reflected (position folded back, change reversed), so
    every value lies in [lo, hi].
    """
    lo, hi = np.log(bounds[0]), np.log(bounds[1])
    width = hi - lo
    x = lo + width * u0
    v, a = 0.0, GAIN_CORRELATION
    out = []
    for n in np.asarray(normals, float):
        out.append(float(np.clip(np.exp(x), bounds[0], bounds[1])))   # clip: exp(log(b)) may miss b by 1 ulp
        if width == 0:
            continue
        v = a * v + step * np.sqrt(1 - a * a) * n
        y = (x + v - lo) % (2 * width)           # fold onto the triangle wave lo..hi..lo
        if y > width:
            y, v = 2 * width - y, -v
        x = lo + y
    return out
