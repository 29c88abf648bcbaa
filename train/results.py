"""Results as typed, versioned files: one writer and one reader for each.

- ``metrics.json``: an :class:`Evaluation`, what ``endosim eval`` (train.evaluate.evaluate),
  ``endosim vo`` (evaluate_vo) and ablate's trivial baselines (train.baselines) write, and what
  ablate, compare and view read back. Its top-level fields are typed; each sequence's entry
  stays the JSON object the scoring functions return (``frames``, ``depth``, ``depth_groups``,
  ``field_angle``, ``pose``, ``pose_diagnostics``, ``camera``, ``depth_kind``: docs/training.md),
  the layout train.pooling, the tables and the bootstrap read.
- ``timings.json``: ablate's training time per run, ``{"version": 1, "seconds": {"<row> seed
  <k>": s}}``.

Both carry ``"version": RESULTS_VERSION``. A reader refuses a file of another version, or of
none, in one line naming the file; nothing re-derives what a file lacks. Files written before
the version existed are converted once by ``endosim upgrade-results DIR`` (:func:`upgrade_results`).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from endosim import EndosimError
from endosim.atomic import atomic_path, atomic_write_bytes

__all__ = [
    "RESULTS_VERSION", "METRICS_FILE", "TIMINGS_FILE", "VO_NAME", "json_text", "Evaluation", "write_evaluation",
    "read_evaluation", "write_timings", "read_timings", "upgrade_results",
]

RESULTS_VERSION = 1
METRICS_FILE = "metrics.json"
TIMINGS_FILE = "timings.json"
VO_NAME = "VO (OpenCV)"          # the method of evaluate_vo's results
# what a sequence's entry may hold (docs/training.md)
ENTRY_KEYS = frozenset({"frames", "camera", "depth_kind", "depth", "depth_groups", "field_angle", "pose",
                        "pose_diagnostics"})


def json_text(obj) -> str:
    """JSON with nan and inf written as null (json.dumps would write NaN, which is not JSON)."""
    def clean(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        return x
    return json.dumps(clean(obj), indent=2)


@dataclass
class Evaluation:
    """One metrics.json. ``method`` and ``sequences`` ({sequence name: entry}) are always there;
    a network's evaluation also records its checkpoint, protocol, training data and camera,
    the field-angle split's half angle, the camera note and the inference rate; a trivial
    baseline its constant ``step`` (4 x 4, mm) and ``stride``. A field that is None is not
    written. The field order is the file's key order."""
    checkpoint: str | None = None
    method: str = ""
    protocol: str | None = None
    protocol_source: str | None = None
    scaling: str | None = None
    trained_on: list[str] | None = None
    trained_camera: str | None = None
    half_fov_deg: float | None = None
    step: list[list[float]] | None = None
    stride: int | None = None
    sequences: dict[str, dict] = field(default_factory=dict)
    camera_note: str | None = None
    inference_fps: float | None = None

    def entries(self) -> list[dict]:
        """The per-sequence entries, in the file's order (what train.pooling pools)."""
        return list(self.sequences.values())

    def to_dict(self) -> dict:
        """The file's JSON object: the version first, then every field that is not None."""
        out = {"version": RESULTS_VERSION}
        out.update((f.name, getattr(self, f.name)) for f in dataclasses.fields(self)
                   if getattr(self, f.name) is not None)
        return out

    @classmethod
    def from_dict(cls, obj, path: Path) -> Evaluation:
        """The result of a parsed metrics.json (its version checked already), or one line
        naming ``path`` and what is wrong."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(obj) - names - {"version"})
        if unknown:
            raise EndosimError(f"{path}: unknown field {unknown[0]!r}; not a metrics.json that endosim writes")
        if not isinstance(obj.get("method"), str) or not isinstance(obj.get("sequences"), dict):
            raise EndosimError(f"{path}: needs a \"method\" string and a \"sequences\" object")
        for name, kinds in FIELD_TYPES.items():
            value = obj.get(name)
            if value is not None and (not isinstance(value, kinds) or isinstance(value, bool)):
                raise EndosimError(f"{path}: {name} is {type(value).__name__} {value!r}, not "
                                   + " or ".join(k.__name__ for k in kinds))
        for name, entry in obj["sequences"].items():
            if not isinstance(entry, dict):
                raise EndosimError(f"{path}: sequence {name!r} is not an object")
            extra = sorted(set(entry) - ENTRY_KEYS)
            if extra:
                raise EndosimError(f"{path}: sequence {name!r} has an unknown field {extra[0]!r}")
        return cls(**{k: v for k, v in obj.items() if k != "version"})


# the JSON types of the optional fields (null: not recorded, or a number that was not finite)
FIELD_TYPES = {"checkpoint": (str,), "protocol": (str,), "protocol_source": (str,), "scaling": (str,),
               "trained_on": (list,), "trained_camera": (str,), "half_fov_deg": (int, float), "step": (list,),
               "stride": (int,), "camera_note": (str,), "inference_fps": (int, float)}


def _metrics_path(path: str | Path) -> Path:
    path = Path(path)
    return path / METRICS_FILE if path.is_dir() else path


def _load(path: Path) -> object:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise EndosimError(f"{path}: not readable JSON ({e})") from None


def _check_version(obj, path: Path) -> None:
    if not isinstance(obj, dict):
        raise EndosimError(f"{path}: not a JSON object, so not a results file endosim writes")
    found = obj.get("version")
    if found == RESULTS_VERSION:
        return
    if "version" not in obj:
        raise EndosimError(f"{path}: no results version (expected {RESULTS_VERSION}): written before results were "
                           "versioned; convert it once with `endosim upgrade-results DIR`")
    raise EndosimError(f"{path}: results version {found!r}, expected {RESULTS_VERSION}: written by another "
                       "endosim version")


def write_evaluation(result: Evaluation, path: str | Path) -> Path:
    """Write result as metrics.json (``path``: the file, or its folder), atomically."""
    path = _metrics_path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(json_text(result.to_dict()))
    return path


def read_evaluation(path: str | Path) -> Evaluation:
    """The Evaluation of a metrics.json (``path``: the file, or its folder); refuses, in one
    line naming the file, one that is not readable, of another version or none, or not laid
    out as an evaluation."""
    path = _metrics_path(path)
    obj = _load(path)
    _check_version(obj, path)
    return Evaluation.from_dict(obj, path)


def write_timings(seconds: dict[str, float], path: str | Path) -> None:
    """Write ablate's {"<row> seed <k>": seconds} as timings.json, atomically."""
    text = json.dumps({"version": RESULTS_VERSION, "seconds": dict(seconds)}, indent=2) + "\n"
    atomic_write_bytes(Path(path), text.encode())


