"""The spotlit, diffuse test scene of the light-model gate (tests/test_lighting_gt.py and
benchmarks/gt_consistency.py): ONE place to say how it is built, so a change of the motion model
is adapted here once.

A small stomach (coarse mesh, 128 x 96 image) whose endoscope moves fast enough (mean step
>= 0.8 mm per frame) that the spotlight's fall-off changes visibly between the frames of a pair;
the gate asserts the measured step, so a change that slows the path cannot weaken it silently.
"""

from __future__ import annotations

from pathlib import Path

from endosim import config

# What the gate needs from the path; the test asserts the rendered sequence meets it.
MIN_MEAN_STEP_MM = 0.8


def light_scene_config(mode: str = "spot", specular: float = 0.0, width: int = 128,
                       height: int = 96, spp: int = 8, translucent: bool = False,
                       exposure_time_constant: float | None = None) -> config.SceneConfig:
    """The gate's scene: the default stomach, small, diffuse (specular 0) unless asked, lit by
    the spot (mode "spot") or flat (mode "flat": same stomach, path and texture, no light).

    The wall is opaque unless `translucent`: the gate compares the light model's residual with
    the flat-lit warp error, and the default's subsurface blur smooths the texture, which lowers
    that reference (interpolation error) but not the model's own floor. The benchmark prints
    the translucent wall's numbers too (docs/light.md). `exposure_time_constant`: the
    auto-exposure loop's, None for the preset's (0: each frame on its own metering, the
    largest frame-to-frame exposure change the camera makes)."""
    cfg = config.load("stomach")
    cfg = config.replace(cfg, "anatomy", rings=200, segments=96)
    cfg = config.replace(cfg, "texture", width=512, height=256,
                         **({} if translucent else {"scatter_mm": (0.0, 0.0, 0.0)}))
    cfg = config.replace(cfg, "camera", width=width, height=height)
    # Speed: a fixed 30 mm/s without pauses, strokes at 0.7-1.3 x 1 mm per frame; no fast turns
    # (the gate is about the light, not about how much of a frame the next one still sees).
    cfg = config.replace(cfg, "trajectory", speed_mm_s=(30.0, 30.0), pause=0.0, burst=0.0)
    cfg = config.replace(cfg, "render", spp=spp, specular=specular)
    if exposure_time_constant is not None:
        cfg = config.replace(cfg, "render", exposure_time_constant=exposure_time_constant)
    # `specular` is the wall's, not a per-seed draw (the default stomach's wet layer is drawn)
    cfg = config.replace(cfg, "randomize", specular=(), roughness=())
    return config.replace(cfg, "light", mode=mode)


def render_light_scene(out: str | Path, mode: str = "spot", specular: float = 0.0, seed: int = 3,
                       frames: int = 9, **kwargs) -> Path:
    """Render the gate's scene into out (a sequence folder) and return its path."""
    from sim.generate import generate_sequence
    generate_sequence(light_scene_config(mode, specular, **kwargs), seed, out, frames, progress=False)
    return Path(out)


def load_pair(seq, t: int, s: int, size: tuple[int, int] | None = None):
    """(target, source, target depth, T_s_t, K, source depth) of frames t and s of a Sequence as
    float64 torch batches of one: images (1, 3, H, W) sRGB in [0, 1], depths (1, 1, H, W) mm."""
    import numpy as np
    import torch
    img = lambda i: torch.from_numpy(np.array(seq.rgb(i))).permute(2, 0, 1)[None].double() / 255.0  # noqa: E731
    dep = lambda i: torch.from_numpy(seq.depth(i))[None, None].double()                              # noqa: E731
    T = torch.from_numpy(np.linalg.inv(seq.poses[s]) @ seq.poses[t])[None]
    K = torch.from_numpy(np.asarray(seq.K))[None]
    return img(t), img(s), dep(t), T, K, dep(s)


def occlusion_free(depth_t, depth_s, T_s_t, K, tol: float = 0.02):
    """(1, 1, H, W) bool: the target point is what the source camera sees (its source-frame z
    agrees with the warped source depth within tol, relative); next to depth edges the
    interpolated depth mixes surfaces and fails this too."""
    from train.geometry import backproject, transform_points, warp
    z = transform_points(T_s_t, backproject(depth_t, K))[:, 2:3]
    seen, _ = warp(depth_s, depth_t, T_s_t, K)
    return (seen - z).abs() < tol * z.clamp(min=1e-6)


def exposure_ratio(seq, t: int, s: int):
    """(1,) float64 e_t / e_s of a sequence's meta.json "exposures" (1 without them)."""
    import torch

    from endosim import format as fmt
    e = fmt.frame_exposures(seq.meta)
    return torch.tensor([1.0 if e is None else e[t] / e[s]], dtype=torch.float64)


def gt_warp_errors(spot_seq, flat_seq, gap: int, comp=None, exposures: bool = True):
    """Mean absolute error (sRGB, [0, 1], channel mean) of warping frame t + gap into t with
    the TRUE depth and pose, over every pair of the sequences, as a dict:
      flat: the flat-lit render (same stomach and path); spot: the spotlit render, plain warp;
      modelled: the spotlit render relit by train.lighting.compensate(comp), the frames'
        exposure ratio divided out (comp should carry the sequence's tone curve:
        Compensation.for_meta); exposures=False leaves the exposure ratio out.
    All three over the same pixels: warp-valid, unoccluded, and kept by compensate's masks
    (saturation, grazing, beam) on the spotlit frames."""

    from train.geometry import warp
    from train.lighting import compensate
    sums = {"flat": 0.0, "spot": 0.0, "modelled": 0.0}
    n = 0
    for t in range(len(spot_seq) - gap):
        tgt, src, d_t, T, K, d_s = load_pair(spot_seq, t, t + gap)
        f_tgt, f_src = load_pair(flat_seq, t, t + gap)[:2]
        relit, valid = compensate(tgt, src, d_t, T, K, comp,
                                  exposure_ratio(spot_seq, t, t + gap) if exposures else None)
        valid = valid & occlusion_free(d_t, d_s, T, K)
        plain, _ = warp(src, d_t, T, K)
        flat, _ = warp(f_src, d_t, T, K)
        m = valid.expand_as(tgt)
        for key, a, b in (("flat", flat, f_tgt), ("spot", plain, tgt), ("modelled", relit, tgt)):
            sums[key] += float((a - b).abs()[m].sum())
        n += int(m.sum())
    return {k: v / max(n, 1) for k, v in sums.items()}
