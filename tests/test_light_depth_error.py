"""benchmarks/light_depth_error.py degrades depth as it says: `noise s` multiplies it by exp(s f)
with f of unit std, `blur` keeps the no-surface pixels at 0 and a plane's depth as it is, and
the whole table runs."""

from __future__ import annotations

import numpy as np
import torch

from conftest import load_benchmark

bench = load_benchmark("light_depth_error")


def test_noise_is_multiplicative_with_the_stated_log_std():
    depth = torch.full((1, 1, 96, 128), 40.0, dtype=torch.float64)
    bad = bench.degrade(depth, "noise", 0.2, np.random.default_rng(0))
    log_ratio = torch.log(bad / depth)
    assert abs(float(log_ratio.std(correction=0)) - 0.2) < 1e-9 and abs(float(log_ratio.mean())) < 1e-9


def test_blur_keeps_holes_and_planes():
    depth = torch.full((1, 1, 40, 50), 30.0, dtype=torch.float64)
    depth[..., :5, :] = 0.0
    bad = bench.degrade(depth, "blur", 3.0, np.random.default_rng(0))
    assert (bad[..., :5, :] == 0).all()
    np.testing.assert_allclose(bad[..., 5:, :].numpy(), 30.0, rtol=1e-12)


def test_the_table_runs_and_the_model_helps_at_the_true_depth(capsys, monkeypatch):
    monkeypatch.setattr(bench, "DEGRADATIONS", [("truth", 0.0), ("noise", 0.3)])
    bench.main(["--gap", "4"])
    rows = [line.split("|") for line in capsys.readouterr().out.splitlines()
            if line.startswith(("| truth", "| noise"))]
    truth, noisy = ([float(c) for c in r[2:6]] for r in rows)
    # measured (the 1 s auto-exposure loop, AVX2): truth[3] 0.09 (bar 0.5), noisy[0] 0.513 (0.9),
    # noisy[2] 0.050 against truth[2] 0.006 (per-frame metering, both stacks: 0.12, 0.513, 0.048)
    assert truth[0] == 1.0 and truth[3] < 0.5            # relit well below plain at the truth
    assert noisy[0] < 0.9 and noisy[2] > truth[2]        # a wrong depth costs the relit warp
