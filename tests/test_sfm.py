"""`endosim sfm` (real/sfm.py, real/sfm_reference.py) and its scoring (train/sfm_report.py).

The scoring is checked without pycolmap, on references built from the truth with planted errors
of known size (scale drift, rotation drift, depth bias, dropped frames), which the report must
give back at that size. The pipeline itself runs once on 40 frames at 144 x 128 (skipped, with
the reason, without pycolmap): its reference must be a valid sequence holding the input's K,
reproject its own points, and score close to the truth."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from endosim import EndosimError, format as fmt
from endosim.validate import validate
from endosim.writer import write_sequence
from real import sfm, sfm_reference
from real.options import SFM_PEAK_THRESHOLD
from real.sfm_reference import Scale
from train import sfm_report
from train.metrics import umeyama

N_FRAMES = 40


def align(src, dst):
    return umeyama(src, dst, degenerate="minimal")


def rot_z(deg: float) -> np.ndarray:
    a = np.radians(deg)
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1.0]])


def planted_reference(truth: fmt.Sequence, out: Path, frames: list[int], kappa: float = 0.0,
                      omega_deg: float = 0.0, bias: float = 0.0) -> Path:
    """The truth's frames `frames` with planted errors: every camera step scaled by exp(kappa i)
    (i the input frame), the orientations turned by a world rotation of omega_deg per frame (so
    each frame-to-frame rotation is off by exactly omega_deg), depth times (1 + bias)."""
    P = truth.poses
    centres = [P[0, :3, 3]]
    for i in range(1, len(truth)):
        centres.append(centres[-1] + np.exp(kappa * i) * (P[i, :3, 3] - P[i - 1, :3, 3]))
    poses = np.array([np.eye(4)] * len(frames))
    for k, i in enumerate(frames):
        poses[k, :3, :3] = rot_z(omega_deg * i) @ P[i, :3, :3]
        poses[k, :3, 3] = centres[i]
    source = {"generator": "planted", "frames": frames,
              "unregistered": {str(i): "left out by the test" for i in range(len(truth)) if i not in frames}}
    meta = fmt.make_meta(frames=len(frames), width=truth.width, height=truth.height, K=truth.K, fps=truth.fps,
                         light=truth.meta["light"], source=source)
    write_sequence(out, rgbs=(truth.rgb(i) for i in frames),
                   depths=(truth.depth(i) * np.float32(1 + bias) for i in frames),
                   timestamps=truth.timestamps[frames], poses=poses, meta=meta)
    return out


# ---------------------------------------------------------------------------------------------
# The scoring, on planted errors (no pycolmap)


def test_the_exact_truth_scores_as_exact(render40, tmp_path):
    truth = fmt.read_sequence(render40)
    ref = planted_reference(truth, tmp_path / "ref", list(range(N_FRAMES)))
    r = sfm_report.score(ref, render40, stride=7)
    assert r["registration"]["rate"] == 1.0
    assert r["ate"]["rmse_mm"] < 1e-6 and abs(r["ate"]["sim3_scale"] - 1) < 1e-9
    assert all(p["rot_mean_deg"] < 1e-4 and p["trans_mean_mm"] < 1e-6 for p in r["rpe"])
    assert abs(r["scale_drift"]["per_100_frames"]) < 1e-6
    assert r["depth"]["abs_rel"] < 1e-6 and r["depth"]["a1"] == 1.0 and r["depth"]["completeness"] == 1.0


def test_planted_drift_and_bias_are_reported_at_their_size(render40, tmp_path):
    truth = fmt.read_sequence(render40)
    frames = [i for i in range(N_FRAMES) if i not in (11, 12, 30)]
    kappa, omega, bias = np.log(1.3) / 100, 0.05, 0.08      # +30 % scale per 100 frames, 0.05 deg a frame, +8 %
    ref = planted_reference(truth, tmp_path / "ref", frames, kappa=kappa, omega_deg=omega, bias=bias)
    sfm_report.write_report(ref, render40, stride=7)
    r = json.loads((ref / sfm_report.REPORT_JSON).read_text())
    assert r["registration"]["registered"] == 37 and r["registration"]["unregistered"].keys() == {"11", "12", "30"}
    assert r["scale_drift"]["per_100_frames"] == pytest.approx(0.30, rel=0.05)
    by_stride = {p["stride"]: p for p in r["rpe"]}
    assert by_stride[1]["rot_mean_deg"] == pytest.approx(omega, rel=1e-3)      # world drift: exact per step
    assert by_stride[7]["rot_mean_deg"] == pytest.approx(7 * omega, rel=1e-3)
    assert r["depth"]["abs_rel"] == pytest.approx(bias, rel=1e-4)               # mm reference: scored as written
    assert r["depth"]["a1"] == 1.0 and r["depth"]["completeness"] == 1.0
    assert r["ate"]["rmse_mm"] > 0.01                                          # a drifting path does not fit one Sim(3)
    assert "+30" in (ref / sfm_report.REPORT_MD).read_text() or "+29" in (ref / sfm_report.REPORT_MD).read_text()
    assert (ref / sfm_report.REPORT_PNG).stat().st_size > 0
    assert "frames 11-12 (2): left out by the test" in (ref / sfm_report.REPORT_MD).read_text()


def test_unregistered_frames_are_listed_as_runs_in_frame_order():
    """meta.json's string keys sort 10 before 9; the runs are in frame order, one line each."""
    reasons = {"10": "a", "9": "a", "11": "a", "2": "b", "3": "c", "100": "a"}
    assert sfm_report.reason_runs(reasons) == [(2, 2, "b"), (3, 3, "c"), (9, 11, "a"), (100, 100, "a")]
    assert sfm_report.reason_lines(reasons) == ["frame 2: b", "frame 3: c", "frames 9-11 (3): a", "frame 100: a"]


