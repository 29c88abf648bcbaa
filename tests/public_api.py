"""What each module of the packages offers and what the others take from it, read with ast.

A module's ``__all__`` is its public API: every public function and class it defines, and every
other name that a module elsewhere in the tree imports from it (``from X import NAME``, or
``X.NAME`` with X bound by an import). tests/test_public_api.py holds each module to that.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("endosim", "sim", "train", "real", "cli")
USERS = PACKAGES + ("benchmarks", "scripts", "tests")     # where the API's users live


@dataclass
class Module:
    name: str
    path: Path
    tree: ast.Module
    defined: set[str] = field(default_factory=set)      # every top-level binding
    public_defs: set[str] = field(default_factory=set)  # public top-level def and class
    declared: list[str] | None = None                   # __all__, when a literal list or tuple


def module_name(path: Path) -> str:
    return ".".join(path.relative_to(ROOT).with_suffix("").parts).removesuffix(".__init__")


def _bindings(node: ast.stmt) -> list[str]:
    if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
        return [node.name]
    if isinstance(node, (ast.Import, ast.ImportFrom)):
        return [a.asname or a.name.split(".")[0] for a in node.names]
    targets = node.targets if isinstance(node, ast.Assign) else \
        [node.target] if isinstance(node, (ast.AnnAssign, ast.AugAssign)) else []
    return [n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)]


def _top_level(tree: ast.Module):
    """Top-level statements, looking inside if/try blocks (optional imports, platform cases)."""
    stack = list(tree.body)
    while stack:
        node = stack.pop(0)
        if isinstance(node, (ast.If, ast.Try)):
            stack[:0] = [*node.body, *getattr(node, "orelse", []), *getattr(node, "finalbody", []),
                         *(s for h in getattr(node, "handlers", []) for s in h.body)]
        else:
            yield node


def read_module(path: Path, name: str | None = None) -> Module:
    m = Module(name or module_name(path), path, ast.parse(path.read_text(encoding="utf-8")))
    for node in _top_level(m.tree):
        m.defined.update(_bindings(node))
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)) and not node.name.startswith("_"):
            m.public_defs.add(node.name)
        if isinstance(node, (ast.Assign, ast.AnnAssign)) and node.value is not None and \
                "__all__" in _bindings(node) and isinstance(node.value, (ast.List, ast.Tuple)):
            m.declared = [e.value for e in node.value.elts if isinstance(e, ast.Constant)]
    return m


def package_modules() -> dict[str, Module]:
    return {module_name(p): read_module(p) for folder in PACKAGES for p in sorted((ROOT / folder).rglob("*.py"))}


def taken_names(tree: ast.Module, modules: set[str]) -> set[tuple[str, str]]:
    """(module, name) for every name this file takes from one of `modules`."""
    bound, taken = _imported(tree, modules)
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            owner_name = _attribute_owner(node, bound, modules)
            if owner_name:
                taken.add(owner_name)
    return taken


def _imported(tree: ast.Module, modules: set[str]) -> tuple[dict[str, str], set[tuple[str, str]]]:
    """({local name: the module it is bound to}, {(module, name) taken by `from module import name`})."""
    bound, taken = {}, set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            for a in node.names:
                if f"{node.module}.{a.name}" in modules:           # a submodule, bound as a name
                    bound[a.asname or a.name] = f"{node.module}.{a.name}"
                elif node.module in modules and a.name != "*":
                    taken.add((node.module, a.name))
        elif isinstance(node, ast.Import):
            for a in node.names:                                    # "import a.b" binds a
                bound[a.asname or a.name.split(".")[0]] = a.name if a.asname else a.name.split(".")[0]
    return bound, taken


def _attribute_owner(node: ast.Attribute, bound: dict[str, str], modules: set[str]) -> tuple[str, str] | None:
    """(module, name) when `node` reads a name of a module bound by an import (x.y.NAME), else None."""
    parts, base = [node.attr], node.value
    while isinstance(base, ast.Attribute):
        parts.append(base.attr)
        base = base.value
    if not (isinstance(base, ast.Name) and base.id in bound):
        return None
    dotted = [bound[base.id], *reversed(parts)]
    for k in range(len(dotted) - 1, 0, -1):                        # the longest module prefix
        owner = ".".join(dotted[:k])
        if owner in modules:
            return None if ".".join(dotted[:k + 1]) in modules else (owner, dotted[k])
    return None


def names_taken_by_others(modules: dict[str, Module]) -> dict[str, set[str]]:
    """{module: the names other files of the tree (code, benchmarks, scripts, tests) take from it}."""
    names = set(modules)
    out: dict[str, set[str]] = {n: set() for n in modules}
    for folder in USERS:
        for path in sorted((ROOT / folder).rglob("*.py")):
            user = module_name(path)
            tree = modules[user].tree if user in modules else ast.parse(path.read_text(encoding="utf-8"))
            for owner, name in taken_names(tree, names):
                # a name the owner does not bind is another module's bound to the same alias
                if owner != user and not name.startswith("__") and name in modules[owner].defined:
                    out[owner].add(name)
    return out


def needs_all(m: Module) -> bool:
    """A module offers something (a definition beyond its docstring): a bare package __init__ does not."""
    return not m.name.endswith("__main__") and bool(m.defined - {"annotations", "__all__"})


def expected_api(m: Module, taken: set[str]) -> set[str]:
    """What __all__ must hold at least: the public definitions and what others take (private names
    taken from elsewhere are test_layering's concern, so left out here)."""
    return m.public_defs | {n for n in taken if not n.startswith("_")}
