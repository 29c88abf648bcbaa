"""The training loop: each method's smoke run learns, resume equals an uninterrupted run, a
non-finite loss stops cleanly, and torchrun with two CPU processes works."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from endosim import EndosimError
from smoke_training import SMOKE_DESCENT, loss_ratio
from train import config as train_config, trainer
from train.config import make_config
from train.trainer import NonFiniteLoss, train

ROOT = Path(__file__).resolve().parent.parent


def rows(run: Path) -> list[dict]:
    return [json.loads(line) for line in open(run / trainer.LOG)]


# The smoke run's measure (tests/smoke_training.py): 4 steps on the whole tiny set as one batch
# (so every step descends the very loss that is measured, BatchNorm's statistics included) at
# the preset's lr, then that loss over its value at the same initial weights. Measured over
# seeds 0-9 (2026-12-21, one thread): self 0.64-0.90, direct 0.83-0.87, generalized 0.73-0.87;
# through the fisheye (seeds 0-4) self 0.46-0.75, direct 0.87-0.88, generalized 0.73-0.92. The
# emulated AVX2 and pre-AVX2 stacks move a seed's ratio by <= 0.004 (benchmarks/stack_drift.py
# --training, seeds 0-1). Nothing learnt gives exactly 1 (test below). (The old measure, 24
# steps of 2 triplets, gave 0.66-0.91 for self, against a threshold of 0.9: the preset's StepLR
# had cut the lr tenfold after each 4 steps.)
LEARNT = 0.97


@pytest.mark.stack_sensitive
@pytest.mark.parametrize("method", ["self", "direct", "generalized"])
def test_smoke_run_lowers_the_training_loss(tiny_seq, tmp_path, method):
    ratio = loss_ratio(method, tiny_seq, 0, tmp_path / "run", **SMOKE_DESCENT)
    assert ratio < LEARNT, ratio
    assert len(rows(tmp_path / "run")) == 4 and (tmp_path / "run" / "losses.png").stat().st_size > 1000


def test_the_smoke_measure_fails_a_run_that_learns_nothing(tiny_seq, tmp_path, monkeypatch):
    """The defect the smoke test guards: an optimiser that never moves the weights."""
    monkeypatch.setattr(torch.optim.Adam, "step", lambda self, closure=None: None)
    assert loss_ratio("generalized", tiny_seq, 0, tmp_path / "run", **SMOKE_DESCENT) == 1.0


def test_checkpoint_carries_everything_to_resume_or_evaluate(tiny_seq, tmp_path):
    cfg = make_config("generalized", [str(tiny_seq)], "smoke", seed=3)
    train(cfg, tmp_path / "run", progress=False)
    state = torch.load(tmp_path / "run" / trainer.CHECKPOINT, weights_only=False)
    assert state["method"] == "generalized" and state["seed"] == 3
    assert state["epoch"] == 1 and state["step"] == 4
    assert state["config"]["width"] == 64 and state["config"]["data"] == [str(tiny_seq)]
    assert {"model", "optimizer", "scheduler"} <= set(state)
    assert state["depth_scale"] > 0


def test_two_identical_runs_write_identical_checkpoint_bytes(tiny_seq, tmp_path, monkeypatch):
    """last.pt is deterministic: the second run (another process id, so another temporary file
    name, which torch used to record inside the zip) writes the same bytes (issue 27, finding 12)."""
    from endosim import atomic
    cfg = make_config("self", [str(tiny_seq)], "smoke", steps_per_epoch=1, seed=5)
    train(cfg, tmp_path / "a", progress=False)
    monkeypatch.setattr(atomic.os, "getpid", lambda: 424242)
    train(cfg, tmp_path / "b", progress=False)
    a, b = ((tmp_path / run / trainer.CHECKPOINT).read_bytes() for run in "ab")
    assert b".tmp-" not in a and a == b


def test_resume_equals_an_uninterrupted_run(tiny_seq, tmp_path):
    args = dict(steps_per_epoch=3, seed=7)
    train(make_config("generalized", [str(tiny_seq)], "smoke", epochs=2, **args), tmp_path / "full",
          progress=False)
    train(make_config("generalized", [str(tiny_seq)], "smoke", epochs=1, **args), tmp_path / "part",
          progress=False)
    train(make_config("generalized", [str(tiny_seq)], "smoke", epochs=2, **args), tmp_path / "part",
          resume=True, progress=False)
    a = torch.load(tmp_path / "full" / trainer.CHECKPOINT, weights_only=False)
    b = torch.load(tmp_path / "part" / trainer.CHECKPOINT, weights_only=False)
    assert a["step"] == b["step"] == 6
    for k, v in a["model"].items():
        assert torch.equal(v, b["model"][k]), k
    assert [r["total"] for r in rows(tmp_path / "full")] == [r["total"] for r in rows(tmp_path / "part")]


def test_stride_warmup_trains_its_epochs_at_their_strides_and_resumes(tiny_seq, tmp_path):
    """The curriculum: epoch e trains at stride_warmup[e], then at stride; the log says which;
    a run resumed after the warm-up equals an uninterrupted one; validation keeps stride."""
    args = dict(steps_per_epoch=2, stride=2, stride_warmup=(1,), seed=4)
    cfg = make_config("self", [str(tiny_seq)], "smoke", epochs=3, **args)
    assert [train_config.epoch_stride(cfg, e) for e in range(3)] == [1, 2, 2]
    train(cfg, tmp_path / "full", progress=False)
    assert [(r["epoch"], r["stride"]) for r in rows(tmp_path / "full")] == [(1, 1), (1, 1), (2, 2), (2, 2),
                                                                            (3, 2), (3, 2)]
    train(make_config("self", [str(tiny_seq)], "smoke", epochs=2, **args), tmp_path / "part", progress=False)
    train(cfg, tmp_path / "part", resume=True, progress=False)
    assert [r["total"] for r in rows(tmp_path / "full")] == [r["total"] for r in rows(tmp_path / "part")]
    saved = torch.load(tmp_path / "full" / trainer.CHECKPOINT, weights_only=False)["config"]
    assert train_config.config_from_dict(saved) == cfg
    del saved["stride_warmup"]                       # a checkpoint from before the curriculum
    assert train_config.config_from_dict(saved).stride_warmup == ()
    with pytest.raises(EndosimError, match="warm-up of 3 epochs leaves none of the 3 at stride 2"):
        make_config("self", [str(tiny_seq)], "smoke", epochs=3, stride=2, stride_warmup=(1, 1, 1))
    with pytest.raises(EndosimError, match="stride must be at least 1"):
        make_config("self", [str(tiny_seq)], "smoke", epochs=3, stride_warmup=(0,))


def test_converge_preset_ends_at_the_medium_stride():
    """The converge preset evaluates at the medium preset's stride, after a warm-up at shorter ones."""
    cfg = make_config("self", ["unused"], "converge")
    assert cfg.stride == train_config.PRESETS["medium"]["stride"] and max(cfg.stride_warmup) < cfg.stride
    assert list(cfg.stride_warmup) == sorted(cfg.stride_warmup)
    from train.ablate import DATASETS
    assert set(DATASETS) == set(train_config.PRESETS)            # ablate renders data for every preset


