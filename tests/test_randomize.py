"""Tests for domain randomisation: sim.randomize (the draws), sim.sensor (the image effects) and
their use in sim.generate (stomach_random renders, the unchanged "off" path)."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from conftest import small_config
from endosim import EndosimError, config, format as fmt, lens as lenses
from endosim.config import ConfigError
from endosim.lens import Lens
from endosim.validate import validate
from sim import camera, randomize, sensor
from sim.generate import (
    NOISE_STREAM,
    SUBFRAME_STREAM,
    auto_exposure,
    build_subject,
    frame_seed,
    generate_sequence,
    make_renderer,
    meter_exposure,
    render_frame,
    srgb_encode,
    subframe_seed,
    tone_params,
)

SEED = 11
RANDOM = "stomach_random"


def random_cfg():
    return config.load(RANDOM)


# --------------------------------------------------------------------------------------------
# Draws


def test_draws_are_reproducible_and_differ_between_seeds():
    cfg = random_cfg()
    a, da = randomize.draw(cfg, SEED, 30)
    b, db = randomize.draw(cfg, SEED, 30)
    assert a == b and da == db
    _, other = randomize.draw(cfg, SEED + 1, 30)
    assert set(other) == set(da)
    for key in da:
        if key != "blur_subframes":          # a fixed setting, not a draw
            assert other[key] != da[key], key


def test_every_key_of_stomach_random_is_drawn_and_in_its_range():
    cfg = random_cfg()
    rz = cfg.randomize
    for seed in range(20):
        drawn_cfg, d = randomize.draw(cfg, seed, 10)
        for key, (section, name) in randomize.SCENE_VALUES.items():
            lo, hi = getattr(rz, key)
            value = d[key]
            if key == "mucosa_rgb":
                assert all(a <= v <= b for a, v, b in zip(lo, value, hi))
                assert drawn_cfg.texture.mucosa_rgb == tuple(value)
            else:
                assert lo <= value <= hi, key
                assert getattr(getattr(drawn_cfg, section), name) == value   # it is in the config
        for key in randomize.EFFECTS:
            lo, hi = getattr(rz, key)
            assert lo <= d[key] <= hi, key
        for key, name in randomize.LENS_KEYS.items():
            lo, hi = getattr(rz, key)
            assert lo <= d["lens"][name] <= hi, key
        assert d["lens"]["model"] == "OPENCV"
        assert len(d["gain"]) == 10 and all(rz.gain[0] <= g <= rz.gain[1] for g in d["gain"])
        assert drawn_cfg.light.beam_width_deg <= drawn_cfg.light.cutoff_deg
        # what is not randomised is the scene's own
        assert drawn_cfg.anatomy == cfg.anatomy and drawn_cfg.trajectory == cfg.trajectory
        assert drawn_cfg.light.intensity == cfg.light.intensity


def dry(cfg: config.SceneConfig) -> config.SceneConfig:
    """cfg without the default stomach's wet-layer draw: every range off."""
    return config.replace(cfg, "randomize", specular=(), roughness=())


@pytest.mark.parametrize("cfg", [dry(config.load("stomach")), config.load("stomach_flat")],
                         ids=["stomach dry", "stomach_flat"])
def test_with_every_range_off_the_config_is_the_input(cfg):
    drawn_cfg, drawn = randomize.draw(cfg, SEED, 50)
    assert drawn_cfg is cfg
    assert drawn == {}


def test_default_stomach_draws_only_its_wet_layer_per_seed():
    """Wet mucosa by default: each seed draws its GGX layer's strength and roughness inside
    stomach.toml's ranges (the same for the same seed, other values for another seed), and
    nothing else."""
    cfg = config.load("stomach")
    (lo_s, hi_s), (lo_r, hi_r) = cfg.randomize.specular, cfg.randomize.roughness
    assert 0 < lo_s < hi_s <= 1 and 0 < lo_r < hi_r < 0.2
    drawn_cfg, drawn = randomize.draw(cfg, SEED, 50)
    assert set(drawn) == {"specular", "roughness"}
    assert lo_s <= drawn["specular"] <= hi_s and lo_r <= drawn["roughness"] <= hi_r
    assert (drawn_cfg.render.specular, drawn_cfg.render.roughness) == (drawn["specular"], drawn["roughness"])
    assert dataclasses.replace(drawn_cfg, render=cfg.render) == cfg
    assert randomize.draw(cfg, SEED, 7)[1] == drawn
    assert randomize.draw(cfg, SEED + 1, 50)[1]["specular"] != drawn["specular"]


