"""The point of the sandbox: every loss term evaluated at the rendered ground truth (stomach_flat)
is at its minimum, and each network gets gradient only from the terms that should reach it."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from train.data import TripletDataset
from train.geometry import camera_of, mat_to_pose_vec, pose_vec_to_mat
from train.losses import inverse_depth_loss, method_loss, photometric_error, photometric_term, pose_loss
from train.networks import DepthPoseModel


@pytest.fixture(scope="module", params=["flat_sequence", "fisheye_flat_sequence"])
def gt(request):
    """A batch of 4 triplets (t-4, t, t+4) at the rendered size, with what the terms need: of the
    pinhole stomach_flat, and (2 triplets, for test time) of the same scene through a 160-degree
    fisheye (range depth, train.geometry.LensCamera).

    Sources 4 frames apart (~1.3 mm): between consecutive frames (~0.3 mm) a 10% depth error
    moves pixels by ~0.1 px, below the rendering noise, so depth would be barely observable."""
    items = (0, 2, 4, 6) if request.param == "flat_sequence" else (1, 5)
    return make_gt(request.getfixturevalue(request.param), items)


@pytest.fixture(scope="module")
def pinhole_gt(flat_sequence):
    """gt of the pinhole only, for the sweeps (their fisheye case is the raises-tests above)."""
    return make_gt(flat_sequence, (0, 2, 4, 6))


def make_gt(path, items):
    ds = TripletDataset([path], channels="red", stride=4)
    batch = torch.utils.data.default_collate([ds[i] for i in items])
    sources = [batch["prev"], batch["next"]]
    identity_min = torch.stack([photometric_error(batch["target"], s) for s in sources]).min(0).values
    return ds, batch, sources, identity_min


def term(gt, depth_factor: float = 1.0, perturb=None):
    """The photometric term with the reference depth (scaled) and reference poses (perturbed).
    At factor 1 and no perturbation this is L_p, L_d->p and L_r->p at the ground truth alike."""
    ds, batch, sources, identity_min = gt
    transforms = [batch["T_prev_t"], batch["T_next_t"]]
    if perturb is not None:
        transforms = [perturb @ T for T in transforms]
    return photometric_term(batch["target"], sources, batch["depth"] * depth_factor, transforms,
                            camera_of(batch), identity_min)


def rigid(ds, mm=(0, 0, 0), deg_axis=(0, 1, 0), deg=0.0):
    """A small camera motion in the dataset's unit (translations given in mm)."""
    aa = torch.tensor([deg_axis], dtype=torch.float32) * np.radians(deg)
    t = torch.tensor([mm], dtype=torch.float32) / ds.depth_scale
    return pose_vec_to_mat(aa, t)


def test_photometric_terms_are_near_zero_at_the_ground_truth(gt):
    t = term(gt)
    assert t.mask.float().mean() > 0.3          # most pixels are kept by the automask
    assert t.masked_mean() < 0.02, float(t.masked_mean())


@pytest.mark.parametrize("factor", [0.9, 1.1])
def test_scaled_depth_raises_the_photometric_terms(gt, factor):
    exact = term(gt)
    wrong = term(gt, depth_factor=factor)
    # measured wrong / exact (0.9, 1.1): pinhole 1.35, 1.33, fisheye 1.63, 1.37; over other
    # item sets of each sequence pinhole 1.31-1.37, fisheye 1.37-1.63; the AVX2 stack moves
    # them by < 1e-5. The bar was 1.3, 1 % under the pinhole's lowest; 1.25 leaves 3 item-set
    # spreads, and a term that ignores the depth gives 1.0.
    assert wrong.masked_mean() > 1.25 * exact.masked_mean()
    assert wrong.loss() > exact.loss()


@pytest.mark.parametrize("mm,deg_axis,deg", [
    ((1, 0, 0), (0, 1, 0), 0), ((-1, 0, 0), (0, 1, 0), 0), ((0, 0, 1), (0, 1, 0), 0),
    ((0, -1, 0), (0, 1, 0), 0), ((0, 0, 0), (0, 1, 0), 1), ((0, 0, 0), (0, 1, 0), -1),
    ((0, 0, 0), (1, 0, 0), 1), ((0, 0, 0), (0, 0, 1), -1)])
def test_perturbed_pose_raises_the_photometric_terms(gt, mm, deg_axis, deg):
    ds = gt[0]
    exact = term(gt)
    wrong = term(gt, perturb=rigid(ds, mm, deg_axis, deg))
    assert wrong.masked_mean() > 1.3 * exact.masked_mean()      # measured 2.8-4.5 (pinhole), 4.9-10 (fisheye)
    assert wrong.loss() > exact.loss()


