"""endosim ablate --preset smoke: renders, trains the three methods, evaluates, writes the
tables; a second run reuses every finished step."""

from __future__ import annotations

from endosim.cli import main


def test_smoke_ablation_writes_both_tables_and_reuses_finished_steps(tmp_path, capsys):
    out = tmp_path / "abl"
    assert main(["ablate", "--out", str(out), "--preset", "smoke", "--quiet"]) == 0
    text = (out / "ablation.md").read_text()
    for table in ("Table I", "Table II"):
        assert table in text
    rows = [line for line in text.splitlines() if line.startswith("| generalized |")]
    assert len(rows) == 6                                   # subject_1, subject_2, train x 2 tables
    assert "**" in text and "versions: endosim" in text
    assert sum(line.startswith("| VO (OpenCV) |") for line in text.splitlines()) == 3   # Table II only
    ckpts = {m: (out / "runs" / m / "last.pt").stat().st_mtime_ns for m in ("self", "direct", "generalized")}
    assert main(["ablate", "--out", str(out), "--preset", "smoke", "--quiet"]) == 0
    assert {m: (out / "runs" / m / "last.pt").stat().st_mtime_ns for m in ckpts} == ckpts
    assert "all cached" in (out / "ablation.md").read_text()


def test_any_train_and_test_sets(tmp_path, tiny_seq, flat_sequence):
    """--train/--test: one row per test set and one for the training data, the VO baseline in
    Table II only; a second --train into the same --out is refused, not silently mixed."""
    out = tmp_path / "s2s"
    assert main(["ablate", "--out", str(out), "--preset", "smoke", "--quiet",
                 "--train", str(tiny_seq), "--test", str(tiny_seq), str(flat_sequence)]) == 0
    text = (out / "ablation.md").read_text()
    table1, table2 = text.split("## Table II")
    for label in (str(tiny_seq), str(flat_sequence), "train (1 sequence)"):
        assert f"| generalized | {label} |" in table1 and f"| generalized | {label} |" in table2
        assert f"| VO (OpenCV) | {label} |" in table2
    assert "VO (OpenCV)" not in table1.split("Table I")[1].split("## Figures")[0]
    assert "tracked |" in table2
    vo_row = next(line for line in table2.splitlines() if line.startswith(f"| VO (OpenCV) | {flat_sequence} |"))
    assert float(vo_row.rstrip(" |").split("|")[-1]) == 1.0         # clean render: every step tracked
    assert main(["ablate", "--out", str(out), "--preset", "smoke", "--quiet",
                 "--train", str(flat_sequence), "--test", str(tiny_seq)]) == 1
