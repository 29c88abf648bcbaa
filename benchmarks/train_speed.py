"""Training throughput of `endosim train` as the command runs it, against the machine's own limit
and, with --baseline, against an earlier commit in the same run (docs/benchmarks.md).

    .venv/bin/python benchmarks/train_speed.py [--baseline COMMIT] [--rows self,direct,...]
        [--sizes 160x128,96x64] [--steps 6] [--data SEQ]

For every size and row (a method, or a `+light` variant, as the ablation names them) it trains on
a rendered medium subject (rendered once into .bench/ unless --data names one) with the medium
preset at that size, in a fresh process per code version, and prints:
- s/step and images/s of the command's steps (the median interval between optimiser steps after
  two warm-up steps: data, networks, loss, backward, optimiser and logging, as `train` runs them),
  for the current code and the baseline commit, which train at once and take their steps in turn,
  and the speed-up (the median ratio over pairs of steps taken back to back);
- the share of each phase of the current code's steps (train.phases), and the checkpoint per epoch;
- the networks' forward + backward alone on the same batch;
- the FLOPs of one step (convolutions and matrix products, torch.utils.flop_counter) divided by
  the step time and by the attainable FLOP rate of this machine, measured here by the faster of
  a large matrix product and a ResNet-sized convolution: the fraction of peak a step reaches.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from train.methods import VARIANTS  # noqa: E402

WARM_UP = 2          # optimiser steps left out of the median: allocation, thread pools, first-touch

# Runs in a fresh process with PYTHONPATH = the code version's tree; uses only make_config and
# train, whose signatures every version shares, and train.phases where the version has it. After
# each optimiser step it says so and waits for "go" on stdin: the parent lets the versions take
# their steps in turn, so a slow spell of a shared machine hits both alike.
CHILD = r"""
import inspect, json, sys, tempfile, time, torch
from train.config import make_config
from train.trainer import train
args = json.loads(sys.argv[1])
cfg = make_config(args["method"], [args["data"]], "medium", width=args["width"], height=args["height"],
                  epochs=1, steps_per_epoch=args["steps"] + args["warm_up"], **args["overrides"])
step, went, waited = torch.optim.Adam.step, [], [0.0]
def step_in_turn(self, *a, **k):
    out = step(self, *a, **k)
    done = time.perf_counter()
    print(f"step {done - went[-1]}" if went else "ready", flush=True)
    sys.stdin.readline()
    went.append(time.perf_counter())
    waited[0] += went[-1] - done
    return out
torch.optim.Adam.step = step_in_turn
extra = {}
if "timer" in inspect.signature(train).parameters:
    from train.phases import PhaseTimer
    extra["timer"] = timer = PhaseTimer()
with tempfile.TemporaryDirectory() as d:
    train(cfg, d + "/run", progress=False, **extra)
if extra:   # the turns were taken inside optimizer.step
    timer.seconds["optimiser"] -= waited[0]
print(json.dumps({"shares": timer.shares(), "checkpoint_s": timer.seconds.get("checkpoint", 0.0)} if extra else {}))
"""


def baseline_tree(commit: str, work: Path) -> Path:
    """The files of `commit` in work/<commit>, from git archive (made once)."""
    sha = subprocess.run(["git", "-C", str(REPO), "rev-parse", commit], check=True, capture_output=True,
                         text=True).stdout.strip()
    tree = work / sha[:12]
    if not (tree / "train" / "trainer.py").is_file():
        tree.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "-C", str(REPO), "archive", sha], check=True, capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
    return tree


def medium_subject(work: Path) -> Path:
    """A medium subject (600 frames, 160 x 128, seed 0), rendered once into work/."""
    seq = work / "medium" / "subject_1"
    if not (seq / "meta.json").is_file() or (seq / ".incomplete").exists():
        subprocess.run([sys.executable, "-m", "cli", "dataset", "--subjects", "1", "--n", "600",
                        "--size", "160x128", "--seed", "0", "--out", str(work / "medium"), "--quiet"],
                       check=True, cwd=REPO)
    return seq


def steps_in_turn(trees: dict[str, Path], args: dict) -> dict[str, dict]:
    """Train args' row with every code version at once, one step each in turn (alternating who
    goes first): per version its step times after the warm-up and what its child reported."""
    children = {name: subprocess.Popen([sys.executable, "-c", CHILD, json.dumps(args)], cwd=tree, text=True,
                                       stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                       env={**os.environ, "PYTHONPATH": str(tree)})
                for name, tree in trees.items()}

    def said(name: str) -> str:
        line = children[name].stdout.readline()
        if not line:
            raise SystemExit(f"training in {trees[name]} failed:\n{children[name].stderr.read()[-3000:]}")
        return line.strip()
    for name in children:
        assert said(name) == "ready"
    times = {name: [] for name in children}
    order = list(children)
    for k in range(1, args["warm_up"] + args["steps"]):
        for name in order if k % 2 else order[::-1]:
            children[name].stdin.write("go\n")
            children[name].stdin.flush()
            seconds = float(said(name).split()[1])
            if k >= args["warm_up"]:
                times[name].append(seconds)
    results = {}
    for name, child in children.items():
        out, err = child.communicate("go\n")
        if child.returncode:
            raise SystemExit(f"training in {trees[name]} failed:\n{err[-3000:]}")
        results[name] = {**json.loads(out.strip().splitlines()[-1]), "times": times[name]}
    return results


def attainable_flops() -> dict[str, float]:
    """FLOP/s of a 2048^2 matrix product and of a 3x3 convolution of ResNet-18's layer2 size."""
    a, b = torch.randn(2048, 2048), torch.randn(2048, 2048)
    x, conv = torch.randn(8, 128, 64, 80), torch.nn.Conv2d(128, 128, 3, padding=1, bias=False)
    rates = {}
    with torch.no_grad():
        for name, fn, flops in (("matmul", lambda: a @ b, 2 * 2048 ** 3),
                                ("conv", lambda: conv(x), 2 * 8 * 128 * 128 * 9 * 64 * 80)):
            fn()
            best = float("inf")
            for _ in range(5):
                t0 = time.perf_counter()
                fn()
                best = min(best, time.perf_counter() - t0)
            rates[name] = flops / best
    return rates


