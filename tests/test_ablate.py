"""endosim ablate --preset smoke: renders, trains the three methods (twice, two seeds),
evaluates, writes the tables, baselines, diagnostics and verdicts; a second run reuses every
finished step."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from cli import main
from endosim import EndosimError
from train.ablate import ablate, label_test_sets, slug

VERDICT_ENDINGS = ("holds", "reversed", "not resolved", "still improving)", "pose at identity)")


def claim_rows(line: str) -> set[str]:
    """The rows a verdict line's claim compares (train.verdicts.CLAIMS)."""
    from train.verdicts import CLAIMS
    claim = next(c for c in CLAIMS if line.startswith(f"- {c.text}:"))
    return {row for d in claim.differences for _, row, _ in d}


def held_open(line: str, improving: set[str], at_identity: set[str]) -> str:
    """The `not resolved (...)` a verdict line must end with ("" if none): its rows still
    improving, and for a pose claim its rows whose pose stayed at identity (train.verdicts)."""
    from train.pooling import POSE_BLOCK_KEYS
    from train.verdicts import CLAIMS
    claim = next(c for c in CLAIMS if line.startswith(f"- {c.text}:"))
    rows = claim_rows(line)
    reasons = [f"{', '.join(sorted(rows & improving))} still improving"] if rows & improving else []
    if claim.metric in POSE_BLOCK_KEYS:
        reasons += [f"{row}'s pose at identity" for row in sorted(rows & at_identity)]
    return f"not resolved ({'; '.join(reasons)})" if reasons else ""


def marks_of(text: str) -> dict[str, str]:
    """{row: mark} from Table II's `training` column (every row, the baselines' `-`)."""
    table2 = text.split("## Table II")[1].split("\n## ")[0]
    return {cells[0]: cells[2] for cells in ([c.strip() for c in line.strip("|").split("|")]
                                             for line in table2.splitlines() if line.startswith("| "))
            if cells[0] != "method"}