def test_a_start_killed_before_its_first_checkpoint_leaves_no_rows_behind(tiny_seq, tmp_path):
    """A process killed mid-epoch (SIGKILL: no clean-up) leaves log.jsonl without last.pt; the
    next start is a fresh run and its log holds its own steps only, once each."""
    cfg = make_config("self", [str(tiny_seq)], "smoke", steps_per_epoch=2)
    train(cfg, tmp_path / "clean", progress=False)
    killed = tmp_path / "killed"
    killed.mkdir()
    (killed / trainer.LOG).write_text('{"step": 1, "epoch": 1, "total": 9.0}\n{"step": 2, "epoch": 1, "total": 8.0}\n')
    train(cfg, killed, progress=False)
    assert rows(killed) == rows(tmp_path / "clean")


def test_existing_run_needs_resume(tiny_seq, tmp_path):
    cfg = make_config("self", [str(tiny_seq)], "smoke")
    train(cfg, tmp_path / "run", progress=False)
    with pytest.raises(EndosimError, match="--resume"):
        train(cfg, tmp_path / "run", progress=False)
    with pytest.raises(EndosimError, match="no checkpoint"):
        train(cfg, tmp_path / "other", resume=True, progress=False)


def test_non_finite_loss_stops_and_keeps_the_last_good_checkpoint(tiny_seq, tmp_path, monkeypatch):
    cfg = make_config("direct", [str(tiny_seq)], "smoke", epochs=3, steps_per_epoch=2)
    real = trainer.method_loss
    calls = []

    def nan_at_step_3(*a, **k):
        total, terms = real(*a, **k)
        calls.append(1)
        if len(calls) == 4:                    # step index 3, in epoch 2
            terms = {**terms, "depth": float("nan")}
            total = total * float("nan")
        return total, terms
    monkeypatch.setattr(trainer, "method_loss", nan_at_step_3)
    with pytest.raises(NonFiniteLoss, match=r"step 3 \(epoch 2\).*depth"):
        train(cfg, tmp_path / "run", progress=False)
    state = torch.load(tmp_path / "run" / trainer.CHECKPOINT, weights_only=False)
    assert state["epoch"] == 1 and state["step"] == 2
    for v in state["model"].values():
        assert torch.isfinite(v.float()).all()


