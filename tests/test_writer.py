"""endosim.writer.SequenceWriter: the folder lock, the fingerprint refusal, resume and the
cleaning of what a killed writer left. (That every writer's bytes are unchanged by it:
test_writer_bytes.py.)"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import cli
from endosim import EndosimError, format as fmt
from endosim.outputs import MADE_BY_FILE
from endosim.validate import validate
from endosim.writer import LOCK_FILE, FolderLock, SequenceWriter, write_incomplete_marker, write_sequence

H, W = 12, 16
K = [[20.0, 0.0, 7.5], [0.0, 20.0, 5.5], [0.0, 0.0, 1.0]]


def small_sequence(seq: Path, n: int = 2, value: int = 7, **kw) -> dict:
    meta = fmt.make_meta(frames=n, width=W, height=H, K=K, fps=30.0, light={}, source={"value": value})
    write_sequence(seq, rgbs=[np.full((H, W, 3), value, np.uint8)] * n,
                   depths=[np.full((H, W), 10.0, np.float32)] * n, timestamps=np.arange(n) / 30.0,
                   poses=np.tile(np.eye(4), (n, 1, 1)), meta=meta, **kw)
    return meta


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


# --------------------------------------------------------------------------------------------
# The lock


def test_second_writer_is_refused_naming_the_pid_of_the_first(tmp_path):
    seq = tmp_path / "seq"
    small_sequence(seq)
    before = snapshot(seq)
    with FolderLock(seq):
        assert (seq / LOCK_FILE).read_text() == f"{os.getpid()}\n"
        with pytest.raises(EndosimError, match=rf"another process \(pid {os.getpid()}\) is writing"):
            small_sequence(seq, value=9, overwrite=True)
    assert snapshot(seq) == before                  # refused before anything was touched
    assert not (seq / LOCK_FILE).exists()           # the holder removes it on release
    small_sequence(seq, value=9, overwrite=True)    # free again
    assert fmt.read_meta(seq)["source"]["value"] == 9


def test_render_with_overwrite_is_refused_while_another_writes(tmp_path, capsys):
    """The issue's scenario: `endosim render ... --out C &`, then 3 s later the same with
    another seed and --overwrite. The first render holds the lock for as long as it runs;
    here the test holds it, so the outcome does not depend on timing."""
    out = tmp_path / "C"
    small_sequence(out)
    before = snapshot(out)
    with FolderLock(out):
        code = cli.main(["render", "--n", "3", "--size", "32x24", "--spp", "1", "--seed", "2",
                         "--out", str(out), "--overwrite", "--quiet"])
    assert code == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert err.startswith(f"endosim: error: {out}: another process (pid {os.getpid()})")
    assert snapshot(out) == before


HOLDER = """
import sys
from endosim.writer import FolderLock
lock = FolderLock(sys.argv[1]).acquire()
print("locked", flush=True)
sys.stdin.read()
"""


def start_holder(folder: Path) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(Path(__file__).parents[1]),
                                                                      os.environ.get("PYTHONPATH")]))}
    p = subprocess.Popen([sys.executable, "-c", HOLDER, str(folder)], stdin=subprocess.PIPE,
                         stdout=subprocess.PIPE, text=True, env=env)
    assert p.stdout.readline() == "locked\n"
    return p


def test_a_lock_held_by_another_process_names_it_and_dies_with_it(tmp_path):
    seq = tmp_path / "seq"
    seq.mkdir()
    holder = start_holder(seq)
    try:
        with pytest.raises(EndosimError, match=rf"\(pid {holder.pid}\)"):
            small_sequence(seq)
        assert list(seq.iterdir()) == [seq / LOCK_FILE]
    finally:
        holder.send_signal(signal.SIGKILL)      # killed: no chance to clean up
        holder.wait(timeout=30)
    assert (seq / LOCK_FILE).exists()           # the file stays, but it locks nothing
    small_sequence(seq)
    validate(seq)
    assert not (seq / LOCK_FILE).exists()


# --------------------------------------------------------------------------------------------
# Preparing the folder


def test_refusal_lists_the_keys_that_differ(tmp_path):
    seq = tmp_path / "seq"
    seq.mkdir()
    write_incomplete_marker(seq, {"a": 1, "cfg": {"spp": 2, "size": [8, 8]}, "gone": 0})
    before = snapshot(seq)
    with pytest.raises(EndosimError, match=r"interrupted sequence made with a different config "
                                           r"\(cfg\.spp, gone, new\); pass --overwrite"):
        SequenceWriter(seq, {"a": 1, "cfg": {"spp": 4, "size": (8, 8)}, "new": 1}).begin()
    assert snapshot(seq) == before


def test_resume_keeps_frames_and_removes_a_killed_writers_temp_files(tmp_path):
    seq = tmp_path / "seq"
    fp = {"seed": 1}
    w = SequenceWriter(seq, fp, resume=True).begin()
    w.write_frame(0, np.zeros((H, W, 3), np.uint8), np.ones((H, W), np.float32))
    w.close()                                           # as if killed after frame 0
    litter = [seq / "rgb" / f".000001.png.tmp-{os.getpid() + 1}.png",
              seq / "depth" / ".000001.npy.tmp-4242.npy", seq / ".meta.json.tmp-77.json"]
    for p in litter:
        p.write_bytes(b"half")
    keep = seq / "rgb" / "notes.tmp"                  # not a temp name of ours
    keep.write_text("mine")
    with SequenceWriter(seq, fp, resume=True) as again:
        assert not again.complete
        assert again.has_frame(0) and not again.has_frame(1)
    assert not any(p.exists() for p in litter)
    assert keep.read_text() == "mine"


def test_without_resume_an_interrupted_run_is_redone(tmp_path):
    seq = tmp_path / "seq"
    w = SequenceWriter(seq, {"seed": 1}).begin()
    w.write_frame(0, np.zeros((H, W, 3), np.uint8), np.ones((H, W), np.float32))
    w.close()
    with SequenceWriter(seq, {"seed": 1}) as again:
        assert not again.has_frame(0)
        assert json.loads((seq / fmt.INCOMPLETE_MARKER).read_text()) == {"seed": 1}


def test_finished_output_is_complete_only_with_a_meta_fingerprint(tmp_path):
    seq = tmp_path / "seq"
    meta = small_sequence(seq)
    before = snapshot(seq)
    with SequenceWriter(seq, {"v": 7}, meta_fingerprint=lambda m: {"v": m["source"]["value"]}) as w:
        assert w.complete
    (seq / MADE_BY_FILE).unlink()          # as a sequence written before the record existed
    before = snapshot(seq)
    with pytest.raises(EndosimError, match="already holds a finished sequence; pass --overwrite"):
        SequenceWriter(seq, meta).begin()
    assert snapshot(seq) == before


def test_a_finished_output_that_records_its_fingerprint_is_redone_by_the_same_job_only(tmp_path):
    """An import or prediction run again (same fingerprint) replaces its own finished output: its
    source may have changed since, so it is redone, not called complete. Another job is refused."""
    seq = tmp_path / "seq"
    meta = small_sequence(seq)                       # write_sequence: no meta_fingerprint, so recorded
    assert json.loads((seq / MADE_BY_FILE).read_text()) == json.loads(json.dumps(meta))
    (seq / "notes.txt").write_text("mine")
    with SequenceWriter(seq, meta) as again:
        assert not again.complete and not (seq / "rgb").exists() and fmt.is_incomplete(seq)
    assert (seq / "notes.txt").read_text() == "mine"
    small_sequence(seq)
    before = snapshot(seq)
    with pytest.raises(EndosimError, match="made with a different config"):
        SequenceWriter(seq, {"importer": "another"}).begin()
    assert snapshot(seq) == before


def test_overwrite_deletes_only_the_formats_files(tmp_path):
    seq = tmp_path / "seq"
    small_sequence(seq, n=3)
    (seq / "notes.txt").write_text("mine")
    small_sequence(seq, n=1, overwrite=True)
    assert sorted(snapshot(seq)) == [MADE_BY_FILE, "depth/000000.npy", "meta.json", "notes.txt", "poses.txt",
                                     "rgb/000000.png"]
    validate(seq)


def test_a_folder_that_holds_no_sequence_is_never_touched(tmp_path):
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "x.txt").write_text("someone else's")
    for overwrite in (False, True):
        with pytest.raises(EndosimError, match="not empty and holds no endosim sequence"):
            SequenceWriter(busy, {}, overwrite=overwrite).begin()
    assert [p.name for p in busy.iterdir()] == ["x.txt"]    # no lock file either