def test_smoke_ablation_with_two_seeds_writes_tables_baselines_diagnostics_and_verdicts(tmp_path):
    out = tmp_path / "abl"
    assert main(["ablate", "--out", str(out), "--preset", "smoke", "--seeds", "2", "--quiet"]) == 0
    text = (out / "ablation.md").read_text()
    for table in ("Table I", "Table II", "## Pose diagnostics", "## Verdicts"):
        assert table in text
    table1, rest = text.split("## Table II")
    table2, rest = rest.split("## Pose diagnostics")
    diagnostics, verdicts = rest.split("## Verdicts")
    rows = [line for line in text.split("## Verdicts")[0].splitlines() if line.startswith("| generalized |")]
    assert len(rows) == 9                                   # subject_1, subject_2, train x 3 tables
    for light_row in ("self+light", "generalized+light"):   # the smoke subjects are spotlit
        assert f"| {light_row} | subject_1 |" in table1 and f"| {light_row} | subject_2 |" in table2
    assert all("\u00b1" in line for line in table1.splitlines() if line.startswith("| direct |"))
    assert "**" in text and "versions: endosim" in text and "seeds 0-1" in text
    for baseline in ("VO (OpenCV)", "identity", "mean motion"):
        assert sum(line.startswith(f"| {baseline} |") for line in table2.splitlines()) == 3
        assert f"| {baseline} |" not in table1
    assert "| self | subject_1 |" in diagnostics
    lines = [line for line in verdicts.split("## Figures")[0].splitlines() if line.startswith("- ")]
    assert len(lines) >= 4 and all(line.endswith(VERDICT_ENDINGS) for line in lines)
    # the paper's 4 claims (rotation judged twice: APE and frame to frame), 6 light ones
    assert sum(line.endswith(VERDICT_ENDINGS) for line in lines) == 11
    assert any(line.startswith("- generalized beats direct on unseen subjects in frame-to-frame rotation error")
               and "rpe_rot_mean(direct, unseen)" in line for line in lines)
    assert "rpe_rot_mean |" in table2
    assert any(line.startswith("- self+light beats self on unseen subjects in depth a1") for line in lines)
    # learning curves: every run validated on subject 7 (no test subject), a mark per row, the
    # verdicts of rows still improving held open, one figure of every curve
    from train.curves import read_curve
    assert (out / "data" / "subject_7" / "meta.json").is_file()
    for m in ("self", "direct", "generalized", "self+light", "generalized+light"):
        for k in (0, 1):
            assert read_curve(out / "runs" / slug(m) / f"seed_{k}" / "val.csv").steps.tolist() == [1, 2, 3, 4]
    marks = marks_of(text)
    assert set(marks) >= {"self", "direct", "generalized"} and marks["identity"] == "-"
    status = {m: mark.split(", pose at identity")[0] for m, mark in marks.items()}
    assert all(status[m] == "converged" or status[m].startswith("still improving at 4 steps")
               for m in ("self", "direct", "generalized", "self+light", "generalized+light"))
    improving = {m for m, mark in marks.items() if mark.startswith("still improving")}
    at_identity = {m for m, mark in marks.items() if ", pose at identity (" in mark}
    for line in lines:
        expected = held_open(line, improving, at_identity)
        assert line.endswith(expected) if expected else "not resolved (" not in line, line
    assert "## Learning curves" in text and "[curves.png](curves.png)" in text
    assert (out / "curves.png").read_bytes()[:4] == b"\x89PNG"
    # each seed is its own run, trained with its own seed
    ckpts = {(m, k): out / "runs" / m / f"seed_{k}" / "last.pt" for m in ("self", "direct", "generalized")
             for k in (0, 1)}
    import torch
    assert all(torch.load(p, weights_only=False)["seed"] == k for (m, k), p in ckpts.items())
    assert all(torch.load(p, weights_only=False)["config"]["val"] == [str(out / "data" / "subject_7")]
               for p in ckpts.values())
    saved = json.loads((out / "eval" / "direct" / "seed_1" / "subject_1" / "metrics.json").read_text())
    entry = saved["sequences"]["subject_1"]
    assert {"depth_groups", "pose_diagnostics"} <= set(entry) and "rot_errors" in entry["pose"]
    stamps = {key: p.stat().st_mtime_ns for key, p in ckpts.items()}
    assert main(["ablate", "--out", str(out), "--preset", "smoke", "--seeds", "2", "--quiet"]) == 0
    assert {key: p.stat().st_mtime_ns for key, p in ckpts.items()} == stamps
    again = (out / "ablation.md").read_text()
    timing = lambda report: next(line for line in report.splitlines() if line.startswith("- training time"))  # noqa: E731
    assert timing(again) == timing(text) and '"self seed 0"' in timing(again)   # kept from the first call
    assert again.split("## Verdicts")[1].split("## Figures")[0] == verdicts.split("## Figures")[0]
    # evaluations and curves kept without their checkpoints (scripts/keep_results.sh) need no retraining
    for p in (out / "runs").glob("*/seed_*/last.pt"):
        p.unlink()
    assert main(["ablate", "--out", str(out), "--preset", "smoke", "--seeds", "2", "--quiet"]) == 0
    assert not (out / "runs" / "self" / "seed_0" / "last.pt").exists()
    verdicts_of = lambda text: text.split("## Verdicts")[1].split("## Figures")[0]   # noqa: E731
    assert verdicts_of((out / "ablation.md").read_text()) == verdicts_of(again)
    # a run without a curve (trained before curves existed) is `no curve`, nothing recomputed
    (out / "runs" / "self" / "seed_1" / "val.csv").unlink()
    assert main(["ablate", "--out", str(out), "--preset", "smoke", "--seeds", "2", "--quiet"]) == 0
    last = (out / "ablation.md").read_text()
    # (4 smoke steps leave a pose at identity or not, by chance: the mark's pose part is optional)
    self_status = marks_of(last)["self"].split(", pose at identity")[0]
    assert self_status in ("no curve", "still improving at 4 steps (1 of 2 seeds)")
    assert "| self | 1 | - | - | - | - | no curve |" in last         # the rotation / identity column too
    assert not (out / "runs" / "self" / "seed_1" / "val.csv").exists()


def test_light_rows_need_spotlit_training_data(tiny_seq, spot_sequence):
    from train.ablate import VARIANTS, runnable_variants
    kept, note = runnable_variants(VARIANTS, [tiny_seq])             # flat-lit
    assert set(kept) == {"self", "direct", "generalized"} and "left out" in note
    kept, note = runnable_variants(VARIANTS, [spot_sequence])
    assert kept == VARIANTS and note == ""


