"""Tests for the `endosim` command (cli.main, called in-process)."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import cli
from endosim import format as fmt
from endosim.validate import validate
from endosim.writer import write_incomplete_marker

TINY_SCENE = "[anatomy]\nrings = 120\nsegments = 64\n[texture]\nwidth = 128\nheight = 64\n"
VENV_BIN = Path(sys.executable).parent


def run(capsys, *argv) -> tuple[int, str, str]:
    code = cli.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def error_line(err: str) -> str:
    """The one error line on stderr (warnings of the renderer's variant choice aside)."""
    lines = [ln for ln in err.strip().splitlines() if not ln.startswith("endosim: warning:")]
    assert len(lines) == 1, err
    assert lines[0].startswith("endosim: error:"), err
    return lines[0]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("scene") / "tiny.toml"
    path.write_text(TINY_SCENE)
    return path


@pytest.fixture(autouse=True)
def _cwd(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)   # nothing lands in the repository (default --out is ./out/...)


@pytest.fixture(scope="module")
def rendered(tmp_path_factory, tiny) -> Path:
    """`endosim render` of 3 tiny frames at 48 x 40, once for the module."""
    out = tmp_path_factory.mktemp("render") / "seq"
    code = cli.main(["render", "--n", "3", "--size", "48x40", "--spp", "1", "--out", str(out),
                     "--scene", str(tiny), "--quiet"])
    assert code == 0
    return out


@pytest.fixture
def copy_of(rendered, tmp_path) -> Path:
    """A private copy of the rendered sequence, free to break."""
    dst = tmp_path / "copy"
    shutil.copytree(rendered, dst)
    return dst


# --------------------------------------------------------------------------------------------
# render / info / preview


def test_render_prints_summary_line(tmp_path, tiny, capsys):
    out = tmp_path / "seq"
    code, stdout, err = run(capsys, "render", "--n", 3, "--size", "48x40", "--spp", 1,
                            "--out", out, "--scene", tiny, "--quiet")
    assert code == 0, err
    last = stdout.strip().splitlines()[-1]
    assert last.startswith("wrote 3 frames to")
    assert str(out) in last and "frames/s" in last
    meta = fmt.read_meta(out)
    assert (meta["frames"], meta["width"], meta["height"]) == (3, 48, 40)
    assert meta["source"]["seed"] == 1                      # the documented default
    assert meta["source"]["config"]["render"]["spp"] == 1
    assert meta["source"]["config"]["anatomy"]["rings"] == 120
    assert meta["source"]["config"]["name"] == "tiny"

    # the same command again: nothing to do
    code, stdout, _ = run(capsys, "render", "--n", 3, "--size", "48x40", "--spp", 1,
                          "--out", out, "--scene", tiny, "--quiet")
    assert code == 0
    assert "already complete" in stdout and "3 frames" in stdout


def test_render_interrupted_then_resumed(tmp_path, tiny, capsys, monkeypatch):
    out = tmp_path / "seq"
    args = ["render", "--n", 4, "--size", "48x40", "--spp", 1, "--out", out, "--scene", tiny,
            "--quiet"]
    real_write_rgb = fmt.write_rgb
    calls = []

    def write_rgb_then_ctrl_c(seq, i, rgb):
        calls.append(i)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real_write_rgb(seq, i, rgb)

    monkeypatch.setattr(fmt, "write_rgb", write_rgb_then_ctrl_c)
    code, _, err = run(capsys, *args)
    monkeypatch.undo()
    assert code == 130
    assert "run the same command again to resume" in err
    assert fmt.is_incomplete(out)

    code, _, err = run(capsys, "info", out)       # a reader refuses the partial folder
    assert code == 1 and "incomplete" in error_line(err)

    code, stdout, err = run(capsys, *args)
    assert code == 0, err
    last = stdout.strip().splitlines()[-1]
    assert last.startswith("wrote 2 frames to") and "resumed: 2 were there" in last
    assert validate(out)["frames"] == 4


def test_render_other_config_needs_overwrite(copy_of, tiny, capsys):
    args = ["render", "--n", 3, "--size", "48x40", "--spp", 2, "--out", copy_of, "--scene", tiny,
            "--quiet"]
    code, _, err = run(capsys, *args)
    assert code == 1
    line = error_line(err)
    assert "--overwrite" in line and "spp" in line
    assert fmt.read_meta(copy_of)["source"]["config"]["render"]["spp"] == 1   # untouched

    code, stdout, err = run(capsys, *args, "--overwrite")
    assert code == 0, err
    assert stdout.strip().splitlines()[-1].startswith("wrote 3 frames to")
    assert fmt.read_meta(copy_of)["source"]["config"]["render"]["spp"] == 2


def test_info_on_sequence(rendered, capsys):
    code, stdout, err = run(capsys, "info", rendered)
    assert code == 0, err
    assert "valid" in stdout
    assert "3 frames" in stdout and "48x40" in stdout
    assert "depth" in stdout and "mm" in stdout
    assert "mesh.ply: yes" in stdout
    # how the camera moves: the statistics of the two steps between the 3 frames
    assert "motion over 2 steps: forward (camera +z)" in stdout
    assert "rotation rate deg/frame (mean +- std) about camera x" in stdout


def test_info_on_a_dataset_pools_the_motion_of_its_sequences(rendered, tmp_path, capsys):
    import shutil
    for k in (1, 2):
        shutil.copytree(rendered, tmp_path / "D" / f"subject_{k}")
    code, stdout, err = run(capsys, "info", "--shallow", tmp_path / "D")
    assert code == 0, err
    assert "dataset of 2 sequences" in stdout and "motion over 4 steps" in stdout


def test_info_shallow(rendered, capsys):
    code, stdout, _ = run(capsys, "info", "--shallow", rendered)
    assert code == 0
    assert "valid" in stdout and "3 frames" in stdout
    assert "median" not in stdout          # no frame opened, so no depth statistics


def test_preview_writes_contact_sheet(rendered, tmp_path, capsys):
    sheet = tmp_path / "sheet.png"
    code, stdout, err = run(capsys, "preview", rendered, "-o", sheet)
    assert code == 0, err
    assert str(sheet) in stdout
    with Image.open(sheet) as im:
        im.load()
        assert im.format == "PNG"
        assert im.width == 2 * 48
        assert im.height > 3 * 40           # one row per frame (3 frames) plus a legend
        pixels = np.asarray(im.convert("RGB"))
    assert pixels.std() > 0
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_preview_frames_must_be_positive(rendered, tmp_path, capsys):
    code, _, err = run(capsys, "preview", rendered, "-o", tmp_path / "s.png", "--frames", 0)
    assert code == 1
    assert "--frames" in error_line(err)
    assert not (tmp_path / "s.png").exists()


# --------------------------------------------------------------------------------------------
# Bad input: one line on stderr, exit code 1


def test_render_zero_frames(tmp_path, tiny, capsys):
    code, _, err = run(capsys, "render", "--n", 0, "--out", tmp_path / "x", "--scene", tiny)
    assert code == 1
    assert "--n" in error_line(err)
    assert not (tmp_path / "x").exists()


def test_render_unknown_preset(tmp_path, capsys):
    code, _, err = run(capsys, "render", "--n", 2, "--scene", "nonexistent_preset",
                       "--out", tmp_path / "x")
    assert code == 1
    line = error_line(err)
    assert "nonexistent_preset" in line and "stomach" in line and "stomach_flat" in line


def test_render_scene_with_unknown_key(tmp_path, capsys):
    scene = tmp_path / "typo.toml"
    scene.write_text("[render]\nsppp = 2\n")
    code, _, err = run(capsys, "render", "--n", 2, "--scene", scene, "--out", tmp_path / "x")
    assert code == 1
    line = error_line(err)
    assert str(scene) in line and "render.sppp" in line
    assert "spp" in line.split("valid keys", 1)[1] and "exposure_level" in line


def test_render_scene_with_wrong_type(tmp_path, capsys):
    scene = tmp_path / "type.toml"
    scene.write_text('[camera]\nwidth = "48"\n')
    code, _, err = run(capsys, "render", "--n", 2, "--scene", scene, "--out", tmp_path / "x")
    assert code == 1
    assert "camera.width" in error_line(err)


def test_render_spp_zero(tmp_path, tiny, capsys):
    code, _, err = run(capsys, "render", "--n", 2, "--spp", 0, "--scene", tiny,
                       "--out", tmp_path / "x")
    assert code == 1
    assert "spp" in error_line(err)


def _unwritable_out(tmp_path: Path) -> Path:
    """An output folder that cannot be created: below a read-only folder, or, where the user
    can write anyway (root ignores modes), below a regular file."""
    ro = tmp_path / "readonly"
    ro.mkdir()
    ro.chmod(0o500)
    probe = ro / "probe"
    try:
        probe.mkdir()
    except OSError:
        return ro / "sub"
    probe.rmdir()
    afile = tmp_path / "afile"
    afile.write_text("not a folder")
    return afile / "seq"


def test_render_unwritable_output(tmp_path, tiny, capsys):
    out = _unwritable_out(tmp_path)
    try:
        code, _, err = run(capsys, "render", "--n", 2, "--size", "48x40", "--spp", 1,
                           "--out", out, "--scene", tiny, "--quiet")
    finally:
        (tmp_path / "readonly").chmod(0o700)
    assert code == 1
    line = error_line(err)
    assert str(out) in line
    assert not out.exists()


def test_info_missing_frame(copy_of, capsys):
    victim = copy_of / "rgb" / "000001.png"
    victim.unlink()
    code, _, err = run(capsys, "info", copy_of)
    assert code == 1
    assert str(victim) in error_line(err)
    assert "missing" in err


def test_info_truncated_depth(copy_of, capsys):
    victim = copy_of / "depth" / "000002.npy"
    data = victim.read_bytes()
    victim.write_bytes(data[: len(data) // 2])
    code, _, err = run(capsys, "info", copy_of)
    assert code == 1
    assert str(victim) in error_line(err)


def test_info_truncated_png(copy_of, capsys):
    victim = copy_of / "rgb" / "000000.png"
    data = victim.read_bytes()
    victim.write_bytes(data[:-20])
    code, _, err = run(capsys, "info", copy_of)
    assert code == 1
    assert str(victim) in error_line(err)


def test_info_nonexistent_path(tmp_path, capsys):
    missing = tmp_path / "nowhere"
    code, _, err = run(capsys, "info", missing)
    assert code == 1
    line = error_line(err)
    assert str(missing) in line and "does not exist" in line


def test_info_incomplete_sequence(copy_of, capsys):
    write_incomplete_marker(copy_of, {"config": "whatever"})
    code, _, err = run(capsys, "info", copy_of)
    assert code == 1
    assert "incomplete" in error_line(err)


@pytest.mark.parametrize("argv", [
    ["render", "--size", "48by40"],
    ["render", "--size", "4x4"],
    ["render", "--n", "three"],
    ["frobnicate"],
    [],
])
def test_argparse_errors_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(argv)
    assert e.value.code == 2
    assert capsys.readouterr().err.strip()


def test_keyboard_interrupt_exits_130(tmp_path, tiny, capsys, monkeypatch):
    import sim.generate

    def interrupted(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(sim.generate, "generate_sequence", interrupted)
    code, _, err = run(capsys, "render", "--n", 2, "--out", tmp_path / "x", "--scene", tiny)
    assert code == 130
    assert "resume" in err


# --------------------------------------------------------------------------------------------
# dataset


DATASET_ARGS = ["--n", 2, "--size", "40x32", "--spp", 1, "--quiet"]


def test_dataset_two_subjects(tmp_path, tiny, capsys):
    d = tmp_path / "D"
    code, stdout, err = run(capsys, "dataset", "--subjects", 2, "--out", d, "--scene", tiny,
                            *DATASET_ARGS)
    assert code == 0, err
    assert sorted(p.name for p in d.iterdir()) == ["subject_1", "subject_2"]
    lines = stdout.strip().splitlines()
    assert len(lines) == 2 and all(ln.startswith("wrote 2 frames to") for ln in lines)
    m1, m2 = fmt.read_meta(d / "subject_1"), fmt.read_meta(d / "subject_2")
    assert m1["source"]["seed"] == 1 and m2["source"]["seed"] == 2
    assert m1["source"]["config"] == m2["source"]["config"]
    p1, p2 = fmt.read_sequence(d / "subject_1").poses, fmt.read_sequence(d / "subject_2").poses
    assert not np.allclose(p1, p2)

    code, stdout, err = run(capsys, "info", d)
    assert code == 0, err
    assert "dataset of 2 sequences" in stdout and "4 frames" in stdout and "valid" in stdout
    assert "subject_1: 2 frames 40x32" in stdout and "subject_2: 2 frames 40x32" in stdout


def test_dataset_shard_renders_only_its_subjects(tmp_path, tiny, capsys):
    d = tmp_path / "D"
    code, stdout, err = run(capsys, "dataset", "--subjects", 2, "--shard", "1/2", "--out", d,
                            "--scene", tiny, *DATASET_ARGS)
    assert code == 0, err
    assert [p.name for p in d.iterdir()] == ["subject_2"]
    assert fmt.read_meta(d / "subject_2")["source"]["seed"] == 2
    assert len(stdout.strip().splitlines()) == 1


def _file_bytes(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def test_dataset_shards_together_equal_one_run_byte_for_byte(tmp_path, tiny, capsys):
    """The array-job recipe (docs/scenes.md): N jobs of the same command with --shard 0/N ...
    N-1/N into one folder give the files of a single run (here one with two worker processes,
    which must not change a byte either), meta.json included."""
    shards, single = tmp_path / "shards", tmp_path / "single"
    for i in range(3):
        code, _, err = run(capsys, "dataset", "--subjects", 4, "--shard", f"{i}/3", "--out", shards,
                           "--scene", tiny, *DATASET_ARGS)
        assert code == 0, err
    code, _, err = run(capsys, "dataset", "--subjects", 4, "--workers", 2, "--out", single,
                       "--scene", tiny, *DATASET_ARGS)
    assert code == 0, err
    got, want = _file_bytes(shards), _file_bytes(single)
    assert sorted({Path(k).parts[0] for k in want}) == [f"subject_{k}" for k in range(1, 5)]
    assert sorted(got) == sorted(want)
    assert [k for k in want if got[k] != want[k]] == []


def test_dataset_seed_offsets_subjects(tmp_path, tiny, capsys):
    d = tmp_path / "D"
    code, _, err = run(capsys, "dataset", "--subjects", 1, "--seed", 10, "--out", d,
                       "--scene", tiny, *DATASET_ARGS)
    assert code == 0, err
    assert fmt.read_meta(d / "subject_1")["source"]["seed"] == 11


@pytest.mark.parametrize("shard", ["3/2", "2/2", "-1/2", "1/0", "a/b", "1"])
def test_dataset_bad_shard_is_an_argparse_error(tmp_path, shard, capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["dataset", "--out", str(tmp_path / "D"), "--shard", shard])
    assert e.value.code == 2
    assert "shard" in capsys.readouterr().err
    assert not (tmp_path / "D").exists()


@pytest.mark.parametrize("flag", ["--subjects", "--workers", "--n"])
def test_dataset_counts_must_be_positive(tmp_path, flag, capsys):
    code, _, err = run(capsys, "dataset", "--out", tmp_path / "D", flag, 0)
    assert code == 1
    assert flag in error_line(err)
    assert not (tmp_path / "D").exists()


def test_dataset_with_process_pool(tmp_path, tiny, capsys):
    # Tests the process pool: --workers 2 renders the subjects in spawned worker processes.
    d = tmp_path / "D"
    code, stdout, err = run(capsys, "dataset", "--subjects", 2, "--workers", 2, "--out", d,
                            "--scene", tiny, *DATASET_ARGS)
    assert code == 0, err
    assert len(stdout.strip().splitlines()) == 2
    summary = validate(d)
    assert summary["kind"] == "dataset" and summary["count"] == 2
    assert {fmt.read_meta(d / n)["source"]["seed"] for n in ("subject_1", "subject_2")} == {1, 2}
    # the workers' files are the ones a single process writes, byte for byte (sampler seeds do
    # not depend on the process or its thread count)
    serial = tmp_path / "serial"
    code, _, err = run(capsys, "dataset", "--subjects", 2, "--out", serial, "--scene", tiny,
                       *DATASET_ARGS)
    assert code == 0, err
    names = sorted(str(p.relative_to(d)) for p in d.rglob("*") if p.is_file())
    assert names == sorted(str(p.relative_to(serial)) for p in serial.rglob("*") if p.is_file())
    for f in names:
        assert (d / f).read_bytes() == (serial / f).read_bytes(), f


# --------------------------------------------------------------------------------------------
# The installed command


def test_console_script_help():
    exe = VENV_BIN / "endosim"
    if not exe.exists():
        pytest.skip(f"console script not installed at {exe}")
    r = subprocess.run([str(exe), "--help"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    for sub in ("render", "dataset", "info", "preview"):
        assert sub in r.stdout


def test_the_console_script_and_python_m_cli_run_the_entry_point():
    """pyproject's `endosim` script names cli.entry.main, and pyproject installs every package."""
    import importlib
    import tomllib
    root = Path(__file__).resolve().parent.parent
    project = tomllib.loads((root / "pyproject.toml").read_text(encoding="utf-8"))
    module, _, name = project["project"]["scripts"]["endosim"].partition(":")
    assert getattr(importlib.import_module(module), name) is cli.entry.main
    packages = {p.parent.name for p in root.glob("*/__init__.py")}
    assert set(project["tool"]["setuptools"]["packages"]) == packages
    r = subprocess.run([sys.executable, "-m", "cli", "--help"], capture_output=True, text=True, timeout=60, cwd=root)
    assert r.returncode == 0 and r.stdout.startswith("usage: endosim "), r.stderr


def test_importing_the_cli_stays_light():
    code = ("import sys, endosim, cli, endosim.config, endosim.format; "
            "heavy = [m for m in ('mitsuba', 'drjit', 'torch', 'trimesh') if m in sys.modules]; "
            "print(heavy); sys.exit(1 if heavy else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60,
                       cwd=Path(__file__).resolve().parent.parent)
    assert r.returncode == 0, r.stdout + r.stderr
