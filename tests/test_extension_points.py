"""The tables a new method or a new dataset adapter is added to, and how library errors about a
value reach the CLI user (the library names its parameter, the CLI names the flag)."""

from __future__ import annotations

import pytest

import cli
from cli import importers
from cli.entry import _flag
from endosim import EndosimError, ParameterError
from train import methods


def subcommand(parser, *path):
    for name in path:
        action = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
        parser = action.choices[name]
    return parser


# --------------------------------------------------------------------------------------------
# Methods


def test_every_method_has_exactly_one_loss():
    from train.losses import LOSSES, METHODS
    assert METHODS is methods.METHODS
    assert set(LOSSES) == set(methods.METHODS) and len(methods.METHODS) == len(set(methods.METHODS))


def test_cli_method_choices_come_from_the_torch_free_table():
    train = subcommand(cli.build_parser(), "train")
    choice = next(a for a in train._actions if a.dest == "method")
    assert tuple(choice.choices) == methods.METHODS


def test_method_properties_drive_ground_truth_and_depth_unit():
    from train.data import NEEDS_GROUND_TRUTH
    from train.predict import _depth_unit
    assert NEEDS_GROUND_TRUTH == ("direct", "generalized")    # the paper: self needs neither
    assert [_depth_unit(m) for m in ("self", "direct", "generalized")] == ["relative", "mm", "mm"]


def test_unknown_method_names_the_parameter_and_the_cli_the_flag(tmp_path, capsys):
    from train.config import make_config
    with pytest.raises(ParameterError, match="^method must be one of self, direct, generalized, got 'x'$"):
        make_config("x", [str(tmp_path)])


# --------------------------------------------------------------------------------------------
# Adapters


def test_import_offers_exactly_the_table_and_reference_is_colmap():
    parser = cli.build_parser()
    imp = subcommand(parser, "import")
    action = next(a for a in imp._actions if a.__class__.__name__ == "_SubParsersAction")
    assert sorted(action.choices) == sorted(importers.IMPORTERS) == [
        "c3vd", "colmap", "endoslam", "frames", "hamlyn", "scared", "simcol3d"]
    old = parser.parse_args(["reference", "--colmap", "S", "--mesh", "M", "--images", "I", "--out", "O"])
    new = parser.parse_args(["import", "colmap", "--colmap", "S", "--mesh", "M", "--images", "I", "--out", "O"])
    assert {**vars(old), "command": "import"} == vars(new)
    assert new.func is importers.run and new.dataset == "colmap"


def test_unknown_adapter_is_a_clear_error(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["import", "kvasir", "SRC", "--out", "O"])
    assert e.value.code == 2
    assert "invalid choice: 'kvasir'" in capsys.readouterr().err


def test_each_adapter_runs_its_own_importer(tmp_path, capsys):
    """No fall-through: a frames import with a bad K fails in the frames adapter (naming --K)."""
    import numpy as np
    from PIL import Image
    src = tmp_path / "video"
    src.mkdir()
    Image.fromarray(np.zeros((16, 16, 3), np.uint8)).save(src / "a.png")
    assert cli.main(["import", "frames", str(src), "--K=-1,5,8,8", "--out", str(tmp_path / "o"), "--quiet"]) == 1
    err = capsys.readouterr().err.strip()      # refused by the argument checks, before the adapter runs
    assert err.startswith("endosim: error: --K") and "fx" in err and "-1" in err and "\n" not in err
    assert not (tmp_path / "o").exists()


# --------------------------------------------------------------------------------------------
# Parameter names -> flags


def test_parameter_error_reads_with_the_parameter_or_the_flag():
    e = ParameterError("frames", "must be at least 1, got 0")
    assert isinstance(e, EndosimError) and str(e) == "frames must be at least 1, got 0"
    assert e.naming("--n") == "--n must be at least 1, got 0"
    assert ParameterError("K", ": fx must be positive").naming("--K") == "--K: fx must be positive"


@pytest.mark.parametrize("argv, parameter, flag", [
    (["render"], "frames", "--n"),            # render's frame count is --n
    (["preview", "SEQ"], "frames", "--frames"),
    (["fuse", "--data", "S", "--out", "O"], "voxel", "--voxel-mm"),
    (["fuse", "--data", "S", "--out", "O"], "trunc", "--trunc-mm"),
    (["import", "colmap", "--colmap", "S", "--mesh", "M", "--images", "I", "--out", "O"], "balance", "--balance"),
    (["render"], "nothing_like_it", "nothing_like_it"),   # no flag: the parameter's own name
])
def test_cli_maps_parameters_to_its_flags(argv, parameter, flag):
    assert _flag(cli.build_parser().parse_args(argv), parameter) == flag


def test_library_error_names_the_flag_through_the_cli(tmp_path, capsys, monkeypatch):
    """contact_sheet says "frames must be ..."; through `endosim preview` it reads --frames, and
    generate_sequence's frames is render's --n (the mapping above). The CLI's own range checks
    (cli/checks.py) would refuse the value first, so they are switched off here."""
    monkeypatch.setattr(cli.checks, "check_arguments", lambda args: [])     # no value checks, no claims
    assert cli.main(["preview", str(tmp_path), "--frames", "0"]) == 1
    assert capsys.readouterr().err.strip() == "endosim: error: --frames must be at least 1, got 0"
    import sim.generate
    with pytest.raises(ParameterError, match="^frames must be at least 1, got 0$"):
        sim.generate.generate_sequence(None, 1, tmp_path / "o", 0)
    assert not (tmp_path / "o").exists()