def test_bad_settings_are_clear_errors(tiny_seq):
    with pytest.raises(EndosimError, match="divisible by 32"):
        make_config("self", [str(tiny_seq)], "smoke", width=70)
    with pytest.raises(EndosimError, match="method must be one of self, direct, generalized"):
        make_config("supervised", [str(tiny_seq)], "smoke")


def test_light_settings(tiny_seq, tmp_path, capsys):
    assert make_config("self", [str(tiny_seq)], "smoke").light == "off"
    with pytest.raises(EndosimError, match="light must be one of off, known, learned, got .on."):
        make_config("self", [str(tiny_seq)], "smoke", light="on")
    with pytest.raises(EndosimError, match="flat-lit"):
        train(make_config("self", [str(tiny_seq)], "smoke", light="known"), tmp_path / "r", progress=False)
    from cli import main
    code = main(["train", "--method", "self", "--data", str(tiny_seq), "--out", str(tmp_path / "c"),
                 "--preset", "smoke", "--quiet", "--light", "known"])
    assert code == 1 and "flat-lit" in capsys.readouterr().err
    # a checkpoint written before the light fields existed still loads, with light off
    d = train_config.config_to_dict(make_config("self", [str(tiny_seq)], "smoke"))
    for key in ("light", "light_gain", "light_lr_factor"):
        del d[key]
    assert train_config.config_from_dict(d).light == "off"


@pytest.mark.parametrize("method,light", [("self", "known"), ("generalized", "learned")])
def test_light_aware_runs_train_and_resume(light_sequences, tmp_path, method, light):
    """make_config(method, data, preset, light=...) trains on spotlit data; the learned profile
    is in the checkpoint and comes back on resume and in inference."""
    from train.inference import load_checkpoint
    cfg = make_config(method, [str(light_sequences[0])], "smoke", light=light)
    summary = train(cfg, tmp_path / "run", progress=False)
    assert summary["steps"] == 4 and all(torch.isfinite(torch.tensor(v)) for v in summary["terms"].values())
    state = torch.load(tmp_path / "run" / trainer.CHECKPOINT, weights_only=False)
    assert state["config"]["light"] == light
    assert ("light.logits" in state["model"]) == (light == "learned")
    if light == "learned":
        # 4 steps at lr x light_lr_factor moved the profile off its flat start
        assert not torch.allclose(state["model"]["light.logits"], torch.full((16,), -6.0))
        model, _, _ = load_checkpoint(tmp_path / "run" / trainer.CHECKPOINT)
        assert torch.equal(model.light.logits.detach(), state["model"]["light.logits"])
        train(make_config(method, [str(light_sequences[0])], "smoke", light=light, epochs=2),
              tmp_path / "run", resume=True, progress=False)


