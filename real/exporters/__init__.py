"""Sequences out into public datasets' own layouts: each exporter is the inverse of its importer
(real/c3vd.py, real/simcol3d.py, real/scared.py, real/tum.py, real/colmap.py), which is the
reference for what endosim believes about the layout. docs/export.md documents them.

``export_sequence(seq, out, layout)`` writes one layout into ``out`` with EXPORT.md beside the
files (what was written, from which sequence, what was clipped or lost). ``out`` follows the
rule of endosim.outputs: a folder holding something this same export did not make is refused
without ``overwrite``.
"""

from __future__ import annotations

from pathlib import Path

from endosim import format as fmt, outputs
from real.exporters import c3vd, colmap, scared, simcol3d, tum
from real.exporters.common import EXPORT_FILE, ExportError, Report, write_export_md
from real.options import SIMCOL3D_SCENE

LAYOUTS = {"c3vd": c3vd.export, "simcol3d": simcol3d.export, "scared": scared.export, "tum": tum.export,
           "colmap": colmap.export}
__all__ = ["EXPORT_FILE", "ExportError", "LAYOUTS", "Report", "export_sequence"]


def export_sequence(seq: str | Path, out: str | Path, layout: str, *, overwrite: bool = False,
                    scene: str = SIMCOL3D_SCENE) -> Report:
    """Write sequence ``seq`` in ``layout`` (a key of LAYOUTS) into ``out``; the Report says what
    was written and lost. ``scene``: SimCol3D's trajectory name (Frames_<scene>)."""
    if layout not in LAYOUTS:
        raise ExportError(f"layout {layout!r}: expected one of {', '.join(LAYOUTS)}")
    s = fmt.read_sequence(seq)
    out = Path(out)
    report = Report(layout, Path(seq), out)
    with outputs.claim_folder(out, overwrite, command=f"export --layout {layout}", inputs=[seq]):
        if layout == "simcol3d":
            simcol3d.export(s, out, report, scene)
        else:
            LAYOUTS[layout](s, out, report)
        write_export_md(report)
    return report