def test_a_relative_reference_is_scaled_by_its_poses_scale(render40, tmp_path):
    """Relative depth is scored after the camera centres' Sim(3) scale, so a bias survives it."""
    truth = fmt.read_sequence(render40)
    ref = planted_reference(truth, tmp_path / "ref", list(range(N_FRAMES)), bias=0.05)
    meta = fmt.read_meta(ref)
    poses = truth.poses.copy()
    poses[:, :3, 3] *= 0.25                                     # a model in quarter units
    meta["depth_unit"] = fmt.DEPTH_UNIT_RELATIVE
    rel = tmp_path / "rel"
    write_sequence(rel, rgbs=(truth.rgb(i) for i in range(N_FRAMES)),
                   depths=(truth.depth(i) * np.float32(0.25 * 1.05) for i in range(N_FRAMES)),
                   timestamps=truth.timestamps, poses=poses, meta=meta)
    r = sfm_report.score(rel, render40, stride=7)
    assert r["ate"]["sim3_scale"] == pytest.approx(4.0, rel=1e-9)
    assert r["depth"]["abs_rel"] == pytest.approx(0.05, rel=1e-4)


def test_a_reference_without_source_frames_is_refused(render40, tmp_path):
    truth = fmt.read_sequence(render40)
    ref = planted_reference(truth, tmp_path / "ref", [0, 1, 2])
    meta = fmt.read_meta(ref)
    del meta["source"]["frames"]
    fmt.write_meta(ref, meta)
    with pytest.raises(EndosimError, match="no source.frames"):
        sfm_report.score(ref, render40, stride=1)


# ---------------------------------------------------------------------------------------------
# The writer's conventions, on a synthetic model (no pycolmap)


def synthetic_model(points, poses, K, observations) -> sfm.SfmModel:
    from endosim.lens import Lens
    return sfm.SfmModel(frames=list(range(len(poses))), poses=np.asarray(poses, float), K=np.asarray(K, float),
                        lens=Lens(), points=np.asarray(points, float), observations=observations, unregistered={})


def test_sparse_depth_is_z_or_range_at_the_observed_pixel_nearest_kept():
    K = np.array([[50.0, 0, 15.5], [0, 50.0, 11.5], [0, 0, 1]])
    pose = np.eye(4)
    pose[:3, 3] = [1.0, -2.0, 3.0]                     # camera centre off the origin
    X_cam = np.array([[0.4, 0.2, 10.0], [0.8, 0.4, 20.0], [-1.0, 0.0, 8.0]])  # points 0 and 1 on one ray
    points = X_cam + pose[:3, 3]
    uv = X_cam[:, :2] / X_cam[:, 2:] * 50 + [15.5, 11.5]
    obs = [np.column_stack([uv, np.arange(3)])]
    model = synthetic_model(points, [pose], K, obs)
    z = sfm_reference.sparse_depth(model, 0, 32, 24, 2.0, fmt.DEPTH_KIND_Z)
    u, v = np.rint(uv).astype(int).T
    assert z[v[0], u[0]] == pytest.approx(2 * 10.0) and z[v[2], u[2]] == pytest.approx(2 * 8.0)
    assert np.count_nonzero(z) == 2                    # the farther point on the shared pixel is hidden
    rng = sfm_reference.sparse_depth(model, 0, 32, 24, 1.0, fmt.DEPTH_KIND_RANGE)
    assert rng[v[2], u[2]] == pytest.approx(np.linalg.norm(X_cam[2]))


