"""Depth split by field angle (train.field_angle) on synthetic cases with known answers, pooled
exactly over sequences, and the fisheye twin of the paper's subjects (same stomach and path)."""

from __future__ import annotations

import numpy as np
import pytest

from endosim import config
from train.field_angle import flat, split_by_field_angle
from train.pooling import pooled_field_angle


def synthetic(frames: int = 3, h: int = 8, w: int = 10):
    """theta grows with the column (0..90 deg); reference range 20..40 mm."""
    theta = np.broadcast_to(np.linspace(0.0, 90.0, w), (h, w)).copy()
    rng = np.random.default_rng(0)
    ref = rng.uniform(20.0, 40.0, (frames, h, w))
    return theta, ref


def test_a_prediction_exact_inside_and_wrong_outside():
    theta, ref = synthetic()
    inner = theta <= 50.0
    pred = np.where(inner, ref, 2.0 * ref)           # exact in the pinhole's cone, twice too far out of it
    split = split_by_field_angle(pred, ref, theta, scale=1.0)
    assert split["half_fov_deg"] == 50.0
    assert split["inner"]["a1"] == 1.0 and split["inner"]["rel_mean"] == pytest.approx(0.0, abs=1e-12)
    assert split["outer"]["a1"] == 0.0 and split["outer"]["rel_mean"] == pytest.approx(1.0)
    assert split["inner"]["pixels"] == 3 * 8 * int(inner[0].sum())
    assert split["inner"]["pixels"] + split["outer"]["pixels"] == ref.size
    # the inner cone on its own scale: exact too, whatever the outer pixels did
    assert split["inner_alone"]["a1"] == 1.0 and split["inner_alone"]["scale"] == pytest.approx(1.0)
    # read as z-depth (range = z / cos theta), the same prediction is too far by 1 / cos theta
    cos = np.cos(np.radians(theta[inner]))
    assert split["inner_as_z"]["a1"] < 1.0
    # a z-depth prediction is exact when read as z, not when read as range
    z = split_by_field_angle(ref * np.cos(np.radians(theta)), ref, theta, scale=1.0)
    assert z["inner_as_z"]["a1"] == 1.0 and z["inner_as_z"]["rel_mean"] == pytest.approx(0.0, abs=1e-12)
    assert z["inner_alone"]["a1"] < 1.0 and cos.min() < 0.8
    # another angle moves the boundary; an angle past every ray leaves the outer region empty
    wide = split_by_field_angle(pred, ref, theta, scale=1.0, half_fov_deg=95.0)
    assert wide["outer"] == {"pixels": 0} and wide["inner"]["a1"] < 1.0
    assert np.isnan(flat(wide)["outer_a1"]) and flat(wide)["half_fov_deg"] == 95.0


def test_regions_share_the_sequence_scale():
    theta, ref = synthetic()
    pred = 0.5 * ref                                  # right shape, half the scale
    split = split_by_field_angle(pred, ref, theta, scale=2.0)
    assert split["inner"]["a1"] == 1.0 and split["outer"]["a1"] == 1.0
    off = split_by_field_angle(pred, ref, theta, scale=1.0)   # a wrong sequence scale hurts both
    assert off["inner"]["a1"] == 0.0 and off["outer"]["a1"] == 0.0
    assert off["inner_alone"]["a1"] == 1.0                    # its own fit recovers the 2


def test_pooling_counts_every_pixel_once():
    theta, ref_a = synthetic(frames=2)
    _, ref_b = synthetic(frames=5)
    pred_a = np.where(theta <= 50, ref_a, 1.3 * ref_a)       # a1 1 inside, 0 outside
    pred_b = np.where(theta <= 50, 1.3 * ref_b, ref_b)       # the other way round
    entries = [{"field_angle": split_by_field_angle(p, r, theta, 1.0)} for p, r in ((pred_a, ref_a), (pred_b, ref_b))]
    pooled = pooled_field_angle(entries)
    n_in = int((theta <= 50).sum())                          # per frame
    assert pooled["inner_pixels"] == 7 * n_in
    assert pooled["inner_a1"] == pytest.approx(2 / 7)         # 2 of 7 frames exact inside
    assert pooled["outer_a1"] == pytest.approx(5 / 7)
    assert pooled["inner_rel_mean"] == pytest.approx(0.3 * 5 / 7)
    entries[1]["field_angle"]["half_fov_deg"] = 40.0
    with pytest.raises(Exception, match="different angles"):
        pooled_field_angle(entries)


def test_the_fisheye_preset_renders_the_same_subjects():
    """`endosim dataset --scene stomach_fisheye` with the medium preset's size draws the same
    stomach, texture and path per seed as the pinhole one: the presets differ only in how the
    scene is seen (camera, light beam, samples per pixel), and build_subject draws the camera
    last."""
    from sim.generate import build_subject
    pinhole, fisheye = (config.replace(config.load(s), "camera", width=160, height=128)
                        for s in ("stomach", "stomach_fisheye"))
    a, b = config.to_dict(pinhole), config.to_dict(fisheye)
    assert {k for k in a if a[k] != b[k]} - {"name"} == {"camera", "light", "render"}
    for seed in (3,):                                 # subject 3 of dataset seed 0
        p, f = build_subject(pinhole, seed, 20), build_subject(fisheye, seed, 20)
        np.testing.assert_array_equal(p.poses, f.poses)
        np.testing.assert_array_equal(p.albedo, f.albedo)
        np.testing.assert_array_equal(p.surfaces.vertices, f.surfaces.vertices)
        assert p.lens.is_pinhole and f.lens.model == "OPENCV_FISHEYE"
