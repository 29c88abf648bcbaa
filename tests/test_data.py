"""Triplets from sequence folders: normalised units, resizing that keeps pixel centres, and the
ground truth still consistent after resizing."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from endosim import EndosimError, format as fmt
from train.data import TripletDataset, resize_depth, resize_intrinsics, select_channels
from warp_numpy import warp


def test_resize_intrinsics_by_hand():
    K = np.array([[100.0, 0, 143.5], [0, 100.0, 127.5], [0, 0, 1]])   # centred 288 x 256
    K2 = resize_intrinsics(K, (288, 256), (144, 64))
    # a centred camera stays centred: cx' = (W' - 1) / 2, cy' = (H' - 1) / 2
    np.testing.assert_allclose(K2, [[50.0, 0, 71.5], [0, 25.0, 31.5], [0, 0, 1]])


def test_resize_intrinsics_moves_projections_with_the_pixel_grid():
    """A point projecting to old pixel coordinate u lands at u' = (u + 0.5) s - 0.5."""
    K = np.array([[80.0, 0, 40.0], [0, 90.0, 30.0], [0, 0, 1]])
    K2 = resize_intrinsics(K, (100, 60), (40, 45))
    X = np.array([3.0, -2.0, 20.0])
    u, v = (K @ X)[:2] / X[2]
    u2, v2 = (K2 @ X)[:2] / X[2]
    assert u2 == pytest.approx((u + 0.5) * 0.4 - 0.5)
    assert v2 == pytest.approx((v + 0.5) * 0.75 - 0.5)


def test_resize_depth_of_a_plane_is_exact_and_edges_are_dropped():
    # a tilted plane: z linear in u and v, so bilinear interpolation at the new centres is exact
    u, v = np.meshgrid(np.arange(12.0), np.arange(8.0))
    z = 20.0 + 0.5 * u + 0.25 * v
    out = resize_depth(torch.tensor(z, dtype=torch.float32)[None], (6, 4))[0].numpy()
    u2, v2 = np.meshgrid((np.arange(6) + 0.5) * 2 - 0.5, (np.arange(4) + 0.5) * 2 - 0.5)
    np.testing.assert_allclose(out, 20.0 + 0.5 * u2 + 0.25 * v2, rtol=1e-6)
    # a depth step and an invalid pixel: no invented surface in between
    z[:, 7:] += 30.0              # new column 3 sits at old u = 6.5, across the step
    z[0, 0] = 0.0
    out = resize_depth(torch.tensor(z, dtype=torch.float32)[None], (6, 4))[0].numpy()
    assert out[0, 0] == 0 and (out[:, 3] == 0).all() and (out[:, 2] > 0).all() and (out[:, 4] > 0).all()


def test_channels():
    rgb = torch.rand(3, 4, 5)
    assert torch.equal(select_channels(rgb, "red"), rgb[:1])
    assert select_channels(rgb, "gray").shape == (1, 4, 5)
    assert torch.equal(select_channels(rgb, "rgb"), rgb)
    with pytest.raises(EndosimError, match="red"):
        select_channels(rgb, "blue")


def test_triplets_carry_the_ground_truth_in_normalised_units(flat_sequence):
    seq = fmt.read_sequence(flat_sequence)
    ds = TripletDataset([flat_sequence], channels="rgb")
    assert len(ds) == len(seq) - 2
    item = ds[0]                                            # target is frame 1
    assert item["frame"] == 1
    s = ds.depth_scale
    valid = seq.depth(1) > 0
    # the median over 5 evenly spaced frames of 16: 0, 3, 7, 11, 15
    assert s == pytest.approx(np.median(np.concatenate([seq.depth(i)[seq.depth(i) > 0]
                                                        for i in (0, 3, 7, 11, 15)])), rel=1e-6)
    np.testing.assert_allclose(item["depth"][0].numpy() * s, seq.depth(1), rtol=1e-6)
    T = np.linalg.inv(seq.poses[0]) @ seq.poses[1]
    np.testing.assert_allclose(item["T_prev_t"][:3, :3].numpy(), T[:3, :3], atol=1e-6)
    np.testing.assert_allclose(item["T_prev_t"][:3, 3].numpy() * s, T[:3, 3], atol=1e-4)
    np.testing.assert_allclose(item["target"].permute(1, 2, 0).numpy(), seq.rgb(1) / 255.0, atol=1e-7)
    assert valid.mean() > 0.99