def test_a_zero_width_range_gives_exactly_its_value():
    cfg = config.replace(config.load(), "randomize", fov_deg=(93.7, 93.7), gain=(1.1, 1.1))
    drawn_cfg, d = randomize.draw(cfg, SEED, 20)
    assert drawn_cfg.camera.fov_deg == 93.7
    assert d["gain"] == [1.1] * 20


def test_turning_one_key_on_does_not_change_the_others():
    base = config.replace(config.load(), "randomize", fov_deg=(80.0, 120.0))
    more = config.replace(base, "randomize", vignetting=(0.1, 0.6), specular=(0.0, 0.5))
    assert randomize.draw(base, SEED, 5)[1]["fov_deg"] == randomize.draw(more, SEED, 5)[1]["fov_deg"]


def test_drawing_does_not_touch_the_subject():
    """The subject (stomach, texture, path) of stomach_random seed s is stomach's seed s:
    randomisation draws from its own stream."""
    plain, rnd = small_config(), small_config(RANDOM)
    a = build_subject(plain, SEED, 4)
    b = build_subject(randomize.draw(rnd, SEED, 4)[0], SEED, 4)
    np.testing.assert_array_equal(a.poses, b.poses)
    np.testing.assert_array_equal(a.lumen.vertices, b.lumen.vertices)


@pytest.mark.parametrize("key, value, match", [
    ("fov_deg", (120.0, 90.0), "lo <= hi"),
    ("fov_deg", (90.0, 100.0, 110.0), "[lo, hi]"),
    ("fov_deg", (90.0, 180.0), "(0, 170)"),
    ("vignetting", (0.0, 1.0), "[0, 1)"),
    ("beam_width_deg", (30.0, 75.0), "beam_width_deg <= cutoff_deg"),
    ("mucosa_rgb", ((0.5, 0.5, 0.5), (0.4, 0.6, 0.6)), "lo <= hi"),
    ("blur_subframes", 0, "blur_subframes"),
    # lists, as a caller writes them (they used to skip every range check)
    ("fov_deg", [120.0, 90.0], "lo <= hi"),
    ("vignetting", [0.0, 5.0], "[0, 1)"),
    ("mucosa_rgb", [[0.5, 0.5, 0.5], [0.4, 0.6, 0.6]], "lo <= hi"),
    # np.arange(2.5) renders 3 sub-frames and the mean divides by 2.5
    ("blur_subframes", 2.5, "blur_subframes must be int"),
])
def test_bad_ranges_are_config_errors(key, value, match):
    with pytest.raises(ConfigError, match=match.replace("[", r"\[").replace("(", r"\(").replace(")", r"\)")):
        config.replace(config.load(), "randomize", **{key: value})


def test_replace_turns_list_ranges_into_tuples():
    cfg = config.replace(config.load(), "randomize", fov_deg=[90.0, 100.0],
                         mucosa_rgb=[[0.6, 0.3, 0.2], [0.8, 0.4, 0.3]])
    assert cfg.randomize.fov_deg == (90.0, 100.0)
    assert cfg.randomize.mucosa_rgb == ((0.6, 0.3, 0.2), (0.8, 0.4, 0.3))
    assert 90.0 <= randomize.draw(cfg, SEED, 2)[0].camera.fov_deg <= 100.0


@pytest.mark.parametrize("changes, match", [
    ({"vignetting": [0.0, 5.0]}, "randomize.vignetting must be"),
    ({"fov_deg": 100.0}, "randomize.fov_deg must be"),
    ({"blur_subframes": 2.5}, "integer"),
])
def test_check_refuses_ranges_that_are_not_tuples_and_fractional_subframes(changes, match):
    """Also a config built with dataclasses.replace (no type check) is caught by check()."""
    cfg = config.load()
    bad = dataclasses.replace(cfg, randomize=dataclasses.replace(cfg.randomize, **changes))
    with pytest.raises(ConfigError, match=match):
        config.check(bad, "test")


