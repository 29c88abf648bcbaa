"""Depth metrics against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from train.metrics import (
    DegenerateAlignment,
    chain_relative,
    depth_metrics,
    pose_ape,
    relative_from_absolute,
    split_groups,
    umeyama,
)


def test_hand_computed_sequence_scaling():
    ref = np.array([[[1.0, 2.0, 4.0]]])
    pred = np.ones_like(ref)
    m = depth_metrics(pred, ref)
    s = 7 / 3                                      # sum(D D^) / sum(D^ D^)
    rel = [abs(s - 1) / 1, abs(s - 2) / 2, abs(s - 4) / 4]
    assert m["scale"] == pytest.approx(s)
    assert m["rel_mean"] == pytest.approx(np.mean(rel))
    assert m["rel_max"] == pytest.approx(4 / 3) and m["rel_median"] == pytest.approx(5 / 12)
    # ratios 7/3, 7/6, 12/7 against 1.25, 1.5625, 1.953
    assert (m["a1"], m["a2"], m["a3"]) == pytest.approx((1 / 3, 1 / 3, 2 / 3))
    assert m["scaling"] == "sequence"


def test_scale_is_removed_and_invalid_pixels_ignored():
    rng = np.random.default_rng(0)
    ref = rng.uniform(10, 90, (3, 8, 9))
    ref[0, 0, :4] = 0                              # invalid reference pixels
    pred = ref / 42.0
    pred[0, 0, :4] = 123.0                         # whatever is predicted there does not count
    m = depth_metrics(pred, ref)
    assert m["scale"] == pytest.approx(42.0)
    assert m["rel_max"] == pytest.approx(0.0, abs=1e-12) and m["a1"] == 1.0


def test_median_scaling_is_per_frame():
    ref = np.stack([np.full((2, 2), 10.0), np.full((2, 2), 20.0)])
    pred = np.stack([np.full((2, 2), 1.0), np.full((2, 2), 4.0)])   # different scale per frame
    assert depth_metrics(pred, ref, scaling="median")["rel_max"] == pytest.approx(0.0)
    assert depth_metrics(pred, ref, scaling="sequence")["rel_max"] > 0.1


def test_bad_input():
    with pytest.raises(ValueError, match="shape"):
        depth_metrics(np.ones((1, 2, 2)), np.ones((1, 2, 3)))
    with pytest.raises(ValueError, match="no valid"):
        depth_metrics(np.ones((1, 2, 2)), np.zeros((1, 2, 2)))
    with pytest.raises(ValueError, match="scaling"):
        depth_metrics(np.ones((1, 2, 2)), np.ones((1, 2, 2)), scaling="mean")


# ---- pose metrics ---------------------------------------------------------------------------

def pose(R, t) -> np.ndarray:
    P = np.eye(4)
    P[:3, :3], P[:3, 3] = R, t
    return P


def smooth_trajectory(rng, n: int) -> np.ndarray:
    """(n, 4, 4) camera-to-world poses, mm: a wandering forward motion with slowly turning view."""
    velocity = np.array([0.0, 0.0, 2.0]) + np.cumsum(rng.normal(0, 0.2, (n, 3)), axis=0)
    positions = np.cumsum(velocity, axis=0)
    turns = Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.02, (n, 3)), axis=0))
    R = (Rotation.from_rotvec(rng.normal(0, 1, 3)) * turns).as_matrix()
    return np.stack([pose(R[i], positions[i]) for i in range(n)])


def rotations_by(theta, rng) -> np.ndarray:
    """(n, 3, 3): rotations by the angles theta (n,) about random axes."""
    axes = rng.normal(size=(len(theta), 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    return Rotation.from_rotvec(axes * np.asarray(theta)[:, None]).as_matrix()


def disguise(ref, s, R, t, R_err=None) -> np.ndarray:
    """A prediction that the similarity x -> s R x + t maps onto ref, with orientation errors
    R_err (n, 3, 3) on the right: aligned, it is [ref_R @ R_err, ref_t] exactly."""
    R_err = np.broadcast_to(np.eye(3), (len(ref), 3, 3)) if R_err is None else R_err
    return np.stack([pose(R.T @ P[:3, :3] @ E, R.T @ (P[:3, 3] - t) / s)
                     for P, E in zip(ref, R_err)])


def random_similarity(rng):
    return rng.uniform(0.1, 10), Rotation.random(random_state=rng).as_matrix(), rng.normal(0, 100, 3)


def test_umeyama_recovers_a_random_similarity():
    rng = np.random.default_rng(1)
    for _ in range(20):
        s, R, t = random_similarity(rng)
        src = rng.normal(0, 50, (int(rng.integers(3, 40)), 3))
        s_, R_, t_ = umeyama(src, s * src @ R.T + t)
        assert s_ == pytest.approx(s, rel=1e-10)
        np.testing.assert_allclose(R_, R, atol=1e-10)
        np.testing.assert_allclose(t_, t, rtol=1e-10, atol=1e-10)
        assert umeyama(src, src @ R.T + t, with_scale=False)[0] == 1.0


def test_umeyama_never_returns_a_reflection():
    # Planar points: the third singular vectors have an arbitrary sign, so U V^T alone is a
    # reflection about half of the time; the det fix must still give the true rotation.
    rng = np.random.default_rng(2)
    reflections = 0
    for _ in range(20):
        s, R, t = random_similarity(rng)
        src = np.c_[rng.normal(0, 50, (10, 2)), np.zeros(10)]
        dst = s * src @ R.T + t
        U, _, Vt = np.linalg.svd((dst - dst.mean(0)).T @ (src - src.mean(0)))
        reflections += np.linalg.det(U @ Vt) < 0
        s_, R_, t_ = umeyama(src, dst)
        assert s_ == pytest.approx(s, rel=1e-10)
        np.testing.assert_allclose(R_, R, atol=1e-10)
    assert reflections > 0, "the fixture never exercised the reflection fix"
    # A mirror image has no exact fit: the answer is the best proper rotation (scipy's Kabsch).
    src = rng.normal(0, 10, (30, 3))
    dst = src * [1, 1, -1]
    _, R_, _ = umeyama(src, dst, with_scale=False)
    best, _ = Rotation.align_vectors(dst - dst.mean(0), src - src.mean(0))
    assert np.linalg.det(R_) == pytest.approx(1.0)
    np.testing.assert_allclose(R_, best.as_matrix(), atol=1e-9)
    # ... and its scale is the least-squares one for that rotation, sum(y . R x) / sum(|x|^2).
    x, y = src - src.mean(0), dst - dst.mean(0)
    assert umeyama(src, dst)[0] == pytest.approx(np.sum(y * (x @ R_.T)) / np.sum(x * x), rel=1e-10)


def test_umeyama_degenerate_input():
    line = np.outer(np.arange(5.0), [1.0, 2.0, 3.0])
    for src in (line, line[:2], np.ones((4, 3)), line[:1]):
        with pytest.raises(DegenerateAlignment, match="undetermined"):
            umeyama(src, src + 1)
    assert issubclass(DegenerateAlignment, ValueError)
    # The minimal-rotation fallback still fits collinear positions exactly.
    R = Rotation.from_rotvec([0.3, -1.0, 0.5]).as_matrix()
    dst = 3 * line @ R.T + [1, 2, 3]
    s, R_, t = umeyama(line, dst, degenerate="minimal")
    assert s == pytest.approx(3) and np.linalg.det(R_) == pytest.approx(1)
    np.testing.assert_allclose(s * line @ R_.T + t, dst, atol=1e-10)
    s, R_, t = umeyama(line, line * 2, degenerate="minimal")   # same frame: nothing to turn
    assert s == pytest.approx(2) and np.allclose(R_, np.eye(3)) and np.allclose(t, 0)
    with pytest.raises(ValueError, match="N, 3"):
        umeyama(np.ones((4, 2)), np.ones((4, 2)))


def test_pose_ape_analytic_case():
    # A known similarity plus a rotation error of theta (random axis) on every frame: the
    # scale is recovered, the translation error is 0 and ||R - I||_F = 2 sqrt(2) sin(theta/2).
    rng = np.random.default_rng(3)
    ref = smooth_trajectory(rng, 150)
    s, R, t = random_similarity(rng)
    theta = 0.2
    m = pose_ape(disguise(ref, s, R, t, rotations_by(np.full(150, theta), rng)), ref)
    expected = 2 * np.sqrt(2) * np.sin(theta / 2)
    assert m["scales"] == pytest.approx([s], rel=1e-10)
    assert m["trans_max"] == pytest.approx(0, abs=1e-9)
    for key in ("rot_mean", "rot_max", "rot_median"):
        assert m[key] == pytest.approx(expected, rel=1e-10)
    assert (m["frames"], m["groups"], m["degenerate_groups"], m["short_group"]) == (150, 1, 0, None)


def test_pose_ape_hand_computed():
    # Reference: the corners of a square in z = 0, identity orientations. Prediction: the same
    # corners lifted to z = +-1 in a saddle pattern. Sigma_xy = diag(1, 1, 0) and the means are 0,
    # so R = I, t = 0 and s = tr(D) / sigma_x^2 = 2 / 3; each aligned corner is (2/3)(+-1, +-1, +-1)
    # and lies sqrt((1/3)^2 + (1/3)^2 + (2/3)^2) = sqrt(6)/3 from its reference.
    xy = np.array([[1, 1], [1, -1], [-1, 1], [-1, -1]], dtype=float)
    ref = np.stack([pose(np.eye(3), [x, y, 0]) for x, y in xy])
    turns = [Rotation.identity(), Rotation.from_euler("z", 90, degrees=True),
             Rotation.from_euler("x", 180, degrees=True), Rotation.from_euler("y", 60, degrees=True)]
    pred = np.stack([pose(r.as_matrix(), [x, y, x * y]) for r, (x, y) in zip(turns, xy)])
    m = pose_ape(pred, ref)
    rot = [0, 2, 2 * np.sqrt(2), np.sqrt(2)]               # 2 sqrt(2) sin(theta / 2)
    assert m["scales"] == pytest.approx([2 / 3])
    assert (m["trans_mean"], m["trans_max"], m["trans_median"]) == pytest.approx([np.sqrt(6) / 3] * 3)
    assert (m["rot_mean"], m["rot_max"], m["rot_median"]) == pytest.approx(
        (np.mean(rot), 2 * np.sqrt(2), (np.sqrt(2) + 2) / 2))
    assert m["short_group"] == {"frames": 4, "merged": False} and m["degenerate_groups"] == 0


@pytest.mark.parametrize("n, sizes, merged", [(320, [150, 150, 20], False), (302, [150, 152], True),
                                              (300, [150, 150], None)])
def test_pose_ape_groups_pool_every_frame_once(n, sizes, merged):
    # Each group hides behind its own similarity and every frame has its own rotation error:
    # the per-group scales come back in order, and mean, max and median are those of all n
    # errors together (a frame lost or counted twice would move the mean).
    rng = np.random.default_rng(4)
    ref = smooth_trajectory(rng, n)
    theta = rng.permutation(np.linspace(0.01, 0.5, n))
    R_err = rotations_by(theta, rng)
    bounds = np.cumsum([0] + sizes)
    sims = [random_similarity(rng) for _ in sizes]
    pred = np.concatenate([disguise(ref[a:b], *sim, R_err[a:b])
                           for (a, b), sim in zip(zip(bounds, bounds[1:]), sims)])
    m = pose_ape(pred, ref, group=150)
    err = 2 * np.sqrt(2) * np.sin(theta / 2)
    assert m["group_sizes"] == sizes and m["groups"] == len(sizes) and m["frames"] == n
    assert m["scales"] == pytest.approx([sim[0] for sim in sims], rel=1e-9)
    assert (m["rot_mean"], m["rot_max"], m["rot_median"]) == pytest.approx(
        (err.mean(), err.max(), np.median(err)), rel=1e-9)
    assert m["trans_max"] < 1e-8
    assert m["short_group"] == (None if merged is None else {"frames": n % 150, "merged": merged})


def test_split_groups():
    groups = split_groups(320, 150)
    assert [(g.start, g.stop) for g in groups] == [(0, 150), (150, 300), (300, 320)]
    assert sorted(i for g in groups for i in g) == list(range(320))
    assert [len(g) for g in split_groups(152, 150)] == [152]          # tail of 2 < 3 merged
    assert [len(g) for g in split_groups(152, 150, min_group=2)] == [150, 2]
    assert [len(g) for g in split_groups(2, 150)] == [2]               # nothing to merge into
    with pytest.raises(ValueError, match="min_group"):
        split_groups(10, 150, min_group=151)


def test_pose_ape_collinear_trajectory_is_counted_not_dropped():
    # A straight push: positions cannot fix the roll about the line. The minimal rotation still
    # fits the positions exactly (translation error 0) and the groups are flagged.
    n = 160                                                 # groups of 150 and 10
    line = np.outer(np.arange(n) * 1.5, [0.6, 0.0, 0.8])
    R0 = Rotation.from_rotvec([0.1, 0.2, 0.3]).as_matrix()
    ref = np.stack([pose(R0, p) for p in line])
    m = pose_ape(np.stack([pose(R0, p / 4) for p in line]), ref)    # same frame, scale 1/4
    assert (m["groups"], m["degenerate_groups"], m["frames"]) == (2, 2, n)
    assert m["scales"] == pytest.approx([4, 4])
    assert m["trans_max"] == pytest.approx(0, abs=1e-9) and m["rot_max"] == pytest.approx(0, abs=1e-9)
    # In a turned frame: positions still fit; the rotation errors reflect the roll choice.
    R = Rotation.from_rotvec([0.5, -2.0, 1.0]).as_matrix()
    m = pose_ape(disguise(ref, 2.0, R, np.array([5.0, 0, 0])), ref)
    assert m["degenerate_groups"] == 2 and m["trans_max"] == pytest.approx(0, abs=1e-9)
    assert np.isfinite([m["rot_mean"], m["rot_max"], m["rot_median"]]).all()
    # Walking the line backwards: the least turn is a half turn, ||R - I||_F = 2 sqrt(2).
    pred = ref.copy()
    pred[:, :3, 3] *= -1
    m = pose_ape(pred, ref)
    assert m["trans_max"] == pytest.approx(0, abs=1e-9)
    assert (m["rot_mean"], m["rot_max"]) == pytest.approx((2 * np.sqrt(2), 2 * np.sqrt(2)))
    # Two frames, one frame: degenerate, evaluated.
    for k in (2, 1):
        m = pose_ape(ref[:k], ref[:k])
        assert (m["frames"], m["degenerate_groups"], m["trans_max"]) == (k, 1, pytest.approx(0))


def test_chain_relative_round_trip_and_direction():
    rng = np.random.default_rng(5)
    P = smooth_trajectory(rng, 30)
    T = relative_from_absolute(P)
    assert T.shape == (29, 4, 4)
    np.testing.assert_allclose(chain_relative(T, first=P[0]), P, atol=1e-9)
    np.testing.assert_allclose(relative_from_absolute(chain_relative(T)), T, atol=1e-12)
    # T_0_1 maps camera-1 points to camera 0: camera 1 sits 2 mm ahead of camera 0, turned 90
    # degrees about the optical axis; its optical centre is at (0, 0, 2) in camera 0.
    Rz = Rotation.from_euler("z", 90, degrees=True).as_matrix()
    P0 = pose(Rotation.from_rotvec([0.2, 0.1, 0]).as_matrix(), [1, 2, 3])
    P1 = P0 @ pose(Rz, [0, 0, 2])
    T01 = relative_from_absolute(np.stack([P0, P1]))[0]
    np.testing.assert_allclose(T01 @ [0, 0, 0, 1], [0, 0, 2, 1], atol=1e-12)
    np.testing.assert_allclose(T01[:3, :3], Rz, atol=1e-12)
    np.testing.assert_allclose(chain_relative(T01[None])[1], T01)
    assert chain_relative(np.zeros((0, 4, 4))).shape == (1, 4, 4)


def test_pose_ape_bad_input():
    with pytest.raises(ValueError, match="differ"):
        pose_ape(np.tile(np.eye(4), (3, 1, 1)), np.tile(np.eye(4), (4, 1, 1)))
    with pytest.raises(ValueError, match=r"N, 4, 4"):
        pose_ape(np.eye(4), np.eye(4))
    with pytest.raises(ValueError, match="no poses"):
        pose_ape(np.zeros((0, 4, 4)), np.zeros((0, 4, 4)))
    bad = np.tile(np.eye(4), (3, 1, 1))
    bad[1, 0, 3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        pose_ape(bad, np.tile(np.eye(4), (3, 1, 1)))


def test_pose_ape_matches_evo():
    pytest.importorskip("evo", reason="evo (GPL-3) is a test-only extra: pip install --no-deps evo==1.38.1")
    from evo.core.metrics import APE, PoseRelation
    from evo.core.trajectory import PosePath3D

    def evo_errors(pred, ref):
        traj_ref, traj_est = PosePath3D(poses_se3=list(ref)), PosePath3D(poses_se3=list(pred))
        traj_est.align(traj_ref, correct_scale=True)        # Sim(3) Umeyama, as evo_ape -as
        out = []
        for relation in (PoseRelation.rotation_part, PoseRelation.translation_part):
            ape = APE(relation)
            ape.process_data((traj_ref, traj_est))
            out.append(ape.error)
        return out

    rng = np.random.default_rng(6)
    for n in (150, 320):                                    # one group; groups pooled
        ref = smooth_trajectory(rng, n)
        pred = disguise(ref, *random_similarity(rng), rotations_by(rng.uniform(0, 0.1, n), rng))
        pred[:, :3, 3] += rng.normal(0, 0.5, (n, 3))        # position noise: a non-exact fit
        m = pose_ape(pred, ref)
        rot, trans = (np.concatenate(e) for e in zip(*[evo_errors(pred[g], ref[g])
                                                       for g in split_groups(n)]))
        assert len(rot) == n and trans.max() > 0.1
        for name, e in (("rot", rot), ("trans", trans)):
            assert m[f"{name}_mean"] == pytest.approx(e.mean(), abs=1e-9)
            assert m[f"{name}_max"] == pytest.approx(e.max(), abs=1e-9)
            assert m[f"{name}_median"] == pytest.approx(np.median(e), abs=1e-9)