def test_ground_truth_stays_consistent_after_resizing(flat_sequence):
    """At half size (and at a non-uniform 3x / 4x reduction) warping next into target with the
    resized depth, rescaled K and the poses still reproduces the target; the K of the original
    size does clearly worse. (A principal point off by a fraction of a pixel hardly changes a
    warp between nearby frames: test_resize_intrinsics_* pin the centres instead.)"""
    for size in ((144, 128), (96, 64)):
        ds = TripletDataset([flat_sequence], size=size, channels="rgb")
        item = ds[2]
        tgt = item["target"].permute(1, 2, 0).numpy()
        src = item["next"].permute(1, 2, 0).numpy()
        depth = item["depth"][0].numpy()
        T = item["T_next_t"].numpy().astype(np.float64)
        K = item["K"].numpy().astype(np.float64)
        warped, valid = warp(src, depth, T, K)
        good = np.abs(warped - tgt)[valid].mean()
        assert good < 0.02, (size, good)
        K_native = ds.sequences[0].K
        warped, valid = warp(src, depth, T, K_native)
        assert np.abs(warped - tgt)[valid].mean() > 1.5 * good


def test_stride_spaces_the_sources(flat_sequence):
    seq = fmt.read_sequence(flat_sequence)
    ds = TripletDataset([flat_sequence], channels="rgb", stride=4)
    assert len(ds) == len(seq) - 8
    item = ds[0]
    assert item["frame"] == 4
    np.testing.assert_allclose(item["prev"].permute(1, 2, 0).numpy(), seq.rgb(0) / 255.0, atol=1e-7)
    np.testing.assert_allclose(item["next"].permute(1, 2, 0).numpy(), seq.rgb(8) / 255.0, atol=1e-7)
    T = np.linalg.inv(seq.poses[8]) @ seq.poses[4]
    np.testing.assert_allclose(item["T_next_t"][:3, :3].numpy(), T[:3, :3], atol=1e-6)


def test_set_stride_respaces_the_sources_and_keeps_the_cache(flat_sequence):
    """A stride curriculum changes the stride between epochs: the triplets and their poses
    follow, frames already decoded are not decoded again."""
    seq = fmt.read_sequence(flat_sequence)
    ds = TripletDataset([flat_sequence], channels="rgb", stride=1)
    first = ds[0]
    assert first["frame"] == 1 and len(ds) == len(seq) - 2
    ds.set_stride(4)
    item = ds[0]
    assert len(ds) == len(seq) - 8 and item["frame"] == 4
    np.testing.assert_allclose(item["next"].permute(1, 2, 0).numpy(), seq.rgb(8) / 255.0, atol=1e-7)
    T = np.linalg.inv(seq.poses[8]) @ seq.poses[4]
    np.testing.assert_allclose(item["T_next_t"][:3, :3].numpy(), T[:3, :3], atol=1e-6)
    assert ds.image(0, 0) is ds.image(0, 0)                 # kept from the stride-1 epoch
    with pytest.raises(EndosimError, match="no triplets at stride 8: .* 17 frames"):
        ds.set_stride(8)
    assert ds.stride == 4 and len(ds) == len(seq) - 8       # a refused stride changes nothing


def test_augmentation_is_the_same_for_the_three_frames(flat_sequence):
    plain = TripletDataset([flat_sequence], channels="red")[3]
    aug = TripletDataset([flat_sequence], channels="red", augment=True, seed=5)[3]
    # every item is augmented: seed 5 draws gain, contrast, gamma 0.87, 0.95, 0.95 for item 3;
    # over seeds 0-9 (items 0, 2, 3) the largest factor is never nearer 1 than 0.063
    assert not torch.allclose(plain["target"], aug["aug_target"])
    # one monotone intensity map for all frames: pixels equal in plain are equal in aug
    a, b = plain["target"].flatten(), aug["aug_target"].flatten()
    order = torch.argsort(a)
    assert (torch.diff(b[order]) >= -1e-6).all()
    # the next frame goes through the same map: its pixels fall exactly on the target's curve
    # wherever the target has the same 8-bit level (np.interp would clamp outside its range)
    a2, b2 = plain["next"].flatten(), aug["aug_next"].flatten()
    known = np.isin(a2.numpy(), a.numpy())
    assert known.mean() > 0.99
    curve = np.interp(a2.numpy()[known], a[order].numpy(), b[order].numpy())
    assert np.abs(curve - b2.numpy()[known]).max() < 1e-5