def test_seeds_must_be_positive_and_variants_known(tmp_path, capsys):
    assert main(["ablate", "--out", str(tmp_path / "x"), "--preset", "smoke", "--seeds", "0", "--quiet"]) == 1
    assert "--seeds must be an integer in [1, 1000], got 0" in capsys.readouterr().err
    with pytest.raises(Exception, match="unknown variant 'nope'"):
        ablate(tmp_path / "y", "smoke", variants=["nope"], progress=False)


def test_any_train_and_test_sets(tmp_path, tiny_seq, flat_sequence):
    """--train/--test: one row per test set and one for the training data, the VO baseline in
    Table II only; a subset of the variants skips the claims it lacks; a second --train into
    the same --out is refused, not silently mixed."""
    out = tmp_path / "s2s"
    ablate(out, "smoke", variants=["direct", "generalized"], seeds=2, progress=False,
           train_data=[tiny_seq], test_data=[tiny_seq, flat_sequence])
    text = (out / "ablation.md").read_text()
    table1, table2 = text.split("## Table II")
    assert tiny_seq.name == flat_sequence.name              # two sets of one name: labelled by their paths
    for label in (str(tiny_seq), str(flat_sequence), "train (1 sequence)"):
        assert f"| generalized | {label} |" in table1 and f"| generalized | {label} |" in table2
        assert f"| VO (OpenCV) | {label} |" in table2
    assert "| self |" not in text
    assert "VO (OpenCV)" not in table1.split("Table I")[1].split("## Figures")[0]
    assert "tracked |" in table2
    vo_row = next(line for line in table2.splitlines() if line.startswith(f"| VO (OpenCV) | {flat_sequence} |"))
    assert float(vo_row.rstrip(" |").split("|")[-1]) == 1.0         # clean render: every step tracked
    verdicts = text.split("## Verdicts")[1].split("## Figures")[0]
    assert "direct is best on the training subjects in depth a1: skipped, no `self` row" in verdicts
    assert sum(line.endswith(VERDICT_ENDINGS) for line in verdicts.splitlines()) == 4   # 1, 2 twice, 4
    assert "(2 seeds)" in verdicts and "\u00b1" in table1
    assert "No validation data (`--val`)" in text and "| generalized | 0 | - | - | - | - | no curve |" in text
    assert main(["ablate", "--out", str(out), "--preset", "smoke", "--quiet",
                 "--train", str(flat_sequence), "--test", str(tiny_seq)]) == 1


def test_a_test_set_is_labelled_by_its_folder_name_unless_two_share_it(tmp_path, monkeypatch):
    data = tmp_path / "data"
    monkeypatch.chdir(data.mkdir() or data)
    assert label_test_sets(["subject_1", str(data / "subject_2"), "../data/subject_3", "."]) \
        == ["subject_1", "subject_2", "subject_3", "data"]
    assert label_test_sets(["a/seq", "b/seq", "c"]) == ["a/seq", "b/seq", "c"]


def test_methods_flag_is_checked_before_any_work(tmp_path, capsys):
    out = tmp_path / "m"
    for bad, what in (("direct,nope", "unknown row 'nope'"), ("direct,", "an empty name")):
        assert main(["ablate", "--out", str(out), "--preset", "smoke", "--methods", bad, "--quiet"]) == 1
        err = capsys.readouterr().err
        assert what in err and "choose from self, direct, generalized, self+light, generalized+light" in err
        assert len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_rows_added_later_reuse_the_finished_ones(tmp_path, tiny_seq, tiny_fisheye, capsys):
    """--methods direct, then direct,self into the same --out: direct is not retrained and both
    rows are in ablation.md; a wide-angle test set gets the field-angle table and no VO row;
    another --train into that --out is refused whatever rows are asked for."""
    out = tmp_path / "later"
    args = ["ablate", "--out", str(out), "--preset", "smoke", "--quiet", "--train", str(tiny_seq),
            "--test", str(tiny_fisheye)]
    assert main(args + ["--methods", "direct"]) == 0
    text = (out / "ablation.md").read_text()
    assert "| direct |" in text and "| self |" not in text
    assert f"| direct | {tiny_fisheye.name} | theta <= 50 deg, sequence scale |" in text    # labelled by its name
    assert f"| VO (OpenCV) | {tiny_fisheye.name} |" not in text and "| VO (OpenCV) | train (1 sequence) |" in text
    assert "no row on" in text
    verdicts = text.split("## Verdicts")[1].split("## Figures")[0]
    assert all(line.endswith("row in this run.") for line in verdicts.splitlines() if line.startswith("- "))
    ckpt = out / "runs" / "direct" / "seed_0" / "last.pt"
    stamp = ckpt.stat().st_mtime_ns
    assert main(args + ["--methods", "direct,self"]) == 0
    assert ckpt.stat().st_mtime_ns == stamp
    text = (out / "ablation.md").read_text()
    assert "| self | train (1 sequence) |" in text and "| direct | train (1 sequence) |" in text
    timing = next(line for line in text.splitlines() if line.startswith("- training time"))
    assert '"direct seed 0"' in timing and '"self seed 0"' in timing     # direct's from the first call
    self_ckpt = out / "runs" / "self" / "seed_0" / "last.pt"
    stamp = self_ckpt.stat().st_mtime_ns
    capsys.readouterr()
    assert main(["ablate", "--out", str(out), "--preset", "smoke", "--quiet", "--methods", "self",
                 "--train", str(tiny_fisheye), "--test", str(tiny_seq)]) == 1
    assert "ablate.json: this ablation used training data" in capsys.readouterr().err
    assert self_ckpt.stat().st_mtime_ns == stamp                  # refused before any work
    assert main(args + ["--methods", "self", "--preset", "small"]) == 1
    assert "used --preset smoke, not small" in capsys.readouterr().err


