"""endosim compare: two ablations' rows side by side, with paired intervals and verdicts."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from cli import main
from endosim import EndosimError
from train.compare import (
    compare,
    compare_markdown,
    contrast,
    contrast_markdown,
    read_ablation,
    read_convergence,
    trend,
    trend_markdown,
)
from train.curves import write_curve
from train.results import VO_NAME, Evaluation, write_evaluation

SETS = {"subject_1": 4, "subject_2": 3, "train_3-6": 6}        # test set folder -> 150-frame groups


def _entry(rng, a1_shift=0.0, rpe_scale=1.0, groups=4):
    frac = np.clip(rng.uniform(0.6, 0.9, groups) + a1_shift, 0, 1)
    poses = groups * 10                     # 10 evaluated poses a group, a step between neighbours
    rpe = rng.uniform(5, 15, poses - 1) * rpe_scale
    return {"depth_groups": [{"valid": 1000, "a1": float(round(1000 * f))} for f in frac],
            "pose": {"frames": poses, "group_sizes": [10] * groups, "rot_errors": rng.uniform(1, 2, poses).tolist(),
                     "rpe_steps": poses - 1, "rpe_rot_errors": rpe.tolist()}}


def _ablation(root, rows=("direct", "generalized"), seeds=(0, 1, 2), a1_shift=0.0, rpe_scale=1.0, sets=SETS):
    """An ablate output's eval/ tree with made-up per-group counts; the same rng stream for every
    call, so two trees differ only by the planted shift and scale (each one for all rows, or
    {row: value})."""
    rng = np.random.default_rng(7)
    for row in rows:
        for k in seeds:
            for name, groups in sets.items():
                folder = root / "eval" / row / f"seed_{k}" / name
                folder.mkdir(parents=True)
                shift = a1_shift.get(row, 0.0) if isinstance(a1_shift, dict) else a1_shift
                scale = rpe_scale.get(row, 1.0) if isinstance(rpe_scale, dict) else rpe_scale
                entry = _entry(rng, shift, scale, groups)
                write_evaluation(Evaluation(method=row, sequences={name: entry}), folder)
    return root


def _by(records):
    return {(r["row"], r["metric"], r["pool"]): r for r in records}


def test_an_ablation_against_itself_differs_by_nothing(tmp_path):
    a = read_ablation(_ablation(tmp_path / "a"))
    records = compare(a, a)
    assert {r["row"] for r in records} == {"direct", "generalized"}
    # each metric on each unseen set alone, on them pooled, and on the training row
    assert {(r["metric"], r["pool"]) for r in records} == {(m, p) for m in ("a1", "rpe_rot_mean", "rot_mean")
                                                          for p in ("subject_1", "subject_2", "unseen", "train")}
    assert len(records) == 24
    for r in records:
        assert r["difference"] == 0 and r["low"] == 0 and r["high"] == 0 and r["A"] == r["B"]
        assert r["verdict"] == "no difference resolved" and r["seeds"] == [0, 1, 2]


def test_planted_differences_are_found_with_their_sign(tmp_path):
    a = read_ablation(_ablation(tmp_path / "a"))
    b = read_ablation(_ablation(tmp_path / "b", a1_shift=0.05, rpe_scale=1.3))
    by = _by(compare(a, b))
    # Paired by construction (one rng stream): the a1 difference is 0.05 in every block and the
    # rpe one 0.3x each step, so the verdicts hold for any stream; measured over seeds 7-16 a1
    # 0.0500, rpe -2.96 to -3.11 (thresholds 0.03 and 0).
    for pool in ("unseen", "train"):
        r = by["direct", "a1", pool]
        assert r["difference"] == pytest.approx(r["B"] - r["A"]) and r["difference"] > 0.03
        assert r["verdict"] == "B better"
    r = by["direct", "rpe_rot_mean", "unseen"]          # an error: higher in B is worse
    assert r["difference"] == pytest.approx(r["A"] - r["B"]) and r["difference"] < 0
    assert r["verdict"] == "B worse"
    # read the other way round, the verdicts turn
    back = _by(compare(b, a))
    assert back["direct", "a1", "unseen"]["verdict"] == "B worse"
    assert back["direct", "rpe_rot_mean", "unseen"]["verdict"] == "B better"


def test_pooled_values_are_the_counts_of_the_unseen_sets_over_the_seeds(tmp_path):
    root = _ablation(tmp_path / "a", rows=("direct",))
    num = den = 0.0
    for k in range(3):
        for name in ("subject_1", "subject_2"):
            entry = json.loads((root / "eval" / "direct" / f"seed_{k}" / name / "metrics.json").read_text())
            for g in entry["sequences"][name]["depth_groups"]:
                num, den = num + g["a1"], den + g["valid"]
    r = _by(compare(read_ablation(root), read_ablation(root)))["direct", "a1", "unseen"]
    assert r["A"] == pytest.approx(num / den)


def test_vo_is_compared_in_pose_only(tmp_path):
    """VO learns nothing: a change in it is the data's alone. It has no depth."""
    roots = []
    for name, scale in (("a", 1.0), ("b", 1.5)):
        root = _ablation(tmp_path / name, rows=("direct",))
        for s, groups in SETS.items():
            entry = _entry(np.random.default_rng(len(s)), rpe_scale=scale, groups=groups)
            (root / "eval" / "vo" / s).mkdir(parents=True)
            write_evaluation(Evaluation(method=VO_NAME, sequences={s: {"pose": entry["pose"]}}),
                             root / "eval" / "vo" / s)
        roots.append(read_ablation(root))
    vo = [r for r in compare(*roots) if r["row"] == "VO (OpenCV)"]
    assert {r["metric"] for r in vo} == {"rpe_rot_mean", "rot_mean"} and all(r["seeds"] == [0] for r in vo)
    assert _by(vo)["VO (OpenCV)", "rpe_rot_mean", "unseen"]["verdict"] == "B worse"


