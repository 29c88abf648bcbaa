"""Issue 27, item 3: running a command again with the same arguments resumes, says it is
complete, or replaces its own output; it is never refused for having run before. What it did
not make (another command's output, or the same command's of another input) is still refused
without --overwrite (endosim/outputs.py, endosim/writer.py; docs/robustness.md).

`check`, `preview` and `compare --figure` are run twice in tests/test_check.py,
tests/test_robustness.py and tests/test_compare.py; `render`, `dataset` and `ablate` resume by
their own rule (tests/test_generate.py, tests/test_cli.py, tests/test_ablate.py)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import cli
from endosim import format as fmt, outputs
from endosim.validate import validate


def run(capsys, *argv) -> tuple[int, str]:
    capsys.readouterr()
    code = cli.main([str(a) for a in argv])
    return code, capsys.readouterr().err.strip()


def files(folder: Path) -> dict[str, int]:
    return {str(p.relative_to(folder)): p.stat().st_mtime_ns for p in folder.rglob("*") if p.is_file()}


@pytest.fixture
def two_seqs(tiny_seq, tmp_path):
    """The rendered tiny sequence and a copy of it elsewhere (another input, same content)."""
    other = tmp_path / "copy" / "seq"
    shutil.copytree(tiny_seq, other)
    return tiny_seq, other


# (command, argv builder (checkpoint, sequence, out) -> argv)
FOLDER_COMMANDS = {
    "eval": lambda ckpt, seq, out: ["eval", "--ckpt", ckpt, "--data", seq, "--out", out],
    "vo": lambda ckpt, seq, out: ["vo", "--data", seq, "--out", out],
    "fuse": lambda ckpt, seq, out: ["fuse", "--data", seq, "--out", out, "--voxel-mm", "2"],
    "export-colmap": lambda ckpt, seq, out: ["export-colmap", seq, "--out", out],
}


@pytest.mark.parametrize("command", sorted(FOLDER_COMMANDS))
def test_a_second_run_replaces_its_own_folder_and_another_input_is_refused(command, two_seqs, smoke_checkpoint,
                                                                          tmp_path, capsys):
    seq, other = two_seqs
    ckpt = smoke_checkpoint("generalized", seq) if command == "eval" else None
    argv = FOLDER_COMMANDS[command]
    out = tmp_path / "out"
    code, err = run(capsys, *argv(ckpt, seq, out))
    assert code == 0, err
    first = files(out)
    assert outputs.read_folder_marker(out) == outputs.made_by(command, [p for p in (ckpt, seq) if p])
    (out / "notes.txt").write_text("mine")
    code, err = run(capsys, *argv(ckpt, seq, out))
    assert code == 0, err                                               # run again: replaced
    again = files(out)
    assert set(again) == set(first) | {"notes.txt"}
    assert all(again[name] > first[name] for name in first if name != outputs.MADE_BY_FILE)
    assert (out / "notes.txt").read_text() == "mine"                    # only its own files
    code, err = run(capsys, *argv(ckpt, other, out))                    # another input: refused
    assert code == 1 and len(err.splitlines()) == 1
    assert err.startswith(f"endosim: error: {out}: folder holds the output of `endosim {command}` of "), err
    assert "pass --overwrite" in err and files(out) == again            # before any work


@pytest.mark.parametrize("command", sorted(FOLDER_COMMANDS))
def test_a_folder_made_by_something_else_is_still_refused(command, tiny_seq, tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "report.txt").write_text("someone else's")
    code, err = run(capsys, *FOLDER_COMMANDS[command](tmp_path / "x.pt", tiny_seq, out))
    assert code == 1
    assert err == (f"endosim: error: {out}: folder is not empty (holds report.txt); pass --overwrite to replace "
                   "what this command writes there, or choose another --out")
    # another command's output is not this one's either
    (out / "report.txt").unlink()
    (out / outputs.MADE_BY_FILE).write_text(
        json.dumps(outputs.made_by("vo" if command != "vo" else "eval", [tiny_seq])))
    (out / "metrics.json").write_text("{}")
    code, err = run(capsys, *FOLDER_COMMANDS[command](tmp_path / "x.pt", tiny_seq, out))
    assert code == 1 and "folder holds the output of `endosim " in err and (out / "metrics.json").read_text() == "{}"


def test_a_killed_fuse_is_run_again(tiny_seq, tmp_path, capsys, monkeypatch):
    """Probe 15: a fuse killed after mesh.ply used to block the re-run ("folder is not empty")."""
    from train import fuse

    def killed(*a, **k):
        raise KeyboardInterrupt
    out = tmp_path / "fused"
    with monkeypatch.context() as m:
        m.setattr(fuse, "score", killed)
        code, err = run(capsys, "fuse", "--data", tiny_seq, "--out", out, "--voxel-mm", "2")
    assert code == 130 and "run the same command again" in err
    assert (out / "mesh.ply").is_file() and not (out / "recon.json").exists()
    code, err = run(capsys, "fuse", "--data", tiny_seq, "--out", out, "--voxel-mm", "2")
    assert code == 0, err
    assert json.loads((out / "recon.json").read_text())["score"]["fscore"]["2mm"]["f"] > 0


def test_predict_again_redoes_its_own_sequence(two_seqs, smoke_checkpoint, tmp_path, capsys):
    seq, other = two_seqs
    ckpt = smoke_checkpoint("generalized", seq)
    out = tmp_path / "pred"
    argv = ["predict", "--ckpt", ckpt, "--input", seq, "--out", out, "--quiet"]
    assert run(capsys, *argv)[0] == 0
    first = files(out)
    code, err = run(capsys, *argv)
    assert code == 0, err
    assert set(files(out)) == set(first) and files(out)["meta.json"] > first["meta.json"]
    validate(out)
    code, err = run(capsys, "predict", "--ckpt", ckpt, "--input", other, "--out", out, "--quiet")
    assert code == 1 and "made with a different config (input)" in err, err


def frames_source(folder: Path, value: int = 60) -> Path:
    from PIL import Image
    folder.mkdir(parents=True)
    for i in range(3):
        Image.fromarray(np.full((12, 16, 3), value + 10 * i, np.uint8)).save(folder / f"{i:03d}.png")
    return folder


def test_import_again_redoes_its_own_copy_with_the_sources_changes(tmp_path, capsys):
    """An import run again after its source changed gives the new copy (it is redone, not
    called complete); an import of another source into the same --out is refused."""
    src = frames_source(tmp_path / "src")
    out = tmp_path / "seq"
    argv = ["import", "frames", src, "--K", "10,10,7.5,5.5", "--out", out, "--quiet"]
    assert run(capsys, *argv)[0] == 0
    from PIL import Image
    Image.fromarray(np.full((12, 16, 3), 200, np.uint8)).save(src / "000.png")   # the source is fixed
    code, err = run(capsys, *argv)
    assert code == 0, err
    assert fmt.read_sequence(out).rgb(0).min() == 200
    other = frames_source(tmp_path / "other")
    code, err = run(capsys, "import", "frames", other, "--K", "10,10,7.5,5.5", "--out", out, "--quiet")
    assert code == 1 and "made with a different config (source)" in err, err


def test_reference_again_redoes_its_own_parts(tiny_seq, tmp_path, capsys):
    from real import colmap
    sparse = tmp_path / "sparse"
    assert run(capsys, "export-colmap", tiny_seq, "--out", sparse)[0] == 0
    model = colmap.read_model(sparse)
    # one image left out splits the reference into two parts
    colmap.write_model(sparse, list(model.cameras.values()), [im for im in model.images if im.name != "000004.png"])
    out = tmp_path / "ref"
    argv = ["reference", "--colmap", sparse, "--mesh", tiny_seq / "mesh.ply", "--images", tiny_seq / "rgb",
            "--out", out]
    code, err = run(capsys, *argv)
    assert code == 0, err
    assert sorted(p.name for p in out.iterdir()) == ["part_01", "part_02"]
    code, err = run(capsys, *argv)
    assert code == 0, err
    for part in ("part_01", "part_02"):
        validate(out / part)
        assert json.loads((out / part / outputs.MADE_BY_FILE).read_text())["importer"] == "reference"


def test_a_refused_ablation_leaves_no_record_to_refuse_the_corrected_one(tiny_seq, tmp_path, capsys):
    """Probe 17: ablate.json was written before --test was read; a typo in --test then
    refused the corrected command with other --train."""
    from train.ablate import claim_setup
    out = tmp_path / "abl"
    code, err = run(capsys, "ablate", "--train", tiny_seq, "--test", tmp_path / "typo", "--out", out, "--quiet")
    assert code == 1 and err == f"endosim: error: {tmp_path / 'typo'}: does not exist"
    assert not out.exists()
    with claim_setup(out, "small", [tmp_path / "another"]):      # what the corrected command claims
        pass
    assert json.loads((out / "ablate.json").read_text())["train"] == [str((tmp_path / "another").resolve())]


def test_ctrl_c_in_train_names_resume_once_there_is_a_checkpoint(tiny_seq, tmp_path, capsys, monkeypatch):
    """Probe 16: the hint after Ctrl-C is what makes the same training go on."""
    from train import trainer

    def interrupted(cfg, out, **k):
        raise KeyboardInterrupt
    monkeypatch.setattr(trainer, "train", interrupted)
    run_dir = tmp_path / "run"
    argv = ["train", "--method", "self", "--data", tiny_seq, "--out", run_dir, "--preset", "smoke", "--quiet"]
    code, err = run(capsys, *argv)
    assert (code, err) == (130, "endosim: interrupted; run the same command again to resume")   # no run yet
    run_dir.mkdir()
    (run_dir / "last.pt").write_bytes(b"")
    code, err = run(capsys, *argv)
    assert (code, err) == (130, "endosim: interrupted; run the same command with --resume to continue from "
                                f"{run_dir / 'last.pt'}")
    code, err = run(capsys, *argv, "--resume")
    assert (code, err) == (130, "endosim: interrupted; run the same command again to resume")


def test_a_failed_replace_names_the_file_not_its_temporary(tiny_seq, tmp_path, capsys, monkeypatch):
    """Probe 18: an --overwrite that cannot write named `.sheet.png.tmp-<pid>.png`."""
    import errno
    import os
    sheet = tmp_path / "sheet.png"
    sheet.write_bytes(b"someone else's")

    def refused(src, dst):
        raise PermissionError(errno.EACCES, "Permission denied", str(src), None, str(dst))
    monkeypatch.setattr(os, "replace", refused)
    code, err = run(capsys, "preview", tiny_seq, "-o", sheet, "--overwrite")
    assert (code, err) == (1, f"endosim: error: {sheet}: Permission denied")
    assert sheet.read_bytes() == b"someone else's" and sorted(p.name for p in tmp_path.iterdir()) == ["sheet.png"]


def test_a_png_stamp_changes_no_pixel_and_is_replaced(tmp_path):
    from PIL import Image
    path = tmp_path / "a.png"
    pixels = np.arange(48, dtype=np.uint8).reshape(4, 4, 3)
    Image.fromarray(pixels).save(path)
    assert outputs.png_stamp(path) is None
    outputs.stamp_png(path, {"command": "preview", "inputs": ["/x"]})
    outputs.stamp_png(path, {"command": "preview", "inputs": ["/y"]})
    assert outputs.png_stamp(path) == {"command": "preview", "inputs": ["/y"]}
    assert path.read_bytes().count(outputs.PNG_KEY.encode()) == 1
    with Image.open(path) as im:
        assert np.array_equal(np.asarray(im), pixels)