def test_feature_scale_makes_texture_features_larger():
    from sim.texture import make_albedo
    tex = config.load().texture
    small = dataclasses.replace(tex, width=128, height=64, scatter_mm=(0.0, 0.0, 0.0))   # the blur is in mm, not scaled
    grads = []
    for scale in (1.0, 2.0):
        albedo = make_albedo(dataclasses.replace(small, feature_scale=scale), np.random.default_rng(0))
        grads.append(np.abs(np.diff(albedo[..., 1], axis=1)).mean())
    assert grads[1] < 0.75 * grads[0]         # measured ratio 0.61 (seed 0), 0.59-0.65 over seeds 0-9


# --------------------------------------------------------------------------------------------
# Image effects


def test_sensor_with_everything_off_is_the_plain_exposure():
    x = np.random.default_rng(0).random((7, 9, 3), dtype=np.float32)
    out = sensor.Sensor(exposure=0.4735).apply(x, 3, noise_seed=5)
    assert out.dtype == np.float32
    assert np.array_equal(out, x * 0.4735)        # bit for bit what generate.py always wrote


@pytest.mark.parametrize("w, h", [(65, 57), (64, 56)])
def test_vignetting_darkens_corners_by_the_expected_factor(w, h):
    s = 0.35
    flat = np.full((h, w, 3), 0.5, np.float32)
    out = sensor.Sensor(exposure=1.0, vignetting=s).apply(flat, 0, noise_seed=0)
    centre = out[(h - 1) // 2:h // 2 + 1, (w - 1) // 2:w // 2 + 1].mean()
    assert centre == pytest.approx(0.5, rel=2e-3)
    for corner in (out[0, 0], out[0, -1], out[-1, 0], out[-1, -1]):
        np.testing.assert_allclose(corner, 0.5 * (1 - s), rtol=1e-6)
    # monotone along the diagonal from the centre out
    diag = out[np.arange(h // 2, h), np.linspace(w // 2, w - 1, h - h // 2).astype(int), 0]
    assert (np.diff(diag) <= 1e-7).all()


def test_noise_has_the_expected_std_and_is_seeded_per_frame():
    shot, read, level = 0.02, 0.01, 0.25
    flat = np.full((200, 200, 3), level, np.float32)
    chain = sensor.Sensor(exposure=1.0, shot_noise=shot, read_noise=read)
    a = chain.apply(flat, 0, noise_seed=frame_seed(SEED, 0, 3))
    expected = np.sqrt(shot ** 2 * level + read ** 2)
    # measured: std within 0.15 % and the mean 0.85 sigma off (|z| <= 1.7 and std within 0.5 %
    # over seeds 11-20); the bright frame's std within 0.6 % over noise seeds 1-10. RNG draws
    # are the same on the AVX2 stack.
    assert a.std() == pytest.approx(expected, rel=0.02)
    assert a.mean() == pytest.approx(level, abs=3 * expected / np.sqrt(a.size))
    assert np.array_equal(a, chain.apply(flat, 0, noise_seed=frame_seed(SEED, 0, 3)))
    assert not np.array_equal(a, chain.apply(flat, 1, noise_seed=frame_seed(SEED, 1, 3)))
    # brighter signal, more noise (shot noise grows with the signal)
    bright = chain.apply(np.full_like(flat, 0.9), 0, noise_seed=1)
    assert bright.std() == pytest.approx(np.sqrt(shot ** 2 * 0.9 + read ** 2), rel=0.02)


def test_gain_walk_stays_within_its_bounds_and_drifts_smoothly():
    lo, hi = 0.8, 1.25
    normals = np.random.default_rng(0).standard_normal(5000)
    g = np.array(randomize.gain_walk((lo, hi), 0.05, 0.5, normals))   # a fast walk: it hits both bounds
    # measured over seeds 0-9: min within 0.03 % of lo and max of hi (bar 2 %), largest step
    # 0.16-0.20 (0.3), lag-1 correlation 0.85-0.88 (0.7); seed 0: 0.85
    assert len(g) == 5000
    assert g.min() >= lo and g.max() <= hi
    assert g.min() < lo * 1.02 and g.max() > hi / 1.02
    step = np.abs(np.diff(np.log(g)))
    assert step.max() < 6 * 0.05
    # smooth: consecutive changes are strongly correlated (an AR(1) change, not white flicker)
    d = np.diff(np.log(g))
    inside = (g[1:-1] > lo * 1.05) & (g[1:-1] < hi / 1.05)
    assert np.corrcoef(d[:-1][inside], d[1:][inside])[0, 1] > 0.7


def test_gain_amplifies_the_noise_as_a_camera_gain_does():
    """Noise is added at the sensor, the gain after it: for signal x before the gain g, the
    output variance is g^2 (shot^2 x + read^2), so its std scales with g (an exposure-like gain,
    before the noise, would give sqrt(shot^2 g x + read^2) instead)."""
    shot, read, level = 0.02, 0.01, 0.25
    flat = np.full((200, 200, 3), level, np.float32)
    chain = sensor.Sensor(exposure=1.0, gain=(1.0, 2.0), shot_noise=shot, read_noise=read)
    a, b = chain.apply(flat, 0, noise_seed=7), chain.apply(flat, 1, noise_seed=7)
    expected = np.sqrt(shot ** 2 * level + read ** 2)
    assert a.std() == pytest.approx(expected, rel=0.02)
    assert b.std() == pytest.approx(2 * expected, rel=0.02)
    assert b.mean() == pytest.approx(2 * level, rel=1e-3)


def test_gain_multiplies_the_exposure_per_frame():
    x = np.full((4, 4, 3), 0.5, np.float32)
    chain = sensor.Sensor(exposure=0.8, gain=(1.0, 1.2))
    np.testing.assert_allclose(chain.apply(x, 1, 0), 0.5 * 0.8 * 1.2, rtol=1e-6)


def test_pose_at_interpolates_and_keeps_frame_poses():
    from warp_numpy import rotation
    P0 = np.eye(4)
    P1 = rotation([0, 1, 0], 4.0)
    P1[:3, 3] = [2.0, 0.0, 1.0]
    poses = np.stack([P0, P1])
    assert np.array_equal(sensor.pose_at(poses, 1.0), P1)
    mid = sensor.pose_at(poses, 0.5)
    np.testing.assert_allclose(mid[:3, :3], rotation([0, 1, 0], 2.0)[:3, :3], atol=1e-12)
    np.testing.assert_allclose(mid[:3, 3], [1.0, 0.0, 0.5])
    ahead = sensor.pose_at(poses, 1.5)                   # past the end: the last segment goes on
    np.testing.assert_allclose(ahead[:3, :3], rotation([0, 1, 0], 6.0)[:3, :3], atol=1e-12)
    sub = sensor.subframe_poses(poses, 1, 0.5, 4)        # centred on frame 1
    np.testing.assert_allclose(sub[:, :3, 3].mean(axis=0), P1[:3, 3], atol=1e-12)


@pytest.fixture(scope="module")
def blur_scene():
    cfg = small_config(spp=8)
    subject = build_subject(cfg, SEED, 6)
    return make_renderer(cfg, subject), subject.poses


def sharpness(img: np.ndarray) -> float:
    return float(np.abs(np.diff(img, axis=1)).mean() + np.abs(np.diff(img, axis=0)).mean())


def test_motion_blur_of_a_static_camera_is_the_sharp_image(blur_scene):
    renderer, poses = blur_scene
    static = np.repeat(poses[2:3], 3, axis=0)
    blur = {"motion_blur": 1.0, "blur_subframes": 4}
    sharp = render_frame(renderer, static, 1, SEED, {})
    blurred = render_frame(renderer, static, 1, SEED, blur)
    assert not np.array_equal(sharp, blurred)           # other samples: it did render sub-frames
    # measured: difference 0.5 % of the mean (bar 3 %), sharpness within 0.34 % (10 %)
    assert np.abs(blurred - sharp).mean() < 0.03 * sharp.mean()   # only sampling noise differs
    assert sharpness(blurred) == pytest.approx(sharpness(sharp), rel=0.1)


def test_motion_blur_of_a_moving_camera_is_blurrier(blur_scene):
    from warp_numpy import rotation
    renderer, poses = blur_scene
    centre = poses[2]
    moving = np.stack([centre @ rotation([0, 1, 0], -10.0), centre, centre @ rotation([0, 1, 0], 10.0)])
    blur = {"motion_blur": 1.0, "blur_subframes": 4}
    sharp = render_frame(renderer, moving, 1, SEED, {})
    blurred = render_frame(renderer, moving, 1, SEED, blur)
    static = render_frame(renderer, np.repeat(centre[None], 3, axis=0), 1, SEED, blur)
    # measured: sharpness 0.73 of the sharp frame's (bar 0.85), difference 7.0x the static one (3x)
    assert sharpness(blurred) < 0.85 * sharpness(sharp)
    assert np.abs(blurred - sharp).mean() > 3 * np.abs(static - sharp).mean()


# --------------------------------------------------------------------------------------------
# Lens


def pattern(K: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """A smooth test pattern that is a function of the ray (normalised coordinates), seen by
    the pinhole K: the same scene whatever pinhole looks at it."""
    w, h = size
    rays = camera.pixel_rays(K, w, h)
    x, y = rays[..., 0], rays[..., 1]
    img = 0.5 + 0.4 * np.sin(9 * x) * np.cos(7 * y)
    return np.repeat(img[..., None], 3, axis=2).astype(np.float32)


def lens_optics(fov=100.0, size=(96, 80)):
    K_raw = camera.intrinsics(*size, fov)
    return sensor.make_optics(K_raw, size, Lens("OPENCV", (-0.07, 0.01, 0.0015, -0.001)))


def test_optics_pinholes_are_centred_and_the_render_covers_the_raw_sensor():
    o = lens_optics()
    for K, (w, h) in ((o.K_render, o.size_render), (o.K_out, o.size_raw)):
        assert K[0, 0] == K[1, 1]
        assert (K[0, 2], K[1, 2]) == ((w - 1) / 2, (h - 1) / 2)
    assert lenses.sampled_inside(*o.distort_maps, o.size_render).all()
    assert lenses.sampled_inside(*o.undistort_maps, o.size_raw).all()


def test_distortion_then_undistortion_returns_the_pattern():
    o = lens_optics()
    wide = pattern(o.K_render, o.size_render)
    chain = sensor.Sensor(exposure=1.0, optics=o)
    out = chain.apply(wide, 0, noise_seed=0)
    expected = pattern(o.K_out, o.size_raw)
    h, w = out.shape[:2]
    interior = (slice(3, h - 3), slice(3, w - 3))
    assert np.abs(out - expected)[interior].max() < 0.03
    assert np.abs(out - expected)[interior].mean() < 0.005
    # the raw image is the distorted view, not the pinhole one: the lens does something
    raw = lenses.remap(wide, *o.distort_maps)
    assert np.abs(raw - pattern(o.K_raw, o.size_raw))[interior].mean() > 0.02


def test_too_strong_a_lens_is_refused():
    K_raw = camera.intrinsics(96, 80, 115.0)
    with pytest.raises(EndosimError, match="folds over"):
        sensor.make_optics(K_raw, (96, 80), Lens("OPENCV", (-0.2, 0.0, 0.0, 0.0)))


def test_every_corner_of_stomach_randoms_lens_ranges_is_usable():
    """At each of the 32 corners of the fov x k1 x k2 x p1 x p2 ranges the optics keep their
    promises: the output pinhole samples only inside the raw image, every raw pixel's bilinear
    taps lie inside the wide render, and (barrel lenses: the raw image sees wider than its own
    pinhole) the output focal length is a little shorter than the raw one, never longer."""
    import itertools
    rz, cam = random_cfg().randomize, config.load().camera
    size = (cam.width, cam.height)
    corners = list(itertools.product(rz.fov_deg, rz.lens_k1, rz.lens_k2, rz.lens_p1, rz.lens_p2))
    assert len(corners) == 2 ** 5
    for fov, *k in corners:
        K_raw = camera.intrinsics(*size, fov)
        o = sensor.make_optics(K_raw, size, Lens("OPENCV", tuple(k)))
        assert lenses.sampled_inside(*o.undistort_maps, o.size_raw).all()
        assert lenses.sampled_inside(*o.distort_maps, o.size_render).all()
        assert o.size_render[0] > size[0] and o.size_render[1] > size[1]
        assert 0.85 < o.K_out[0, 0] / K_raw[0, 0] < 1.0, (fov, k)


def test_stomach_randoms_lens_is_barrel_at_the_raw_corners():
    """r_d / r_u < 1 at the raw image's corners (and so everywhere inside: with k1 < 0 < k2 the
    radial factor 1 + k1 r^2 + k2 r^4 only grows outward past its minimum, it stays < 1 while
    k1 + k2 r^2 < 0) for every corner of the fov x k1 x k2 x p1 x p2 ranges."""
    import itertools
    rz, cam = random_cfg().randomize, config.load().camera
    w, h = cam.width, cam.height
    corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], float)
    for fov, *k in itertools.product(rz.fov_deg, rz.lens_k1, rz.lens_k2, rz.lens_p1, rz.lens_p2):
        K = camera.intrinsics(w, h, fov)
        xy_d = (corners - K[:2, 2]) / K[0, 0]
        xy_u = lenses.undistort_points(xy_d, Lens("OPENCV", tuple(k)))
        ratio = np.linalg.norm(xy_d, axis=1) / np.linalg.norm(xy_u, axis=1)
        assert (ratio < 1).all(), (fov, k, ratio)


@pytest.mark.parametrize("fov, k", [
    (100.0, (-0.07, 0.01, 0.0015, -0.001)),     # strong barrel: the output pinhole is wider than raw
    (115.0, (-0.03, 0.005, 0.002, 0.002)),      # weak barrel: raw pixels are densest near the corners
])
def test_the_render_resolves_what_the_raw_pixels_sample(fov, k):
    """Neighbouring raw pixels look up render pixels at least one render pixel apart: the wide
    render is at least as fine as the raw sensor's sampling anywhere on it."""
    size = (96, 80)
    o = sensor.make_optics(camera.intrinsics(*size, fov), size, Lens("OPENCV", k))
    mx, my = (m.astype(np.float64) for m in o.distort_maps)
    step_u = np.hypot(np.diff(mx, axis=1), np.diff(my, axis=1))
    step_v = np.hypot(np.diff(mx, axis=0), np.diff(my, axis=0))
    assert min(step_u.min(), step_v.min()) >= 1 - 1e-4


def test_lens_image_is_the_output_pinholes_image():
    """A frame through the lens chain (no noise) matches a direct render at the output K."""
    cfg = small_config(spp=8, width=96, height=80)
    subject = build_subject(cfg, SEED, 2)
    o = lens_optics(cfg.camera.fov_deg, (96, 80))
    wide = make_renderer(cfg, subject, o.K_render, o.size_render)
    wide.set_pose(subject.poses[0])
    through = sensor.Sensor(exposure=1.0, optics=o).apply(wide.rgb(seed=1), 0, noise_seed=0)
    direct = {}
    for name, K in (("out", o.K_out), ("raw", o.K_raw)):
        r = make_renderer(cfg, dataclasses.replace(subject, K=K))
        r.set_pose(subject.poses[0])
        direct[name] = r.rgb(seed=1)
    inner = (slice(4, -4), slice(4, -4))
    err_out = np.abs(through - direct["out"])[inner].mean()
    err_raw = np.abs(through - direct["raw"])[inner].mean()
    assert err_out < 0.1 * direct["out"].mean()
    assert err_out < 0.5 * err_raw            # the K that meta.json records is the right one


# --------------------------------------------------------------------------------------------
# Sequences


@pytest.fixture(scope="module")
def random_seq(tmp_path_factory):
    out = tmp_path_factory.mktemp("random") / "seq"
    generate_sequence(small_config(RANDOM, 96, 80, spp=4), SEED, out, 5, progress=False)
    return out


def test_subframe_seeds_have_their_own_stream():
    """Sub-frame k of frame i is seeded by (seed, SUBFRAME_STREAM, i, k), not by stream 4 + k:
    no sub-frame (up to the 64 allowed) shares a seed with another frame stream."""
    others = {frame_seed(SEED, i, s) for i in range(5) for s in range(100) if s != SUBFRAME_STREAM}
    subs = {subframe_seed(SEED, i, k) for i in range(5) for k in range(64)}
    assert len(subs) == 5 * 64
    assert not subs & others


def test_stomach_random_writes_a_valid_sequence_with_its_draws_in_meta(random_seq):
    summary = validate(random_seq)
    assert summary["frames"] == 5 and (summary["width"], summary["height"]) == (96, 80)
    cfg = small_config(RANDOM, 96, 80, spp=4)
    meta = fmt.read_meta(random_seq)
    drawn_cfg, drawn = randomize.draw(cfg, SEED, 5)
    rec = meta["source"]["randomization"]
    assert rec == json.loads(json.dumps(drawn))
    assert meta["source"]["config"] == config.to_dict(cfg)          # the ranges
    assert meta["light"]["cutoff_deg"] == drawn["cutoff_deg"]
    # K is the output pinhole of the drawn lens, not the raw camera's
    o = sensor.make_optics(camera.intrinsics(96, 80, drawn["fov_deg"]), (96, 80), Lens.from_dict(drawn["lens"]))
    np.testing.assert_allclose(meta["K"], o.K_out)
    raw = meta["source"]["raw_camera"]
    assert raw["lens"] == drawn["lens"] and np.allclose(raw["K_raw"], o.K_raw)
    # the samples actually taken: spp 4 split among 3 sub-frames is 3 x 1
    assert drawn["motion_blur"] > 0 and drawn["blur_subframes"] == 3
    assert (meta["light"]["spp"], meta["light"]["blur_subframes"], meta["light"]["spp_per_subframe"]) == (3, 3, 1)


def mesh_z(seq, K: np.ndarray, i: int, pixels: np.ndarray) -> np.ndarray:
    """z-depth of mesh.ply through the given pixel centres (N, 2) of frame i with intrinsics K,
    cast by trimesh: independent of the renderer that wrote the depth."""
    import trimesh
    mesh = trimesh.load(seq.mesh_path, process=False)
    rays = np.c_[(pixels - K[:2, 2]) / np.diag(K)[:2], np.ones(len(pixels))]
    P = seq.poses[i]
    origins = np.repeat(P[None, :3, 3], len(rays), axis=0)
    locations, index, _ = mesh.ray.intersects_location(origins, rays @ P[:3, :3].T, multiple_hits=False)
    z = np.zeros(len(rays))
    z[index] = ((locations - P[:3, 3]) @ P[:3, :3])[:, 2]
    return z


def test_stomach_random_depth_is_exact_for_the_output_K(random_seq):
    """Depth is z-depth for the K in meta.json (the output pinhole of the drawn lens): casting
    mesh.ply with that K through a grid of pixel centres, corners included, gives the stored
    depth; with the raw camera's K (a forgotten undistortion) it does not."""
    seq = fmt.read_sequence(random_seq)
    u, v = np.meshgrid(np.linspace(0, seq.width - 1, 12), np.linspace(0, seq.height - 1, 10))
    pixels = np.c_[u.ravel(), v.ravel()].round()
    raw_K = np.array(seq.meta["source"]["raw_camera"]["K_raw"])
    for i in (0, len(seq) - 1):
        stored = seq.depth(i)[pixels[:, 1].astype(int), pixels[:, 0].astype(int)]
        assert (stored > 0).all()
        np.testing.assert_allclose(mesh_z(seq, seq.K, i, pixels), stored, rtol=1e-4)
        wrong = np.abs(mesh_z(seq, raw_K, i, pixels) - stored) / stored
        assert np.median(wrong) > 0.01


def test_unrandomised_render_is_the_plain_pipeline(tmp_path):
    """stomach.toml with every range off (its wet-layer draw too) renders exactly what
    build_subject + Renderer + the auto-exposure loop over each frame's metering + the tone
    curve + srgb_encode give without any randomisation code in between."""
    cfg = dry(small_config())
    out = tmp_path / "seq"
    generate_sequence(cfg, SEED, out, 3, progress=False)
    seq = fmt.read_sequence(out)
    subject = build_subject(cfg, SEED, 3)
    r = make_renderer(cfg, subject)
    knee, gamma = tone_params(cfg)
    depths = r.depths(subject.poses)
    linears = []
    for i in range(3):
        r.set_pose(subject.poses[i])
        linears.append(r.rgb(seed=frame_seed(SEED, i)))
    exposures = auto_exposure([meter_exposure(x, cfg) for x in linears], cfg.trajectory.fps,
                              cfg.render.exposure_time_constant)
    assert cfg.render.exposure_time_constant > 0 and seq.meta["exposures"] == exposures
    for i, (linear, exposure) in enumerate(zip(linears, exposures)):
        expected = srgb_encode(sensor.tone_curve(linear * exposure, knee, gamma))
        assert np.array_equal(seq.rgb(i), expected)
        assert np.array_equal(seq.depth(i), depths[i])
    assert fmt.read_meta(out)["source"]["randomization"] == {}


def test_stomach_random_pngs_carry_the_drawn_effects(tmp_path):
    """The PNGs are the drawn effects applied to the drawn scene: frame 0 rebuilt from
    render_frame + Sensor.from_drawn(meta's draws, meta's exposure, the drawn lens) + srgb_encode
    is the stored PNG byte for byte, and differs from the frame without those effects."""
    cfg = small_config(RANDOM)
    out = tmp_path / "seq"
    generate_sequence(cfg, SEED, out, 3, progress=False)
    seq = fmt.read_sequence(out)
    drawn = seq.meta["source"]["randomization"]
    exposure = seq.meta["exposures"][0]
    cfg_drawn = randomize.draw(cfg, SEED, 3)[0]
    subject = build_subject(cfg_drawn, SEED, 3)
    w, h = cfg.camera.width, cfg.camera.height
    optics = sensor.make_optics(camera.intrinsics(w, h, drawn["fov_deg"]), (w, h), Lens.from_dict(drawn["lens"]))
    r = make_renderer(cfg_drawn, subject, optics.K_render, optics.size_render)
    noise_seed = frame_seed(SEED, 0, NOISE_STREAM)
    blurred = render_frame(r, subject.poses, 0, SEED, drawn)
    tone = tone_params(cfg_drawn)
    chain = sensor.Sensor.from_drawn(drawn, exposure, optics, tone)
    png = seq.rgb(0)
    assert np.array_equal(png, srgb_encode(chain.apply(blurred, 0, noise_seed)))
    sharp = render_frame(r, subject.poses, 0, SEED, {})
    no_effects = sensor.Sensor.from_drawn({}, exposure, optics, tone)   # the lens and the tone curve only
    assert not np.array_equal(png, srgb_encode(no_effects.apply(sharp, 0, noise_seed)))
    assert not np.array_equal(png, srgb_encode(chain.apply(sharp, 0, noise_seed)))      # no blur
    assert not np.array_equal(png, srgb_encode(no_effects.apply(blurred, 0, noise_seed)))  # no sensor


def test_resume_with_other_drawn_values_is_refused(random_seq, monkeypatch):
    """Same config and seed, but the draws came out differently (say, a new endosim): refused."""
    real = randomize.draw

    def other(cfg, seed, frames):
        c, d = real(cfg, seed, frames)
        return c, {**d, "vignetting": d["vignetting"] + 0.01}

    monkeypatch.setattr(randomize, "draw", other)
    with pytest.raises(EndosimError, match="randomization"):
        generate_sequence(small_config(RANDOM, 96, 80, spp=4), SEED, random_seq, 5, progress=False)


def test_a_lens_that_folds_over_is_refused_before_the_folder_is_touched(tmp_path):
    cfg = config.replace(small_config(), "randomize", fov_deg=(115.0, 115.0), lens_k1=(-0.3, -0.3))
    out = tmp_path / "seq"
    with pytest.raises(EndosimError, match="folds over"):
        generate_sequence(cfg, SEED, out, 2, progress=False)
    assert not out.exists()
