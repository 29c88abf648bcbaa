"""Evaluation protocols (train.protocols) against numbers computed by hand on tiny fixtures."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from endosim import EndosimError
from train.metrics import depth_metrics, pose_ape, relative_rotation_error
from train.protocols import (
    monodepth2_depth,
    monodepth2_pose,
    resolve,
    scale_and_shift,
    scale_shift_depth,
    score_depth,
    score_pose,
    simcol3d_depth,
    simcol3d_pose,
    snippet_ate,
)


def poses(positions, rotations=None) -> np.ndarray:
    """Camera-to-world poses from positions (N, 3) and optional rotation matrices (N, 3, 3)."""
    P = np.tile(np.eye(4), (len(positions), 1, 1))
    P[:, :3, 3] = positions
    if rotations is not None:
        P[:, :3, :3] = rotations
    return P


def rz(deg: float) -> np.ndarray:
    return Rotation.from_euler("z", deg, degrees=True).as_matrix()


def similarity(P, s, R, t) -> np.ndarray:
    """The same trajectory in another world frame and scale: positions s R x + t, orientations R R_i."""
    out = P.copy()
    out[:, :3, :3] = R @ P[:, :3, :3]
    out[:, :3, 3] = s * P[:, :3, 3] @ R.T + t
    return out


# ---- protocol names -----------------------------------------------------------------------

def test_scaling_is_an_alias_of_the_protocols():
    assert resolve(None, None) == "paper"
    assert resolve(None, "sequence") == "paper" and resolve(None, "median") == "monodepth2"
    assert resolve("simcol3d", None) == "simcol3d" and resolve("paper", "sequence") == "paper"
    with pytest.raises(EndosimError, match="--scaling median means --protocol monodepth2"):
        resolve("paper", "median")
    with pytest.raises(EndosimError, match="unknown protocol 'kitti'"):
        resolve("kitti", None)


def test_paper_protocol_is_the_papers_metrics():
    rng = np.random.default_rng(1)
    ref = rng.uniform(10, 90, (4, 5, 6))
    pred = ref * rng.uniform(0.8, 1.2, ref.shape) / 3.0
    assert score_depth("paper", pred, ref) == depth_metrics(pred, ref, "sequence")
    P = poses(np.cumsum(rng.normal(size=(7, 3)), axis=0), Rotation.random(7, random_state=2).as_matrix())
    Q = similarity(P, 0.5, rz(30), [1, 2, 3])
    Q[3, :3, 3] += [0.2, 0, 0]
    got = score_pose("paper", Q, P, group=4)
    assert {k: got[k] for k in pose_ape(Q, P, group=4)} == pose_ape(Q, P, group=4)
    assert got["rpe_rot_mean"] == relative_rotation_error(Q, P)["rpe_rot_mean"]


# ---- relative rotation error --------------------------------------------------------------

def test_relative_rotation_error_by_hand():
    ref = poses(np.zeros((3, 3)))
    pred = poses(np.zeros((3, 3)), np.stack([np.eye(3), np.eye(3), rz(3.0)]))
    r = relative_rotation_error(pred, ref)            # steps: 0 deg, then 3 deg
    assert r["rpe_rot_mean"] == pytest.approx(1.5) and r["rpe_rot_max"] == pytest.approx(3.0)
    assert r["rpe_rot_median"] == pytest.approx(1.5) and r["rpe_steps"] == 2
    # a constant rotation of the prediction's world (what Sim(3) alignment is for) costs nothing
    moved = similarity(pred, 2.0, rz(40.0), [5, 0, 0])
    assert relative_rotation_error(moved, ref)["rpe_rot_mean"] == pytest.approx(1.5)
    one = relative_rotation_error(pred[:1], ref[:1])              # a single frame has no step
    assert one["rpe_steps"] == 0 and math.isnan(one["rpe_rot_mean"])


# ---- monodepth2 ---------------------------------------------------------------------------

def test_monodepth2_depth_by_hand():
    # frame 0: the 200 mm pixel is beyond the 150 mm cap and left out; median ratio 20 / 2 = 10
    # scales [1, 2, 2] to [10, 20, 20] against [10, 20, 40]
    # frame 1: median ratio 30 / 3 = 10; 600 -> 6000 is clamped to 150 against 30
    ref = np.array([[[10.0, 20.0], [40.0, 200.0]], [[30.0, 30.0], [30.0, 30.0]]])
    pred = np.array([[[1.0, 2.0], [2.0, 7.0]], [[3.0, 3.0], [3.0, 600.0]]])
    m = monodepth2_depth(pred, ref)
    f0 = dict(abs_rel=(20 / 40) / 3, sq_rel=(400 / 40) / 3, rmse=math.sqrt(400 / 3),
              rmse_log=math.log(2) / math.sqrt(3), a=2 / 3)
    f1 = dict(abs_rel=(120 / 30) / 4, sq_rel=(120 ** 2 / 30) / 4, rmse=math.sqrt(120 ** 2 / 4),
              rmse_log=math.log(5) / 2, a=3 / 4)
    for k in ("abs_rel", "sq_rel", "rmse", "rmse_log"):
        assert m[k] == pytest.approx((f0[k] + f1[k]) / 2), k        # mean over frames
    for k in ("a1", "a2", "a3"):                                     # ratio 2 fails even 1.25^3
        assert m[k] == pytest.approx((f0["a"] + f1["a"]) / 2), k
    assert m["scale"] == pytest.approx(10.0) and m["scale_std"] == pytest.approx(0.0)
    assert m["cap_mm"] == 150.0 and m["frames_skipped"] == 0


def test_snippet_ate_by_hand():
    g = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    p = np.array([[0.0, 0, 0], [0.5, 0.5, 0], [1, 0, 0]])
    # s = (0.5 + 2) / (0.5 + 1) = 5/3; errors (-1/6, 5/6, 0) and (-1/3, 0, 0): sum 26/36 + 4/36
    assert snippet_ate(g, p) == pytest.approx(math.sqrt(30 / 36) / 3)
    # the prediction is moved onto the first reference position before scaling (the reference
    # snippet starts at the origin; the scale acts about the origin, as in the original)
    assert snippet_ate(g, p - 3.0) == pytest.approx(math.sqrt(30 / 36) / 3)


def test_monodepth2_pose_by_hand():
    theta = 6.0
    ref = poses([[0, 0, 0], [1, 0, 0], [2, 0, 0]])
    pred = poses([[0, 0, 0], [0.5, 0.5, 0], [1, 0, 0]], np.stack([np.eye(3), np.eye(3), rz(theta)]))
    m = monodepth2_pose(pred, ref)
    # snippets start at frames 0 and 1 (frames 0-2 and 1-2): ATE as above, then
    # g = [0, (1,0,0)], p = [0, (0.5,-0.5,0)]: s = 1, error (0.5, 0.5) -> sqrt(0.5) / 2
    ates = [math.sqrt(30 / 36) / 3, math.sqrt(0.5) / 2]
    assert m["snippets"] == 2
    assert m["ate5_mean"] == pytest.approx(np.mean(ates)) and m["ate5_std"] == pytest.approx(np.std(ates))
    # rotation errors per pose: [0, 0, theta] and [0, theta], mean per snippet
    res = [math.radians(theta) / 3, math.radians(theta) / 2]
    assert m["re5_mean"] == pytest.approx(np.mean(res)) and m["re5_std"] == pytest.approx(np.std(res))


def test_monodepth2_pose_ignores_world_frame_and_scale_and_uses_five_frames():
    rng = np.random.default_rng(3)
    ref = poses(np.cumsum(rng.normal(size=(9, 3)), axis=0), Rotation.random(9, random_state=4).as_matrix())
    m = monodepth2_pose(similarity(ref, 0.1, rz(70), [3, -1, 2]), ref)
    assert m["ate5_mean"] == pytest.approx(0.0, abs=1e-12) and m["re5_mean"] == pytest.approx(0.0, abs=1e-7)
    assert m["snippets"] == 8 and m["snippet"] == 5
    # an error at frame 6 reaches the snippets holding it (starting at frames 2-5), not the others
    bad = ref.copy()
    bad[6, :3, 3] += [0.5, 0, 0]
    per_start = [monodepth2_pose(bad[i:i + 5], ref[i:i + 5])["ate5_mean"] for i in (0, 1, 2)]
    assert per_start[0] == pytest.approx(0.0, abs=1e-12) and per_start[1] == pytest.approx(0.0, abs=1e-12)
    assert per_start[2] > 0.01


# ---- scale and shift ----------------------------------------------------------------------

def test_scale_and_shift_by_hand():
    # x = [1, 2, 3], y = [1, 3, 2]: mean 2 and 2, Sxy = 1, Sxx = 2 -> s = 1/2, t = 2 - 1 = 1
    assert scale_and_shift(np.array([1.0, 2, 3]), np.array([1.0, 3, 2])) == pytest.approx((0.5, 1.0))
    assert scale_and_shift(np.array([2.0, 2.0]), np.array([1.0, 3.0])) == (0.0, 2.0)   # singular


def test_scale_shift_depth_by_hand():
    # inverse prediction [1, 2, 3] against inverse reference [1, 3, 2]: aligned [1.5, 2, 2.5],
    # i.e. depth [2/3, 1/2, 2/5] against [1, 1/3, 1/2]
    ref = np.array([[[1.0, 1 / 3, 1 / 2]]])
    pred = 1.0 / np.array([[[1.0, 2.0, 3.0]]])
    m = scale_shift_depth(pred, ref)
    assert m["abs_rel"] == pytest.approx((1 / 3 + 1 / 2 + 1 / 5) / 3)
    assert m["rmse"] == pytest.approx(math.sqrt(((1 / 3) ** 2 + (1 / 6) ** 2 + (1 / 10) ** 2) / 3))
    assert m["a1"] <= 1 / 3 and m["a2"] == 1.0                    # ratios 1.5, 1.5, 1.25
    assert (m["scale"], m["shift"]) == pytest.approx((0.5, 1.0))
    # an exact affine inverse depth is recovered whatever its scale and shift
    ref = np.array([[[10.0, 20.0], [40.0, 25.0]]])
    m = scale_shift_depth(1.0 / (3.0 / ref + 0.7), ref)
    assert m["abs_rel"] == pytest.approx(0.0, abs=1e-12) and m["a1"] == 1.0


def test_scale_shift_caps_the_aligned_inverse_depth():
    # x = [1, 2, 3] against y = [2, 1, 0.001]: the fit puts x = 3 below 1 / 150, so it is capped
    x, y = np.array([1.0, 2, 3]), np.array([2.0, 1.0, 0.001])
    sxy = np.sum((x - x.mean()) * (y - y.mean()))
    s = sxy / np.sum((x - x.mean()) ** 2)
    t = y.mean() - s * x.mean()
    assert s * 3 + t < 1 / 150
    depth = [1 / (s * 1 + t), 1 / (s * 2 + t), 150.0]
    m = scale_shift_depth(1.0 / x[None, None], 1.0 / y[None, None])
    assert m["abs_rel"] == pytest.approx(np.mean(np.abs(np.array(depth) - 1 / y) * y))


# ---- SimCol3D -----------------------------------------------------------------------------

def test_simcol3d_depth_by_hand():
    # per-frame means: pred [1, 2], ref [10, 30] -> s = (10 + 60) / (1 + 4) = 14
    ref = np.array([[[10.0, 10.0]], [[20.0, 40.0]]])
    pred = np.array([[[1.0, 1.0]], [[1.0, 3.0]]])
    m = simcol3d_depth(pred, ref)
    assert m["scale"] == pytest.approx(14.0)
    # frame 0: errors 4, 4; frame 1: 14 - 20 = -6 and 42 - 40 = 2
    assert m["l1"] == pytest.approx((4 + 4) / 2)
    assert m["rel_pct"] == pytest.approx((40.0 + (30.0 + 5.0) / 2) / 2, rel=1e-3)   # eps 1e-3 mm
    assert m["rmse"] == pytest.approx((4 + math.sqrt(20)) / 2)


def test_simcol3d_pose_by_hand():
    ref = poses([[0, 0, 0], [1, 0, 0], [3, 0, 0], [4, 0, 0]])
    pred = poses([[0, 0, 0], [2, 0, 0], [4, 0, 0], [6, 0, 0]])
    m = simcol3d_pose(pred, ref)
    # steps 1, 2, 1 against 2, 2, 2: s = (2 + 4 + 2) / 12 = 2/3 -> positions 0, 4/3, 8/3, 4
    assert m["scale"] == pytest.approx(2 / 3)
    assert m["ate_median"] == pytest.approx(np.median([0, 1 / 3, 1 / 3, 0]))
    assert m["rte_median"] == pytest.approx(np.median([1 / 3, 2 / 3, 1 / 3]))
    assert m["rot_median_deg"] == pytest.approx(0.0)
    # the prediction in another world frame and scale scores the same (both start at the origin)
    m2 = simcol3d_pose(similarity(pred, 5.0, rz(25), [1, 2, 3]), ref)
    assert m2["ate_median"] == pytest.approx(m["ate_median"]) and m2["scale"] == pytest.approx(m["scale"] / 5)


def test_simcol3d_pose_rotation_by_hand():
    theta = 4.0
    ref = poses([[0, 0, 0], [1, 0, 0], [3, 0, 0], [4, 0, 0]])
    pred = poses(ref[:, :3, 3], np.stack([np.eye(3), rz(theta), np.eye(3), np.eye(3)]))
    m = simcol3d_pose(pred, ref)
    # relative rotations theta, -theta, 0 -> median theta; the second step's translation is seen
    # rotated by -theta: s = (1 + 4 cos(theta) + 1) / (1 + 4 + 1)
    c = math.cos(math.radians(theta))
    assert m["rot_median_deg"] == pytest.approx(theta)
    assert m["scale"] == pytest.approx((2 + 4 * c) / 6)