def test_too_short_sequence_is_refused(tmp_path, flat_sequence):
    import shutil
    short = tmp_path / "short"
    shutil.copytree(flat_sequence, short)
    meta = fmt.read_meta(short)
    meta["frames"] = 2
    meta["exposures"] = meta["exposures"][:2]
    fmt.write_meta(short, meta)
    ts, poses = fmt.read_poses(short / "poses.txt")
    fmt.write_poses(short, ts[:2], poses[:2])
    for i in range(2, 16):
        fmt.rgb_path(short, i).unlink()
        fmt.depth_path(short, i).unlink()
    with pytest.raises(EndosimError, match="3 frames"):
        TripletDataset([short])
    with pytest.raises(EndosimError, match="17 frames"):
        TripletDataset([flat_sequence], stride=8)


def test_augmentation_only_changes_what_the_networks_see(flat_sequence):
    """The losses read the clean frames (monodepth2): with augment on, prev/target/next are the
    stored frames, the augmented ones come under aug_*, and the loss at the ground truth does
    not change; the model's forward sees the augmented frames."""
    from train.losses import method_loss
    from train.networks import DepthPoseModel
    plain_ds = TripletDataset([flat_sequence], channels="red", stride=4)
    aug_ds = TripletDataset([flat_sequence], channels="red", stride=4, augment=True, seed=5)
    assert "aug_target" not in plain_ds[0]
    items = [0, 2]
    plain = torch.utils.data.default_collate([plain_ds[i] for i in items])
    aug = torch.utils.data.default_collate([aug_ds[i] for i in items])
    for k in ("prev", "target", "next"):
        assert torch.equal(plain[k], aug[k])
        assert not torch.allclose(aug[k], aug["aug_" + k])
    seq = aug_ds.sequences[0]
    np.testing.assert_allclose(aug["target"][0].permute(1, 2, 0).numpy(), seq.rgb(4)[..., :1] / 255.0, atol=1e-7)
    d = plain["depth"].clamp(min=0.1, max=10.0)
    disps = {0: (1 / d - 0.1) / (10.0 - 0.1)}
    poses = {"prev": plain["T_prev_t"], "next": plain["T_next_t"]}
    for method in ("self", "generalized"):
        assert (method_loss(method, aug, disps, poses, 0.1, 10.0)[1]
                == method_loss(method, plain, disps, poses, 0.1, 10.0)[1])
    # the networks see the augmented frames
    torch.manual_seed(0)
    model = DepthPoseModel("red", scales=(0,)).eval()
    with torch.no_grad():
        d_aug = model(aug)[0][0]
        d_plain = model(plain)[0][0]
        d_swapped = model({**aug, "target": aug["aug_target"], "prev": aug["aug_prev"], "next": aug["aug_next"]})[0][0]
    assert not torch.allclose(d_aug, d_plain) and torch.allclose(d_aug, d_swapped)


def test_light_items_carry_the_sequences_spot(light_sequences, flat_sequence):
    import math

    from endosim import EndosimError
    item = TripletDataset([light_sequences[0]], channels="red", light=True)[0]
    assert float(item["light_cutoff"]) == pytest.approx(math.radians(70.0))
    assert float(item["light_beam_width"]) == pytest.approx(math.radians(45.0))
    assert "light_cutoff" not in TripletDataset([light_sequences[0]], channels="red")[0]
    with pytest.raises(EndosimError, match="flat-lit"):
        TripletDataset([flat_sequence], channels="red", light=True)


def test_kept_frames_give_the_items_read_from_disk(flat_sequence):
    """The decoded and resized frames and depth maps a TripletDataset keeps are what reading
    them again gives, through augmentation and a second epoch; the byte budget bounds them."""
    kept = TripletDataset([flat_sequence], size=(64, 64), channels="red", augment=True)
    fresh = TripletDataset([flat_sequence], size=(64, 64), channels="red", augment=True, cache_bytes=0)
    for epoch in (0, 1):
        kept.set_epoch(epoch)
        fresh.set_epoch(epoch)
        for i in range(len(kept)):
            a, b = kept[i], fresh[i]
            assert a.keys() == b.keys()
            assert all(torch.equal(a[k], b[k]) if torch.is_tensor(a[k]) else a[k] == b[k] for k in a)
    frames = len(kept.sequences[0])
    assert len(kept._cache) == 2 * frames - 2 * kept.stride and not fresh._cache   # depth: targets only
    one_frame = 64 * 64 * 4
    small = TripletDataset([flat_sequence], size=(64, 64), channels="red", cache_bytes=3 * one_frame + 1)
    small[0], small[1]
    assert len(small._cache) == 3