def test_the_setup_record_names_data_inside_the_folder_relative_to_it(tmp_path, monkeypatch):
    from train.ablate import SETUP, claim_setup
    out = tmp_path / "abl"
    with claim_setup(out, "medium", [out / "data" / "subject_3", tmp_path / "elsewhere"]):
        pass                           # entering the claim writes the record
    saved = json.loads((out / SETUP).read_text())
    assert saved["train"] == ["data/subject_3", str((tmp_path / "elsewhere").resolve())]
    monkeypatch.chdir(tmp_path)        # the same folder spelled relative, then moved: still the same setup
    claim_setup(Path("abl"), "medium", [Path("abl/data/subject_3"), tmp_path / "elsewhere"])
    moved = tmp_path / "moved"
    out.rename(moved)
    claim_setup(moved, "medium", [moved / "data" / "subject_3", tmp_path / "elsewhere"])
    with pytest.raises(EndosimError, match="used training data"):
        claim_setup(moved, "medium", [moved / "data" / "subject_4", tmp_path / "elsewhere"])


def test_unversioned_evaluations_are_refused_until_upgraded_then_read_back(tmp_path, tiny_seq, capsys):
    """A re-run reads every evaluation back through train.results: files as an older endosim
    wrote them (no version; timings.json a flat {run: seconds}) are refused in one line naming
    one and `endosim upgrade-results`; converted, they are read back, nothing is trained or
    evaluated again and the tables are the same. VO's steps taken at another stride than the
    networks' are evaluated again."""
    out = tmp_path / "old"
    argv = ["ablate", "--out", str(out), "--preset", "smoke", "--methods", "direct", "--train", str(tiny_seq),
            "--test", str(tiny_seq), "--quiet"]
    assert main(argv) == 0
    first = (out / "ablation.md").read_text()
    files = sorted(out.rglob("metrics.json"))
    vo = next((out / "eval" / "vo").glob("*/metrics.json"))
    stride = next(iter(json.loads(next((out / "eval" / "direct" / "seed_0").glob("*/metrics.json")).read_text())
                       ["sequences"].values()))["pose"]["stride"]
    for p in files:                    # as endosim wrote them before results were versioned
        old = json.loads(p.read_text())
        assert old.pop("version") == 1
        p.write_text(json.dumps(old, indent=2))
    (out / "timings.json").write_text(json.dumps(json.loads((out / "timings.json").read_text())["seconds"]))
    ckpt = out / "runs" / "direct" / "seed_0" / "last.pt"
    capsys.readouterr()
    assert main(argv) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "metrics.json: no results version" in err and "upgrade-results" in err
    assert main(["upgrade-results", str(out)]) == 0
    assert f"{len(files) + 1} file(s) converted" in capsys.readouterr().out
    stamps = {p: p.stat().st_mtime_ns for p in [ckpt, *files]}
    assert main(argv) == 0
    assert {p: p.stat().st_mtime_ns for p in [ckpt, *files]} == stamps        # read back, nothing redone
    again = (out / "ablation.md").read_text()
    assert again.split("## How this was made")[0] == first.split("## How this was made")[0]
    other = json.loads(vo.read_text())            # VO's steps taken at another stride: run again
    for e in other["sequences"].values():
        e["pose"]["rpe_stride"] = stride + 6
    vo.write_text(json.dumps(other))
    assert main(argv) == 0
    assert all(e["pose"]["rpe_stride"] == stride for e in json.loads(vo.read_text())["sequences"].values())


