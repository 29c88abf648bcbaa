"""One rule for the outputs that are not sequences (export-colmap, eval, vo, fuse, preview):
a command never replaces what is already there unless it was given --overwrite.

`claim_folder` is called before any work: a folder that is missing or empty is fine (it is
created when the first file is written); a non-empty one is refused unless `overwrite`, naming
what is in it. `claim_file` does the same for a single file. With `overwrite`, only the files the
command writes are replaced; nothing else in the folder is deleted. (Sequence folders have their
own rule, with resume: sim/generate.py and real/adapters.py.)
"""

from __future__ import annotations

from pathlib import Path

from endosim import EndosimError


def _shown(names: list[str]) -> str:
    return ", ".join(names[:3]) + (f" and {len(names) - 3} more" if len(names) > 3 else "")


def claim_folder(path: str | Path, overwrite: bool, flag: str = "--out") -> Path:
    """Refuse `path` if it is a file, or a non-empty folder without `overwrite`."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise EndosimError(f"{path}: exists and is not a folder; choose another {flag}")
    if path.is_dir() and not overwrite:
        present = sorted(p.name for p in path.iterdir())
        if present:
            raise EndosimError(f"{path}: folder is not empty (holds {_shown(present)}); pass --overwrite "
                               f"to replace what this command writes there, or choose another {flag}")
    return path


def claim_file(path: str | Path, overwrite: bool, flag: str = "-o") -> Path:
    """Refuse `path` if it is a folder, or an existing file without `overwrite`."""
    path = Path(path)
    if path.is_dir():
        raise EndosimError(f"{path}: is a folder; {flag} names the file to write")
    if path.exists() and not overwrite:
        raise EndosimError(f"{path}: exists; pass --overwrite to replace it, or choose another {flag}")
    return path
