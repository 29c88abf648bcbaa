"""The CPU side of benchmarks/gpu_check.py: its torch parts run and fill the table, and its
render check passes a rendered sequence and fails one whose stored depth is off by 1e-4."""

from __future__ import annotations

import shutil

import numpy as np

from conftest import load_benchmark
from endosim import format as fmt

gpu_check = load_benchmark("gpu_check")


def test_torch_parts_time_every_row_on_the_cpu(capsys):
    assert gpu_check.main(["--device", "cpu", "--size", "64x64", "--train-batch", "2",
                           "--infer-batch", "2", "--steps", "1", "--preset-steps", "0", "--frames", "0"]) == 0
    table = capsys.readouterr().out
    for label in gpu_check.ROWS:
        row = next(line for line in table.splitlines() if line.startswith(f"| train | {label} step"))
        seconds = float(row.split("|")[3])
        assert seconds > 0 and np.isfinite(seconds)
    infer = [line for line in table.splitlines() if line.startswith("| infer |")]
    assert len(infer) == 4                       # depth and pose, float32 and bf16 autocast
    assert all(float(line.split("|")[3]) > 0 for line in infer)


def test_preset_row_trains_the_preset_with_train_on_a_synthetic_sequence(tmp_path, monkeypatch):
    """The converge row runs train() itself (the preset's size and batch) on a sequence written
    without a renderer, and compares with the CPU figure of the same row."""
    monkeypatch.setattr(gpu_check, "PRESET", "smoke")
    monkeypatch.setitem(gpu_check.CPU_STEP_S, gpu_check.PRESET_METHOD, 1.0)
    (row,) = gpu_check.preset_rows(gpu_check.torch.device("cpu"), 2, tmp_path)
    assert row[0] == "preset" and "64x64 batch 2" in row[1] and row[2] > 0
    assert "steps/s" in row[4] and "2-core AVX2 CPU 1.0 s" in row[4]
    assert (tmp_path / "preset_run" / "last.pt").is_file()


def test_cuda_without_a_gpu_is_one_line_and_exit_2(capsys, monkeypatch):
    monkeypatch.setattr(gpu_check.torch.cuda, "is_available", lambda: False)
    assert gpu_check.main(["--device", "cuda", "--frames", "0"]) == 2
    assert capsys.readouterr().err.strip().count("\n") == 0


def test_depth_check_passes_the_truth_and_fails_a_small_error(tiny_seq, tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(gpu_check, "CHECK_EVERY", 3)
    assert gpu_check.check_depth(str(tiny_seq)) == 0
    assert "pass" in capsys.readouterr().out
    broken = tmp_path / "seq"
    shutil.copytree(tiny_seq, broken)
    path = fmt.depth_path(broken, 3)
    np.save(path, np.load(path) * np.float32(1.0001))
    assert gpu_check.check_depth(str(broken)) == 1
    assert "FAIL" in capsys.readouterr().out


def test_format_table_marks_skipped_values():
    table = gpu_check.format_table([("render", "500 frames", float("nan"), "s", "skipped: no mitsuba")])
    assert "| render | 500 frames | - | s | skipped: no mitsuba |" in table