def real_batch(data: Path, width: int, height: int, overrides: dict) -> dict:
    from train.data import TripletDataset
    ds = TripletDataset([data], size=(width, height), stride=14, augment=True,
                        light=overrides.get("light") == "known")
    return torch.utils.data.default_collate([ds[i] for i in range(0, 8 * 37, 37)])


def step_flops_and_networks(method: str, overrides: dict, batch: dict) -> tuple[float, float]:
    """(FLOPs of one training step, seconds of the networks' forward + backward alone)."""
    from torch.utils.flop_counter import FlopCounterMode

    from train.config import make_config
    from train.losses import method_loss
    from train.networks import DepthPoseModel
    from train.trainer import batch_compensation
    torch.manual_seed(0)
    model = DepthPoseModel("red")
    cfg = make_config(method, ["unused"], "medium", **overrides)
    with FlopCounterMode(display=False) as counter:
        disps, poses = model(batch)
        loss, _ = method_loss(method, batch, disps, poses, cfg.min_depth, cfg.max_depth, cfg.weights,
                              batch_compensation(cfg, batch, model))
        loss.backward()

    def networks():
        disps, poses = model(batch)
        (sum(d.mean() for d in disps.values()) + sum(p.sum() for p in poses.values())).backward()
    networks()
    times = []
    for _ in range(3):
        t0 = time.perf_counter()
        networks()
        times.append(time.perf_counter() - t0)
    return counter.get_total_flops(), sorted(times)[1]


