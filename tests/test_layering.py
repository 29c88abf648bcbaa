"""The import rule (docs/design.md, "Layers and the import rule"): sim never imports torch, train never imports mitsuba or sim, and
`import endosim` stays light."""

from __future__ import annotations

import subprocess
import sys


def loaded_after(statement: str) -> set[str]:
    code = f"import sys\n{statement}\nprint(' '.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    return set(out.stdout.split())


def top(modules: set[str]) -> set[str]:
    return {m.split(".")[0] for m in modules}


def test_sim_never_imports_torch():
    mods = top(loaded_after("import sim.generate, sim.dataset, sim.render; sim.render.variant()"))
    assert "mitsuba" in mods and "torch" not in mods and "train" not in mods


def test_train_never_imports_mitsuba_or_sim():
    mods = top(loaded_after("import train.trainer, train.inference, train.metrics, train.evaluate, train.ablate, "
                            "train.predict, train.fuse, real.frames, real.colmap, real.adapters"))
    assert "torch" in mods
    assert not {"mitsuba", "drjit", "sim"} & mods


def test_import_endosim_is_light():
    mods = top(loaded_after("import endosim, endosim.cli, endosim.format, endosim.config"))
    assert not {"torch", "mitsuba", "drjit", "trimesh", "sim", "train"} & mods


def test_real_never_imports_torch_or_train():
    mods = top(loaded_after("import real.reference, real.colmap, real.c3vd, real.simcol3d, endosim.lens"))
    assert not {"torch", "train"} & mods
