"""endosim ablate --sweep KEY=V1,V2,...: the keys and what each value sets (train/sweep.py), the
rows of a smoke sweep against plain `endosim train` runs of the same values, re-running, and
the one-line refusals before any work."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import torch

from cli import main
from endosim import EndosimError
from train.sweep import (
    CONFIG_KEYS,
    POSE_RATIO,
    SUPERVISED_SCALE,
    WEIGHT_KEYS,
    WEIGHTS_READ,
    parse_sweep,
    sweep_rows,
    swept_overrides,
)

PAPER = dict(alpha=0.85, smoothness=1e-3, gamma=30.0, psi=15.0, zeta=15.0, theta=160.0)


def test_the_tables_name_the_losses_weights_and_the_trainers_fields():
    import dataclasses

    from train.config import TrainConfig
    from train.losses import LossWeights
    from train.methods import METHODS
    assert WEIGHT_KEYS == tuple(f.name for f in dataclasses.fields(LossWeights))
    assert dataclasses.asdict(LossWeights()) == PAPER
    assert set(CONFIG_KEYS) <= {f.name for f in dataclasses.fields(TrainConfig)}
    assert set(WEIGHTS_READ) == set(METHODS)


def test_weights_read_are_the_weights_each_loss_reads(tiny_seq):
    """Doubling a weight changes a method's loss exactly when WEIGHTS_READ lists it (a sweep
    leaves the other methods' rows unswept on that ground)."""
    from train.data import TripletDataset
    from train.losses import LossWeights, method_loss
    from train.networks import DepthPoseModel
    ds = TripletDataset([str(tiny_seq)], size=(64, 64))
    batch = torch.utils.data.default_collate([ds[i] for i in range(2)])
    torch.manual_seed(0)
    with torch.no_grad():
        disps, poses = DepthPoseModel("red", (0, 1))(batch)
    for method, read in WEIGHTS_READ.items():
        base = float(method_loss(method, batch, disps, poses, 0.1, 10.0, LossWeights())[0])
        for name in WEIGHT_KEYS:
            changed = float(method_loss(method, batch, disps, poses, 0.1, 10.0,
                                        LossWeights(**{**PAPER, name: PAPER[name] * 0.5}))[0])
            assert (changed != base) == (name in read), (method, name)


def test_what_each_key_sets():
    rows = {"direct": dict(method="direct"), "generalized": dict(method="generalized")}
    scale = parse_sweep("supervised_scale=0.01,1,100")
    swept, bases = sweep_rows(rows, scale, PAPER)
    assert list(swept) == ["direct supervised_scale=0.01", "direct supervised_scale=1", "direct supervised_scale=100",
                           "generalized"]                  # generalized reads none of gamma, zeta, theta
    assert bases["direct supervised_scale=100"] == "direct" and swept["generalized"] == rows["generalized"]
    w = swept["direct supervised_scale=100"]["weights"]
    assert (w["gamma"], w["zeta"], w["theta"]) == (3000.0, 1500.0, 16000.0)
    assert {k: w[k] for k in ("alpha", "smoothness", "psi")} == {"alpha": 0.85, "smoothness": 1e-3, "psi": 15.0}
    assert swept["direct supervised_scale=1"]["weights"] == PAPER
    # zeta/theta: the ratio, their product kept; the paper's 15/160 gives the paper's weights exactly
    ratio = parse_sweep(f"{POSE_RATIO}=0.01,0.09375,1")
    for k, r in enumerate(ratio.values):
        w = swept_overrides(ratio, k, {"method": "direct"}, PAPER)["weights"]
        assert w["zeta"] / w["theta"] == pytest.approx(r, rel=1e-12)
        assert w["zeta"] * w["theta"] == pytest.approx(15.0 * 160.0, rel=1e-12)
    assert swept_overrides(ratio, 1, {"method": "direct"}, PAPER)["weights"] == PAPER
    # a plain weight replaces the row's own on top of it; smoothness sweeps self and generalized, not direct
    w = swept_overrides(parse_sweep("theta=5"), 0, {"method": "direct", "weights": {"gamma": 1.0}}, PAPER)["weights"]
    assert (w["gamma"], w["theta"], w["zeta"]) == (1.0, 5.0, 15.0)
    swept, _ = sweep_rows({**rows, "self": dict(method="self")}, parse_sweep("smoothness=0,0.01"), PAPER)
    assert list(swept) == ["direct", "generalized smoothness=0", "generalized smoothness=0.01",
                           "self smoothness=0", "self smoothness=0.01"]
    # a TrainConfig key sweeps every row and sets the field
    swept, _ = sweep_rows(rows, parse_sweep("lr=1e-4,2e-4"), PAPER)
    assert list(swept) == ["direct lr=0.0001", "direct lr=0.0002", "generalized lr=0.0001", "generalized lr=0.0002"]
    assert swept["generalized lr=0.0002"] == {"method": "generalized", "lr": 2e-4}
    assert parse_sweep("stride=2,4").values == (2, 4) and parse_sweep("light=off,known").texts == ("off", "known")