def test_six_finished_subjects_are_kept_as_they_are(tmp_path, tiny_seq, monkeypatch):
    """The paper's split renders data/subject_1..6 only while one is missing or unfinished: a
    finished set is a finished step, whatever this version would render."""
    import shutil
    import subprocess

    from train import ablate as ablate_module
    calls = []
    monkeypatch.setattr(subprocess, "run", lambda cmd, **kw: calls.append(cmd))
    monkeypatch.setitem(ablate_module.DATASETS, "tiny", dict(frames=10, size=(64, 64)))
    for k in range(1, 7):
        shutil.copytree(tiny_seq, tmp_path / "data" / f"subject_{k}")
    # the six of an ablation from before the validation subject: subject 7 is rendered alone
    ablate_module.render_subjects(tmp_path, "tiny", 0, False)
    assert len(calls) == 1 and calls[0][calls[0].index("--subjects") + 1] == "7"
    assert calls[0][calls[0].index("--shard") + 1] == "6/7"
    shutil.copytree(tiny_seq, tmp_path / "data" / "subject_7")
    calls.clear()
    assert ablate_module.render_subjects(tmp_path, "tiny", 0, False) == tmp_path / "data"
    assert calls == []
    shutil.rmtree(tmp_path / "data" / "subject_6")
    ablate_module.render_subjects(tmp_path, "tiny", 0, False)
    assert len(calls) == 1 and "dataset" in calls[0] and "--shard" not in calls[0]


def test_validation_data_of_ones_own(tmp_path, tiny_seq, flat_sequence, monkeypatch, capsys):
    """--train/--test with --val: every run has its curve on --val; a row still improving holds
    its claims open (forced here: 4 smoke steps decide nothing), a converged one does not, and a
    converged one whose pose stayed at identity holds its pose claims open, not its depth ones; --val
    that is a test set, or without --train, is a one-line error before any work."""
    from train import ablate as ablate_module
    from train.convergence import IMPROVING, Convergence
    monkeypatch.setattr(ablate_module, "judge", lambda curve: Convergence(IMPROVING, 4, 0.5, 0.0)
                        if "generalized" in str(curve.path) else Convergence("converged", 4, 0.0, 0.0, 1.0))
    out = tmp_path / "own"
    ablate(out, "smoke", variants=["direct", "generalized"], progress=False, train_data=[tiny_seq],
           test_data=[flat_sequence], val_data=[tiny_seq])
    text = (out / "ablation.md").read_text()
    assert marks_of(text) == {"direct": "converged, pose at identity (1.00x identity's rotation error)",
                              "generalized": "still improving at 4 steps",
                              "identity": "-", "mean motion": "-", "VO (OpenCV)": "-"}
    verdicts = [line for line in text.split("## Verdicts")[1].split("## Learning curves")[0].splitlines()
                if line.startswith("- ") and not line.endswith("row in this run.")]
    depth = [line for line in verdicts if "depth a1" in line]
    pose = [line for line in verdicts if "rotation" in line]
    assert depth and all(line.endswith("not resolved (generalized still improving)") for line in depth)
    assert pose and all(line.endswith("not resolved (generalized still improving; direct's pose at identity)")
                        for line in pose)
    assert "| direct | 0 | 4 | +0.0000 | +0.000 | 1.00 (at identity) | converged |" in text
    assert "No validation data" not in text and (out / "curves.png").is_file()
    for args, message in (
            (["--train", str(tiny_seq), "--test", str(flat_sequence), "--val", str(flat_sequence)],
             "is also in the test set"),
            (["--val", str(tiny_seq)], "--val needs --train"),
            (["--train", str(tiny_seq), "--test", str(flat_sequence), "--val", str(tmp_path / "nope")],
             "no such folder")):
        assert main(["ablate", "--out", str(tmp_path / "bad"), "--preset", "smoke", "--quiet", *args]) == 1
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1
        assert not (tmp_path / "bad").exists()
