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
    ckpts = {m: (out / "runs" / m / "last.pt").stat().st_mtime_ns for m in ("self", "direct", "generalized")}
    assert main(["ablate", "--out", str(out), "--preset", "smoke", "--quiet"]) == 0
    assert {m: (out / "runs" / m / "last.pt").stat().st_mtime_ns for m in ckpts} == ckpts
    assert "all cached" in (out / "ablation.md").read_text()