@pytest.mark.parametrize("text, message", [
    ("nope=1,2", "unknown key 'nope'"), ("gamma", "no KEY=V1,V2,..."), ("gamma=1,,2", "an empty value"),
    ("gamma=-1", "gamma must be a number in [0, 1e+06], got -1"), ("gamma=x", "'x' is not a number"),
    ("supervised_scale=0", "supervised_scale must be a factor in (0, 1e+06], got 0"),
    ("zeta/theta=inf", "must be a ratio in (0, 1e+06], got inf"), ("alpha=2", "alpha must be a number in [0, 1]"),
    ("stride=1.5", "'1.5' is not an integer"), ("lr=nan", "lr must be a positive number"),
    ("light=bright", "light must be one of off, known, learned"), ("gamma=1,1.0", "the value 1 is given twice")])
def test_bad_sweeps_are_one_line_before_any_work(tmp_path, capsys, text, message):
    out = tmp_path / "abl"
    assert main(["ablate", "--out", str(out), "--preset", "smoke", "--quiet", "--sweep", text]) == 1
    err = capsys.readouterr().err
    assert message in err and f"--sweep {text}" in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_a_sweep_no_row_reads_is_refused_before_any_work(tmp_path, capsys):
    out = tmp_path / "abl"
    assert main(["ablate", "--out", str(out), "--preset", "smoke", "--quiet", "--sweep", "gamma=1,2",
                 "--sweep", "lr=1e-4"]) == 1
    assert "--sweep given 2 times (gamma=1,2; lr=1e-4): one sweep per call" in capsys.readouterr().err
    assert main(["ablate", "--out", str(out), "--preset", "smoke", "--quiet", "--methods", "generalized,self",
                 "--sweep", f"{SUPERVISED_SCALE}=0.1,10"]) == 1
    err = capsys.readouterr().err
    assert "no row of this ablation (generalized, self) has a loss that reads gamma, zeta, theta" in err
    assert len(err.strip().splitlines()) == 1 and not out.exists()
    with pytest.raises(EndosimError, match="reads gamma"):        # the library refuses it too
        from train.ablate import ablate
        ablate(out, "smoke", variants=["self"], sweep=parse_sweep("gamma=1,2"), progress=False)
    assert not out.exists()


@pytest.fixture(scope="module")
def other_tiny(tmp_path_factory):
    """tiny_seq's scene with another subject seed: a test set the sweep did not train on."""
    from conftest import small_config
    from sim.generate import generate_sequence
    out = tmp_path_factory.mktemp("other_tiny") / "seq"
    generate_sequence(small_config("stomach_flat", 64, 64, spp=2), 5, out, 10, progress=False)
    return out


def _metrics(path: Path) -> dict:
    return {name: {"depth": e["depth"], "pose": {k: v for k, v in e["pose"].items() if k != "stride"}}
            for name, e in json.loads(path.read_text())["sequences"].items()}


