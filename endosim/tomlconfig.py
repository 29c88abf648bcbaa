"""TOML files -> frozen dataclasses: the generic part of the scene loader (endosim/config.py
holds the schema).

A file may name a `base` file it is applied on top of (tables merged key by key), checked
against dataclass annotations (int, float, str and tuples of them, as strings because modules
use `from __future__ import annotations`). Unknown or missing keys are errors that list the
valid ones, so a typo never passes silently.
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Any, Callable

from endosim import EndosimError

__all__ = [
    "ConfigError", "read_toml", "merge", "resolve", "as_tuple", "plain", "check_type", "split_top", "build", "replace",
]


class ConfigError(EndosimError):
    pass


def read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{path}: not valid TOML ({e})") from None
    except UnicodeDecodeError as e:      # TOML is UTF-8 by definition
        raise ConfigError(f"{path}: not UTF-8 text (byte {e.start}), so not a TOML file") from None


def merge(base: dict, over: dict) -> dict:
    """`over` applied on top of `base`: tables merge key by key, any other value replaces."""
    out = dict(base)
    for k, v in over.items():
        out[k] = merge(base[k], v) if isinstance(v, dict) and isinstance(base.get(k), dict) else v
    return out


def resolve(path: Path, locate: Callable[[str], Path],
            default_base: Callable[[Path, dict], Path | None],
            combine: Callable[[Path, dict, dict], dict] = lambda path, base, data: merge(base, data),
            seen: tuple[Path, ...] = ()) -> dict:
    """The file merged on top of its base chain.

    locate: a `base` value (a name) -> its file; a `base` ending in .toml is a path, relative
    to the file that names it. default_base(path, data): the base of a file that names none,
    or None for a root file (complete by itself). combine(path, base, data): the merge (the
    caller may check that the two fit together first).
    """
    if path.resolve() in seen:
        raise ConfigError(f"{path}: 'base' chain loops back to itself")
    data = read_toml(path)
    base_name = data.pop("base", None)
    if base_name is not None and not isinstance(base_name, str):
        raise ConfigError(f"{path}: 'base' must be a preset name or a .toml path, got {base_name!r}")
    if base_name is None:
        base_path = default_base(path, data)
        if base_path is None:
            return data
    elif base_name.endswith(".toml") and not Path(base_name).is_absolute():
        base_path = locate(str(path.parent / base_name))
    else:
        base_path = locate(base_name)
    base = resolve(base_path, locate, default_base, combine, seen + (path.resolve(),))
    return combine(path, base, data)


def as_tuple(v: Any) -> Any:
    return tuple(as_tuple(x) for x in v) if isinstance(v, list) else v


def plain(v: Any) -> Any:
    """Tuples (nested) back to lists, for JSON."""
    return [plain(x) for x in v] if isinstance(v, (tuple, list)) else v


def check_type(value: Any, annotation: str, where: str) -> None:
    """A TOML value against a dataclass annotation: int, float (an int is fine), str, and
    tuples of those; other annotations are not checked."""
    def fits(v, ann: str) -> bool:
        ann = ann.strip()
        if ann == "int":
            return isinstance(v, int) and not isinstance(v, bool)
        if ann == "float":
            return isinstance(v, (int, float)) and not isinstance(v, bool)
        if ann == "str":
            return isinstance(v, str)
        if ann.startswith("tuple["):
            inner = ann[len("tuple["):-1]
            if not isinstance(v, (list, tuple)):
                return False
            if inner.endswith(", ..."):
                return all(fits(x, inner[:-len(", ...")]) for x in v)
            parts = split_top(inner)
            return len(v) == len(parts) and all(fits(x, a) for x, a in zip(v, parts))
        return True
    if not fits(value, annotation):
        raise ConfigError(f"{where} must be {annotation}, got {value!r}")


def split_top(text: str) -> list[str]:
    """'float, tuple[int, int]' -> ['float', 'tuple[int, int]'] (commas at bracket depth 0)."""
    parts, depth, start = [], 0, 0
    for i, ch in enumerate(text):
        depth += ch == "["
        depth -= ch == "]"
        if ch == "," and depth == 0:
            parts.append(text[start:i])
            start = i + 1
    return parts + [text[start:]]


def _check_keys(cls: type, given: dict, source: str, section: str, *, complete: bool) -> dict:
    types = {f.name: f.type for f in dataclasses.fields(cls)}
    bad = sorted(set(given) - set(types))
    if bad:
        raise ConfigError(f"{source}: unknown key(s) {', '.join(section + '.' + k for k in bad)}; "
                          f"valid keys in [{section}]: {', '.join(types)}")
    missing = [k for k in types if k not in given]
    if complete and missing:
        raise ConfigError(f"{source}: missing key(s) in [{section}]: {', '.join(missing)}")
    for key, value in given.items():
        check_type(value, types[key], f"{source}: {section}.{key}")
    return {key: as_tuple(value) for key, value in given.items()}


def build(cls: type, given: Any, source: str, section: str):
    """One table -> an instance of the dataclass `cls`: every key known, none missing, each of
    its annotated type; lists become tuples."""
    if not isinstance(given, dict):
        raise ConfigError(f"{source}: [{section}] must be a table of keys, got {given!r}")
    return cls(**_check_keys(cls, given, source, section, complete=True))


def replace(obj: Any, changes: dict, source: str, section: str):
    """obj (a dataclass instance) with some keys changed, checked as `build` checks a table."""
    return dataclasses.replace(obj, **_check_keys(type(obj), changes, source, section, complete=False))