def test_the_ground_truth_is_the_minimum_of_a_depth_sweep(pinhole_gt):
    gt = pinhole_gt
    factors = [0.8, 0.9, 0.95, 1.0, 1.05, 1.1, 1.25]
    losses = [float(term(gt, depth_factor=f).loss()) for f in factors]
    assert int(np.argmin(losses)) == factors.index(1.0), losses


def test_the_ground_truth_is_the_minimum_of_a_pose_sweep(pinhole_gt):
    gt = pinhole_gt
    ds = gt[0]
    shifts = [-2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0]
    for axis in ((1, 0, 0), (0, 1, 0), (0, 0, 1)):
        losses = [float(term(gt, perturb=rigid(ds, mm=tuple(s * a for a in axis))).loss()) for s in shifts]
        assert int(np.argmin(losses)) == shifts.index(0.0), (axis, losses)


def test_direct_terms_are_exactly_zero_at_the_ground_truth(gt):
    _, batch, _, _ = gt
    valid = batch["depth"] > 0
    disp = torch.where(valid, 1 / batch["depth"].clamp(min=1e-6), torch.zeros_like(batch["depth"]))
    assert float(inverse_depth_loss(disp, disp, valid)) == 0.0
    for key in ("T_prev_t", "T_next_t"):
        r, x = mat_to_pose_vec(batch[key])
        assert float(pose_loss(r, x, r, x)) == 0.0
    # and they are not zero one step away
    assert float(inverse_depth_loss(disp * 1.1, disp, valid)) > 0
    r, x = mat_to_pose_vec(batch["T_next_t"])
    assert float(pose_loss(r, x + 1e-3, r, x)) > 0


def reference_disps(batch, min_depth, max_depth, scales=(0, 1, 2, 3)):
    """Sigmoid disparities that decode exactly to the reference depth at scale 0."""
    d = batch["depth"].clamp(min=min_depth, max=max_depth)
    disp = (1 / d - 1 / max_depth) / (1 / min_depth - 1 / max_depth)
    return {s: torch.nn.functional.avg_pool2d(disp, 2 ** s) if s else disp for s in scales}


def test_method_losses_at_the_ground_truth(gt):
    """Fed the reference depth and poses, the direct loss has exactly-zero supervision terms and
    every photometric term of every method is small."""
    _, batch, _, _ = gt
    poses = {"prev": batch["T_prev_t"], "next": batch["T_next_t"]}
    disps = reference_disps(batch, 0.1, 10.0, scales=(0,))
    for method in ("self", "direct", "generalized"):
        total, terms = method_loss(method, batch, disps, poses, 0.1, 10.0)
        assert torch.isfinite(total)
        assert terms["photometric"] < 0.02
    _, terms = method_loss("direct", batch, disps, poses, 0.1, 10.0)
    assert terms["pose"] == 0.0 and terms["depth"] < 1e-5
    _, terms = method_loss("generalized", batch, disps, poses, 0.1, 10.0)
    assert terms["depth_to_photo"] < 0.02 and terms["ref_to_photo"] < 0.02


def grads_after(loss, model):
    model.zero_grad(set_to_none=True)
    loss.backward(retain_graph=True)
    norm = lambda net: sum(float(p.grad.abs().sum()) for p in net.parameters() if p.grad is not None)  # noqa: E731
    return norm(model.depth), norm(model.pose)


def test_each_term_reaches_only_its_network(flat_sequence):
    """L_d->p reaches only the depth network, L_r->p only the pose network, L_p both."""
    torch.manual_seed(0)
    ds = TripletDataset([flat_sequence], size=(64, 64), channels="red")
    batch = torch.utils.data.default_collate([ds[i] for i in range(2)])
    model = DepthPoseModel("red", scales=(0,))
    disps, poses = model(batch)
    from train.networks import disp_to_depth
    _, depth = disp_to_depth(disps[0], 0.1, 10.0)
    sources = [batch["prev"], batch["next"]]
    ident = torch.stack([photometric_error(batch["target"], s) for s in sources]).min(0).values
    pred_T, ref_T = [poses["prev"], poses["next"]], [batch["T_prev_t"], batch["T_next_t"]]
    K, tgt = batch["K"], batch["target"]
    d_to_p = photometric_term(tgt, sources, depth, ref_T, K, ident).loss()
    r_to_p = photometric_term(tgt, sources, batch["depth"], pred_T, K, ident).loss()
    l_p = photometric_term(tgt, sources, depth, pred_T, K, ident).loss()
    g_depth, g_pose = grads_after(d_to_p, model)
    assert g_depth > 0 and g_pose == 0
    g_depth, g_pose = grads_after(r_to_p, model)
    assert g_depth == 0 and g_pose > 0
    g_depth, g_pose = grads_after(l_p, model)
    assert g_depth > 0 and g_pose > 0
