"""The import rule between the packages (docs/design.md, "Layers and the import rule"), checked two ways:

- statically: every import statement of endosim/, sim/, train/, real/ and cli/, at module level
  or inside a function, parsed with ast and held against the rules below; the exceptions the
  code needs are listed by name in EXCEPTIONS, so a new one is a decision, not an accident;
- at run time: what importing a module really loads (transitively), in a fresh interpreter.

The rules: cli is the top, the only package above sim, real and train, and nothing imports it;
at module level it imports only their torch-free tables (CLI_TABLES), the rest inside the
command that runs it. sim never imports torch, train or real; train never imports mitsuba,
drjit or sim; real never imports torch or train, and sim only where listed; endosim, the
foundation, imports none of sim, train, real, torch, and none of mitsuba, drjit, trimesh at
module level.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("endosim", "sim", "train", "real", "cli")
# what the CLI may import at module level from the layers below: names only, no torch or numpy
CLI_TABLES = {"train.methods", "train.options", "train.sweep", "real.options"}   # train.sweep: ablate --sweep's keys
HEAVY = {"torch", "mitsuba", "drjit", "trimesh"}

# (importing module, imported module, where): the only crossings the rules below allow.
EXCEPTIONS = {
    # numpy-only intrinsics helper (no mitsuba behind it)
    ("real.c3vd", "sim.camera", "module"),
    # reference depth is ray cast by the renderer, imported when an import runs
    ("real.reference", "sim.render", "function"),
    # so is an SfM reference's depth from the mesh fused from its multi-view stereo
    ("real.sfm_reference", "sim.render", "function"),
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
        if dst == "cli":
            rule = "nothing imports cli, the top layer"
        elif src == "cli" and imp.where == "module" and (dst in HEAVY | {"sim"} or (
                dst in {"train", "real"} and imp.target not in CLI_TABLES | {dst})):
            rule = f"cli imports at module level only the torch-free tables {sorted(CLI_TABLES)}"
        elif src == "sim" and dst in {"torch", "train", "real"}:
            rule = "sim never imports torch, train or real"
        elif src == "train" and dst in {"mitsuba", "drjit", "sim", "real"}:
            rule = "train never imports mitsuba, drjit or sim (nor real, except as listed)"
        elif src == "real" and dst in {"torch", "train", "sim"}:
            rule = "real never imports torch or train (nor sim, except as listed)"
        elif src == "endosim" and dst in {"sim", "train", "real", "torch"}:
            rule = "endosim, the foundation, imports none of sim, train, real, torch"
        elif src == "endosim" and imp.where == "module" and dst in HEAVY:
            rule = "endosim imports no heavy module at module level"
        if rule:
            bad.append(f"{imp.module}:{imp.line} imports {imp.target} ({imp.where} level): {rule}")
    return bad


def import_cycles(imports: list[Import], modules: set[str]) -> list[list[str]]:
    """The groups of modules that import one another, directly or round a loop (at module level
    or inside a function alike: a lazy import only hides a circle), each sorted; [] when none.
    An import of a name resolves to the module that holds it ("endosim.EndosimError" ->
    "endosim")."""
    def owner(target: str) -> str | None:
        parts = target.split(".")
        return next((".".join(parts[:k]) for k in range(len(parts), 0, -1) if ".".join(parts[:k]) in modules), None)

    graph = {m: set() for m in modules}
    for imp in imports:
        dst = owner(imp.target)
        if imp.module in graph and dst and dst != imp.module:
            graph[imp.module].add(dst)
    reach = {}
    for m in graph:                                # every module each one reaches
        seen, stack = set(), [m]
        while stack:
            for nxt in graph[stack.pop()] - seen:
                seen.add(nxt)
                stack.append(nxt)
        reach[m] = seen
    groups = {tuple(sorted(n for n in reach[m] if m in reach[n])) for m in graph if m in reach[m]}
    return sorted(list(g) for g in groups)


def test_no_module_imports_round_a_circle():
    imports = all_imports()
    modules = {i.module for i in imports} | {m for m in code_modules() if top(m) in PACKAGES}
    assert "endosim.format" in modules and "endosim.writer" in modules
    assert import_cycles(imports, modules) == []


def test_import_cycles_are_seen():
    code = {"train.x": "from train import y\n", "train.y": "def f():\n    from train.z import g\n",
            "train.z": "from train.x import X\n", "train.w": "from train.x import X\n"}
    imports = [i for m, src in code.items() for i in imports_of(src, m)]
    assert import_cycles(imports, set(code)) == [["train.x", "train.y", "train.z"]]
    code["train.z"] = "import numpy\n"
    assert import_cycles([i for m, src in code.items() for i in imports_of(src, m)], set(code)) == []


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
    assert violations(imports_of("def f():\n    import trimesh\n", "endosim.format")) == []   # lazy: allowed
    assert violations(imports_of("import trimesh\n", "endosim.format"))
    assert violations(imports_of("def f():\n    import torch\n", "endosim.format"))     # at no level


def test_the_cli_rules_are_judged():
    assert violations(imports_of("def f():\n    import cli.entry\n", "train.ablate"))   # nothing imports cli
    assert violations(imports_of("from cli import checks\n", "endosim.outputs"))
    lazy = "def run(args):\n    import torch\n    from sim.generate import g\n    from train.trainer import t\n"
    assert violations(imports_of(lazy, "cli.train")) == []      # inside the command: allowed
    tables = "from train.methods import METHODS\nfrom train.options import LIGHTS\nfrom real.options import X\n"
    assert violations(imports_of(tables, "cli.train")) == []
    for heavy in ("import torch", "from train.trainer import train", "import sim.generate", "from real import colmap"):
        assert violations(imports_of(heavy + "\n", "cli.x")), heavy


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


def test_importing_endosim_loads_only_the_foundation():
    modules = sorted(p.stem for p in (ROOT / "endosim").glob("*.py") if p.stem != "__init__")
    loaded = loaded_after("import endosim, " + ", ".join(f"endosim.{m}" for m in modules))
    assert {f"endosim.{m}" for m in modules} <= loaded          # the walk found the modules
    assert not {"cli", "sim", "train", "real", "torch", "mitsuba", "drjit", "trimesh"} & tops(loaded)


def test_building_the_cli_parser_is_light():
    loaded = loaded_after("import cli; cli.build_parser()")
    assert not {"torch", "mitsuba", "drjit", "trimesh", "sim"} & tops(loaded)
    assert {m for m in loaded if top(m) in ("train", "real")} == {"train", "real"} | CLI_TABLES


def test_real_never_imports_torch_or_train():
    mods = tops(loaded_after("import real.reference, real.colmap, real.c3vd, real.simcol3d, endosim.lens"))
    assert not {"torch", "train"} & mods


# --------------------------------------------------------------------------------------------
# Private names stay in their module

# Where modules' code lives: the packages, and the benchmarks that import them. tests/ is left
# out: a test may reach into the internals of the module it tests.
CODE_DIRS = PACKAGES + ("benchmarks",)


def private_uses(source: str, module: str, modules: set[str]) -> list[str]:
    """`from X import _name` and `X._name` (X bound by an import) in one file, where X is another
    of `modules`: a leading underscore means "this module only", so a name another module needs
    is made public or moved, never borrowed. Dunder names (__version__) are public."""
    tree = ast.parse(source)
    bound = {}                                  # local name -> the module it is bound to
    found = []

    def private(name: str) -> bool:
        return name.startswith("_") and not name.startswith("__")

    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            for a in node.names:
                full = f"{node.module}.{a.name}"
                if full in modules:             # "from endosim import format as fmt": a module
                    bound[a.asname or a.name] = full
                elif private(a.name) and node.module != module:
                    found.append(f"{module}:{node.lineno}: from {node.module} import {a.name}")
        elif isinstance(node, ast.Import):
            for a in node.names:
                bound[a.asname or a.name.split(".")[0]] = a.name if a.asname else a.name.split(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and private(node.attr):
            parts, base = [], node.value
            while isinstance(base, ast.Attribute):
                parts.append(base.attr)
                base = base.value
            if isinstance(base, ast.Name) and base.id in bound:
                target = ".".join([bound[base.id], *reversed(parts)])
                if target in modules and target != module:
                    found.append(f"{module}:{node.lineno}: {target}.{node.attr}")
    return found


def code_modules() -> dict[str, Path]:
    out = {}
    for folder in CODE_DIRS:
        for path in sorted((ROOT / folder).rglob("*.py")):
            out[".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")] = path
    return out


def test_no_module_uses_another_modules_private_names():
    modules = code_modules()
    assert len(modules) > 60                    # the walk found the source
    found = [use for name, path in modules.items()
             for use in private_uses(path.read_text(encoding="utf-8"), name, set(modules))]
    assert found == []


def test_private_uses_are_seen():
    modules = {"endosim.format", "endosim.lens", "train.metrics", "train.protocols", "train"}
    code = ("from endosim import format as fmt\n"
            "import endosim.lens\n"
            "from train.metrics import _inv, depth_metrics\n"
            "def f():\n"
            "    return fmt._read(1), endosim.lens._grid(2), fmt.read_meta, fmt.__name__\n")
    assert private_uses(code, "train.protocols", modules) == [
        "train.protocols:3: from train.metrics import _inv",
        "train.protocols:5: endosim.format._read", "train.protocols:5: endosim.lens._grid"]
    own = "import train.metrics\nx = train.metrics._inv\n"
    assert private_uses(own, "train.metrics", modules) == []          # its own names: allowed