def test_the_similarity_moves_centres_and_turns_orientations():
    rng = np.random.default_rng(0)
    poses = np.array([np.eye(4)] * 5)
    poses[:, :3, 3] = rng.normal(size=(5, 3))
    poses[:, :3, :3] = [rot_z(a) for a in rng.uniform(-30, 30, 5)]
    s, R, t = 3.0, rot_z(40.0), np.array([1.0, 2.0, 3.0])
    out = sfm_reference.transform_poses(poses, s, R, t)
    assert np.allclose(out[:, :3, 3], s * poses[:, :3, 3] @ R.T + t)
    # a point seen in camera coordinates x_c: world s R (P x_c) + t equals P' (s x_c)
    x_c = np.array([0.3, -0.2, 2.0])
    assert np.allclose(s * R @ (poses[2, :3, :3] @ x_c + poses[2, :3, 3]) + t,
                       out[2, :3, :3] @ (s * x_c) + out[2, :3, 3])
    model = synthetic_model(np.zeros((0, 3)), poses, np.eye(3), [np.zeros((0, 3))] * 5)
    s_mm, R1, t1 = sfm_reference.similarity(model, None, Scale("mm", 7.0), align)
    first = sfm_reference.transform_poses(poses, s_mm, R1, t1)
    assert np.allclose(first[0], np.eye(4)) and np.linalg.norm(first[-1, :3, 3]) == pytest.approx(7.0)


# ---------------------------------------------------------------------------------------------
# Refusals before any work (no pycolmap)


def test_what_the_pipeline_cannot_use_is_refused_in_one_line(render40):
    from types import SimpleNamespace
    seq = fmt.read_sequence(render40)
    omni = SimpleNamespace(path=seq.path, K=seq.K, width=seq.width, height=seq.height,
                           lens=SimpleNamespace(model="OMNIDIRECTIONAL"))
    with pytest.raises(EndosimError, match="camera model OMNIDIRECTIONAL has no COLMAP equivalent"):
        sfm.colmap_camera(omni)
    no_poses = fmt.read_sequence(render40)
    no_poses.has_poses = False
    with pytest.raises(EndosimError, match="--scale gt needs the sequence's true poses"):
        sfm_reference.check_request(no_poses, sfm.SfmSettings(), Scale("gt"))
    fisheye = fmt.read_sequence(render40)
    fisheye.meta = dict(fisheye.meta, camera={"model": "OPENCV_FISHEYE", "k1": 0.0, "k2": 0.0, "k3": 0.0, "k4": 0.0})
    with pytest.raises(EndosimError, match="--refine-intrinsics refines a pinhole K"):
        sfm_reference.check_request(fisheye, sfm.SfmSettings(refine_intrinsics=True), Scale("relative"))


def test_without_pycolmap_the_command_says_how_to_install_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "pycolmap", None)
    with pytest.raises(EndosimError, match=r"needs pycolmap, which is not installed: pip install 'endosim\[sfm\]'"):
        sfm.load_pycolmap()


def run_sfm(*argv) -> None:
    from cli import sfm as command
    from cli.checks import check_arguments
    parser = argparse.ArgumentParser()
    command.add(parser.add_subparsers())
    args = parser.parse_args(["sfm", *map(str, argv)])
    check_arguments(args)
    args.func(args)


def test_an_output_inside_the_input_is_refused(render40):
    with pytest.raises(EndosimError, match="inside"):
        run_sfm(render40, "--out", render40 / "ref")


# ---------------------------------------------------------------------------------------------
# The pipeline (pycolmap)


@pytest.fixture(scope="module")
def sfm_run(render40, tmp_path_factory):
    """`endosim sfm` on the 40 frames: (REF, the model it wrote REF from)."""
    pytest.importorskip("pycolmap", reason="endosim sfm needs the sfm extra: pip install 'endosim[sfm]'")
    ref = tmp_path_factory.mktemp("sfm_ref") / "ref"
    models = []

    def keep(*a, **k):
        models.append(reconstruct(*a, **k))
        return models[-1]
    reconstruct = sfm.reconstruct
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(sfm, "reconstruct", keep)
        run_sfm(render40, "--out", ref)
    return ref, models[0]