def test_direct_logs_the_two_parts_of_the_pose_loss(tiny_seq, tmp_path):
    train(make_config("direct", [str(tiny_seq)], "smoke"), tmp_path / "run", progress=False)
    first = rows(tmp_path / "run")[0]
    assert first["pose_trans"] > 0 and first["pose_rot"] > 0
    assert first["pose"] == pytest.approx(first["pose_trans"] + first["pose_rot"], rel=1e-5)


def test_cli_train_smoke(tiny_seq, tmp_path, capsys):
    from cli import main
    code = main(["train", "--method", "self", "--data", str(tiny_seq), "--out", str(tmp_path / "r"),
                 "--preset", "smoke", "--quiet"])
    assert code == 0
    assert capsys.readouterr().out.startswith("trained self for 1 epochs (4 steps)")


def test_cli_stride_warmup(tiny_seq, tmp_path, capsys):
    """--stride-warmup sets the curriculum, 'none' removes a preset's, a bad list is a one-line
    usage error, and --resume refuses a different one."""
    from cli import main
    run = tmp_path / "r"
    args = ["train", "--method", "self", "--data", str(tiny_seq), "--preset", "smoke", "--quiet",
            "--epochs", "2", "--steps-per-epoch", "1", "--stride", "2"]
    assert main(args + ["--out", str(run), "--stride-warmup", "1"]) == 0
    assert [r["stride"] for r in rows(run)] == [1, 2]
    assert main(args + ["--out", str(tmp_path / "n"), "--stride-warmup", "none"]) == 0
    assert [r["stride"] for r in rows(tmp_path / "n")] == [2, 2]
    with pytest.raises(SystemExit):
        main(args + ["--out", str(tmp_path / "x"), "--stride-warmup", "4,a"])
    assert "strides must look like 4,4,7 or none, got '4,a'" in capsys.readouterr().err
    assert main(args + ["--out", str(run), "--stride-warmup", "2", "--resume"]) != 0
    assert "--stride-warmup" in capsys.readouterr().err


def test_torchrun_with_two_cpu_processes(tiny_seq, tmp_path):
    """DistributedDataParallel over gloo: both ranks train, rank 0 alone writes."""
    run = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--standalone",
           "-m", "cli", "train", "--method", "generalized", "--data", str(tiny_seq),
           "--out", str(run), "--preset", "smoke", "--quiet", "--device", "cpu"]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    state = torch.load(run / trainer.CHECKPOINT, weights_only=False)
    assert state["step"] == 4
    assert len(rows(run)) == 4                 # one log, from rank 0
    assert out.stdout.count("trained generalized") == 2   # each rank returns


def test_inference_gives_depth_in_mm_at_the_training_size(tiny_seq, tmp_path):
    from train.inference import load_checkpoint, predict_depths
    cfg = make_config("generalized", [str(tiny_seq)], "smoke")
    train(cfg, tmp_path / "run", progress=False)
    model, cfg2, scale = load_checkpoint(tmp_path / "run" / trainer.CHECKPOINT)
    assert cfg2 == cfg
    pred, ref = predict_depths(model, cfg2, scale, tiny_seq)
    assert pred.shape == ref.shape == (10, 64, 64)
    # depth_scale mm per unit, the network's range [min_depth, max_depth] units
    assert (pred >= cfg.min_depth * scale * 0.999).all() and (pred <= cfg.max_depth * scale * 1.001).all()
    with pytest.raises(EndosimError, match="not found"):
        load_checkpoint(tmp_path / "nothing.pt")


def test_cli_weight_flags(tiny_seq, tmp_path, capsys):
    from cli import main
    code = main(["train", "--method", "direct", "--data", str(tiny_seq), "--out", str(tmp_path / "r"),
                 "--preset", "smoke", "--quiet", "--weight", "gamma=3", "--weight", "theta=16"])
    assert code == 0
    saved = torch.load(tmp_path / "r" / trainer.CHECKPOINT, weights_only=False)["config"]["weights"]
    assert saved["gamma"] == 3.0 and saved["theta"] == 16.0 and saved["zeta"] == 15.0
    code = main(["train", "--method", "direct", "--data", str(tiny_seq), "--out", str(tmp_path / "s"),
                 "--preset", "smoke", "--weight", "beta=1"])
    assert code == 1 and "unknown weight 'beta'" in capsys.readouterr().err
