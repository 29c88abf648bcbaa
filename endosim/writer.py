"""The format's write protocol (docs/design.md, "Write protocol"): SequenceWriter, the one way an
output folder of sequences is written, the incomplete marker and made-by record it keeps, and
:func:`write_sequence` for a whole sequence at once. Every file goes through endosim.format's
codecs; this module is built on that one, never the other way round.

The renderer (sim/generate.py), the importers (real/), reference and predict all write through
it, in this order:

1. **lock** ``<out>/.endosim.lock`` with an exclusive ``fcntl.flock``; the file holds the
   writer's PID. The OS drops the lock when the process dies, so a killed writer leaves no
   stale lock, and a second writer of the same folder is refused naming the first one's PID.
2. **prepare** ``out`` by what it holds (itself and its ``part_NN`` folders), comparing the
   *fingerprint* (what must match for an existing folder to be this output) with the one in
   the incomplete marker, or with a finished sequence's (``meta_fingerprint`` of its meta.json):

   - missing or empty: ready;
   - holding files but no sequence: refused, never touched (not even with ``overwrite``);
   - finished with the same fingerprint: :attr:`SequenceWriter.complete`, nothing to do (a
     render: its meta.json says what made it); a finished import or prediction, whose
     fingerprint its ``MADE_BY_FILE`` records, is redone (its source may have changed);
   - interrupted with the same fingerprint: resumed (``resume=True``: frames already written
     are kept) or redone from the start;
   - anything else: refused naming the keys that differ; with ``overwrite`` replaced, deleting
     only the names the format owns (``format.FORMAT_DIRS``, ``format.FORMAT_FILES``).

   Temporary files a killed writer left (``endosim.atomic.is_temp_name``) are deleted.
3. **mark** every sequence folder with the incomplete marker (holding the fingerprint) before
   any frame is written: until it is removed, readers refuse the folder and a re-run resumes.
4. **frames, poses, mesh**, each file atomically (the format's writers); with optional channels
   the normals go with their frame (``write_frame``), flow and occlusion after all frames
   (``write_motion``: they need the next frame's depth).
5. **finish(meta)**: meta.json, then the marker is removed. Closing releases the lock.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import re
import shutil
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from endosim import EndosimError, format as fmt
from endosim.atomic import is_temp_name, json_default
from endosim.outputs import MADE_BY_FILE

__all__ = [
    "LOCK_FILE", "write_incomplete_marker", "remove_incomplete_marker", "read_incomplete_marker", "write_made_by",
    "read_made_by", "FolderLock", "SequenceFolder", "SequenceWriter", "write_sequence", "differences", "our_folders",
    "remove_format_files",
]

LOCK_FILE = ".endosim.lock"
# Sub-sequences of one output (a reference import split at unregistered images): OUT/part_NN.
PART_PATTERN = re.compile(r"part_\d+")


def write_incomplete_marker(seq: str | os.PathLike, config: Any) -> Path:
    """Mark ``seq`` as being rendered; ``config`` (JSON-able) is what a resume should re-render."""
    path = Path(seq) / fmt.INCOMPLETE_MARKER
    fmt.write_json_object(path, config)
    return path


def remove_incomplete_marker(seq: str | os.PathLike) -> None:
    """Mark ``seq`` complete (call after its last file is written); no error if already absent."""
    with contextlib.suppress(FileNotFoundError):
        (Path(seq) / fmt.INCOMPLETE_MARKER).unlink()


def read_incomplete_marker(seq: str | os.PathLike) -> dict:
    """The config an interrupted render was writing (what :func:`write_incomplete_marker` got)."""
    return fmt.read_json_object(Path(seq) / fmt.INCOMPLETE_MARKER)


def write_made_by(seq: str | os.PathLike, fingerprint: Any) -> None:
    """Record the fingerprint a finished sequence was written with (``MADE_BY_FILE``)."""
    fmt.write_json_object(Path(seq) / MADE_BY_FILE, fingerprint)


def read_made_by(seq: str | os.PathLike) -> Any:
    """What :func:`write_made_by` recorded, or None (none recorded, or unreadable)."""
    try:
        return json.loads((Path(seq) / MADE_BY_FILE).read_text())
    except (OSError, ValueError):
        return None


class FolderLock:
    """An exclusive OS lock on ``<folder>/LOCK_FILE`` (``fcntl.flock``), refused at once when
    another process holds it. The lock file is deleted on release; one a killed process left
    behind holds no lock and is simply taken over."""

    def __init__(self, folder: str | os.PathLike):
        self.folder = Path(folder)
        self.path = self.folder / LOCK_FILE
        self._fd: int | None = None

    def acquire(self) -> FolderLock:
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _recorded_pid(fd)
                os.close(fd)
                raise EndosimError(f"{self.folder}: another process ({holder}) is writing this folder; "
                                   "wait for it to finish, or stop it (a re-run then resumes)") from None
            except BaseException:
                os.close(fd)
                raise
            # The holder before us deletes the file on release, maybe between our open and our
            # flock: then we hold a file no one else finds, and a third writer could lock a new
            # one. Only a lock on the file that is at the path counts.
            try:
                current = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except FileNotFoundError:
                current = False
            if current:
                break
            os.close(fd)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()   # while still holding it (see acquire)
        os.close(self._fd)
        self._fd = None

    def __enter__(self) -> FolderLock:
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def _recorded_pid(fd: int) -> str:
    os.lseek(fd, 0, os.SEEK_SET)
    text = os.read(fd, 32).decode("ascii", "replace").strip()
    return f"pid {text}" if text.isdigit() else "its pid not yet recorded"


class SequenceFolder:
    """One sequence folder being written (marked incomplete by :meth:`SequenceWriter.begin`)."""

    def __init__(self, path: Path, fingerprint: dict, record: bool = False):
        self.path = path
        self.fingerprint = fingerprint
        self.record = record        # finish() records the fingerprint (write_made_by)

    def has_frame(self, i: int, depth: bool = True, normals: bool = False) -> bool:
        """Frame ``i``'s files are there (from a run this one resumes)."""
        return (fmt.rgb_path(self.path, i).exists() and (not depth or fmt.depth_path(self.path, i).exists())
                and (not normals or fmt.channel_path(self.path, fmt.NORMALS, i).exists()))

    def write_frame(self, i: int, rgb: np.ndarray, depth: np.ndarray | None = None,
                    normals: np.ndarray | None = None) -> None:
        """Frame ``i``: depth (H, W) float32 mm first (None: a sequence without depth), its
        normals (H, W, 3) float32 if given, then rgb (so rgb's presence means the frame is whole)."""
        if depth is not None:
            fmt.write_depth(self.path, i, depth)
        if normals is not None:
            fmt.write_normals(self.path, i, normals)
        fmt.write_rgb(self.path, i, rgb)

    def has_motion(self, i: int, channels: tuple[str, ...]) -> bool:
        """Frame ``i``'s files of the motion channels (flow, occlusion) among ``channels`` are there."""
        return all(fmt.channel_path(self.path, c, i).exists() for c in channels if c in (fmt.FLOW, fmt.OCCLUSION))

    def write_motion(self, i: int, flow: np.ndarray | None, occlusion: np.ndarray | None) -> None:
        """Frame ``i``'s flow to frame i + 1 and its occlusion codes (each None: not wanted)."""
        if flow is not None:
            fmt.write_flow(self.path, i, flow)
        if occlusion is not None:
            fmt.write_occlusion(self.path, i, occlusion)

    def write_poses(self, timestamps: np.ndarray, poses: np.ndarray) -> None:
        fmt.write_poses(self.path, timestamps, poses)

    def write_mesh(self, vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray | None = None) -> None:
        fmt.write_mesh(self.path, vertices, faces, uv)

    @property
    def has_mesh(self) -> bool:
        return (self.path / fmt.MESH_FILE).exists()

    def finish(self, meta: dict) -> Path:
        """The last step: meta.json, then the incomplete marker goes."""
        fmt.write_meta(self.path, meta)
        if self.record:
            write_made_by(self.path, self.fingerprint)
        remove_incomplete_marker(self.path)
        return self.path


