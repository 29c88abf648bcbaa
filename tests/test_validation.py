"""train --val: the learning curve's rows and columns, its figure, resume truncation, the
training left exactly as it is without --val, and the CLI's one-line errors."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from cli import main
from train import trainer
from train.config import make_config
from train.curves import COLUMNS, CURVES_PNG, FIRST_LINE, VAL_CSV, read_curve, write_curve
from train.trainer import train


def _cfg(seq, **overrides):
    return make_config("generalized", [str(seq)], "smoke", **{"steps_per_epoch": 2, "seed": 4, **overrides})


def test_val_csv_has_a_row_per_evaluation_and_curves_png_is_drawn(tiny_seq, tmp_path):
    run = tmp_path / "run"
    train(_cfg(tiny_seq, epochs=2, steps_per_epoch=3, val=(str(tiny_seq),), val_every=2), run, progress=False)
    text = (run / VAL_CSV).read_text().splitlines()
    assert text[0] == FIRST_LINE and text[1] == ",".join(COLUMNS)
    curve = read_curve(run / VAL_CSV)
    assert curve.steps.tolist() == [2, 4, 6]              # every 2 steps; the last (6) is one of them
    assert np.all((curve["a1"] >= 0) & (curve["a1"] <= 1))
    assert np.all(np.isfinite(curve["rot_deg"])) and np.all(np.isfinite(curve["tdir_deg"]))
    # the reference lines: the same in every row; identity's rotation error is the true motion's
    for ref in ("identity_rot_deg", "constant_depth_a1", "mean_motion_tdir_deg"):
        assert np.isfinite(curve[ref]).all() and np.ptp(curve[ref]) == 0
    assert curve.reference("identity_rot_deg") > 0
    assert np.all(curve["eval_s"] > 0) and np.all(curve["eval_cpu_s"] > 0)
    assert (run / CURVES_PNG).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_end_of_training_is_always_evaluated(tiny_seq, tmp_path):
    run = tmp_path / "run"
    train(_cfg(tiny_seq, epochs=1, steps_per_epoch=3, val=(str(tiny_seq),), val_every=2), run, progress=False)
    assert read_curve(run / VAL_CSV).steps.tolist() == [2, 3]


def test_validation_leaves_the_training_as_it_is(tiny_seq, tmp_path, monkeypatch):
    """Scored after every step, the run logs the same losses and ends with the same weights as
    one without --val (random streams untouched, BatchNorm back in train mode), and the
    networks are scored in eval mode."""
    from train import validation
    modes = []
    real = validation.depth_mm

    def recording(model, *a, **k):
        modes.append(any(m.training for m in model.modules()))
        return real(model, *a, **k)
    monkeypatch.setattr(validation, "depth_mm", recording)
    train(_cfg(tiny_seq, epochs=2), tmp_path / "plain", progress=False)
    train(_cfg(tiny_seq, epochs=2, val=(str(tiny_seq),), val_every=1), tmp_path / "val", progress=False)
    assert (tmp_path / "plain" / trainer.LOG).read_bytes() == (tmp_path / "val" / trainer.LOG).read_bytes()
    a, b = (torch.load(tmp_path / r / trainer.CHECKPOINT, weights_only=False)["model"] for r in ("plain", "val"))
    assert all(torch.equal(v, b[k]) for k, v in a.items())
    assert read_curve(tmp_path / "val" / VAL_CSV).steps.tolist() == [1, 2, 3, 4]
    assert modes and not any(modes)                       # every depth batch scored in eval mode
    assert not (tmp_path / "plain" / VAL_CSV).exists()


def test_resume_drops_the_rows_past_the_checkpoint(tiny_seq, tmp_path):
    """A run that died after its checkpoint at step 2 left rows for steps 3 and 4: resumed, they
    are measured again, and the curve is that of an uninterrupted run."""
    val = dict(val=(str(tiny_seq),), val_every=1)
    train(_cfg(tiny_seq, epochs=2, **val), tmp_path / "full", progress=False)
    part = tmp_path / "part"
    train(_cfg(tiny_seq, epochs=1, **val), part, progress=False)
    kept = read_curve(part / VAL_CSV)
    assert kept.steps.tolist() == [1, 2]
    stale = [{c: float(kept[c][-1]) for c in COLUMNS} | {"step": s, "a1": -1.0} for s in (3, 4)]
    rows = [{c: float(kept[c][k]) for c in COLUMNS} | {"step": int(kept.steps[k])} for k in range(2)]
    write_curve(part / VAL_CSV, rows + stale)
    assert read_curve(part / VAL_CSV).steps.tolist() == [1, 2, 3, 4]
    train(_cfg(tiny_seq, epochs=2, **val), part, resume=True, progress=False)
    full, again = read_curve(tmp_path / "full" / VAL_CSV), read_curve(part / VAL_CSV)
    assert again.steps.tolist() == [1, 2, 3, 4] and np.all(again["a1"] >= 0)
    for c in COLUMNS[1:-2]:                                 # all but the times
        np.testing.assert_allclose(again[c], full[c], rtol=1e-6, err_msg=c)


def test_a_failed_start_leaves_no_curve(tiny_seq, tmp_path, monkeypatch):
    def fail(*a, **k):
        raise trainer.NonFiniteLoss("stop")
    run = tmp_path / "run"
    from train import validation
    real = validation.Validator.__call__

    def evaluate_then_fail(self, step, total):
        real(self, step, total)
        fail()
    monkeypatch.setattr(validation.Validator, "__call__", evaluate_then_fail)
    with pytest.raises(trainer.NonFiniteLoss):
        train(_cfg(tiny_seq, val=(str(tiny_seq),), val_every=1), run, progress=False)
    assert not run.exists()


def test_cli_train_with_val(tiny_seq, tmp_path, capsys):
    run = tmp_path / "run"
    assert main(["train", "--method", "self", "--data", str(tiny_seq), "--out", str(run), "--preset", "smoke",
                 "--val", str(tiny_seq), "--val-every", "2", "--quiet"]) == 0
    assert "val.csv, curves.png" in capsys.readouterr().out
    assert read_curve(run / VAL_CSV).steps.tolist() == [2, 4]
    saved = torch.load(run / trainer.CHECKPOINT, weights_only=False)["config"]
    assert saved["val"] == [str(tiny_seq)] and saved["val_every"] == 2
    # --resume continues with the run's own validation; another one is refused
    assert main(["train", "--method", "self", "--data", str(tiny_seq), "--out", str(run), "--resume",
                 "--val-every", "3", "--quiet"]) == 1
    assert "--val-every 3 differs from the run's 2" in capsys.readouterr().err


@pytest.mark.parametrize("flags, message", [
    (["--val", "{missing}"], "--val {missing}: no such folder"),
    (["--val", "{seq}", "--val-every", "0"], "--val-every must be an integer in [1, 1000000000], got 0"),
    (["--val-every", "5"], "--val-every 5 needs --val"),
])
def test_cli_val_errors_come_before_any_work(tiny_seq, tmp_path, capsys, flags, message):
    run = tmp_path / "run"
    missing = tmp_path / "nope"
    flags = [f.format(missing=missing, seq=tiny_seq) for f in flags]
    assert main(["train", "--method", "self", "--data", str(tiny_seq), "--out", str(run), "--preset", "smoke",
                 "--quiet", *flags]) == 1
    err = capsys.readouterr().err
    assert message.format(missing=missing) in err and len(err.strip().splitlines()) == 1
    assert not run.exists()


def test_a_validation_sequence_without_poses_is_refused_before_training(tiny_seq, tmp_path):
    import shutil

    from endosim import EndosimError
    from endosim.format import POSES_FILE
    seq = tmp_path / "noposes"
    shutil.copytree(tiny_seq, seq)
    meta = json.loads((seq / "meta.json").read_text())
    meta["poses"] = "none"
    (seq / "meta.json").write_text(json.dumps(meta))
    (seq / POSES_FILE).unlink()
    with pytest.raises(EndosimError, match="noposes: has no ground-truth poses"):
        train(_cfg(tiny_seq, val=(str(seq),)), tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()
