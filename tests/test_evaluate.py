"""endosim eval on a smoke checkpoint: metrics, tables and figures are written and consistent."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from PIL import Image

from train.config import make_config
from train.eval_report import tables_markdown
from train.evaluate import evaluate, inference_rate, predict_trajectory
from train.inference import load_checkpoint
from train.results import RESULTS_VERSION


@pytest.fixture(scope="module")
def run(tiny_seq, smoke_checkpoint):
    return smoke_checkpoint("generalized", tiny_seq)


def test_evaluate_writes_metrics_tables_and_figures(run, tiny_seq, tmp_path):
    results = evaluate(run, [tiny_seq], tmp_path / "ev", group=5)
    name = tiny_seq.name
    saved = json.loads((tmp_path / "ev" / "metrics.json").read_text())
    assert saved["version"] == RESULTS_VERSION and list(saved)[:2] == ["version", "checkpoint"]
    assert saved["sequences"][name]["frames"] == 10
    depth, pose = saved["sequences"][name]["depth"], saved["sequences"][name]["pose"]
    assert set(("a1", "a2", "a3", "rel_mean", "rel_max", "rel_median")) <= set(depth)
    assert set(("rot_mean", "rot_max", "rot_median", "trans_mean", "trans_max", "trans_median")) <= set(pose)
    assert pose["frames"] == 10 and pose["groups"] == 2
    assert len(pose["rot_errors"]) == len(pose["trans_errors"]) == 10
    assert np.mean(pose["rot_errors"]) == pytest.approx(pose["rot_mean"])
    groups = saved["sequences"][name]["depth_groups"]
    assert [g["frames"] for g in groups] == [[0, 5], [5, 10]]
    valid = sum(g["valid"] for g in groups)
    assert sum(g["a1"] for g in groups) / valid == pytest.approx(depth["a1"])
    assert sum(g["rel_sum"] for g in groups) / valid == pytest.approx(depth["rel_mean"])
    assert sum(sum(g["rel_hist"]) for g in groups) == valid
    diag = saved["sequences"][name]["pose_diagnostics"]
    for key in ("identity_pair_mm", "identity_pair_deg", "true_step_mm", "reversal_mm", "reversal_deg"):
        assert diag[key] is None or diag[key] >= 0, key
    assert set(diag["corr"]) == {"rot_x", "rot_y", "rot_z", "trans_x", "trans_y", "trans_z"}
    assert set(diag["stride_slope"]) == {"trans", "rot"} and diag["pairs"] == 9
    assert saved["inference_fps"] == pytest.approx(results.inference_fps) and np.isfinite(saved["inference_fps"])
    md = (tmp_path / "ev" / "metrics.md").read_text()
    assert "Table I" in md and "Table II" in md and "**" not in md      # one method: nothing to rank
    assert "## Pose diagnostics" in md and "| generalized | " + name + " |" in md
    # figures at the size their figsize x dpi 80 gives (depth: 4 rows of 4 panels), with content
    for f, size in ((f"depth_{name}.png", (800, 640)), (f"trajectory_{name}.png", (640, 288))):
        with Image.open(tmp_path / "ev" / f) as im:
            assert im.size == size, f
            colours = im.convert("RGB").getcolors(maxcolors=1 << 20)
        assert len(colours) > 200, f        # colour maps and curves, not a blank canvas
    cloud = trimesh.load(tmp_path / "ev" / f"cloud_{name}_ref.ply")
    assert len(cloud.vertices) > 0.9 * 64 * 64 and cloud.vertices[:, 2].min() > 0


def test_inference_rate_is_frames_over_the_timed_seconds(monkeypatch):
    """frames / seconds of depth + pose calls, the warm-up excluded: on a fake clock a depth
    call takes 30 ms (the first, warm-up, one 1 s more) and a pose call 20 ms, so 20 frames/s."""
    import types

    import train.evaluate
    clock, calls = [100.0], []

    class Model:
        def depth(self, x):
            clock[0] += 0.03 + (1.0 if not calls else 0.0)
            calls.append("depth")

        def pose(self, a, b):
            clock[0] += 0.02
            calls.append("pose")

    monkeypatch.setattr(train.evaluate, "time", types.SimpleNamespace(perf_counter=lambda: clock[0]))
    assert inference_rate(Model(), make_config("self", ["unused"], "smoke"), frames=7) == pytest.approx(20.0)
    assert calls.count("depth") == calls.count("pose") == 8      # 7 timed frames + the warm-up


def test_predicted_trajectory_starts_at_identity_and_is_rigid(run, tiny_seq):
    model, cfg, scale = load_checkpoint(run)
    traj = predict_trajectory(model, cfg, scale, tiny_seq)
    assert traj.shape == (10, 4, 4)
    np.testing.assert_array_equal(traj[0], np.eye(4))
    R = traj[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-5)


def test_pose_is_evaluated_at_the_training_stride(tiny_seq, flat_sequence, smoke_checkpoint, tmp_path):
    """A network trained on pairs 2 frames apart is chained over every 2nd frame, and each
    group still spans `group` frames of video (6 frames -> 3 poses)."""
    ckpt = smoke_checkpoint("direct", tiny_seq, stride=2)
    model, cfg, scale = load_checkpoint(ckpt)
    assert cfg.stride == 2
    assert predict_trajectory(model, cfg, scale, tiny_seq, stride=2).shape == (5, 4, 4)   # frames 0, 2, .., 8
    result = evaluate(ckpt, [flat_sequence], tmp_path / "ev", group=6)
    pose = result.sequences[flat_sequence.name]["pose"]
    # 16 frames -> 8 poses in groups of 3; the tail of 2 joins the group before it
    assert pose["stride"] == 2 and pose["frames"] == 8 and pose["group_sizes"] == [3, 5]


def test_tables_mark_the_best_value_per_column():
    def run_with(a1, rot):
        return {"sequences": {"s": {"depth": {"a1": a1, "a2": 1, "a3": 1, "rel_mean": 1 - a1, "rel_max": 1,
                                              "rel_median": 1},
                                    "pose": {"rot_mean": rot, "rot_max": 1, "rot_median": 1, "trans_mean": 1,
                                             "trans_max": 1, "trans_median": 1}}}}
    md = tables_markdown({"good": run_with(0.9, 0.1), "bad": run_with(0.5, 0.3)})
    good = [line for line in md.splitlines() if line.startswith("| good")]
    bad = [line for line in md.splitlines() if line.startswith("| bad")]
    assert "**0.9000**" in good[0] and "**0.1000**" in good[1]       # a1 higher, rot lower wins
    assert "**0.5000**" not in bad[0] and "**0.3000**" not in bad[1]
    assert "\u2020" not in md                                  # no mean-motion row: nothing to compare


def test_tables_show_spread_over_seeds_and_mark_rows_that_lose_to_mean_motion():
    pose = {k: 1.0 for k in ("rot_max", "rot_median", "trans_max", "trans_median")}
    runs = {"direct": {"sequences": {"s": {"pose": {**pose, "rot_mean": [0.5, 0.01], "trans_mean": [2.0, 0.1]}}}},
            "mean motion": {"sequences": {"s": {"pose": {**pose, "rot_mean": 0.6, "trans_mean": 1.5}}}}}
    md = tables_markdown(runs)
    row = next(line for line in md.splitlines() if line.startswith("| direct"))
    cells = [c.strip() for c in row.strip("|").split("|")]
    assert cells[2] == "**0.5000 \u00b1 0.0100**"                # beats mean motion in rotation: no mark
    assert cells[5] == "2.0000 \u00b1 0.1000 \u2020"               # loses in translation: marked
    assert "\u2020 does not beat `mean motion`" in md
    assert "\u2020" not in next(line for line in md.splitlines() if line.startswith("| mean motion"))


def test_cli_eval(run, tiny_seq, tmp_path, capsys):
    from cli import main
    assert main(["eval", "--ckpt", str(run), "--data", str(tiny_seq), "--out", str(tmp_path / "e")]) == 0
    out = capsys.readouterr().out
    assert f"{tiny_seq.name}: a1 " in out and "frames/s (depth + pose)" in out
    assert main(["eval", "--ckpt", str(tmp_path / "none.pt"), "--data", str(tiny_seq),
                 "--out", str(tmp_path / "f")]) == 1


def test_paper_protocol_gives_the_papers_numbers(run, tiny_seq, tmp_path):
    """The default protocol (paper; --scaling sequence is resolved onto it, test_protocols.py)
    scores with the paper's functions, pinned by hand in test_metrics.py: one least-squares depth
    scale per sequence and Sim(3) APE per group, its keys and values unchanged."""
    from endosim import format as fmt
    from train.inference import predict_depths
    from train.metrics import depth_groups, depth_metrics, pose_ape
    r = evaluate(run, [tiny_seq], tmp_path / "a", group=5, figures=False)
    model, cfg, scale = load_checkpoint(run)
    pred, ref = predict_depths(model, cfg, scale, tiny_seq)
    traj = predict_trajectory(model, cfg, scale, tiny_seq)
    expected_pose = pose_ape(traj, fmt.read_sequence(tiny_seq).poses, group=5)
    e = r.sequences[tiny_seq.name]
    assert r.protocol == "paper" and r.scaling == "sequence"
    assert e["depth"] == depth_metrics(pred, ref, "sequence")
    assert e["depth_groups"] == depth_groups(pred, ref, "sequence", 5)
    assert {k: e["pose"][k] for k in expected_pose} == expected_pose
    assert e["pose"]["rpe_rot_mean"] >= 0                       # the added key, beside the paper's
    md = (tmp_path / "a" / "metrics.md").read_text()
    assert "## Table I: depth (scaled per sequence)" in md and "| a1 | a2 | a3 | rel_mean |" in md


@pytest.mark.parametrize("protocol", ["monodepth2", "scale-shift", "simcol3d"])
def test_tables_take_the_protocols_columns(protocol):
    from train.protocols import TABLE_KEYS, TITLES
    depth_keys, pose_keys = TABLE_KEYS[protocol]
    runs = {"m": {"sequences": {"s": {"depth": {k: 0.5 for k in depth_keys},
                                      "pose": {k: 0.25 for k in pose_keys}}}}}
    md = tables_markdown(runs, protocol)
    assert f"## Table I: {TITLES[protocol][0]}" in md and f"## Table II: {TITLES[protocol][1]}" in md
    assert "| method | data | " + " | ".join(depth_keys) + " |" in md
    assert "| m | s | " + " | ".join(["0.5000"] * len(depth_keys)) + " |" in md
    assert "| m | s | " + " | ".join(["0.2500"] * len(pose_keys)) + " |" in md


def test_cli_eval_protocol_and_alias(run, tiny_seq, tmp_path, capsys):
    from cli import main
    assert main(["eval", "--ckpt", str(run), "--data", str(tiny_seq), "--out", str(tmp_path / "m"),
                 "--scaling", "median"]) == 0
    assert f"{tiny_seq.name} (monodepth2): abs_rel " in capsys.readouterr().out
    saved = json.loads((tmp_path / "m" / "metrics.json").read_text())
    assert saved["protocol"] == "monodepth2" and "evaluate_depth.py" in saved["protocol_source"]
    pose = saved["sequences"][tiny_seq.name]["pose"]
    assert pose["snippets"] == 9 and pose["ate5_mean"] >= 0      # 10 poses: snippets at frames 0-8
    assert "| abs_rel | sq_rel |" in (tmp_path / "m" / "metrics.md").read_text()
    assert main(["eval", "--ckpt", str(run), "--data", str(tiny_seq), "--out", str(tmp_path / "n"),
                 "--scaling", "median", "--protocol", "simcol3d"]) == 1
    assert "--scaling median means --protocol monodepth2" in capsys.readouterr().err
    assert not (tmp_path / "n").exists()                        # refused before any work