class SequenceWriter(SequenceFolder):
    """Writes the output folder ``out``: one sequence (``parts`` 1), or a dataset of ``parts``
    sequences ``out/part_01`` ... (:attr:`parts`). See the module docstring for the protocol.

    fingerprint: JSON-able; what a re-run must match to resume (kept in the marker).
    overwrite: replace an output made otherwise. resume: keep the frames of an interrupted run
    of the same fingerprint (else they are redone). meta_fingerprint: the fingerprint of a
    finished sequence from its meta.json (None: a finished output is never "the same", so a
    re-run needs ``overwrite``).

    Use as a context manager (``with SequenceWriter(...) as w``), or :meth:`begin` and
    :meth:`close`. The writer methods of one sequence (``write_frame``, ``finish`` ...) act on
    ``out`` itself; with several parts use those of :attr:`parts`.
    """

    def __init__(self, out: str | os.PathLike, fingerprint: Any, *, overwrite: bool = False,
                 resume: bool = False, meta_fingerprint: Callable[[dict], Any] | None = None,
                 parts: int = 1):
        if parts < 1:
            raise ValueError(f"parts must be at least 1, got {parts}")
        out = Path(out)
        try:   # as the marker will hold it (tuples become lists ...), so the comparison is fair
            fingerprint = json.loads(json.dumps(fingerprint, default=json_default))
        except (TypeError, ValueError) as e:
            raise fmt.FormatError(f"{out / fmt.INCOMPLETE_MARKER}: cannot be written as JSON ({e})") from e
        super().__init__(out, fingerprint, record=meta_fingerprint is None)
        self.out = self.path
        self.overwrite = overwrite
        self.resume = resume
        self.meta_fingerprint = meta_fingerprint
        self.complete = False
        self.parts = [self] if parts == 1 else [
            SequenceFolder(self.out / f"part_{k:0{max(2, len(str(parts)))}d}", self.fingerprint, self.record)
            for k in range(1, parts + 1)]
        self._lock = FolderLock(self.out)

    def __enter__(self) -> SequenceWriter:
        return self.begin()

    def __exit__(self, *exc) -> None:
        self.close()

    def begin(self) -> SequenceWriter:
        """Lock, prepare and mark the output; afterwards :attr:`complete` says if there is nothing to do."""
        _refuse_foreign(self.out)   # before anything is created there
        try:
            self.out.mkdir(parents=True, exist_ok=True)
            self._lock.acquire()
        except OSError as e:
            raise EndosimError(f"{self.out}: cannot write there ({e.strerror})") from None
        try:
            self.complete = self._prepare()
            if not self.complete:
                for part in self.parts:   # all marked before any is written: a crash leaves markers
                    part.path.mkdir(exist_ok=True)
                    write_incomplete_marker(part.path, self.fingerprint)
        except BaseException:
            self.close()
            raise
        return self

    def close(self) -> None:
        """Release the lock (the marker stays if the output was not finished)."""
        self._lock.release()

    def _prepare(self) -> bool:
        """Make ``out`` ready (the rules of the module docstring); True if it is complete already."""
        _refuse_foreign(self.out)   # again, now under the lock
        ours = our_folders(self.out)
        for folder in [self.out] + [p for p in ours if p != self.out]:
            _remove_temp_files(folder)
        if not ours:
            return False
        interrupted = [p for p in ours if fmt.is_incomplete(p)]
        try:
            if interrupted:
                existing = [read_incomplete_marker(p) for p in interrupted]
            elif self.meta_fingerprint is not None:
                existing = [self.meta_fingerprint(fmt.read_meta(p)) for p in ours]
            else:                      # finished: MADE_BY_FILE says by what (None: no record, or not ours)
                existing = [read_made_by(p) for p in ours]
                existing = None if None in existing else existing
        except fmt.FormatError:
            if not self.overwrite:
                raise
            existing = None            # damaged: overwrite replaces it
        same = existing is not None and all(e == self.fingerprint for e in existing)
        if same and not interrupted and self.meta_fingerprint is not None:
            return True
        if not (same or self.overwrite):
            if existing is None:
                raise EndosimError(f"{self.out}: already holds a finished sequence; pass --overwrite to "
                                   "replace it (only the format's own files are deleted), or choose another --out")
            other = next(e for e in existing if e != self.fingerprint)
            diff = ", ".join(differences(other, self.fingerprint)) or "unknown fields"
            what = "an interrupted sequence" if interrupted else "a sequence"
            raise EndosimError(f"{self.out}: holds {what} made with a different config ({diff}); "
                               "pass --overwrite to replace it, or choose another --out")
        if not (same and self.resume and interrupted):
            for folder in ours:
                remove_format_files(folder)
                if folder != self.out and not any(folder.iterdir()):
                    folder.rmdir()
        return False


