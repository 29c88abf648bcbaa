"""Tests of train.networks: names and shapes against torchvision's ResNet-18, output shapes,
disp_to_depth by hand, the conv1 adaptation of load_pretrained, its errors, and a tiny overfit."""

from __future__ import annotations

import math

import pytest
import torch

from endosim import EndosimError
from train.networks import (
    DepthDecoder,
    DepthNet,
    DepthPoseModel,
    PoseDecoder,
    PoseNet,
    ResNet18Encoder,
    disp_to_depth,
    input_normaliser,
    load_pretrained,
    normalise_input,
)

torch.set_num_threads(2)


def resnet18_expected() -> dict[str, tuple[int, ...]]:
    """torchvision resnet18 state_dict names and shapes without fc, from the architecture facts:
    conv1 7x7 (64, in 3), bn1; layer1..4 of two BasicBlocks, widths 64, 128, 256, 512; the first
    block of layer2..4 has a stride-2 conv1 and a 1x1 downsample (conv + BN)."""
    def bn(prefix, c):
        return {f"{prefix}.weight": (c,), f"{prefix}.bias": (c,), f"{prefix}.running_mean": (c,),
                f"{prefix}.running_var": (c,), f"{prefix}.num_batches_tracked": ()}

    out = {"conv1.weight": (64, 3, 7, 7), **bn("bn1", 64)}
    c_in = 64
    for layer, c in enumerate((64, 128, 256, 512), start=1):
        for block in (0, 1):
            p = f"layer{layer}.{block}"
            out[f"{p}.conv1.weight"] = (c, c_in, 3, 3)
            out.update(bn(f"{p}.bn1", c))
            out[f"{p}.conv2.weight"] = (c, c, 3, 3)
            out.update(bn(f"{p}.bn2", c))
            if block == 0 and c != c_in:
                out[f"{p}.downsample.0.weight"] = (c, c_in, 1, 1)
                out.update(bn(f"{p}.downsample.1", c))
            c_in = c
    return out


def test_expected_list_spot_checks():
    # A few literal entries of torchvision's resnet18().state_dict(), to pin the generator above.
    exp = resnet18_expected()
    assert len(exp) == 120  # torchvision's 122 minus fc.weight and fc.bias
    assert list(exp)[:7] == ["conv1.weight", "bn1.weight", "bn1.bias", "bn1.running_mean",
                             "bn1.running_var", "bn1.num_batches_tracked", "layer1.0.conv1.weight"]
    assert exp["layer1.0.conv1.weight"] == (64, 64, 3, 3)
    assert exp["layer2.0.downsample.0.weight"] == (128, 64, 1, 1)
    assert exp["layer3.0.conv1.weight"] == (256, 128, 3, 3)
    assert exp["layer4.0.downsample.1.running_mean"] == (512,)
    assert exp["layer4.1.bn2.running_var"] == (512,)
    assert "layer1.0.downsample.0.weight" not in exp


def test_encoder_state_dict_matches_torchvision_names_and_shapes():
    got = {k: tuple(v.shape) for k, v in ResNet18Encoder(3).state_dict().items()}
    assert got == resnet18_expected()
    assert list(got) == list(resnet18_expected())  # same order too


