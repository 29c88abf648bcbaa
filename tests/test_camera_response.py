"""The camera response (per-frame auto-exposure, tone curve) and the lens mask (issue 18 parts 1
and 4): frames do not depend on --n, meta.json declares what linear-light code needs and the
light model inverts it, masked pixels are black with depth 0 and no photometric term uses them."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from conftest import small_config
from endosim import config, format as fmt
from endosim.tomlconfig import ConfigError
from endosim.validate import validate
from sim import sensor
from sim.generate import generate_sequence, srgb_encode
from train.lighting import (
    Compensation,
    SpotLight,
    camera_to_linear,
    compensate,
    linear_to_camera,
    linear_to_tone,
    tone_to_linear,
)

SEED = 1


@pytest.fixture(scope="module")
def short_and_long(tmp_path_factory):
    """The default stomach (small) rendered with --n 6 and --n 12, same seed."""
    root = tmp_path_factory.mktemp("n")
    cfg = small_config("stomach", 48, 40, spp=2)
    for n in (6, 12):
        generate_sequence(cfg, SEED, root / f"n{n}", n, progress=False)
    return fmt.read_sequence(root / "n6"), fmt.read_sequence(root / "n12")


def test_a_frame_does_not_depend_on_the_number_of_frames(short_and_long):
    """Frame k of --n 6 is byte for byte frame k of --n 12 (a rule that meters probe frames
    spread over the whole sequence, as before, gives them different exposures)."""
    short, long = short_and_long
    np.testing.assert_array_equal(short.poses, long.poses[:6])     # the path is prefix-stable
    for k in range(6):
        assert np.array_equal(short.rgb(k), long.rgb(k)), f"frame {k} differs"
        assert np.array_equal(short.depth(k), long.depth(k))
    assert short.meta["exposures"] == long.meta["exposures"][:6]
    # ... and the auto-exposure follows the view
    assert len(set(long.meta["exposures"])) > 1


def test_meta_declares_the_tone_curve_and_exposures(short_and_long):
    _, seq = short_and_long
    cfg = config.load("stomach")
    assert seq.meta["tone"] == {"curve": "shoulder", "gamma": cfg.render.tone_gamma,
                                "knee": cfg.render.tone_knee, "encoding": "sRGB"}
    assert fmt.tone_params(seq.meta) == (cfg.render.tone_knee, cfg.render.tone_gamma)
    assert fmt.frame_exposures(seq.meta).shape == (len(seq),)
    assert "exposure" not in seq.meta["light"]
    assert "mask" not in seq.meta and seq.image_mask is None       # mask "none": no key


def test_tone_curve_is_linear_to_the_knee_then_a_soft_shoulder_below_one():
    knee = 0.6
    x = np.linspace(0, 6, 6001, dtype=np.float32)
    y = sensor.tone_curve(x, knee)
    np.testing.assert_array_equal(y[x <= knee], x[x <= knee])
    assert (y < 1).all() and (np.diff(y) >= 0).all()
    slope = np.diff(y) / np.diff(x)
    i = int(np.searchsorted(x, knee))
    assert slope[i - 1] == pytest.approx(1, abs=1e-3) and slope[i + 1] == pytest.approx(1, abs=5e-3)
    # 2.5x over the knee is still below the 8-bit 255, where a hard clip saturates at 1
    assert srgb_encode(sensor.tone_curve(np.float32([2.5 * knee]), knee))[0] < 255
    # gamma first: u = x^gamma
    np.testing.assert_allclose(sensor.tone_curve(np.float32([0.25, 0.5]), 0.6, 1.5), [0.125, 0.5 ** 1.5], rtol=1e-6)
    assert sensor.tone_curve(x, 1.0, 1.0) is x


@pytest.mark.parametrize("knee, gamma", [(0.6, 1.5), (0.8, 1.0), (1.0, 1.3), (1.0, 1.0)])
def test_light_model_inverts_the_tone_curve(knee, gamma):
    """lighting's torch curve is sim.sensor's; its inverse gives the linear value back, and the
    8-bit values the renderer stores decode to within their quantisation step."""
    x = np.linspace(0, 3, 301, dtype=np.float32)
    y = sensor.tone_curve(x, knee, gamma)
    xt = torch.from_numpy(x).double()
    np.testing.assert_allclose(linear_to_tone(xt, knee, gamma).numpy(), y, rtol=1e-5, atol=1e-7)
    back = tone_to_linear(torch.from_numpy(y).double(), knee, gamma).numpy()
    keep = y < 0.999                     # the shoulder's top is squeezed into float32's last digits
    np.testing.assert_allclose(back[keep], x[keep], rtol=1e-3, atol=1e-5)
    # through 8 bits: the decoded value re-encodes to the same byte
    stored = srgb_encode(y).astype(np.float64) / 255
    decoded = camera_to_linear(torch.from_numpy(stored), knee, gamma)
    again = np.round(linear_to_camera(decoded, knee, gamma).numpy() * 255)
    np.testing.assert_array_equal(again[stored < 0.98], (stored * 255)[stored < 0.98])


def test_tone_parameters_may_differ_per_batch_item():
    x = torch.rand(2, 3, 4, 5, dtype=torch.float64)
    knee, gamma = torch.tensor([0.6, 1.0]), torch.tensor([1.5, 1.0])
    y = linear_to_tone(x, knee, gamma)
    torch.testing.assert_close(y[0], linear_to_tone(x[0], 0.6, 1.5))
    torch.testing.assert_close(y[1], x[1])
    torch.testing.assert_close(tone_to_linear(y, knee, gamma), x)


def test_compensate_divides_out_the_exposure_and_the_tone_curve():
    """A wall seen twice from the same pose, the second exposure twice the first: with the
    exposure ratio and the tone curve the warped source is the target (gain off, so nothing
    else could absorb the change); without the ratio it is not."""
    H = W = 16
    K = torch.tensor([[[20.0, 0, 7.5], [0, 20.0, 7.5], [0, 0, 1]]], dtype=torch.float64)
    depth = torch.full((1, 1, H, W), 30.0, dtype=torch.float64)
    T = torch.eye(4, dtype=torch.float64)[None]
    linear = 0.05 + 0.3 * torch.rand(1, 3, H, W, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    knee, gamma = 0.6, 1.5
    src, tgt = linear_to_camera(linear, knee, gamma), linear_to_camera(2 * linear, knee, gamma)
    comp = Compensation(SpotLight.from_degrees(70, 45), gain=False, tone_knee=knee, tone_gamma=gamma)
    warped, valid = compensate(tgt, src, depth, T, K, comp, torch.tensor([2.0]))
    inner = valid[0, 0, 2:-2, 2:-2]
    assert inner.all()
    torch.testing.assert_close(warped[..., 2:-2, 2:-2], tgt[..., 2:-2, 2:-2], atol=1e-9, rtol=0)
    plain, _ = compensate(tgt, src, depth, T, K, comp)
    assert (plain - tgt)[..., 2:-2, 2:-2].abs().mean() > 0.05


# --------------------------------------------------------------------------------------------
# Lens mask


def test_mask_shapes():
    r = 20.0
    meta = {"width": 61, "height": 41, "mask": {"shape": "round", "centre": [30.0, 20.0], "radius": r}}
    rnd = fmt.image_mask(meta)
    octa = fmt.image_mask({**meta, "mask": {**meta["mask"], "shape": "octagon"}})
    at = lambda m, dx, dy: bool(m[20 + dy, 30 + dx])           # noqa: E731
    for m in (rnd, octa):
        assert at(m, 0, 0) and at(m, 20, 0) and at(m, 0, -20) and not at(m, 21, 0)
        assert not m[0, 0] and not m[-1, -1]
    assert not at(rnd, 19, 8) and at(octa, 19, 8)              # between the circle and the octagon
    assert not at(octa, 15, 15) and not at(rnd, 15, 15)        # beyond the diagonal side (30 > 28.3)
    assert at(octa, 14, 14)                                    # 28 <= 20 sqrt 2
    assert fmt.mask_meta("none", 61, 41) is None
    assert fmt.mask_meta("octagon", 288, 256) == {"shape": "octagon", "centre": [143.5, 127.5], "radius": 128.0}


def test_bad_mask_or_tone_value_is_one_clear_line():
    with pytest.raises(ConfigError, match="camera.mask must be one of none, round, octagon, got 'square'"):
        config.replace(config.load("stomach"), "camera", mask="square")
    with pytest.raises(ConfigError, match=r"render.tone_knee must be in \(0, 1\] \(1: no shoulder\), got 1.5"):
        config.replace(config.load("stomach"), "render", tone_knee=1.5)
    with pytest.raises(ConfigError, match=r"render.tone_gamma must be in \(0, 4\]"):
        config.replace(config.load("stomach"), "render", tone_gamma=0.0)
    # mask "none" leaves the config dict (fingerprint, meta.json) as before the key existed
    assert "mask" not in config.to_dict(config.load("stomach"))["camera"]


@pytest.fixture(scope="module")
def masked(tmp_path_factory):
    out = tmp_path_factory.mktemp("mask") / "seq"
    cfg = config.replace(small_config("stomach", 48, 40, spp=2), "camera", mask="round")
    generate_sequence(cfg, SEED, out, 4, progress=False, channels=("normals",))
    return fmt.read_sequence(out)


def test_masked_render_is_black_with_depth_zero_outside(masked):
    meta = masked.meta
    assert meta["mask"] == fmt.mask_meta("round", 48, 40)
    assert meta["version"] == fmt.FORMAT_VERSION
    assert meta["source"]["config"]["camera"]["mask"] == "round"
    inside = masked.image_mask
    assert 0 < (~inside).sum() < inside.sum()
    for i in range(len(masked)):
        assert not masked.rgb(i)[~inside].any()
        assert not masked.depth(i)[~inside].any() and not masked.normals(i)[~inside].any()
        assert (masked.depth(i)[inside] > 0).all() and masked.rgb(i)[inside].any()
    assert validate(masked.path)["frames"] == 4


def test_validate_refuses_light_outside_the_mask(masked, tmp_path):
    import shutil
    bad = tmp_path / "bad"
    shutil.copytree(masked.path, bad)
    rgb = masked.rgb(1).copy()
    rgb[0, 0] = 9
    fmt.write_rgb(bad, 1, rgb)
    with pytest.raises(fmt.FormatError, match=r"000001.png: pixels outside the lens mask .* are not black"):
        validate(bad)
    meta = json.loads((masked.path / "meta.json").read_text())
    meta["mask"]["shape"] = "hexagon"
    fmt.write_meta(bad, meta)
    with pytest.raises(fmt.FormatError, match="mask must be"):
        validate(bad, deep=False)


def test_training_ignores_pixels_outside_the_mask(masked):
    """TripletDataset hands out the mask at the training size; the photometric term leaves out
    target pixels outside it and pixels whose warped source reads the source's black border,
    even where a (wrong) depth would let them be compared."""
    from train.data import TripletDataset
    from train.losses import photometric_term
    ds = TripletDataset([masked.path], size=(24, 20))
    item = ds[1]
    m = item["mask"]
    assert m.shape == (1, 20, 24) and set(m.unique().tolist()) == {0.0, 1.0}
    assert (item["depth"][m == 0] == 0).all()
    b = {k: v[None] for k, v in item.items() if torch.is_tensor(v)}
    depth = torch.full_like(b["depth"], 1.0)              # a surface everywhere, border included
    sources, Ts = [b["prev"], b["next"]], [b["T_prev_t"], b["T_next_t"]]
    ident = torch.zeros_like(depth) + 1.0                 # automask keeps every pixel
    plain = photometric_term(b["target"], sources, depth, Ts, b["K"], ident)
    masked_term = photometric_term(b["target"], sources, depth, Ts, b["K"], ident, image_mask=b["mask"])
    assert (plain.mask[b["mask"] == 0] > 0).any()          # without the mask the border is compared
    assert (masked_term.mask[b["mask"] == 0] == 0).all()
    assert (masked_term.mask <= plain.mask).all() and masked_term.mask.sum() > 0
    # a source sample near the border (a bilinear tap outside) is dropped too
    shift = torch.eye(4)[None].clone()
    shift[0, 0, 3] = 0.3 * depth.mean()                   # moves the view sideways by a lot
    moved = photometric_term(b["target"], [b["next"]], depth, [shift], b["K"], ident, image_mask=b["mask"])
    assert moved.mask.sum() < masked_term.mask.sum()


def test_evaluation_ignores_pixels_outside_the_mask(masked):
    """Depth metrics count reference pixels with depth > 0 only, so none outside the mask: a
    prediction that is garbage there scores as one that is right."""
    from train.metrics import depth_groups, depth_metrics
    ref = np.stack([masked.depth(i) for i in range(len(masked))])
    good = ref * 1.1 + (ref == 0) * 50.0                   # right inside, anything outside
    garbage = np.where(masked.image_mask, good, 1e4)
    assert depth_metrics(garbage, ref) == depth_metrics(good, ref)
    assert depth_groups(garbage, ref)[0]["valid"] == int((ref > 0).sum()) <= int(masked.image_mask.sum()) * len(ref)


def test_octagon_key_is_documented_in_the_root_preset():
    text = (config.SCENES_DIR / "stomach.toml").read_text()
    assert 'mask = "none"' in text and "octagon" in text
    assert math.isclose(config.load("stomach").render.tone_knee, 0.6)


@pytest.mark.parametrize("key, value, message", [
    ("exposures", [1.0, 2.0], "exposures must be a list of 12 positive numbers"),
    ("exposures", [0.0] * 12, "exposures must be a list of 12 positive numbers"),
    ("tone", {"curve": "shoulder", "gamma": 1.5, "knee": 1.5, "encoding": "sRGB"}, "tone must be"),
    ("tone", {"curve": "filmic", "gamma": 1.5, "knee": 0.6, "encoding": "sRGB"}, "tone must be"),
])
def test_bad_response_keys_are_refused(short_and_long, tmp_path, key, value, message):
    import shutil
    _, seq = short_and_long
    bad = tmp_path / "bad"
    shutil.copytree(seq.path, bad)
    meta = dict(seq.meta, **{key: value})
    fmt.write_meta(bad, meta)
    with pytest.raises(fmt.FormatError, match=f"meta.json: {message}"):
        fmt.read_sequence(bad)


def _highlights(seq) -> tuple[np.ndarray, np.ndarray]:
    """(highlight mask, brightest channel) of every frame: look_stats' highlight definition
    (every channel > 0.85, saturation < 0.25) on the stored 8-bit values."""
    x = np.stack([seq.rgb(i) for i in range(len(seq))]).astype(np.float64) / 255.0
    hi, lo = x.max(-1), x.min(-1)
    return (lo > 0.85) & ((hi - lo) / np.maximum(hi, 1e-9) < 0.25), hi


def test_wet_highlights_survive_the_camera_response_and_the_saturation_mask(tmp_path):
    """The default stomach's drawn GGX layer puts white highlights in the frames after the
    metered exposure and the tone curve's shoulder (far more than the diffuse wall of the same
    seeds shows), and most of them reach the light model's saturation level, so its mask drops
    them. Pooled over seeds 0-5: one seed's highlights are too few to tell (per seed, wet
    0-1.7 % of pixels and dry 0-0.23 %: of seeds 0-7 only 1 and 6 met the former single-seed
    claim, 'wet > 0.1 % and dry none')."""
    cfg = small_config(width=96, height=80, spp=4)
    dry = config.replace(cfg, "randomize", specular=(), roughness=())
    wet_hl, wet_hi, dry_hl = [], [], []
    for seed in range(6):
        for name, c in (("wet", cfg), ("dry", dry)):
            generate_sequence(c, seed, tmp_path / f"{name}{seed}", 6, progress=False)
        hl, hi = _highlights(fmt.read_sequence(tmp_path / f"wet{seed}"))
        wet_hl.append(hl), wet_hi.append(hi), dry_hl.append(_highlights(fmt.read_sequence(tmp_path / f"dry{seed}"))[0])
    wet_hl, wet_hi, dry_hl = np.concatenate(wet_hl), np.concatenate(wet_hi), np.concatenate(dry_hl)
    assert fmt.read_meta(tmp_path / "wet0")["source"]["randomization"].keys() == {"specular", "roughness"}
    # measured: wet 0.64 % of pixels, dry 0.08 % (x 7.8), 82 % of wet highlights saturated;
    # seeds 8-13 and 14-19 pooled: wet 0.60 and 0.30 %, x 15.7 and x 4.7, 74 and 90 %
    assert 0.001 < wet_hl.mean() < 0.05 and wet_hl.mean() > 3 * dry_hl.mean(), (wet_hl.mean(), dry_hl.mean())
    assert np.mean(wet_hi[wet_hl] >= Compensation.saturation) > 0.5
