"""endosim fuse: TSDF fusion of depth and poses, scored against the simulator's mesh."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import trimesh

from cli import main
from endosim import EndosimError, format as fmt
from train.fuse import fuse, surface_nets
from train.predict import predict


def test_oracle_depth_and_poses_reconstruct_the_seen_surface(tiny_seq, tmp_path, capsys):
    """The gate: exact depth and poses give F-score >= 0.95 at 2 mm over the seen surface."""
    assert main(["fuse", "--data", str(tiny_seq), "--out", str(tmp_path / "r")]) == 0
    assert "F-score at 1/2/5 mm" in capsys.readouterr().out
    rec = json.loads((tmp_path / "r" / "recon.json").read_text())
    s = rec["score"]
    assert s["fscore"]["2mm"]["f"] >= 0.95, s
    assert s["accuracy_median_mm"] < 0.5 and s["completeness_median_mm"] < 0.5
    assert 0 < s["seen_reference_points"] < s["reference_points"]     # only the seen part counts
    mesh = trimesh.load(tmp_path / "r" / "mesh.ply", process=False)
    assert len(mesh.faces) == rec["triangles"] > 1000
    assert (tmp_path / "r" / "recon.png").stat().st_size > 5000


def _copy(seq, dst, depth_factor=1.0, transform=None, meta_update=None):
    """A copy of seq with depth times depth_factor and poses premultiplied by transform (4x4 Sim(3))."""
    shutil.copytree(seq, dst)
    s = fmt.read_sequence(dst)
    for i in range(len(s)):
        fmt.write_depth(dst, i, (s.depth(i) * depth_factor).astype(np.float32))
    if transform is not None:
        P = s.poses.copy()
        scale = np.cbrt(np.linalg.det(transform[:3, :3]))
        P[:, :3, :3] = (transform[:3, :3] / scale) @ P[:, :3, :3]
        P[:, :3, 3] = P[:, :3, 3] @ transform[:3, :3].T + transform[:3, 3]
        fmt.write_poses(dst, s.timestamps, P)
    if meta_update:
        meta = fmt.read_meta(dst)
        meta.update(meta_update)
        fmt.write_meta(dst, meta)
    return dst


def test_wrong_depth_scores_low(tiny_seq, tmp_path):
    """The score can fail: depth 15% too far moves the surface by 3-5 mm (what was seen comes
    from the reference, the true sequence)."""
    bad = _copy(tiny_seq, tmp_path / "bad", depth_factor=1.15)
    rec = fuse(bad, tmp_path / "r", reference=tiny_seq)
    assert rec["alignment"]["scale"] == pytest.approx(1.0)
    assert rec["score"]["fscore"]["2mm"]["f"] < 0.5


def test_predicted_sequence_is_sim3_aligned_before_fusing(tiny_seq, tmp_path):
    """A 'prediction' that is the truth at half scale in a rotated, shifted world: the alignment
    finds scale 2, and the fused mesh matches the reference again."""
    import torch

    from train.geometry import axis_angle_to_matrix
    T = np.eye(4)
    T[:3, :3] = 0.5 * axis_angle_to_matrix(torch.tensor([[0.3, -0.2, 0.5]], dtype=torch.float64))[0].numpy()
    T[:3, 3] = [10.0, -4.0, 7.0]
    by = {"reference": str(tiny_seq), "source_frames": list(range(10))}
    pred = _copy(tiny_seq, tmp_path / "pred", 0.5, T,
                 {"depth_unit": "relative", "source": {"predicted_by": by}})
    (pred / "mesh.ply").unlink()
    rec = fuse(pred, tmp_path / "r")
    assert rec["alignment"]["scale"] == pytest.approx(2.0, rel=1e-6)
    assert rec["alignment"]["rmse_mm"] < 1e-6
    assert rec["score"]["fscore"]["2mm"]["f"] >= 0.95


def test_predict_then_fuse_records_alignment(tiny_seq, smoke_checkpoint, tmp_path):
    predict(smoke_checkpoint("generalized", tiny_seq), tiny_seq, tmp_path / "pred", progress=False)
    rec = fuse(tmp_path / "pred", tmp_path / "r", voxel=2.0)
    assert rec["alignment"]["frames"] == 10 and rec["alignment"]["scale"] > 0
    assert set(rec["score"]["fscore"]) == {"1mm", "2mm", "5mm"}
    assert rec["reference_mesh"].endswith("mesh.ply")


def test_relative_depth_without_reference_is_fused_but_not_scored(tiny_seq, tmp_path):
    rel = _copy(tiny_seq, tmp_path / "rel", meta_update={"depth_unit": "relative"})
    rec = fuse(rel, tmp_path / "r")
    assert "score" not in rec and "up to scale" in rec["note"]
    assert (tmp_path / "r" / "mesh.ply").exists()


@pytest.mark.parametrize("kwargs,message", [
    ({"voxel": 0.0}, "^voxel must be a positive number, got 0.0$"), ({"voxel": 0.01}, "choose a larger voxel"),
    ({"voxel": 1.0, "trunc": 0.5}, "^trunc must be at least the voxel size 1, got 0.5$"),
])
def test_bad_options_are_refused_before_writing(tiny_seq, tmp_path, kwargs, message):
    with pytest.raises(EndosimError, match=message):
        fuse(tiny_seq, tmp_path / "r", **kwargs)
    assert not (tmp_path / "r").exists()


def test_surface_nets_of_a_sphere_lie_on_it():
    g = np.arange(-10, 11, dtype=float)
    X, Y, Z = np.meshgrid(g, g, g, indexing="ij")
    f = (np.sqrt(X ** 2 + Y ** 2 + Z ** 2) - 6.3) / 3
    v, faces = surface_nets(f.astype(np.float32), np.ones_like(f), np.array([-10.0, -10, -10]), 1.0)
    r = np.linalg.norm(v, axis=1)
    assert np.abs(r - 6.3).max() < 0.15
    mesh = trimesh.Trimesh(v, faces)
    assert mesh.is_watertight and mesh.volume > 0           # closed, normals outward
    assert mesh.volume == pytest.approx(4 / 3 * np.pi * 6.3 ** 3, rel=0.05)


def test_se3_alignment_keeps_a_metric_predictions_scale_error(tiny_seq, tmp_path):
    """The truth at 0.8 scale, declared in mm (a metric network that is 20 % short): Sim(3)
    hides the error (scale 1.25 found, fused surface right), SE(3) keeps it (scale 1, the surface
    misplaced by millimetres, a low F-score), and relative depth cannot be fused at its own scale."""
    by = {"reference": str(tiny_seq), "source_frames": list(range(10))}
    T = np.diag([0.8, 0.8, 0.8, 1.0])
    short = _copy(tiny_seq, tmp_path / "short", 0.8, T, {"source": {"predicted_by": by}})
    (short / "mesh.ply").unlink()
    sim3 = fuse(short, tmp_path / "sim3")
    se3 = fuse(short, tmp_path / "se3", align="se3")
    assert sim3["alignment"]["scale"] == pytest.approx(1.25, rel=1e-6) and sim3["alignment"]["align"] == "sim3"
    assert se3["alignment"]["scale"] == 1.0 and se3["alignment"]["align"] == "se3"
    assert se3["alignment"]["rmse_mm"] > 1000 * sim3["alignment"]["rmse_mm"]   # scale 1 fits worse
    assert sim3["score"]["fscore"]["2mm"]["f"] >= 0.95 > 0.5 > se3["score"]["fscore"]["2mm"]["f"]
    rel = _copy(short, tmp_path / "rel", meta_update={"depth_unit": "relative"})
    with pytest.raises(EndosimError, match="relative.*--align sim3"):
        fuse(rel, tmp_path / "r", align="se3")
    with pytest.raises(EndosimError, match="align must be one of sim3, se3"):
        fuse(short, tmp_path / "r", align="sim2")
    assert not (tmp_path / "r").exists()


def test_the_cli_offers_exactly_the_alignments_fuse_knows():
    """The parser may not import torch (train.fuse does), so it spells the choices out: pinned."""
    from cli import build_parser
    from train.fuse import ALIGNMENTS
    parser = build_parser()
    fuse = next(a for a in parser._subparsers._group_actions[0].choices["fuse"]._actions
                if "--align" in a.option_strings)
    assert tuple(fuse.choices) == ALIGNMENTS


def test_a_fisheye_sequence_fuses_through_its_lens(tiny_fisheye, tmp_path):
    """The gate through the 160-degree fisheye (range depth, rays beyond 90 degrees): exact depth
    and poses give F-score >= 0.95 at 2 mm; through a focal length 10 % off it does not pass."""
    s = fuse(tiny_fisheye, tmp_path / "r")["score"]
    assert s["fscore"]["2mm"]["f"] >= 0.95 and s["accuracy_median_mm"] < 0.5, s
    K = fmt.read_sequence(tiny_fisheye).K.copy()
    K[0, 0] *= 1.1
    K[1, 1] *= 1.1
    bad = _copy(tiny_fisheye, tmp_path / "bad", meta_update={"K": K.tolist()})
    assert fuse(bad, tmp_path / "b", reference=tiny_fisheye)["score"]["fscore"]["2mm"]["f"] < 0.8


def test_nearest_distances_exact_near_and_bounded_far():
    """Distances below fuse.FAR_MM are cKDTree's exactly; beyond it (points in a tube's lumen,
    nearly equidistant from its whole wall: what made fuse of a poor prediction take > 300 s)
    they are at most FAR_GRID_MM * sqrt(3) too long, never too short (issue 27, finding 15)."""
    from scipy.spatial import cKDTree

    from train import fuse as fuse_module
    rng = np.random.default_rng(0)
    angle, z = rng.uniform(0, 2 * np.pi, 200_000), rng.uniform(0, 100, 200_000)
    wall = np.column_stack([30 * np.cos(angle), 30 * np.sin(angle), z])
    r = np.concatenate([rng.uniform(25, 35, 500), rng.uniform(0, 15, 500)])      # near the wall, in the lumen
    a, h = rng.uniform(0, 2 * np.pi, 1000), rng.uniform(10, 90, 1000)
    queries = np.column_stack([r * np.cos(a), r * np.sin(a), h])
    exact = cKDTree(wall).query(queries)[0]
    got = fuse_module.nearest_distances(wall, queries)
    near = exact < fuse_module.FAR_MM
    assert near.sum() > 400 and (~near).sum() > 400
    np.testing.assert_array_equal(got[near], exact[near])
    excess = got[~near] - exact[~near]
    assert excess.min() >= 0 and excess.max() <= fuse_module.FAR_GRID_MM * np.sqrt(3)