def test_only_rows_and_seeds_both_ran_are_compared(tmp_path):
    a = read_ablation(_ablation(tmp_path / "a", rows=("direct", "self")))
    b = read_ablation(_ablation(tmp_path / "b", rows=("direct", "generalized"), seeds=(0,)))
    records = compare(a, b)
    assert {r["row"] for r in records} == {"direct"} and all(r["seeds"] == [0] for r in records)


def test_other_frames_are_refused(tmp_path):
    a = read_ablation(_ablation(tmp_path / "a", rows=("direct",)))
    b = read_ablation(_ablation(tmp_path / "b", rows=("direct",), sets={**SETS, "subject_1": 5}))
    with pytest.raises(EndosimError, match="different frames"):
        compare(a, b)


def test_command_prints_the_table_and_refuses_a_folder_without_evaluations(tmp_path, capsys):
    _ablation(tmp_path / "a")
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "a"), "--names", "old,new"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("A = old, B = new.") and out.count("| direct |") == 12
    assert out == compare_markdown(compare(read_ablation(tmp_path / "a"), read_ablation(tmp_path / "a")), "old", "new")
    (tmp_path / "empty").mkdir()
    assert main(["compare", str(tmp_path / "a"), str(tmp_path / "empty")]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no eval/ folder" in err


def test_an_unversioned_or_unknown_version_evaluation_is_refused_in_one_line(tmp_path, capsys):
    """compare reads every metrics.json through train.results: one without a version (written
    before results were versioned) or of another version is refused, naming the file."""
    root = _ablation(tmp_path / "a", rows=("direct",), seeds=(0,))
    path = root / "eval" / "direct" / "seed_0" / "subject_2" / "metrics.json"
    saved = json.loads(path.read_text())
    for version, why in ((None, "no results version (expected 1)"), (99, "results version 99, expected 1")):
        obj = {k: v for k, v in saved.items() if k != "version"}
        if version is not None:
            obj["version"] = version
        path.write_text(json.dumps(obj))
        assert main(["compare", str(root), str(root)]) == 1
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and f"{path}: {why}" in err, err


def test_figure_is_drawn_replaced_by_the_same_compare_and_else_only_with_overwrite(tmp_path, capsys):
    a, b = str(_ablation(tmp_path / "a")), str(_ablation(tmp_path / "b", a1_shift=0.05))
    png = tmp_path / "forest.png"
    assert main(["compare", a, b, "--figure", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["compare", a, b, "--figure", str(png)]) == 0          # the same compare again: replaced
    before = png.read_bytes()
    for ab, argv, why in (([b, a], ["--figure", str(png)], "holds the output of `endosim compare` of"),
                          ([a, b], ["--figure", str(tmp_path / "f.jpg")], "is a PNG"),
                          ([a, b], ["--names", "only-one"], "expected 2 names, one per ablation")):
        capsys.readouterr()
        assert main(["compare", *ab, *argv]) == 1
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and why in err, err
    assert png.read_bytes() == before and not (tmp_path / "f.jpg").exists()
    assert main(["compare", a, b, "--figure", str(png), "--overwrite"]) == 0


def test_only_ablates_own_training_row_is_the_train_pool(tmp_path):
    """A test set whose folder merely starts with "train" is unseen data; the training-data row
    is ablate's "train (3-6)" or "train (N sequences)"."""
    root = _ablation(tmp_path / "a", rows=("direct",), seeds=(0,), sets={"train_set": 3, "train_2_sequences": 4})
    by = _by(compare(read_ablation(root), read_ablation(root)))

    def a1(name):
        metrics = json.loads((root / "eval" / "direct" / "seed_0" / name / "metrics.json").read_text())
        groups = metrics["sequences"][name]["depth_groups"]
        return sum(g["a1"] for g in groups) / sum(g["valid"] for g in groups)
    assert by["direct", "a1", "unseen"]["A"] == pytest.approx(a1("train_set"))
    assert by["direct", "a1", "train"]["A"] == pytest.approx(a1("train_2_sequences"))


def test_a_contrast_finds_the_row_that_loses_less(tmp_path):
    """From A to B direct loses 0.05 a1 in every block and generalized nothing: "generalized loses
    less than direct" holds, is the difference of the two rows' changes, and read the other way
    round is reversed."""
    a = read_ablation(_ablation(tmp_path / "a"))
    b = read_ablation(_ablation(tmp_path / "b", a1_shift={"direct": -0.05}))
    per_row = _by(compare(a, b))
    by = {(r["metric"], r["pool"]): r for r in contrast(a, b, "generalized", "direct")}
    r = by["a1", "unseen"]
    assert r["change_x"] == pytest.approx(per_row["generalized", "a1", "unseen"]["difference"]) and r["change_x"] == 0
    assert r["change_y"] == pytest.approx(per_row["direct", "a1", "unseen"]["difference"]) and r["change_y"] < -0.03
    assert r["contrast"] == pytest.approx(r["change_x"] - r["change_y"]) and r["low"] > 0
    assert r["verdict"] == "holds" and r["seeds"] == [0, 1, 2]
    assert by["rpe_rot_mean", "unseen"]["verdict"] == "not resolved"      # rotation unchanged in both
    back = {(r["metric"], r["pool"]): r for r in contrast(a, b, "direct", "generalized")}
    assert back["a1", "unseen"]["verdict"] == "reversed"
    table = contrast_markdown(list(by.values()), "exact", "sfm")
    assert table.startswith('Claim: "generalized loses less than direct from exact to sfm"')
    assert table.count("| holds |") >= 1


def _runs(root, row, seeds, a1_end, rot_end):
    """runs/<row>/seed_<k>/val.csv whose last quarter ends at a1 a1_end (flat at 0.9 before;
    a rise of 0.05 is still improving) and rotation rot_end against identity's 10 degrees."""
    for k in seeds:
        steps = range(100, 1501, 100)
        rows = [{"step": s, "a1": 0.9 + (a1_end - 0.9) * max(0, s - 1100) / 400, "rot_deg": rot_end,
                 "tdir_deg": 30.0, "identity_rot_deg": 10.0, "constant_depth_a1": 0.4, "mean_motion_tdir_deg": 50.0}
                for s in steps]
        folder = root / "runs" / row / f"seed_{k}"
        folder.mkdir(parents=True)
        write_curve(folder / "val.csv", rows)


def test_a_contrast_is_held_open_as_ablates_verdicts_are(tmp_path, capsys):
    """The contrast that holds by its interval is held `not resolved` when a seed it uses was
    still improving; a pose network at identity holds the pose metrics only; a run outside the
    seeds compared, or without a curve, holds nothing."""
    a, b = _ablation(tmp_path / "a"), _ablation(tmp_path / "b", a1_shift={"direct": -0.05}, rpe_scale={"direct": 1.3})
    for root in (a, b):
        _runs(root, "generalized", (0, 1, 2), 0.9, 3.0)                  # converged, pose learnt
        _runs(root, "direct", (0, 1), 0.9, 3.0)                          # seed 2 has no curve
    _runs(a, "direct", (5,), 0.95, 9.5)                                 # a seed that is not compared
    ea, eb = read_ablation(a), read_ablation(b)

    def verdicts():
        runs = {"exact": read_convergence(a), "sfm": read_convergence(b)}
        return {(r["metric"], r["pool"]): r["verdict"] for r in contrast(ea, eb, "generalized", "direct", runs=runs)}
    assert read_convergence(a)["direct"].keys() == {0, 1, 5}
    assert verdicts()["a1", "unseen"] == "holds"
    shutil.rmtree(b / "runs" / "generalized" / "seed_1")
    _runs(b, "generalized", (1,), 0.95, 9.5)                            # still improving, pose at identity
    v = verdicts()
    assert v["a1", "unseen"] == "the intervals alone: holds; not resolved (still improving: generalized in sfm)"
    assert v["rpe_rot_mean", "unseen"] == ("the intervals alone: holds; not resolved (still improving: "
                                           "generalized in sfm; pose at identity: generalized in sfm)")
    assert v["rot_mean", "unseen"] == "not resolved"                  # by its interval already: nothing to hold
    assert main(["compare", str(a), str(b), "--names", "exact,sfm", "--contrast", "generalized,direct"]) == 0
    out = capsys.readouterr().out
    assert "| the intervals alone: holds; not resolved (still improving: generalized in sfm) |" in out


def test_a_contrast_needs_both_rows_in_both_ablations(tmp_path, capsys):
    a = _ablation(tmp_path / "a")
    b = _ablation(tmp_path / "b", rows=("direct",))
    with pytest.raises(EndosimError, match="ablation B has no generalized row"):
        contrast(read_ablation(a), read_ablation(b), "generalized", "direct")
    assert main(["compare", str(a), str(a), "--contrast", "generalized,direct"]) == 0
    out = capsys.readouterr().out
    assert '"generalized loses less than direct from' in out and out.count("| not resolved |") >= 1
    for bad in ("generalized", "direct,direct", "generalized,nonsense"):
        assert main(["compare", str(a), str(a), "--contrast", bad]) == 1
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "--contrast: expected two different rows" in err, err


def test_a_trend_follows_each_row_across_ablations(tmp_path):
    """direct's a1 planted 0, +0.05 and +0.1 higher in three ablations, generalized's unchanged:
    the trend gives each value pooled over its own seeds (3, 2 and 2 here), inside its interval."""
    roots = [_ablation(tmp_path / "a"),
             _ablation(tmp_path / "b", seeds=(0, 1), a1_shift={"direct": 0.05}),
             _ablation(tmp_path / "c", seeds=(0, 1), a1_shift={"direct": 0.1})]
    points = trend([read_ablation(r) for r in roots])
    by = {(p["row"], p["metric"], p["index"]): p for p in points}
    assert {m for _, m, _ in by} == {"a1", "rpe_rot_mean"} and {i for *_, i in by} == {0, 1, 2}
    assert [by["direct", "a1", i]["seeds"] for i in range(3)] == [[0, 1, 2], [0, 1], [0, 1]]
    base = by["direct", "a1", 1]["estimate"] - 0.05           # b and c draw the same numbers, 2 seeds each
    assert by["direct", "a1", 2]["estimate"] - 0.1 == pytest.approx(base, abs=2e-3)
    assert by["generalized", "a1", 1]["estimate"] == by["generalized", "a1", 2]["estimate"]
    for p in points:
        assert p["low"] < p["estimate"] < p["high"]
    table = trend_markdown(points, ["exact", "worse", "worst"])
    assert "| direct | depth a1 |" in table and table.count("(2 seeds)") == 8


def test_compare_of_several_ablations_prints_the_trend_and_each_against_the_first(tmp_path, capsys):
    a, b, c = (str(_ablation(tmp_path / n, seeds=(0, 1), a1_shift=s)) for n, s in (("a", 0), ("b", 0.02), ("c", 0.04)))
    for root in (a, b, c):                  # the identity pose baseline: a line of rotation only
        for name in ("subject_1", "subject_2"):
            entry = _entry(np.random.default_rng(3), groups=SETS[name])
            del entry["depth_groups"]
            folder = tmp_path / root / "eval" / "baselines" / name / "identity"
            folder.mkdir(parents=True)
            write_evaluation(Evaluation(method="identity", sequences={name: entry}), folder)
    png = tmp_path / "trend.png"
    assert main(["compare", a, b, c, "--names", "exact,L1,L2", "--contrast", "generalized,direct",
                 "--trend", str(png), "--levels", "0,0.33,1", "--level-name", "pose error"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("Each row on the unseen test sets") and "| exact | L1 | L2 |" in out
    identity = next(line for line in out.splitlines() if line.startswith("| identity pose (baseline) |"))
    assert "frame-to-frame rotation" in identity
    assert len(set(identity.rstrip(" |").split(" | ")[2:])) == 1         # the same test frames in all
    assert "## L1 against exact" in out and "## L2 against exact" in out
    assert out.count('Claim: "generalized loses less than direct from exact to') == 2
    assert png.stat().st_size > 0 and f"wrote {png}" in out
    for argv, why in (([a], "compare needs at least two ablations, got 1"),
                      ([a, b, c, "--figure", str(tmp_path / "f.png")], "--figure draws two ablations, got 3"),
                      ([a, b, c, "--levels", "0,1"], "--levels: expected 3 numbers"),
                      ([a, b, c, "--levels", "0,x,1"], "--levels: expected 3 numbers"),
                      ([a, b, "--trend", str(tmp_path / "t.pdf")], "the figure is a PNG")):
        assert main(["compare", *argv]) == 1
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and why in err, (argv, err)


def test_a_trend_refuses_ablations_of_other_test_frames_or_strides(tmp_path):
    a = read_ablation(_ablation(tmp_path / "a"))
    b = read_ablation(_ablation(tmp_path / "b", sets={"subject_1": 3, "subject_2": 3, "train_3-6": 6}))
    with pytest.raises(EndosimError, match="different frames"):
        trend([a, b])
    c = read_ablation(_ablation(tmp_path / "c"))
    for per_seed in c["direct"].values():
        for entries in per_seed.values():
            for e in entries:
                e["pose"]["rpe_stride"] = 7
    with pytest.raises(EndosimError, match=r"direct: frame-to-frame steps of \[7, None\] frames"):
        trend([c, a])
