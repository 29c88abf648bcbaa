"""The light model's ground-truth gate: on a rendered spotlit, diffuse stomach moving >= 0.8 mm a
frame, warping with the TRUE depth and pose and relighting with train.lighting explains the
frames as well as flat lighting does, and the truth stays the minimum of the light-aware loss."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from endosim import format as fmt
from light_scene import MIN_MEAN_STEP_MM, exposure_ratio, gt_warp_errors, load_pair, occlusion_free
from train.data import TripletDataset
from train.geometry import pose_vec_to_mat
from train.lighting import Compensation, LearnedSpotProfile, SpotLight, compensate, irradiance_ratio, spot_profile
from train.losses import photometric_error, photometric_term
from train.memo import Memo


@pytest.fixture(scope="module")
def seqs(light_sequences):
    spot, flat = light_sequences
    return fmt.read_sequence(spot), fmt.read_sequence(flat)


@pytest.fixture(scope="module")
def errors(seqs):
    spot, flat = seqs
    comp = Compensation.for_meta(SpotLight.from_meta(spot.meta["light"]), spot.meta)
    return {gap: gt_warp_errors(spot, flat, gap, comp) for gap in (1, 2, 4)}


def test_the_scene_moves_fast_enough(seqs):
    spot, _ = seqs
    steps = np.linalg.norm(np.diff(spot.poses[:, :3, 3], axis=0), axis=1)
    assert steps.mean() >= MIN_MEAN_STEP_MM, steps
    assert spot.meta["light"]["mode"] == "spot" and spot.meta["source"]["config"]["render"]["specular"] == 0


# Measured on the gate's scene (seed 3, the presets' 1 s auto-exposure loop, AVX2), gaps 1, 2,
# 4: modelled / flat 0.96, 1.00, 1.06, modelled / spot 0.09, spot / flat 11.4 at gap 4 (per-frame
# metering: 0.99, 1.03, 1.08, 0.12, 8.8; the AVX2 stack moved those by < 1e-5). Over scene seeds
# 0-6, measured with per-frame metering: modelled / flat 0.90-1.09 (gate 1.2), modelled / spot
# 0.12-0.45 (0.5), spot / flat 2.2-8.8 (2).
@pytest.mark.parametrize("gap", [1, 2, 4])
def test_modelled_light_is_as_consistent_as_flat_light(errors, gap):
    e = errors[gap]
    assert e["modelled"] <= 1.2 * e["flat"], e


def test_modelling_halves_the_error_at_gap_4(errors):
    e = errors[4]
    assert e["modelled"] <= 0.5 * e["spot"], e
    # and the uncompensated spotlit warp is really worse than flat: the gate can fail
    assert e["spot"] > 2 * e["flat"], e


@pytest.fixture(scope="module")
def per_frame_spot(tmp_path_factory):
    """The spotlit gate scene with each frame exposed on its own metering (time constant 0):
    the largest exposure change between frames the camera makes."""
    from light_scene import render_light_scene
    out = render_light_scene(tmp_path_factory.mktemp("light0") / "spot", "spot", frames=13,
                             exposure_time_constant=0.0)
    return fmt.read_sequence(out)


def test_the_camera_response_is_divided_out(seqs, per_frame_spot):
    """With the gain off nothing absorbs the per-frame exposure or the tone curve: modelled with
    both, the gap-4 error is still as small as flat's, under the presets' auto-exposure loop and
    under per-frame metering; leaving out the exposure ratio, or decoding plain sRGB instead of
    inverting the tone curve, makes it far worse (so both are needed). The defects are checked
    where the exposure swings most: the loop (1 s) moves it little within 13 frames, so there
    leaving the ratio out costs less (no exposure / both 1.34, seed 3)."""
    # Measured (seed 3, per-frame metering): both / flat 1.08 (gate 1.2), no exposure / both
    # 4.5 (2), no tone / both 3.1 (1.5), on both stacks. The defects' cost depends on how far
    # the scene's metered exposure swings: over scene seeds 0-6 no exposure / both is 1.4-9.8
    # and no tone / both 1.3-3.1, so seeds 1 and 4 would not show them; seed 3 is a scene that does.
    spot, flat = seqs
    light = SpotLight.from_meta(spot.meta["light"])
    assert spot.meta["source"]["config"]["render"]["exposure_time_constant"] > 0
    both = gt_warp_errors(spot, flat, 4, Compensation.for_meta(light, spot.meta, gain=False))
    assert both["modelled"] <= 1.2 * both["flat"], both
    spot = per_frame_spot
    light = SpotLight.from_meta(spot.meta["light"])
    assert len(set(spot.meta["exposures"])) > 1 and spot.meta["tone"]["knee"] < 1
    both = gt_warp_errors(spot, flat, 4, Compensation.for_meta(light, spot.meta, gain=False))
    assert both["modelled"] <= 1.2 * both["flat"], both
    no_exposure = gt_warp_errors(spot, flat, 4, Compensation.for_meta(light, spot.meta, gain=False), exposures=False)
    no_tone = gt_warp_errors(spot, flat, 4, Compensation(light, gain=False))
    assert no_exposure["modelled"] > 2 * both["modelled"] and no_tone["modelled"] > 1.5 * both["modelled"]


@pytest.fixture(scope="module")
def batch(light_sequences):
    ds = TripletDataset([light_sequences[0]], channels="rgb", stride=4, light=True)
    b = torch.utils.data.default_collate([ds[i] for i in range(len(ds))])
    return ds, b


def light_loss(batch, depth_factor=1.0, perturb=None):
    """The light-aware L_p at the reference depth (scaled) and poses (perturbed): loss()."""
    ds, b = batch
    sources = [b["prev"], b["next"]]
    Ts = [b["T_prev_t"], b["T_next_t"]]
    if perturb is not None:
        Ts = [perturb @ T for T in Ts]
    ident = torch.stack([photometric_error(b["target"], s) for s in sources]).min(0).values
    comp = Compensation(SpotLight.from_batch(b), tone_knee=b["tone_knee"], tone_gamma=b["tone_gamma"])
    return float(photometric_term(b["target"], sources, b["depth"] * depth_factor, Ts, b["K"], ident, light=comp,
                                  exposure_ratios=[b["exposure_ratio_prev"], b["exposure_ratio_next"]]).loss())


def test_the_true_depth_is_the_minimum_of_a_depth_sweep(batch):
    factors = [0.8, 0.9, 0.95, 1.0, 1.05, 1.1, 1.25]
    losses = [light_loss(batch, f) for f in factors]
    assert int(np.argmin(losses)) == factors.index(1.0), losses


def test_the_true_pose_is_the_minimum_of_a_pose_sweep(batch):
    ds = batch[0]
    shifts = [-1.0, -0.5, 0.0, 0.5, 1.0]       # mm along each axis
    for axis in ((1, 0, 0), (0, 1, 0), (0, 0, 1)):
        losses = []
        for s in shifts:
            t = torch.tensor([[s * a for a in axis]], dtype=torch.float32) / ds.depth_scale
            losses.append(light_loss(batch, perturb=pose_vec_to_mat(torch.zeros(1, 3), t)))
        assert int(np.argmin(losses)) == shifts.index(0.0), (axis, losses)
    for axis in ((1, 0, 0), (0, 1, 0), (0, 0, 1)):
        degrees = [-1.0, 0.0, 1.0]
        losses = [light_loss(batch, perturb=pose_vec_to_mat(
            torch.tensor([[math.radians(d) * a for a in axis]]), torch.zeros(1, 3))) for d in degrees]
        assert int(np.argmin(losses)) == 1, (axis, losses)


def test_gradients_reach_depth_and_pose_on_rendered_frames(batch):
    _, b = batch
    depth = b["depth"].clone().requires_grad_()
    aa = torch.zeros(len(depth), 3, requires_grad=True)
    T = pose_vec_to_mat(aa, torch.zeros(len(depth), 3)) @ b["T_next_t"]
    comp = Compensation(SpotLight.from_batch(b), tone_knee=b["tone_knee"], tone_gamma=b["tone_gamma"])
    warped, valid = compensate(b["target"], b["next"], depth, T, b["K"], comp, b["exposure_ratio_next"])
    loss = (warped - b["target"]).abs()[valid.expand_as(warped)].mean()
    loss.backward()
    assert depth.grad.abs().sum() > 0 and aa.grad.abs().sum() > 0
    assert torch.isfinite(depth.grad).all() and torch.isfinite(aa.grad).all()


def test_flat_mode_ratio_is_exactly_one_on_rendered_frames(seqs):
    _, flat = seqs
    tgt, src, d_t, T, K, _ = load_pair(flat, 0, 4)
    r = irradiance_ratio(d_t, T, K, SpotLight.from_meta(flat.meta["light"]))
    assert torch.equal(r, torch.ones_like(d_t))


def test_a_learned_profile_recovers_the_true_one(seqs):
    """Fit LearnedSpotProfile alone, at the true depth and pose, on pairs 2 and 4 frames apart: the
    profile is within 0.05 (5 % of its on-axis value) of Mitsuba's over the angles the frames
    show inside the beam."""
    spot, _ = seqs
    light = SpotLight.from_meta(spot.meta["light"])
    pairs = []
    for gap in (2, 4):
        for t in range(0, len(spot) - gap, 3):
            tgt, src, d_t, T, K, d_s = load_pair(spot, t, t + gap)
            pairs.append((tgt, src, d_t, T, K, occlusion_free(d_t, d_s, T, K), exposure_ratio(spot, t, t + gap)))
    torch.manual_seed(0)
    profile = LearnedSpotProfile().double()
    opt = torch.optim.Adam(profile.parameters(), lr=0.08)
    for _ in range(80):
        opt.zero_grad()
        loss = 0.0
        for tgt, src, d_t, T, K, unoccluded, ratio in pairs:
            warped, valid = compensate(tgt, src, d_t, T, K, Compensation.for_meta(profile, spot.meta), ratio)
            m = (valid & unoccluded).expand_as(tgt)
            loss = loss + (warped - tgt).abs()[m].mean()
        loss.backward()
        opt.step()
    # the angles the target rays cover (the image diagonal): the corner pixel's ray
    K = torch.tensor(spot.K)
    corner = math.atan(math.hypot(K[0, 2] / K[0, 0], K[1, 2] / K[1, 1]))
    a = torch.linspace(0, min(corner, light.cutoff), 60, dtype=torch.float64)
    with torch.no_grad():
        learned = profile.profile(a)
    true = spot_profile(a, light.cutoff, light.beam_width)
    err = (learned - true).abs().max()        # measured 0.0061 on both stacks; bound 0.05
    print(f"learned profile max error {float(err):.4f}")
    assert err <= 0.05, (float(err), learned.numpy().round(3).tolist(), true.numpy().round(3).tolist())


def test_a_memo_shares_the_terms_common_parts_without_changing_a_number(batch):
    """The generalized loss warps with one depth under two sets of poses; with a train.memo.Memo
    the target side of the light model, the sources' saturation and the target's linear values
    are computed once (5 entries for 2 terms x 2 sources) and the loss and its gradients are
    those of computing everything again."""
    _, b = batch
    sources = [b["prev"], b["next"]]
    ident = torch.stack([photometric_error(b["target"], s) for s in sources]).min(0).values
    comp = Compensation(SpotLight.from_batch(b), tone_knee=b["tone_knee"], tone_gamma=b["tone_gamma"])
    ratios = [b["exposure_ratio_prev"], b["exposure_ratio_next"]]
    nudge = pose_vec_to_mat(torch.tensor([[0.0, 0.01, 0.0]]), torch.tensor([[0.01, 0.0, 0.0]]))

    def two_terms(memo):
        depth = (b["depth"] * 1.05).requires_grad_()
        aa = torch.zeros(len(depth), 3, requires_grad=True)
        moved = [pose_vec_to_mat(aa, torch.zeros(len(depth), 3)) @ nudge @ T for T in (b["T_prev_t"], b["T_next_t"])]
        terms = [photometric_term(b["target"], sources, depth, Ts, b["K"], ident, light=comp, exposure_ratios=ratios,
                                  memo=memo).loss() for Ts in (moved, [b["T_prev_t"], b["T_next_t"]])]
        sum(terms).backward()
        return [float(t) for t in terms], depth.grad, aa.grad

    memo = Memo()
    shared, fresh = two_terms(memo), two_terms(None)
    assert len(memo._values) == 5
    assert shared[0] == fresh[0] and shared[0][0] != shared[0][1]
    for a, f in zip(shared[1:], fresh[1:]):     # gradients: the same sums, in another order
        assert f.abs().sum() > 0 and torch.allclose(a, f, rtol=1e-4, atol=1e-7 * float(f.abs().max()))