def test_the_pipeline_writes_a_valid_scored_reference(sfm_run, render40):
    validate(sfm_run[0], deep=True)
    ref, truth = fmt.read_sequence(sfm_run[0]), fmt.read_sequence(render40)
    source = ref.meta["source"]
    assert source["generator"] == "endosim sfm" and set(source["stages"]) == {"features", "matching", "mapping",
                                                                              "depth", "scale"}
    assert source["stages"]["mapping"]["init_min_tri_angle_deg"] == 2.0
    assert len(ref) + len(source["unregistered"]) == N_FRAMES and len(ref) >= 0.9 * N_FRAMES
    assert np.array_equal(ref.K, truth.K)                                  # K held fixed
    assert ref.depth_unit == "mm" and source["stages"]["scale"]["mode"] == "gt"
    r = json.loads((sfm_run[0] / sfm_report.REPORT_JSON).read_text())
    # measured 0.11 mm over a 6.0 mm path, RPE@1 0.064 deg, depth a1 0.98: bounds with room
    assert r["ate"]["rmse_mm"] < 0.1 * r["ate"]["true_path_mm"]
    assert r["rpe"][0]["rot_mean_deg"] < 0.5
    assert r["depth"]["a1"] > 0.8 and 0 < r["depth"]["completeness"] < 0.2


def test_the_model_reprojects_its_points_in_endosims_pixel_convention(sfm_run):
    """A 0.5 px slip between COLMAP's pixel centres and ours would leave residuals of 0.5 px or more."""
    model = sfm_run[1]
    residuals = []
    for k, P in enumerate(model.poses):
        obs = model.observations[k]
        X = (model.points[obs[:, 2].astype(int)] - P[:3, 3]) @ P[:3, :3]
        uv = X @ model.K.T
        residuals.append(np.linalg.norm(uv[:, :2] / uv[:, 2:] - obs[:, :2], axis=1))
    assert np.median(np.concatenate(residuals)) < 0.3      # COLMAP's own mean: 0.2 px


def test_a_different_request_is_refused_without_overwrite(sfm_run, render40):
    with pytest.raises(EndosimError, match="overwrite"):
        run_sfm(render40, "--out", sfm_run[0], "--seed", 1)


def test_dense_depth_is_ray_cast_from_the_densifiers_mesh(sfm_run, render40, tmp_path, monkeypatch):
    """The dense path's wiring, with the true mesh standing in for the fused one: REF's depth is
    then the truth's (the Sim(3)-scaled SfM poses are 0.1 mm off), and mesh.ply is written."""
    from endosim.ply import read_ply
    truth = fmt.read_sequence(render40)
    vertices, faces = read_ply(truth.mesh_path)
    calls = []

    def densify(rgbs, poses, K, sparse, progress=None):
        calls.append((len(rgbs), poses.shape, np.count_nonzero(sparse[0])))
        return vertices, faces, {"stand-in": "true mesh"}
    monkeypatch.setattr(sfm, "reconstruct", lambda *a, **k: sfm_run[1])
    ref = tmp_path / "dense"
    sfm_reference.build_reference(render40, ref, sfm.SfmSettings(), Scale("gt"), align, progress=False,
                                  densify=densify, dense_record={"stand-in": True})
    assert calls == [(len(sfm_run[1].frames), (len(sfm_run[1].frames), 4, 4), calls[0][2])] and calls[0][2] > 0
    out = fmt.read_sequence(ref)
    assert out.has_mesh and out.meta["source"]["stages"]["depth"]["mvs"] == {"stand-in": "true mesh"}
    r = sfm_report.score(ref, render40, stride=7)
    # measured: completeness 1.0, a1 0.94 (the SfM poses move fold edges); a wrong K or unscaled pose: far less
    assert r["depth"]["completeness"] > 0.95 and r["depth"]["a1"] > 0.85


def test_relative_and_known_length_scales_and_a_rerun(sfm_run, render40, tmp_path, monkeypatch):
    """The same model written in its own units and from a known length; the same command twice."""
    monkeypatch.setattr(sfm, "reconstruct", lambda *a, **k: sfm_run[1])
    model = sfm_run[1]
    rel = tmp_path / "rel"
    for _ in range(2):                                  # the second run redoes it without --overwrite
        sfm_reference.build_reference(render40, rel, sfm.SfmSettings(), Scale("relative"), align, progress=False)
    out = fmt.read_sequence(rel)
    assert out.depth_unit == fmt.DEPTH_UNIT_RELATIVE and np.allclose(out.poses[0], np.eye(4), atol=1e-9)
    truth = fmt.read_sequence(render40)
    span = np.linalg.norm(truth.poses[model.frames[-1], :3, 3] - truth.poses[model.frames[0], :3, 3])
    mm = tmp_path / "mm"
    sfm_reference.build_reference(render40, mm, sfm.SfmSettings(), Scale("mm", float(span)), align, progress=False)
    r = sfm_report.score(mm, render40, stride=7)
    assert fmt.read_sequence(mm).depth_unit == fmt.DEPTH_UNIT_MM
    assert r["ate"]["sim3_scale"] == pytest.approx(1.0, abs=0.05)          # the length fixed the scale
    # relative depth times the centres' Sim(3) scale is the --scale gt reference's depth
    r_rel = sfm_report.score(rel, render40, stride=7)
    r_gt = json.loads((sfm_run[0] / sfm_report.REPORT_JSON).read_text())
    assert r_rel["depth"]["abs_rel"] == pytest.approx(r_gt["depth"]["abs_rel"], rel=1e-4)
    assert r_rel["ate"]["rmse_mm"] == pytest.approx(r_gt["ate"]["rmse_mm"], rel=1e-6)


