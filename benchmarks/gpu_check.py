"""The prepared GPU check: one table of what a CUDA machine does with endosim, from one run.

    python benchmarks/gpu_check.py [--device cuda] [--size 288x256] [--train-batch 8]
                                   [--infer-batch 32] [--steps 10] [--preset-steps 40]
                                   [--frames 500] [--out DIR]

Parts, each a few rows of the table (benchmarks/gpu_check.sh runs this with a time limit):

- render: `endosim render --n FRAMES` of the default scene with the cuda_ad_rgb variant, timed
  as a whole command, then the ray-cast depth check of the tests (mesh.ply cast again through
  every pixel centre with the stored poses and K must give the stored depth, rtol 1e-5) on every
  50th frame. Mitsuba runs in child processes (torch and Mitsuba stay apart); the part is
  skipped, with the reason, when Mitsuba is not installed.
- train: one optimiser step of each ablation row (the three methods, and self / generalized with
  the known light) on a synthetic batch at SIZE, batch TRAIN_BATCH (speed does not depend on the
  pixels): median seconds over STEPS steps after two warm-ups, and images per second.
- preset: `train()` itself, as `endosim train --preset converge` runs it (the real data path,
  batch assembly, checkpoint), for PRESET_STEPS steps of one row (PRESET_METHOD) on a synthetic
  sequence written at the preset's data size: seconds a step (the phases' sum over the steps,
  the first included) and steps per second, beside the 2-core AVX2 CPU's figure for the same
  step (CPU_STEP_S, docs/benchmarks.md). Nothing else depends on this row.
- infer: the depth network on INFER_BATCH frames and the pose network on INFER_BATCH pairs, in
  float32 and under bfloat16 autocast: frames per second (aim on a GPU: >= 500 at 288x256,
  batch 32).

On the CPU (--device cpu) it runs the same code at whatever size is given; the tests use that.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import torch  # noqa: E402

from train.geometry import pose_vec_to_mat  # noqa: E402
from train.lighting import Compensation, SpotLight  # noqa: E402
from train.losses import method_loss  # noqa: E402
from train.networks import DepthPoseModel  # noqa: E402
from train.phases import STEP_PHASES, PhaseTimer  # noqa: E402

ROWS = {"self": ("self", False), "direct": ("direct", False), "generalized": ("generalized", False),
        "self+light": ("self", True), "generalized+light": ("generalized", True)}
CHECK_EVERY = 50            # frames of the render that the depth check casts again
PRESET, PRESET_METHOD = "converge", "generalized"
# s a step at 96 x 64, batch 8, on the 2-core AVX2 EPYC (docs/benchmarks.md, "Training step")
CPU_STEP_S = {"self": 1.53, "direct": 1.46, "generalized": 1.85}


def synthetic_batch(b: int, w: int, h: int, dev: torch.device) -> dict:
    """Random frames, a plane's depth and small motions: what a training step needs, nothing read."""
    g = torch.Generator().manual_seed(0)
    K = torch.tensor([[0.42 * w, 0, (w - 1) / 2], [0, 0.42 * w, (h - 1) / 2], [0, 0, 1.0]])
    small = lambda: pose_vec_to_mat(torch.randn(b, 3, generator=g) * 0.01,  # noqa: E731
                                    torch.randn(b, 3, generator=g) * 0.02)
    batch = {"prev": torch.rand(b, 1, h, w, generator=g), "target": torch.rand(b, 1, h, w, generator=g),
             "next": torch.rand(b, 1, h, w, generator=g), "K": K.expand(b, 3, 3).clone(),
             "depth": torch.full((b, 1, h, w), 30.0), "T_prev_t": small(), "T_next_t": small()}
    return {k: v.to(dev) for k, v in batch.items()}


def sync(dev: torch.device) -> None:
    if dev.type == "cuda":
        torch.cuda.synchronize(dev)


