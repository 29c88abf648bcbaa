"""endosim.tomlconfig, the generic TOML -> dataclass loader, on its own: any dataclass, any
base rule, no scene schema involved."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from endosim import tomlconfig
from endosim.tomlconfig import ConfigError


@dataclass(frozen=True)
class Lens:
    name: str
    focal: float
    size: tuple[int, int]
    taps: tuple[float, ...]


def test_build_checks_keys_and_types_and_makes_tuples():
    lens = tomlconfig.build(Lens, {"name": "a", "focal": 2, "size": [3, 4], "taps": [0.5, 1]}, "f", "lens")
    assert lens == Lens("a", 2, (3, 4), (0.5, 1))
    with pytest.raises(ConfigError, match=r"f: unknown key\(s\) lens.zoom; valid keys in \[lens\]: name, focal"):
        tomlconfig.build(Lens, {"name": "a", "focal": 2, "size": [3, 4], "taps": [], "zoom": 1}, "f", "lens")
    with pytest.raises(ConfigError, match=r"f: missing key\(s\) in \[lens\]: size, taps"):
        tomlconfig.build(Lens, {"name": "a", "focal": 2}, "f", "lens")
    with pytest.raises(ConfigError, match=r"f: lens.size must be tuple\[int, int\], got \[3, 4.5\]"):
        tomlconfig.build(Lens, {"name": "a", "focal": 2, "size": [3, 4.5], "taps": []}, "f", "lens")
    with pytest.raises(ConfigError, match=r"f: \[lens\] must be a table"):
        tomlconfig.build(Lens, 3, "f", "lens")


def test_replace_checks_only_the_changed_keys():
    lens = Lens("a", 2.0, (3, 4), ())
    assert tomlconfig.replace(lens, {"taps": [1.0]}, "cli", "lens").taps == (1.0,)
    with pytest.raises(ConfigError, match="cli: lens.focal must be float"):
        tomlconfig.replace(lens, {"focal": "x"}, "cli", "lens")


def test_resolve_follows_the_callers_base_rule(tmp_path: Path):
    (tmp_path / "root.toml").write_text('[lens]\nname = "r"\nfocal = 1.0\n')
    (tmp_path / "mid.toml").write_text('[lens]\nfocal = 2.0\n')                 # default base: root
    (tmp_path / "top.toml").write_text('base = "mid"\n[lens]\nname = "t"\n')

    def locate(name: str) -> Path:
        return Path(name) if name.endswith(".toml") else tmp_path / f"{name}.toml"

    def default_base(path: Path, data: dict) -> Path | None:
        return None if path.name == "root.toml" else tmp_path / "root.toml"

    assert tomlconfig.resolve(tmp_path / "top.toml", locate, default_base) == {"lens": {"name": "t", "focal": 2.0}}
    (tmp_path / "loop.toml").write_text('base = "loop"\n')
    with pytest.raises(ConfigError, match="loops back"):
        tomlconfig.resolve(tmp_path / "loop.toml", locate, default_base)
