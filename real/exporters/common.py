"""What every layout exporter shares: the checks that refuse a sequence a layout cannot hold,
the depth quantiser that says what it clipped, image and text writers, and EXPORT.md.

Every file goes through ``endosim.atomic`` (written under a temporary name, then renamed), so
an interrupted export never leaves a half-written file under its final name.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from endosim import EndosimError, format as fmt
from endosim.atomic import atomic_write_bytes

__all__ = [
    "EXPORT_FILE", "ExportError", "Report", "require", "Quantiser", "number", "write_text", "write_image",
    "write_export_md",
]

EXPORT_FILE = "EXPORT.md"


class ExportError(EndosimError):
    """A sequence a layout cannot hold; the message is one line naming the sequence or value."""


@dataclass
class Report:
    """What an export wrote and lost, for EXPORT.md and the command's output."""
    layout: str
    sequence: Path
    out: Path
    files: list[str] = field(default_factory=list)        # "name: what it holds"
    conventions: list[str] = field(default_factory=list)  # how endosim's values became the layout's
    lost: list[str] = field(default_factory=list)         # what was clipped, dropped or approximated
    import_hint: str = ""                                 # how to read it back

    def warn(self, message: str) -> None:
        """Record something clipped or lost, and say it on stderr (one line)."""
        self.lost.append(message)
        print(f"endosim: warning: {message}", file=sys.stderr)


def require(seq: fmt.Sequence, layout: str, *, depth: bool = True, poses: bool = True,
            lenses: tuple[str, ...] = ("PINHOLE",)) -> None:
    """Refuse, in one line naming the sequence, what the layout cannot express: a lens model
    outside ``lenses``, range depth, relative depth, or missing depth or poses it needs."""
    lens = seq.lens
    model = "PINHOLE" if lens.is_pinhole else lens.model
    if model not in lenses:
        raise ExportError(f"{seq.path}: camera model {lens.model} cannot be expressed in the {layout} layout "
                          f"(it holds {', '.join(lenses)}); undistort the sequence to a pinhole first")
    if depth and not seq.has_depth:
        raise ExportError(f"{seq.path}: has no depth (meta.json \"depth\": \"none\"); the {layout} layout "
                          "ships a depth map per frame")
    if poses and not seq.has_poses:
        raise ExportError(f"{seq.path}: has no poses (meta.json \"poses\": \"none\"); the {layout} layout "
                          "ships a pose per frame")
    if depth and seq.depth_unit != fmt.DEPTH_UNIT_MM:
        raise ExportError(f"{seq.path}: depth_unit is {seq.depth_unit!r}; the {layout} layout codes "
                          "depth in millimetres")
    if depth and seq.depth_kind != fmt.DEPTH_KIND_Z:
        raise ExportError(f"{seq.path}: depth_kind is {seq.depth_kind!r}; the {layout} layout holds z-depth")
    if seq.K[0, 1] != 0:
        raise ExportError(f"{seq.path}: K has skew {seq.K[0, 1]:g}; the {layout} layout has none")


@dataclass
class Quantiser:
    """mm -> integer codes ``round(mm * codes_per_mm)`` within ``[1, top]``; 0 stays 0 (no
    depth). Depth beyond ``top`` becomes ``beyond`` (a saturation code, or 0), depth that would
    round to 0 becomes 1; both are counted per file, for one warning at the end."""
    codes_per_mm: float
    top: int
    beyond: int
    step: int = 1                 # codes are multiples of this (SimCol3D: 256)
    far: list[tuple[str, int, float]] = field(default_factory=list)    # (file, pixels, max mm)
    near: int = 0

    @property
    def max_mm(self) -> float:
        return self.top / self.codes_per_mm

    def __call__(self, depth: np.ndarray, name: str) -> np.ndarray:
        d = np.asarray(depth, np.float64)
        valid = d > 0
        k = np.rint(d * self.codes_per_mm / self.step)
        too_far = valid & (k * self.step > self.top)
        too_near = valid & (k < 1)
        k = np.clip(k, 1, self.top // self.step) * self.step
        code = np.where(valid, k, 0)
        code[too_far] = self.beyond
        if too_far.any():
            self.far.append((name, int(too_far.sum()), float(d[too_far].max())))
        self.near += int(too_near.sum())
        return code.astype(np.uint16)

    def report(self, report: Report, beyond_means: str) -> None:
        """Warn once about the far and near pixels (the first file named), if there were any."""
        if self.far:
            px = sum(n for _, n, _ in self.far)
            deepest = max(m for _, _, m in self.far)
            report.warn(f"{self.far[0][0]}: depth beyond {round(self.max_mm, 1):g} mm (the layout's coded range) in "
                        f"{len(self.far)} file(s), {px} px, up to {deepest:.1f} mm: written as {beyond_means}")
        if self.near:
            report.warn(f"{self.near} px of depth below half a code ({0.5 * self.step / self.codes_per_mm:g} mm) "
                        "written as the smallest code")


def number(v: float) -> str:
    """17 significant digits: a float64 read back is the same float64."""
    return f"{float(v):.17g}"


def write_text(path: Path, lines: list[str]) -> None:
    atomic_write_bytes(path, ("\n".join(lines) + "\n").encode("utf-8"))


def write_image(path: Path, pixels: np.ndarray) -> None:
    """An 8-bit RGB (H, W, 3) or 16-bit single-channel (H, W) image; the suffix picks PNG or TIFF.
    OpenCV writes BGR, so colour is flipped here and nowhere else."""
    import cv2
    a = pixels[..., ::-1] if pixels.ndim == 3 else pixels
    ok, data = cv2.imencode(path.suffix, np.ascontiguousarray(a))
    if not ok:
        raise ExportError(f"{path}: OpenCV could not encode the image")
    atomic_write_bytes(path, data.tobytes())


def write_export_md(report: Report) -> Path:
    """EXPORT.md beside the files: what was written, from which sequence, what was lost."""
    from endosim import __version__
    lines = [f"# {report.layout} layout, exported by endosim {__version__}", "",
             f"From the sequence `{report.sequence.resolve()}` (`endosim export SEQ --layout {report.layout}`;",
             "docs/export.md in the endosim repository says how each value was converted and why).", "",
             "## Files", "", *[f"- {f}" for f in report.files], "",
             "## Conventions", "", *[f"- {c}" for c in report.conventions], "",
             "## Clipped or lost", "", *([f"- {x}" for x in report.lost] or ["- nothing"]), ""]
    if report.import_hint:
        lines += ["## Reading it back", "", report.import_hint, ""]
    path = report.out / EXPORT_FILE
    write_text(path, lines[:-1])
    return path