def read_timings(path: str | Path) -> dict[str, float]:
    """{"<row> seed <k>": seconds} of a timings.json, refused in one line as read_evaluation does."""
    path = Path(path)
    obj = _load(path)
    _check_version(obj, path)
    seconds = obj.get("seconds")
    if set(obj) != {"version", "seconds"} or not _is_timings(seconds):
        raise EndosimError(f"{path}: needs exactly \"version\" and a \"seconds\" object of numbers")
    return {k: float(v) for k, v in seconds.items()}


def _is_timings(obj) -> bool:
    return isinstance(obj, dict) and all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                         for v in obj.values())


def upgrade_results(folder: str | Path) -> dict[str, list[Path]]:
    """One-off: convert, in place, every metrics.json and timings.json under folder that was
    written before results were versioned (endosim up to this version: the same layout without
    ``version``; timings.json a flat {run: seconds}) to RESULTS_VERSION. Each file is checked
    first, and nothing is written unless all are convertible; each is then replaced
    atomically. Files at RESULTS_VERSION are left as they are, so a second run changes
    nothing. Returns {"converted": [...], "current": [...]}; refuses a folder holding no such
    file, or one of an unknown version or layout."""
    folder = Path(folder)
    if not folder.is_dir():
        raise EndosimError(f"{folder}: no such folder")
    files = sorted(p for name in (METRICS_FILE, TIMINGS_FILE) for p in folder.rglob(name) if p.is_file())
    if not files:
        raise EndosimError(f"{folder}: holds no {METRICS_FILE} or {TIMINGS_FILE}: nothing to convert")
    todo, current = [], []
    for path in files:
        obj = _load(path)
        if isinstance(obj, dict) and "version" in obj:
            if path.name == METRICS_FILE:
                read_evaluation(path)
            else:
                read_timings(path)        # refuses another version
            current.append(path)
            continue
        if path.name == METRICS_FILE:
            if not isinstance(obj, dict):
                raise EndosimError(f"{path}: not a JSON object, so not a metrics.json that endosim writes")
            todo.append((path, Evaluation.from_dict(obj, path)))
        else:
            if not _is_timings(obj):
                raise EndosimError(f"{path}: not a {TIMINGS_FILE} that ablate writes (a flat object of seconds)")
            todo.append((path, obj))
    for path, new in todo:
        if isinstance(new, Evaluation):
            write_evaluation(new, path)
        else:
            write_timings(new, path)
    return {"converted": [p for p, _ in todo], "current": current}
