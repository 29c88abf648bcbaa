"""Every module of the packages declares its public API in ``__all__`` (tests/public_api.py says
what that must hold), so a reader sees at the top what a module offers, and ``import *`` and the
docs agree with it."""

from __future__ import annotations

import ast

from public_api import Module, expected_api, names_taken_by_others, needs_all, package_modules, read_module, taken_names


def problems(m: Module, taken: set[str]) -> list[str]:
    if m.declared is None:
        return [f"{m.name}: no literal __all__"]
    out = [f"{m.name}: __all__ names {n!r} twice" for n in sorted(set(m.declared))
           if m.declared.count(n) > 1]
    out += [f"{m.name}: __all__ names {n!r}, which it does not define" for n in m.declared if n not in m.defined]
    out += [f"{m.name}: {n!r} is public (defined here, or taken by another module) but not in __all__"
            for n in sorted(expected_api(m, taken) - set(m.declared))]
    return out


def test_every_module_declares_its_whole_public_api():
    modules = package_modules()
    assert len(modules) > 60                              # the walk found the source
    taken = names_taken_by_others(modules)
    found = [p for name, m in modules.items() if needs_all(m) for p in problems(m, taken[name])]
    assert found == []


def test_the_rule_sees_missing_extra_and_taken_names(tmp_path):
    path = tmp_path / "mod.py"
    path.write_text('import os\n__all__ = ["f", "ghost", "f"]\nLIMIT = 3\ndef f(): pass\n'
                    'def g(): pass\ndef _h(): pass\nclass K: pass\n')
    m = read_module(path, "mod")
    assert m.defined == {"os", "__all__", "LIMIT", "f", "g", "_h", "K"} and m.public_defs == {"f", "g", "K"}
    assert problems(m, {"LIMIT", "_h"}) == [
        "mod: __all__ names 'f' twice",
        "mod: __all__ names 'ghost', which it does not define",
        "mod: 'K' is public (defined here, or taken by another module) but not in __all__",
        "mod: 'LIMIT' is public (defined here, or taken by another module) but not in __all__",
        "mod: 'g' is public (defined here, or taken by another module) but not in __all__"]
    path.write_text("X = 1\n")
    assert problems(read_module(path, "mod"), set()) == ["mod: no literal __all__"]


def test_names_taken_are_seen_through_every_kind_of_import():
    modules = {"endosim", "endosim.format", "train.metrics", "train"}
    code = ("from endosim import format as fmt, EndosimError\n"
            "import train.metrics\n"
            "from train.metrics import depth_metrics\n"
            "import endosim.format as f2\n"
            "x = fmt.read_meta, train.metrics.umeyama, f2.MARKER, fmt.__name__\n")
    assert taken_names(ast.parse(code), modules) == {
        ("endosim", "EndosimError"), ("endosim.format", "read_meta"), ("train.metrics", "umeyama"),
        ("train.metrics", "depth_metrics"), ("endosim.format", "MARKER"), ("endosim.format", "__name__")}