def median_seconds(fn, steps: int, dev: torch.device) -> float:
    for _ in range(2):                                   # warm-up: allocator, cuDNN autotune
        fn()
    sync(dev)
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        fn()
        sync(dev)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def train_rows(dev: torch.device, w: int, h: int, batch_size: int, steps: int) -> list[tuple]:
    batch = synthetic_batch(batch_size, w, h, dev)
    light = Compensation(SpotLight.from_degrees(70.0, 45.0))
    rows = []
    for label, (method, lit) in ROWS.items():
        torch.manual_seed(0)
        model = DepthPoseModel("red").to(dev)
        optimizer = torch.optim.Adam(model.parameters(), lr=1e-4)

        def step():
            optimizer.zero_grad(set_to_none=True)
            disps, poses = model(batch)
            loss = method_loss(method, batch, disps, poses, 0.1, 100.0, light=light if lit else None)[0]
            loss.backward()
            optimizer.step()
        s = median_seconds(step, steps, dev)
        rows.append(("train", f"{label} step, {w}x{h} batch {batch_size}", s, "s",
                     f"{batch_size / s:.1f} img/s"))
    return rows


def synthetic_sequence(out: Path, frames: int, w: int, h: int) -> Path:
    """A sequence in the format without a renderer: a smooth random texture on a wall 30 mm away,
    the camera moving 0.3 mm a frame along its axis (speed does not depend on the pixels)."""
    import numpy as np

    from endosim import format as fmt
    from endosim.writer import write_sequence
    rng = np.random.default_rng(0)
    K = np.array([[0.42 * w, 0, (w - 1) / 2], [0, 0.42 * w, (h - 1) / 2], [0, 0, 1.0]])
    poses = np.repeat(np.eye(4)[None], frames, axis=0)
    poses[:, 2, 3] = 0.3 * np.arange(frames)
    rgbs = [rng.integers(40, 220, (h, w, 3), dtype=np.uint8) for _ in range(frames)]
    depths = [np.full((h, w), 30.0 - 0.3 * i, np.float32) for i in range(frames)]
    meta = fmt.make_meta(frames=frames, width=w, height=h, K=K, fps=30.0, light={}, source={"gpu_check": True})
    return write_sequence(out, rgbs=rgbs, depths=depths, timestamps=np.arange(frames) / 30.0, poses=poses,
                          meta=meta)


def preset_rows(dev: torch.device, steps: int, work: Path) -> list[tuple]:
    """PRESET_METHOD trained by train() for `steps` steps of PRESET on a synthetic sequence."""
    from train.ablate import DATASETS
    from train.config import make_config
    from train.trainer import train
    w, h = DATASETS[PRESET]["size"]
    probe = make_config(PRESET_METHOD, ["unused"], PRESET)
    seq = synthetic_sequence(work / "preset_seq", 2 * probe.stride + 8, w, h)
    cfg = make_config(PRESET_METHOD, [str(seq)], PRESET, epochs=1, steps_per_epoch=steps, stride_warmup=())
    timer = PhaseTimer()
    train(cfg, work / "preset_run", device=str(dev), progress=False, timer=timer)
    s = sum(timer.seconds[p] for p in STEP_PHASES) / steps
    cpu = CPU_STEP_S[PRESET_METHOD]
    return [("preset", f"{PRESET} {PRESET_METHOD} step, train(), {cfg.width}x{cfg.height} batch {cfg.batch_size}",
             s, "s", f"{1 / s:.2f} steps/s; 2-core AVX2 CPU {cpu} s ({cpu / s:.1f}x)")]


def infer_rows(dev: torch.device, w: int, h: int, batch_size: int, steps: int) -> list[tuple]:
    torch.manual_seed(0)
    model = DepthPoseModel("red").to(dev).eval()
    frames = torch.rand(batch_size, 1, h, w, device=dev)
    rows = []
    for dtype in (torch.float32, torch.bfloat16):
        def depth():
            with torch.no_grad(), torch.autocast(dev.type, dtype=dtype, enabled=dtype != torch.float32):
                model.depth(frames)

        def pose():
            with torch.no_grad(), torch.autocast(dev.type, dtype=dtype, enabled=dtype != torch.float32):
                model.pose(frames, frames.flip(0))
        name = "float32" if dtype == torch.float32 else "bf16 autocast"
        for part, fn in (("depth", depth), ("pose", pose)):
            s = median_seconds(fn, steps, dev)
            rows.append(("infer", f"{part} net, {name}, {w}x{h} batch {batch_size}", batch_size / s,
                         "frames/s", "aim >= 500" if dev.type == "cuda" else ""))
    return rows