def test_a_sweeps_rows_are_the_runs_trained_alone(tmp_path, tiny_seq, other_tiny):
    """The row of supervised_scale=0.5 is `endosim train` with gamma 15, zeta 7.5, theta 80 (psi
    kept): the same weights bit for bit, the same learning curve and the same metrics; the value
    1 is the plain direct row (its folder); generalized stays one reference row; the section and
    figure are written; the same call again trains nothing."""
    out = tmp_path / "sweep"
    args = ["ablate", "--out", str(out), "--preset", "smoke", "--quiet", "--methods", "direct,generalized",
            "--train", str(tiny_seq), "--test", str(other_tiny), "--val", str(tiny_seq),
            "--sweep", "supervised_scale=0.5,1"]
    assert main(args) == 0
    plain = tmp_path / "plain"
    assert main(["train", "--method", "direct", "--data", str(tiny_seq), "--out", str(plain), "--preset", "smoke",
                 "--weight", "gamma=15", "--weight", "zeta=7.5", "--weight", "theta=80", "--val", str(tiny_seq),
                 "--quiet"]) == 0
    row = out / "runs" / "direct_supervised_scale_0.5" / "seed_0"
    swept, alone = (torch.load(p / "last.pt", weights_only=False) for p in (row, plain))
    assert swept["config"]["weights"] == {**PAPER, "gamma": 15.0, "zeta": 7.5, "theta": 80.0}
    assert swept["config"] == {**alone["config"], "data": swept["config"]["data"], "val": swept["config"]["val"]}
    assert swept["model"].keys() == alone["model"].keys()
    assert all(torch.equal(swept["model"][k], alone["model"][k]) for k in swept["model"])
    curves = [(p / "val.csv").read_text().splitlines() for p in (row, plain)]     # all but the timing columns
    assert curves[0][1].endswith(",eval_s,eval_cpu_s")
    assert [line.split(",")[:-2] for line in curves[0]] == [line.split(",")[:-2] for line in curves[1]]
    assert main(["eval", "--ckpt", str(plain / "last.pt"), "--data", str(other_tiny),
                 "--out", str(tmp_path / "ev")]) == 0
    assert _metrics(out / "eval" / "direct_supervised_scale_0.5" / "seed_0" / other_tiny.name / "metrics.json") \
        == _metrics(tmp_path / "ev" / "metrics.json")
    # the paper's weights are the direct row itself: one folder, no second training
    assert (out / "runs" / "direct" / "seed_0" / "last.pt").is_file()
    assert not (out / "runs" / "direct_supervised_scale_1").exists()
    text = (out / "ablation.md").read_text()
    table2 = text.split("## Table II")[1].split("\n## ")[0]
    for label in ("direct supervised_scale=0.5", "direct supervised_scale=1", "generalized"):
        assert f"| {label} | {other_tiny.name} |" in table2 and f"| {label} | train (1 sequence) |" in table2
    section = text.split("## Sweep of `supervised_scale`")[1].split("\n## ")[0]
    lines = [line for line in section.splitlines() if line.startswith("| ") and "---" not in line][1:]
    assert [line.split(" | ")[:3] for line in lines] == [
        ["| direct", "0.5", "unseen"], ["| direct", "0.5", "train"], ["| direct", "1 *", "unseen"],
        ["| direct", "1 *", "train"], ["| generalized", "-", "unseen"], ["| generalized", "-", "train"]]
    # each cell: the pooled metric inside its interval; the training column the row's mark
    for line in lines:
        cells = line.strip("| ").split(" | ")
        for cell in cells[3:6]:
            est, lo, hi = map(float, cell.replace("[", "").replace("]", "").replace(",", "").split())
            assert lo <= est <= hi or math.isnan(lo)
        assert cells[6].startswith(("converged", "still improving"))     # train.convergence.row_mark
    assert (out / "sweep.png").read_bytes()[:4] == b"\x89PNG"
    assert "direct supervised_scale=0.5 | 0 | 4 |" in text        # its learning curve, judged like every row
    stamps = {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*/seed_0/last.pt")}
    assert len(stamps) == 3
    assert main(args) == 0
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps


def test_a_run_folder_trained_with_other_weights_is_refused(tmp_path, tiny_seq, smoke_checkpoint):
    """A row's folder holding a run of other loss weights (made by hand, or an older sweep) is
    not taken for that row."""
    import shutil

    from train.ablate import _trained
    from train.config import make_config
    from train.losses import LossWeights
    run = tmp_path / "run"
    run.mkdir()
    shutil.copy(smoke_checkpoint("direct", tiny_seq), run / "last.pt")
    cfg = make_config("direct", [str(tiny_seq)], "smoke")
    assert _trained(run, cfg)
    with pytest.raises(EndosimError, match="trained with weights .* use another --out"):
        _trained(run, make_config("direct", [str(tiny_seq)], "smoke", weights=LossWeights(gamma=3.0)))