def first_frames(truth: fmt.Sequence, n: int, path: Path, extra_meta: dict | None = None) -> fmt.Sequence:
    """A copy of truth's first n frames (with extra meta.json keys)."""
    meta = {**truth.meta, "frames": n, **(extra_meta or {})}
    if fmt.EXPOSURES_KEY in meta:
        meta[fmt.EXPOSURES_KEY] = meta[fmt.EXPOSURES_KEY][:n]
    write_sequence(path, rgbs=(truth.rgb(i) for i in range(n)), depths=(truth.depth(i) for i in range(n)),
                   timestamps=truth.timestamps[:n], poses=truth.poses[:n], meta=meta)
    return fmt.read_sequence(path)


def test_a_lens_mask_keeps_every_keypoint_inside_it(render40, tmp_path):
    """A sequence with a round lens mask: SIFT is given it (shrunk by MASK_MARGIN_PX), so no
    keypoint lies outside it, although the frames (a render without a border) have texture there."""
    pycolmap = pytest.importorskip("pycolmap", reason="endosim sfm needs the sfm extra: pip install 'endosim[sfm]'")
    truth, n = fmt.read_sequence(render40), 12
    seq = first_frames(truth, n, tmp_path / "masked", {fmt.MASK_KEY: fmt.mask_meta("round", truth.width, truth.height)})
    inside = seq.image_mask
    assert 0.5 < inside.mean() < 0.95                              # corners outside: texture there
    shrunk = sfm.feature_mask(inside) > 0
    assert (shrunk <= inside).all() and shrunk.sum() < inside.sum()
    try:
        sfm.reconstruct(seq, tmp_path / "work", sfm.SfmSettings(threads=1), progress=False)
    except EndosimError:
        pass                                    # 12 frames may map or not: the keypoints are the test
    db = pycolmap.Database.open(tmp_path / "work" / "database.db")
    try:
        xy = np.concatenate([db.read_keypoints(im.image_id)[:, :2] for im in db.read_all_images()])
    finally:
        db.close()
    assert len(xy) > 50 * n
    u, v = (np.round(xy - 0.5).astype(int).T)                      # COLMAP's pixel centres are at +0.5
    assert inside[v.clip(0, seq.height - 1), u.clip(0, seq.width - 1)].all()


def test_a_lower_peak_threshold_finds_more_features(render40, tmp_path):
    """--peak-threshold reaches COLMAP's SIFT: the same frames give more keypoints at a lower one."""
    pycolmap = pytest.importorskip("pycolmap", reason="endosim sfm needs the sfm extra: pip install 'endosim[sfm]'")
    seq = first_frames(fmt.read_sequence(render40), 12, tmp_path / "first")
    medians = {}
    for t in (SFM_PEAK_THRESHOLD, SFM_PEAK_THRESHOLD / 4):
        try:
            sfm.reconstruct(seq, tmp_path / f"work_{t}", sfm.SfmSettings(peak_threshold=t), progress=False)
        except EndosimError:
            pass                                # 12 frames may map or not: the keypoints are the test
        medians[t] = np.median(sfm.feature_counts(tmp_path / f"work_{t}" / "database.db",
                                                  [fmt.frame_name(i) + ".png" for i in range(12)], pycolmap))
    assert medians[SFM_PEAK_THRESHOLD / 4] > 1.2 * medians[SFM_PEAK_THRESHOLD] > 0    # measured: 467 against 325


def test_few_features_and_few_frames_registered_give_the_peak_threshold_hint():
    assert "--peak-threshold" in sfm.low_registration_hint(72, 600, 41)
    assert sfm.low_registration_hint(72, 600, 400) is None        # features enough: another cause
    assert sfm.low_registration_hint(400, 600, 41) is None        # most registered: nothing to say
    with pytest.raises(ValueError, match="peak_threshold"):
        sfm.SfmSettings(peak_threshold=0)
