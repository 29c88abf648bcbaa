"""One rule for the outputs that are not sequences (check, eval, vo, fuse, export-colmap,
preview, compare --figure): a command replaces its own earlier output of the same input, and
never what it did not make unless it was given --overwrite. No command writes inside its input.

Who made an output is recorded with it: a folder holds ``MADE_BY_FILE`` (JSON: the command and
its resolved inputs), a PNG file a text chunk of the same JSON (``PNG_KEY``). `claim_folder` and
`claim_file` are called before any work (by each command's argument check, in ``cli/``) and
refuse, in one line,

- a dangling symbolic link, a file where a folder is wanted or a folder where a file is;
- an output that is an input, or inside an input folder (it would change what is being read);
- an existing output that is not the same command's of the same inputs, unless ``overwrite``.

A folder that is missing, empty, or holds only what a killed writer left (temporary files, a
marker) is free. The claim they return is entered around the command (``cli.entry.main``):
it writes the marker before the first file, so an interrupted run is still its own and the
re-run replaces it; a command that fails before writing anything takes the marker (and a
folder it created) away again, leaving nothing behind. A file is stamped once it is written.
Either way only the files the command writes are replaced; nothing else is deleted.
(Sequence folders have their own rule, with resume: ``endosim.writer``.)
"""

from __future__ import annotations

import json
import os
import struct
import zlib
from pathlib import Path

from endosim import EndosimError

__all__ = [
    "MADE_BY_FILE", "PNG_KEY", "made_by", "refuse_unusable", "read_folder_marker", "Claim", "claim_folder",
    "claim_file", "png_stamp", "stamp_png",
]

MADE_BY_FILE = ".endosim-made-by.json"
PNG_KEY = "endosim-made-by"


def _shown(names: list[str]) -> str:
    return ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")


def made_by(command: str, inputs) -> dict:
    """The record of an output: the command and its inputs as absolute, resolved paths (so
    `check seq` and `check ./seq/` are the same input, and two folders both named seq are not)."""
    return {"command": command, "inputs": [str(Path(p).resolve()) for p in inputs if p is not None]}


def _describe(record: dict | None) -> str:
    if not record:
        return "something else"
    inputs = ", ".join(record.get("inputs") or []) or "no input"
    return f"the output of `endosim {record.get('command')}` of {inputs}"


def refuse_unusable(path: str | Path, inputs, flag: str = "--out") -> None:
    """Refuse an output `path` that is a dangling symbolic link, or is one of `inputs` or inside
    an input folder: no command writes into what it reads."""
    path = Path(path)
    if path.is_symlink() and not path.exists():
        raise EndosimError(f"{path}: is a symbolic link to {os.readlink(path)}, which does not exist; "
                           f"choose another {flag}")
    target = path.resolve()
    for inp in inputs:
        if inp is None:
            continue
        src = Path(inp).resolve()
        if target == src or (src.is_dir() and src in target.parents):
            where = "is" if target == src else "is inside"
            raise EndosimError(f"{flag} {path} {where} the input {inp}, which this command only reads; "
                               f"choose an {flag} outside it")


def _temp_name(name: str) -> bool:
    from endosim.atomic import is_temp_name  # here: endosim.atomic imports numpy
    return is_temp_name(name)


def read_folder_marker(path: Path) -> dict | None:
    try:
        record = json.loads((path / MADE_BY_FILE).read_text())
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) else None


class Claim:
    """An output a command may write (see the module docstring); a context manager around the
    command's work. `folder`: a folder with a marker file (`marker`, holding `record`), else a
    PNG stamped when written."""

    def __init__(self, path: Path, record: dict, folder: bool, marker: str = MADE_BY_FILE):
        self.path, self.record, self.folder, self.marker = Path(path), record, folder, marker

    def __enter__(self) -> Claim:
        if not self.folder:
            return self
        # the topmost folder this claim creates, so that a failed command can take it away again
        self._created = next((p for p in reversed([self.path, *self.path.parents]) if not p.exists()), None)
        marker = self.path / self.marker
        self._before = _snapshot(self.path, self.marker)
        self._old_marker = marker.read_bytes() if marker.is_file() else None
        from endosim.atomic import atomic_write_bytes
        atomic_write_bytes(marker, (json.dumps(self.record, indent=2) + "\n").encode())
        return self

    def __exit__(self, kind, error, tb) -> None:
        if not self.folder:
            if kind is None and self.path.is_file():
                stamp_png(self.path, self.record)
            return
        if kind is None or _snapshot(self.path, self.marker) != self._before:
            return                      # it wrote something: the marker says whose it is
        # failed before writing anything: leave the folder as it was
        marker = self.path / self.marker
        if self._old_marker is None:
            marker.unlink(missing_ok=True)
        else:
            marker.write_bytes(self._old_marker)
        folder = self.path
        while self._created is not None and folder.is_dir() and not any(folder.iterdir()):
            folder.rmdir()
            if folder == self._created:
                break
            folder = folder.parent


