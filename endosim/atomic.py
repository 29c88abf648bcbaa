"""Atomic file writes: a file appears under its final name complete or not at all.

Every file endosim writes (sequence files, checkpoints, metrics, figures) goes through
:func:`atomic_path`. A writer killed midway leaves at most a hidden temporary file named
``.<name>.tmp-<pid><suffix>`` next to the target; :func:`is_temp_name` recognises such names, so
the one who resumes the job can delete them (``endosim.writer`` does).
"""

from __future__ import annotations

import contextlib
import os
import re
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from endosim import EndosimError

__all__ = ["os", "temp_path", "is_temp_name", "atomic_path", "atomic_write_bytes", "json_default"]

# .<name>.tmp-<pid><suffix>, possibly followed by the ".npy" np.save appends (see atomic_path)
_TEMP_NAME = re.compile(r"\..+\.tmp-\d+(\.[^.]+)*")


def temp_path(path: Path) -> Path:
    """The temporary name :func:`atomic_path` writes ``path`` under in this process."""
    return path.with_name(f".{path.name}.tmp-{os.getpid()}{path.suffix}")


def is_temp_name(name: str) -> bool:
    """True for the name of a temporary file of :func:`atomic_path` (any process)."""
    return _TEMP_NAME.fullmatch(name) is not None


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, durable: bool = True) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; move it onto ``path`` only if the block succeeds.

    The temporary name is ``.<name>.tmp-<pid><suffix>``: hidden, unique per process, and ending
    in the target's suffix so that writers which look at the extension (Pillow picks the
    encoder from it, ``np.save`` appends ``.npy`` when it is missing) behave as for the target.
    If the writer still appended ``.npy`` (a target without that suffix) the appended file is
    the one moved. On any exception the temporary file is removed and the old ``path``, if any,
    is left untouched. The parent folder is created if needed.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temp_path(path)
    candidates = [tmp] if tmp.suffix == ".npy" else [tmp, tmp.with_name(tmp.name + ".npy")]
    try:
        yield tmp
        written = next((p for p in candidates if p.exists()), None)
        if written is None:
            raise EndosimError(f"{path}: the writer produced no file at {tmp}")
        # fsync before the rename, so that after a power loss the final name holds either the
        # old content or the complete new one, never an empty file. Frame files skip it
        # (durable=False): a killed process still never leaves a partial file under the final
        # name, and the fsync would cost ~5% of render time.
        if durable:
            with open(written, "rb+") as f:
                os.fsync(f.fileno())
        os.replace(written, path)
    except BaseException as e:
        for p in candidates:
            with contextlib.suppress(OSError):
                p.unlink()
        if isinstance(e, OSError) and (not e.filename or str(e.filename) in map(str, candidates)):
            # a full disk shows up in the writer's f.write(), which names no file, and a folder
            # one may not write in names the temporary file: name the file being written
            raise OSError(e.errno, e.strerror or str(e), str(path)) from e
        raise


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def json_default(obj: Any) -> Any:
    """Let numpy arrays/scalars and paths into JSON (configs and K often carry them)."""
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise TypeError(f"{type(obj).__name__} is not JSON serialisable")