def render_rows(frames: int, out: Path, variant: str) -> list[tuple]:
    """Render in a child process, then check its depth in another (Mitsuba stays out of here)."""
    try:
        import importlib.util
        if importlib.util.find_spec("mitsuba") is None:
            raise ImportError("mitsuba is not installed")
    except ImportError as e:
        return [("render", f"{frames} frames, {variant}", float("nan"), "s", f"skipped: {e}")]
    seq = out / "render"
    env = dict(os.environ, ENDOSIM_VARIANT=variant, PYTHONPATH=str(ROOT))
    t0 = time.perf_counter()
    run = subprocess.run([sys.executable, "-m", "cli", "render", "--n", str(frames), "--out", str(seq),
                          "--quiet", "--overwrite"], env=env, capture_output=True, text=True)
    seconds = time.perf_counter() - t0
    if run.returncode != 0:
        return [("render", f"{frames} frames, {variant}", seconds, "s", "failed: " + run.stderr.strip()[-200:])]
    check = subprocess.run([sys.executable, str(Path(__file__)), "--check-depth", str(seq)], env=env,
                           capture_output=True, text=True)
    verdict = check.stdout.strip().splitlines()[-1] if check.returncode == 0 else \
        "depth check failed: " + (check.stdout + check.stderr).strip()[-300:]
    return [("render", f"{frames} frames, {variant}, whole command", seconds, "s", f"{frames / seconds:.1f} frames/s"),
            ("render", "ray-cast depth check", check.returncode == 0, "pass", verdict)]


def check_depth(seq_dir: str) -> int:
    """The tests' ray-cast check on every CHECK_EVERY-th frame; prints one verdict line."""
    import numpy as np
    import trimesh

    from endosim import config, format as fmt
    from sim import render
    seq = fmt.read_sequence(seq_dir)
    mesh = trimesh.load(seq.mesh_path, process=False)
    cfg = config.load("stomach")          # only its light and render sections: depth ignores both
    r = render.Renderer(render.MeshData(mesh.vertices, mesh.faces, np.zeros((len(mesh.vertices), 2))),
                        np.full((2, 2, 3), 0.5, np.float32), seq.K, seq.width, seq.height, cfg.light, cfg.render)
    idx = list(range(0, len(seq), CHECK_EVERY))
    again = r.depths(seq.poses[idx])
    worst = max(float(np.max(np.abs(again[j] - seq.depth(i)) / np.maximum(seq.depth(i), 1e-6)))
                for j, i in enumerate(idx))
    ok = worst <= 1e-5
    print(f"{len(idx)} frames cast again: worst relative depth difference {worst:.2e} "
          f"({'pass' if ok else 'FAIL'}, limit 1e-5); variant {render.variant()}")
    return 0 if ok else 1


def format_table(rows: list[tuple]) -> str:
    lines = ["| part | what | value | unit | note |", "|---|---|---|---|---|"]
    for part, what, value, unit, note in rows:
        v = value if isinstance(value, bool) else (f"{value:.4g}" if value == value else "-")
        lines.append(f"| {part} | {what} | {v} | {unit} | {note} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--size", default="288x256")
    ap.add_argument("--train-batch", type=int, default=8)
    ap.add_argument("--infer-batch", type=int, default=32)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--preset-steps", type=int, default=40, help="steps of the preset row (0: skip it)")
    ap.add_argument("--frames", type=int, default=500, help="frames to render (0: skip the render part)")
    ap.add_argument("--out", default=None, help="folder for the render (default: a temporary one)")
    ap.add_argument("--check-depth", metavar="SEQ", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.check_depth:
        return check_depth(args.check_depth)
    dev = torch.device(args.device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        print("gpu_check: error: --device cuda but torch sees no CUDA device", file=sys.stderr)
        return 2
    w, h = (int(x) for x in args.size.split("x"))
    name = torch.cuda.get_device_name(dev) if dev.type == "cuda" else f"CPU, {torch.get_num_threads()} threads"
    print(f"endosim GPU check: {name}; torch {torch.__version__}")
    rows = train_rows(dev, w, h, args.train_batch, args.steps)
    with tempfile.TemporaryDirectory() as tmp:
        if args.preset_steps:
            rows += preset_rows(dev, args.preset_steps, Path(tmp))
        rows += infer_rows(dev, w, h, args.infer_batch, args.steps)
        if args.frames:
            variant = "cuda_ad_rgb" if dev.type == "cuda" else os.environ.get("ENDOSIM_VARIANT", "llvm_ad_rgb")
            rows += render_rows(args.frames, Path(args.out) if args.out else Path(tmp), variant)
    print(format_table(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
