"""The anatomy kinds a scene can choose with `[anatomy] kind`: for each, the schema of its
[anatomy] table, its root preset (scenes/<preset>.toml, naming every key) and the function that
builds its lumen (sim/, named as "module:function" so that this module never imports sim).

Adding a kind: a schema class here, a row in KINDS, the generator module under sim/ and its
root preset under scenes/ (docs/anatomy.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, ClassVar

__all__ = ["DEFAULT_KIND", "MAX_LENGTH_MM", "StomachConfig", "ColonConfig", "AnatomyKind", "KINDS"]

DEFAULT_KIND = "stomach"      # the kind of a scene whose [anatomy] table names none


# Physical bounds: no anatomy is longer or wider than this (a colon is ~1.5 m); beyond them the
# generator's arithmetic overflows (cKDTree: "data must be finite") instead of saying why.
MAX_LENGTH_MM = 5000.0
MAX_RADIUS_MM = 500.0
# A stomach shorter than this is not a stomach (adults: ~170-250 mm); a much shorter one would
# only fail later as a wall margin the lumen cannot keep.
MIN_CENTRELINE_MM = 50.0


def _profile_problems(profile) -> list[str]:
    """radius_profile: >= 2 pairs [fraction, radius], fractions increasing in [0, 1]."""
    if not (len(profile) >= 2 and all(len(p) == 2 for p in profile)):
        return ["anatomy.radius_profile must be >= 2 pairs [fraction, radius_mm > 0]"]
    out = []
    fractions = [p[0] for p in profile]
    if not (all(0 <= f <= 1 for f in fractions) and all(a < b for a, b in zip(fractions, fractions[1:]))):
        out.append(f"anatomy.radius_profile fractions must increase strictly within [0, 1], got {fractions}")
    if not all(0 < p[1] <= MAX_RADIUS_MM for p in profile):
        out.append(f"anatomy.radius_profile radii must be in (0, {MAX_RADIUS_MM:g}] mm, got {[p[1] for p in profile]}")
    return out


def _length_problems(cfg, keys) -> list[str]:
    """Each of these mm values at most MAX_LENGTH_MM."""
    return [f"anatomy.{k} must be <= {MAX_LENGTH_MM:g} mm, got {getattr(cfg, k)}"
            for k in keys if not getattr(cfg, k) <= MAX_LENGTH_MM]


@dataclass(frozen=True)
class StomachConfig:
    kind: ClassVar[str] = "stomach"
    centreline_mm: float
    bend_deg: float
    twist_mm: float
    radius_profile: tuple[tuple[float, float], ...]
    radius_jitter: float
    rugae_count: int
    rugae_height_mm: float
    rugae_span: tuple[float, float]
    noise_mm: float
    rings: int
    segments: int

    def problems(self) -> list[str]:
        """Value errors a wrong file would otherwise only reveal inside the generator."""
        out = []
        if not (self.rings >= 16 and self.segments >= 16):
            out.append("anatomy.rings and anatomy.segments must be >= 16")
        out += _profile_problems(self.radius_profile)
        if not MIN_CENTRELINE_MM <= self.centreline_mm <= MAX_LENGTH_MM:
            out.append(f"anatomy.centreline_mm must be in [{MIN_CENTRELINE_MM:g}, {MAX_LENGTH_MM:g}] mm, "
                       f"got {self.centreline_mm}")
        out += _length_problems(self, ("twist_mm", "rugae_height_mm", "noise_mm"))
        if min(self.radius_jitter, self.noise_mm, self.rugae_height_mm, self.twist_mm) < 0:
            out.append("anatomy.radius_jitter, noise_mm, rugae_height_mm and twist_mm must be >= 0")
        if not 0 <= self.rugae_count <= 1000:
            out.append(f"anatomy.rugae_count must be in [0, 1000], got {self.rugae_count}")
        return out


@dataclass(frozen=True)
class ColonConfig:
    kind: ClassVar[str] = "colon"
    layout_mm: tuple[tuple[float, float, float], ...]
    jitter_mm: float
    flexure_mm: float
    radius_profile: tuple[tuple[float, float], ...]
    radius_jitter: float
    haustra_span: tuple[float, float]
    haustra_spacing_mm: tuple[float, float]
    fold_height: tuple[float, float]
    fold_width_mm: float
    fold_arch_mm: float
    haustra_bulge_mm: float
    taenia_width_mm: float
    taenia_depth_mm: float
    noise_mm: float
    rings: int
    segments: int

    def problems(self) -> list[str]:
        out = []
        if not (self.rings >= 16 and self.segments >= 24):
            out.append("anatomy.rings must be >= 16 and anatomy.segments >= 24")
        if len(self.layout_mm) < 2:
            out.append("anatomy.layout_mm must have >= 2 points [x, y, z]")
        elif any(math.dist(a, b) == 0 for a, b in zip(self.layout_mm, self.layout_mm[1:])):
            out.append("anatomy.layout_mm has two equal consecutive points")
        elif not all(abs(v) <= MAX_LENGTH_MM for p in self.layout_mm for v in p):
            out.append(f"anatomy.layout_mm coordinates must be within +-{MAX_LENGTH_MM:g} mm")
        out += _profile_problems(self.radius_profile)
        out += _length_problems(self, ("jitter_mm", "flexure_mm", "fold_width_mm", "fold_arch_mm",
                                       "haustra_bulge_mm", "taenia_width_mm", "taenia_depth_mm", "noise_mm"))
        if not self.haustra_spacing_mm[1] <= MAX_LENGTH_MM:
            out.append(f"anatomy.haustra_spacing_mm must be <= {MAX_LENGTH_MM:g} mm, "
                       f"got {list(self.haustra_spacing_mm)}")
        if not 0 <= self.haustra_span[0] < self.haustra_span[1] <= 1:
            out.append(f"anatomy.haustra_span must be 0 <= a < b <= 1, got {list(self.haustra_span)}")
        lo, hi = self.haustra_spacing_mm
        if not 0 < lo <= hi:
            out.append(f"anatomy.haustra_spacing_mm must be [lo, hi] with 0 < lo <= hi, got [{lo}, {hi}]")
        lo, hi = self.fold_height
        if not 0 <= lo <= hi < 0.6:
            out.append(f"anatomy.fold_height must be [lo, hi] with 0 <= lo <= hi < 0.6 "
                       f"(fractions of the radius), got [{lo}, {hi}]")
        for key in ("jitter_mm", "fold_arch_mm", "haustra_bulge_mm", "taenia_depth_mm", "noise_mm"):
            if getattr(self, key) < 0:
                out.append(f"anatomy.{key} must be >= 0, got {getattr(self, key)}")
        for key in ("flexure_mm", "fold_width_mm", "taenia_width_mm"):
            if getattr(self, key) <= 0:
                out.append(f"anatomy.{key} must be > 0, got {getattr(self, key)}")
        return out


@dataclass(frozen=True)
class AnatomyKind:
    schema: type
    preset: str           # root preset: scenes/<preset>.toml
    generator: str        # "module:function", function(anatomy config, rng) -> sim.lumen.Lumen

    def load_generator(self) -> Callable:
        import importlib
        module, name = self.generator.split(":")
        return getattr(importlib.import_module(module), name)


KINDS = {
    "stomach": AnatomyKind(StomachConfig, "stomach", "sim.anatomy:make_stomach"),
    "colon": AnatomyKind(ColonConfig, "colon", "sim.colon:make_colon"),
}
