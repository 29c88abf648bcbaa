"""generate_dataset: one sequence per subject (subject_1 ... subject_K), each its own stomach.

Subject k is rendered with seed `seed + k`, into `<out>/subject_k`, so any shard or worker can
render any subject without coordination: `shard=(i, n)` keeps the subjects with (k-1) % n == i,
and a finished subject is skipped by generate_sequence itself.
"""

from __future__ import annotations

import os
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path
from typing import Iterator

from endosim.config import SceneConfig
from sim.generate import RenderReport, generate_sequence

__all__ = ["subject_plan", "generate_dataset"]


def subject_plan(subjects: int, seed: int, shard: tuple[int, int] | None) -> list[tuple[str, int]]:
    """[(folder name, seed)] of the subjects this shard renders."""
    i, n = shard or (0, 1)
    return [(f"subject_{k}", seed + k) for k in range(1, subjects + 1) if (k - 1) % n == i]


def _render_one(cfg: SceneConfig, seed: int, out: Path, frames: int, overwrite: bool,
                progress: bool, threads: int | None, channels: tuple[str, ...] = ()) -> RenderReport:
    if threads:
        import drjit as dr
        dr.set_thread_count(threads)   # share the cores between worker processes
    return generate_sequence(cfg, seed, out, frames, overwrite=overwrite, progress=progress, channels=channels)


def generate_dataset(cfg: SceneConfig, out: Path, subjects: int, frames: int, seed: int = 0,
                     workers: int = 1, shard: tuple[int, int] | None = None,
                     overwrite: bool = False, progress: bool = True,
                     channels: tuple[str, ...] = ()) -> Iterator[RenderReport]:
    """Render the subjects of this shard; yields one report per subject as it finishes
    (``channels``: the optional ground truth of generate_sequence)."""
    plan = subject_plan(subjects, seed, shard)
    if workers <= 1:
        for name, s in plan:
            yield generate_sequence(cfg, s, out / name, frames, overwrite=overwrite, progress=progress,
                                    channels=channels)
        return
    threads = max(1, (os.cpu_count() or 1) // workers)
    # spawn, not fork: drjit's thread pool does not survive a fork
    with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
        jobs = [pool.submit(_render_one, cfg, s, out / name, frames, overwrite, False, threads, channels)
                for name, s in plan]
        for job in as_completed(jobs):
            yield job.result()