def write_sequence(
    seq: str | os.PathLike,
    *,
    rgbs: Iterable[np.ndarray],
    depths: Iterable[np.ndarray],
    timestamps: np.ndarray,
    poses: np.ndarray,
    meta: dict,
    overwrite: bool = False,
) -> Path:
    """Write a whole sequence: frames (H, W, 3) uint8 and (H, W) float32 mm, poses (N, 4, 4).

    Through :class:`SequenceWriter`: the folder carries ``format.INCOMPLETE_MARKER``
    (holding ``meta``) until everything is written, so a crash midway leaves a sequence that
    readers refuse rather than a short one; a folder holding another sequence is replaced
    only with ``overwrite``.
    """
    seq = Path(seq)
    n = int(meta["frames"])
    with SequenceWriter(seq, meta, overwrite=overwrite) as w:
        count = 0
        for i, (rgb, depth) in enumerate(zip(rgbs, depths, strict=True)):
            w.write_frame(i, rgb, depth)
            count += 1
        if count != n:
            raise fmt.FormatError(f"{seq / fmt.META_FILE}: frames is {n} but {count} frames were given")
        w.write_poses(timestamps, poses)
        w.finish(meta)
    return seq


def differences(a: Any, b: Any, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two nested dicts (``config.render.spp``)."""
    if not (isinstance(a, dict) and isinstance(b, dict)):
        return [] if a == b else [prefix.rstrip(".") or "fingerprint"]
    out = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += differences(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k}")
    return out


def our_folders(out: Path) -> list[Path]:
    """``out`` and its ``part_NN`` folders that hold a sequence, finished or interrupted."""
    if not out.is_dir():
        return []
    candidates = [out] + sorted(p for p in out.iterdir() if p.is_dir() and PART_PATTERN.fullmatch(p.name))
    return [p for p in candidates if fmt.is_sequence(p) or fmt.is_incomplete(p)]


def _refuse_foreign(out: Path) -> None:
    """Refuse a file, or a folder with something in it but no sequence (a lock file and
    temporary files a killed writer left are not "something")."""
    if out.is_symlink() and not out.exists():
        raise EndosimError(f"{out}: is a symbolic link to {os.readlink(out)}, which does not exist; "
                           "choose another --out")
    if out.exists() and not out.is_dir():
        raise EndosimError(f"{out}: exists and is not a folder")
    if out.is_dir() and not our_folders(out) and any(
            p.name != LOCK_FILE and not is_temp_name(p.name) for p in out.iterdir()):
        raise EndosimError(f"{out}: folder is not empty and holds no endosim sequence; choose another --out")


def remove_format_files(folder: Path) -> None:
    """Delete the names the sequence format owns in ``folder``; anything else survives."""
    for name in fmt.FORMAT_DIRS:
        shutil.rmtree(folder / name, ignore_errors=True)
    for name in fmt.FORMAT_FILES:
        (folder / name).unlink(missing_ok=True)


def _remove_temp_files(folder: Path) -> None:
    """Temporary files of a killed writer (only ever called under the lock: none is live)."""
    for d in (folder, *(folder / name for name in fmt.FORMAT_DIRS)):
        if d.is_dir():
            for p in d.iterdir():
                if is_temp_name(p.name) and p.is_file():
                    p.unlink(missing_ok=True)