def _median_time(fn, repeat: int = 3) -> float:
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return sorted(times)[len(times) // 2]


def levers(data: Path, width: int, height: int) -> None:
    """Each lever alone, off and on, on the same real batch: seconds of the part it acts on
    (the direct loss for SSIM's mean, generalized+light's for the light model), and the ratio."""
    import torch.nn.functional as F

    from train import losses, memo as memo_module
    from train.config import make_config
    from train.data import TripletDataset
    from train.losses import method_loss
    from train.networks import DepthPoseModel
    from train.trainer import batch_compensation
    light = {"light": "known"}
    batch = real_batch(data, width, height, light)
    torch.manual_seed(0)
    model = DepthPoseModel("red")
    with torch.no_grad():
        disps, poses = model(batch)
    cfg = make_config("generalized", ["unused"], "medium", width=width, height=height, **light)

    def loss_fb(method="generalized", comp=True):
        d = {k: v.clone().requires_grad_() for k, v in disps.items()}
        p = {k: v.clone().requires_grad_() for k, v in poses.items()}
        method_loss(method, batch, d, p, cfg.min_depth, cfg.max_depth, cfg.weights,
                    batch_compensation(cfg, batch, model) if comp else None)[0].backward()

    def nets_fb(m=model, b=batch):
        d, p = m(b)
        (sum(x.mean() for x in d.values()) + sum(x.sum() for x in p.values())).backward()
    rows = []
    box = losses.box_mean
    pooled = _median_time(lambda: (setattr(losses, "box_mean", lambda t: F.avg_pool2d(t, 3, stride=1)),
                                   loss_fb("direct", False), setattr(losses, "box_mean", box)))
    rows.append(("SSIM window mean: avg_pool2d -> shifted sums", "direct loss f+b", pooled,
                 _median_time(lambda: loss_fb("direct", False))))
    get = memo_module.Memo.get
    memo_module.Memo.get = lambda self, name, inputs, compute: compute()
    unshared = _median_time(loss_fb)
    memo_module.Memo.get = get
    rows.append(("light model's shared parts once (memo)", "generalized+light loss f+b", unshared,
                 _median_time(loss_fb)))
    params = list(model.parameters())
    for p_ in params:
        p_.grad = torch.randn_like(p_)
    loop, fused = (torch.optim.Adam(params, lr=1e-9, fused=f) for f in (False, True))
    rows.append(("Adam: per-tensor loop -> fused", "optimiser step", _median_time(loop.step),
                 _median_time(fused.step)))
    fresh = TripletDataset([data], size=(width, height), stride=14, augment=True, cache_bytes=0)
    kept = TripletDataset([data], size=(width, height), stride=14, augment=True)
    items = range(0, 8 * 37, 37)
    for i in items:
        kept[i]
    rows.append(("frames kept in memory", "8 items", _median_time(lambda: [fresh[i] for i in items]),
                 _median_time(lambda: [kept[i] for i in items])))
    plain = _median_time(nets_fb)
    last = model.to(memory_format=torch.channels_last)
    cl_batch = {k: v.contiguous(memory_format=torch.channels_last) if torch.is_tensor(v) and v.dim() == 4 else v
                for k, v in batch.items()}
    rows.append(("channels_last", "networks f+b", plain, _median_time(lambda: nets_fb(last, cl_batch))))
    model.to(memory_format=torch.contiguous_format)
    big = torch.utils.data.default_collate([kept[i] for i in range(0, 16 * 37, 37)])
    rows.append(("batch 16 instead of 8, per 8 images", "networks f+b", plain,
                 _median_time(lambda: nets_fb(model, big)) / 2))
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    rows.append((f"{threads} threads instead of 1", "networks f+b", _median_time(nets_fb), plain))
    torch.set_num_threads(threads)
    print(f"\nlevers at {width}x{height}, each alone (median of 3):")
    print(f"{'lever':>46s} {'acts on':>28s} {'off s':>7s} {'on s':>7s} {'gain':>6s}")
    for name, part, off, on in rows:
        print(f"{name:>46s} {part:>28s} {off:7.3f} {on:7.3f} {off / on:5.2f}x", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", help="an earlier commit to measure in the same run (e.g. the one before a change)")
    ap.add_argument("--rows", default=",".join(VARIANTS), help="ablation rows (default: all)")
    ap.add_argument("--sizes", default="160x128,96x64")
    ap.add_argument("--steps", type=int, default=8, help="timed steps per row, after the warm-up")
    ap.add_argument("--data", type=Path, help="a sequence to train on (default: render a medium subject)")
    ap.add_argument("--work", type=Path, default=REPO / ".bench", help="where the subject and trees go")
    ap.add_argument("--levers", action="store_true", help="also time each lever alone, on and off")
    args = ap.parse_args()
    rows = [r.strip() for r in args.rows.split(",")]
    unknown = [r for r in rows if r not in VARIANTS]
    if unknown:
        raise SystemExit(f"--rows: unknown row {unknown[0]!r}; choose from {', '.join(VARIANTS)}")
    data = args.data or medium_subject(args.work)
    trees = {"current": REPO}
    if args.baseline:
        trees = {"baseline": baseline_tree(args.baseline, args.work), **trees}
    rates = attainable_flops()
    peak = max(rates.values())
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, batch 8, {data}; attainable: "
          + ", ".join(f"{k} {v / 1e9:.1f} GFLOP/s" for k, v in rates.items()))
    print(f"baseline: {args.baseline or '-'}; {args.steps} timed steps after {WARM_UP} warm-up steps, "
          "the versions' steps taken in turn")
    head = (f"{'size':>8s} {'row':>18s} {'base s':>7s} {'s/step':>7s} {'img/s':>6s} {'speed-up':>8s} "
            f"{'nets f+b':>8s} {'GFLOP':>6s} {'% peak':>6s}  phases (current code)")
    print(head)
    for size in args.sizes.split(","):
        width, height = (int(v) for v in size.split("x"))
        for row in rows:
            overrides = {k: v for k, v in VARIANTS[row].items() if k != "method"}
            method = VARIANTS[row]["method"]
            spec = {"method": method, "data": str(data), "width": width, "height": height,
                    "steps": args.steps, "warm_up": WARM_UP, "overrides": overrides}
            results = steps_in_turn(trees, spec)
            for r in results.values():
                r["step_s"] = statistics.median(r["times"])
            flops, nets = step_flops_and_networks(method, {"width": width, "height": height, **overrides},
                                                  real_batch(data, width, height, overrides))
            new = results["current"]
            base = results.get("baseline")
            shares = " ".join(f"{p} {100 * v:.0f}%" for p, v in new["shares"].items() if v >= 0.005)
            # the speed-up: median over the pairs of steps taken back to back
            gain = statistics.median(b / c for b, c in zip(base["times"], new["times"])) if base else float("nan")
            print(f"{size:>8s} {row:>18s} {base['step_s'] if base else float('nan'):7.2f} {new['step_s']:7.2f} "
                  f"{8 / new['step_s']:6.2f} {gain:7.2f}x "
                  f"{nets:8.2f} {flops / 1e9:6.1f} {100 * flops / new['step_s'] / peak:5.0f}%  {shares}; "
                  f"checkpoint {new['checkpoint_s']:.2f} s/epoch", flush=True)
        if args.levers:
            levers(data, width, height)


if __name__ == "__main__":
    main()