def _snapshot(path: Path, marker: str) -> dict:
    """Names and modification times under `path` (its marker left out)."""
    if not path.is_dir():
        return {}
    return {str(p.relative_to(path)): p.lstat().st_mtime_ns for p in path.rglob("*")
            if p.relative_to(path) != Path(marker)}


def claim_folder(path: str | Path, overwrite: bool, flag: str = "--out", command: str = "",
                 inputs=()) -> Claim:
    """Refuse `path` as `command`'s output folder of `inputs` (the module docstring's rules)."""
    path = Path(path)
    record = made_by(command, inputs)
    refuse_unusable(path, record["inputs"], flag)
    if path.exists() and not path.is_dir():
        raise EndosimError(f"{path}: exists and is not a folder; choose another {flag}")
    if path.is_dir() and not overwrite:
        present = sorted(p.name for p in path.iterdir() if p.name != MADE_BY_FILE and not _temp_name(p.name))
        found = read_folder_marker(path)
        if present and found != record:
            what = f"holds {_describe(found)}" if found else f"is not empty (holds {_shown(present)})"
            raise EndosimError(f"{path}: folder {what}; pass --overwrite to replace what this command "
                               f"writes there, or choose another {flag}")
    return Claim(path, record, folder=True)


def claim_file(path: str | Path, overwrite: bool, flag: str = "-o", command: str = "", inputs=()) -> Claim:
    """Refuse `path` as `command`'s output PNG of `inputs` (the module docstring's rules)."""
    path = Path(path)
    record = made_by(command, inputs)
    refuse_unusable(path, record["inputs"], flag)
    if path.is_dir():
        raise EndosimError(f"{path}: is a folder; {flag} names the file to write")
    if path.exists() and not overwrite:
        found = png_stamp(path)
        if found != record:
            what = f"holds {_describe(found)}" if found else "exists"
            raise EndosimError(f"{path}: {what}; pass --overwrite to replace it, or choose another {flag}")
    return Claim(path, record, folder=False)


# -- PNG text chunks: a stamp that travels with the file and changes no pixel

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def _chunks(data: bytes):
    """(type, body, start, end) of every chunk of a PNG file's bytes; stops at damage."""
    pos = len(_PNG_SIGNATURE)
    while pos + 12 <= len(data):
        length, kind = struct.unpack(">I4s", data[pos:pos + 8])
        end = pos + 12 + length
        if end > len(data):
            return
        yield kind, data[pos + 8:pos + 8 + length], pos, end
        pos = end


def png_stamp(path: Path) -> dict | None:
    """The record stamped into a PNG by `stamp_png`, or None (not a PNG, or no stamp)."""
    try:
        data = Path(path).read_bytes()
    except OSError:
        return None
    if not data.startswith(_PNG_SIGNATURE):
        return None
    for kind, body, _, _ in _chunks(data):
        key, _, text = body.partition(b"\0")
        if kind == b"tEXt" and key == PNG_KEY.encode():
            try:
                record = json.loads(text.decode("latin-1"))
            except ValueError:
                return None
            return record if isinstance(record, dict) else None
    return None


def stamp_png(path: Path, record: dict) -> None:
    """Put `record` into the PNG at `path` as a tEXt chunk (before IEND, replacing an older
    stamp); the file is rewritten atomically. Not a PNG: left as it is."""
    data = Path(path).read_bytes()
    if not data.startswith(_PNG_SIGNATURE):
        return
    body = PNG_KEY.encode() + b"\0" + json.dumps(record).encode("ascii")   # json escapes the rest
    chunk = struct.pack(">I", len(body)) + b"tEXt" + body + struct.pack(">I", zlib.crc32(b"tEXt" + body))
    kept, iend = [_PNG_SIGNATURE], None
    for kind, b, start, end in _chunks(data):
        if kind == b"IEND":
            iend = data[start:end]
        elif not (kind == b"tEXt" and b.partition(b"\0")[0] == PNG_KEY.encode()):
            kept.append(data[start:end])
    if iend is None:
        return
    from endosim.atomic import atomic_write_bytes
    atomic_write_bytes(path, b"".join(kept) + chunk + iend)