def count(module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_parameter_counts():
    assert count(ResNet18Encoder(3)) == 11_689_512 - 513_000  # torchvision resnet18 minus fc
    assert count(ResNet18Encoder(1)) == 11_176_512 - 64 * 2 * 7 * 7
    assert count(ResNet18Encoder(3).conv1) == 64 * 3 * 49


@pytest.mark.parametrize("w,h", [(288, 256), (64, 96)])
def test_encoder_feature_shapes(w, h):
    enc = ResNet18Encoder(3)
    assert enc.num_ch_enc == (64, 64, 128, 256, 512)
    with torch.no_grad():
        feats = enc(torch.rand(2, 3, h, w))
    assert [tuple(f.shape) for f in feats] == [
        (2, c, h // 2 ** (i + 1), w // 2 ** (i + 1)) for i, c in enumerate(enc.num_ch_enc)]


def test_non_divisible_size_and_wrong_channels_raise():
    enc = ResNet18Encoder(1)
    with pytest.raises(ValueError, match="288 x 250"):
        enc(torch.rand(1, 1, 250, 288))
    with pytest.raises(ValueError, match="channel"):
        enc(torch.rand(1, 3, 64, 64))
    with pytest.raises(ValueError, match="100 x 64"):
        PoseNet(1)(torch.rand(1, 1, 64, 100), torch.rand(1, 1, 64, 100))


def test_depth_decoder_scales_shapes_and_range():
    enc, dec = ResNet18Encoder(1), DepthDecoder(ResNet18Encoder.num_ch_enc)
    with torch.no_grad():
        disps = dec(enc(torch.rand(2, 1, 64, 96)))
    assert list(disps) == [0, 1, 2, 3]
    for s, d in disps.items():
        assert d.shape == (2, 1, 64 // 2 ** s, 96 // 2 ** s)
        assert d.min() > 0 and d.max() < 1
    # Only the requested heads exist.
    dec2 = DepthDecoder(scales=(0,))
    assert list(dec2.disp_heads) == ["0"]
    with torch.no_grad():
        assert list(dec2(enc(torch.rand(1, 1, 64, 64)))) == [0]


def test_depthnet_batch_independent_and_channels_last():
    net = DepthNet(1).eval()
    x = torch.rand(3, 1, 64, 96)
    with torch.no_grad():
        together = net(x)[0]
        alone = torch.cat([net(x[i:i + 1])[0] for i in range(3)])
        torch.testing.assert_close(together, alone, atol=1e-5, rtol=1e-4)
        net_cl = net.to(memory_format=torch.channels_last)
        cl = net_cl(x.contiguous(memory_format=torch.channels_last))[0]
        torch.testing.assert_close(cl, together, atol=1e-5, rtol=1e-4)


def test_disp_to_depth_hand_values():
    disp = torch.tensor([0.0, 1.0, 0.5])
    scaled, depth = disp_to_depth(disp, 1.0, 100.0)
    torch.testing.assert_close(depth[:2], torch.tensor([100.0, 1.0]))
    # disp 0.5: 1/100 + (1 - 1/100) / 2 = 0.505
    torch.testing.assert_close(scaled[2], torch.tensor(0.505))
    torch.testing.assert_close(depth * scaled, torch.ones(3))
    with pytest.raises(ValueError):
        disp_to_depth(disp, 10.0, 1.0)


def test_disp_to_depth_gradcheck():
    disp = torch.rand(1, 1, 3, 4, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda d: disp_to_depth(d, 0.5, 80.0)[1], (disp,))


def test_posenet_shapes_and_small_initial_output():
    net = PoseNet(in_channels_per_frame=1, frames=2)
    assert net.encoder.in_channels == 2
    with torch.no_grad():
        rot, trans = net(torch.rand(4, 1, 64, 96), torch.rand(4, 1, 64, 96))
    assert rot.shape == (4, 3) and trans.shape == (4, 3)
    # The 0.01 output scale keeps the initial motion near identity (well below 0.05 rad).
    assert 0 < rot.abs().max() < 0.05 and 0 < trans.abs().max() < 0.05
    assert PoseDecoder().scale == 0.01
    with pytest.raises(ValueError, match="2 frames"):
        net(torch.rand(1, 1, 64, 64))


def test_input_normaliser():
    mean, std = input_normaliser("red")
    assert mean.shape == (1, 1, 1, 1) and math.isclose(mean.item(), 0.485, rel_tol=1e-6)
    assert math.isclose(std.item(), 0.229, rel_tol=1e-6)
    mean, std = input_normaliser("rgb")
    torch.testing.assert_close(mean.flatten(), torch.tensor([0.485, 0.456, 0.406]))
    torch.testing.assert_close(std.flatten(), torch.tensor([0.229, 0.224, 0.225]))
    mean, std = input_normaliser("gray")
    assert math.isclose(mean.item(), 0.299 * 0.485 + 0.587 * 0.456 + 0.114 * 0.406, rel_tol=1e-6)
    assert 0.224 < std.item() < 0.229
    x = torch.full((1, 1, 2, 2), 0.485)
    assert normalise_input(x, "red").abs().max() < 1e-6
    with pytest.raises(ValueError):
        input_normaliser("bgr")


# ---------------------------------------------------------------------------------------------
# load_pretrained
# ---------------------------------------------------------------------------------------------

def fake_torchvision_state_dict(seed: int = 0) -> dict[str, torch.Tensor]:
    """Random tensors with torchvision resnet18's names and shapes, fc included. Convs are
    He-scaled and running_var positive, so features stay O(1) through the 18 layers."""
    g = torch.Generator().manual_seed(seed)
    sd = {}
    for k, shape in resnet18_expected().items():
        if k.endswith("num_batches_tracked"):
            sd[k] = torch.tensor(1000, dtype=torch.long)
        elif len(shape) == 4:
            fan_in = shape[1] * shape[2] * shape[3]
            sd[k] = torch.randn(shape, generator=g) * math.sqrt(2.0 / fan_in)
        elif k.endswith("running_var"):
            sd[k] = 0.5 + torch.rand(shape, generator=g)
        elif k.endswith(".weight"):
            sd[k] = 0.5 + 0.5 * torch.rand(shape, generator=g)
        else:  # bias, running_mean
            sd[k] = 0.1 * torch.randn(shape, generator=g)
    sd["fc.weight"] = torch.randn(1000, 512, generator=g)
    sd["fc.bias"] = torch.randn(1000, generator=g)
    return sd


@pytest.fixture(scope="module")
def weights_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("weights") / "resnet18-fake.pth"
    sd = fake_torchvision_state_dict()
    torch.save(sd, path)
    return path, sd


def test_load_pretrained_rgb_equals_file(weights_file):
    path, sd = weights_file
    enc = ResNet18Encoder(3)
    load_pretrained(enc, path)
    own = enc.state_dict()
    for k, v in sd.items():
        if not k.startswith("fc."):
            torch.testing.assert_close(own[k], v, rtol=0, atol=0)


def test_load_pretrained_one_channel_is_sum_of_rgb_filters(weights_file):
    path, sd = weights_file
    enc = ResNet18Encoder(1)
    load_pretrained(enc, path)
    torch.testing.assert_close(enc.conv1.weight.data, sd["conv1.weight"].sum(1, keepdim=True))
    torch.testing.assert_close(enc.layer3[1].conv2.weight.data, sd["layer3.1.conv2.weight"])


def test_load_pretrained_two_frames_each_half_is_sum_over_two(weights_file):
    path, sd = weights_file
    net = PoseNet(1, frames=2)
    load_pretrained(net.encoder, path, frames=2)
    w = net.encoder.conv1.weight.data
    assert w.shape == (64, 2, 7, 7)
    half = sd["conv1.weight"].sum(1, keepdim=True) / 2
    torch.testing.assert_close(w[:, :1], half)
    torch.testing.assert_close(w[:, 1:], half)
    # 2 frames x RGB: the RGB filters halved, repeated.
    enc6 = ResNet18Encoder(6)
    load_pretrained(enc6, path, frames=2)
    torch.testing.assert_close(enc6.conv1.weight.data[:, 3:], sd["conv1.weight"] / 2)


@pytest.mark.parametrize("image", ["constant", "random"])
def test_sum_rule_gray_image_gives_rgb_response(weights_file, image):
    """What the sum rule promises: x through the 1-channel encoder == (x, x, x) through the RGB
    one; and two identical stacked frames through the pose encoder == one frame."""
    path, _ = weights_file
    enc1, enc3, enc_pose = ResNet18Encoder(1), ResNet18Encoder(3), ResNet18Encoder(2)
    load_pretrained(enc1, path)
    load_pretrained(enc3, path)
    load_pretrained(enc_pose, path, frames=2)
    g = torch.Generator().manual_seed(1)
    x = torch.full((2, 1, 64, 96), 0.4) if image == "constant" else torch.rand(2, 1, 64, 96, generator=g)
    with torch.no_grad():
        f1 = enc1.eval()(x)
        f3 = enc3.eval()(x.expand(-1, 3, -1, -1))
        fp = enc_pose.eval()(torch.cat([x, x], dim=1))
    for a, b, c in zip(f1, f3, fp):
        scale = b.abs().max().item()
        assert 0.01 < scale < 1e3  # features neither vanished nor exploded
        assert (a - b).abs().max().item() <= 1e-5 * max(1.0, scale)
        assert (c - b).abs().max().item() <= 1e-5 * max(1.0, scale)


def test_load_pretrained_accepts_state_dict_key_and_missing_counters(tmp_path):
    sd = fake_torchvision_state_dict(2)
    path = tmp_path / "wrapped.pth"
    # A checkpoint dict, and counters absent as in files saved before BatchNorm had them.
    torch.save({"state_dict": {k: v for k, v in sd.items() if "num_batches" not in k},
                "epoch": 90}, path)
    enc = ResNet18Encoder(3)
    load_pretrained(enc, path)
    torch.testing.assert_close(enc.bn1.running_var, sd["bn1.running_var"])
    assert enc.bn1.num_batches_tracked.item() == 0


def test_load_pretrained_errors_name_the_file(tmp_path):
    enc = ResNet18Encoder(1)
    missing = tmp_path / "nope.pth"
    with pytest.raises(EndosimError, match="nope.pth.*not found"):
        load_pretrained(enc, missing)

    text = tmp_path / "notes.pth"
    text.write_text("not a torch file")
    with pytest.raises(EndosimError, match="notes.pth"):
        load_pretrained(enc, text)

    listing = tmp_path / "list.pth"
    torch.save([torch.zeros(3)], listing)
    with pytest.raises(EndosimError, match="list.pth.*not a state_dict"):
        load_pretrained(enc, listing)

    sd = fake_torchvision_state_dict()
    partial = tmp_path / "partial.pth"
    torch.save({k: v for k, v in sd.items() if not k.startswith("layer4")}, partial)
    with pytest.raises(EndosimError, match="partial.pth.*missing.*layer4"):
        load_pretrained(enc, partial)

    wrong = tmp_path / "wrong_shape.pth"
    bad = dict(sd)
    bad["layer2.0.conv1.weight"] = torch.zeros(128, 64, 5, 5)
    torch.save(bad, wrong)
    with pytest.raises(EndosimError, match=r"wrong_shape.pth.*layer2.0.conv1.weight.*\(128, 64, 3, 3\)"):
        load_pretrained(enc, wrong)

    gray_file = tmp_path / "gray_conv1.pth"
    bad = dict(sd)
    bad["conv1.weight"] = torch.zeros(64, 1, 7, 7)  # must be the RGB original
    torch.save(bad, gray_file)
    with pytest.raises(EndosimError, match="gray_conv1.pth.*conv1.weight"):
        load_pretrained(enc, gray_file)

    extra = tmp_path / "resnet34ish.pth"
    torch.save({**sd, "layer1.2.conv1.weight": torch.zeros(64, 64, 3, 3)}, extra)
    with pytest.raises(EndosimError, match="resnet34ish.pth.*unexpected.*layer1.2"):
        load_pretrained(enc, extra)

    with pytest.raises(ValueError, match="2 frame"):
        load_pretrained(ResNet18Encoder(3), missing, frames=2)


def test_depthnet_overfits_one_target_a_little():
    torch.manual_seed(0)
    net = DepthNet(1, scales=(0,))
    x = torch.rand(1, 1, 64, 64)
    yy, xx = torch.meshgrid(torch.linspace(0, 1, 64), torch.linspace(0, 1, 64), indexing="ij")
    target = (0.2 + 0.6 * xx * yy).view(1, 1, 64, 64)
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    losses = []
    for _ in range(20):
        loss = (net(x)[0] - target).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    # measured losses[-1] / losses[0] 0.09-0.35 over seeds 0-9; seed 0 0.091 (AVX-512), 0.096 (AVX2)
    assert losses[-1] < 0.7 * losses[0], losses


def test_model_poses_equal_forwards_poses_and_read_the_augmented_frames():
    torch.manual_seed(0)
    model = DepthPoseModel("rgb").eval()
    frames = {k: torch.rand(2, 3, 64, 96) for k in ("prev", "target", "next")}
    batch = {**frames, "aug_prev": frames["prev"].flip(-1)}
    with torch.no_grad():
        _, poses = model(batch)
        alone = model.poses(batch)
        clean = model.poses(frames)
    assert set(alone) == {"prev", "next"}
    assert all(torch.equal(alone[k], poses[k]) for k in alone)
    assert torch.equal(alone["next"], clean["next"]) and not torch.equal(alone["prev"], clean["prev"])
