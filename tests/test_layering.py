"""The import rule between the packages (docs/design.md, "Layers and the import rule"), checked two ways:

- statically: every import statement of endosim/, sim/, train/ and real/, at module level or
  inside a function, parsed with ast and held against the rules below; the exceptions the
  code needs are listed by name in EXCEPTIONS, so a new one is a decision, not an accident;
- at run time: what importing a module really loads (transitively), in a fresh interpreter.

The rules: sim never imports torch, train or real; train never imports mitsuba, drjit or sim;
real never imports torch or train, and sim only where listed; endosim imports none of sim,
train, real, and none of torch, mitsuba, drjit, trimesh at module level, except the CLI, which
imports each subcommand's module inside that subcommand.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("endosim", "sim", "train", "real")

# (importing module, imported module, where): the only crossings the rules below allow.
EXCEPTIONS = {
    # the CLI's --method choices: a torch-free table, at module level so the parser has it
    ("endosim.cli", "train.methods", "module"),
    # numpy-only intrinsics helper (no mitsuba behind it)
    ("real.c3vd", "sim.camera", "module"),
    # reference depth is ray cast by the renderer, imported when an import runs
    ("real.reference", "sim.render", "function"),
    # predict reads its input through the importers' readers (COLMAP cameras, image folders)
    ("train.predict", "real.colmap", "function"),
    ("train.predict", "real.frames", "function"),
}


@dataclass(frozen=True)
class Import:
    module: str      # the importing module, e.g. "train.predict"
    target: str      # the imported module, e.g. "real.colmap" ("endosim.format" for "from endosim import format")
    where: str       # "module" (executed on import) or "function" (inside a def: when called)
    line: int


def imports_of(source: str, module: str) -> list[Import]:
    """Every absolute import statement of one file, with where it runs."""
    tree = ast.parse(source)
    found = []

    def visit(node: ast.AST, where: str) -> None:
        for child in ast.iter_child_nodes(node):
            inner = "function" if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)) else where
            if isinstance(child, ast.Import):
                found.extend(Import(module, a.name, where, child.lineno) for a in child.names)
            elif isinstance(child, ast.ImportFrom) and child.level == 0 and child.module:
                if child.module in PACKAGES:   # "from endosim import format": a submodule or a name
                    found.extend(Import(module, f"{child.module}.{a.name}", where, child.lineno)
                                 for a in child.names)
                else:
                    found.append(Import(module, child.module, where, child.lineno))
            visit(child, inner)

    visit(tree, "module")
    return found


def all_imports() -> list[Import]:
    out = []
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            module = ".".join(path.relative_to(ROOT).with_suffix("").parts)
            out += imports_of(path.read_text(encoding="utf-8"), module.removesuffix(".__init__"))
    return out


def top(name: str) -> str:
    return name.split(".")[0]


def violations(imports: list[Import]) -> list[str]:
    bad = []
    for imp in imports:
        src, dst = top(imp.module), top(imp.target)
        key = (imp.module, imp.target, imp.where)
        if key in EXCEPTIONS or src == dst:
            continue
        rule = None
        if src == "sim" and dst in {"torch", "train", "real"}:
            rule = "sim never imports torch, train or real"
        elif src == "train" and dst in {"mitsuba", "drjit", "sim", "real"}:
            rule = "train never imports mitsuba, drjit or sim (nor real, except as listed)"
        elif src == "real" and dst in {"torch", "train", "sim"}:
            rule = "real never imports torch or train (nor sim, except as listed)"
        elif src == "endosim" and imp.module != "endosim.cli" and dst in {"sim", "train", "real"}:
            rule = "endosim imports none of sim, train, real"
        elif src == "endosim" and imp.where == "module" and dst in {"sim", "train", "real", "torch",
                                                                       "mitsuba", "drjit", "trimesh"}:
            rule = "endosim imports no heavy module or other package at module level"
        if rule:
            bad.append(f"{imp.module}:{imp.line} imports {imp.target} ({imp.where} level): {rule}")
    return bad


def test_every_import_statement_keeps_the_layers():
    imports = all_imports()
    assert len({i.module for i in imports}) > 40     # the walk found the source
    assert violations(imports) == []


def test_the_listed_exceptions_are_all_still_needed():
    """An exception the code no longer uses is removed from the list, so the list stays true."""
    used = {(i.module, i.target, i.where) for i in all_imports()}
    assert EXCEPTIONS <= used, EXCEPTIONS - used


def test_imports_inside_functions_are_seen_and_judged():
    code = ("import numpy\n"
            "def f():\n"
            "    import torch\n"
            "    if True:\n"
            "        from train import losses\n"
            "class C:\n"
            "    def g(self):\n"
            "        from real.colmap import read_model\n")
    found = imports_of(code, "sim.fake")
    assert [(i.target, i.where) for i in found] == [
        ("numpy", "module"), ("torch", "function"), ("train.losses", "function"), ("real.colmap", "function")]
    assert len(violations(found)) == 3
    assert violations(imports_of("def f():\n    import torch\n", "endosim.format"))  == []   # lazy: allowed
    assert violations(imports_of("import torch\n", "endosim.format"))


# --------------------------------------------------------------------------------------------
# What importing really loads (transitively)


def loaded_after(statement: str) -> set[str]:
    code = f"import sys\n{statement}\nprint(' '.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    return set(out.stdout.split())


def tops(modules: set[str]) -> set[str]:
    return {top(m) for m in modules}


def test_sim_never_imports_torch():
    mods = tops(loaded_after("import sim.generate, sim.dataset, sim.render; sim.render.variant()"))
    assert "mitsuba" in mods and "torch" not in mods and "train" not in mods


def test_train_never_imports_mitsuba_or_sim():
    mods = tops(loaded_after("import train.trainer, train.inference, train.metrics, train.evaluate, train.ablate, "
                             "train.predict, train.fuse, real.frames, real.colmap, real.adapters"))
    assert "torch" in mods
    assert not {"mitsuba", "drjit", "sim"} & mods


def test_import_endosim_and_building_the_cli_parser_is_light():
    loaded = loaded_after("import endosim, endosim.cli, endosim.format, endosim.config, endosim.writer; "
                          "endosim.cli.build_parser()")
    assert not {"torch", "mitsuba", "drjit", "trimesh", "sim", "real"} & tops(loaded)
    assert {m for m in loaded if top(m) == "train"} == {"train", "train.methods"}


def test_real_never_imports_torch_or_train():
    mods = tops(loaded_after("import real.reference, real.colmap, real.c3vd, real.simcol3d, endosim.lens"))
    assert not {"torch", "train"} & mods
