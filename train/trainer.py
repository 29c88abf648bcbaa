"""One training loop for the three methods; the method only picks the loss (train.losses).

Read top to bottom: config -> data -> model and optimiser -> (resume) -> epochs of steps ->
a checkpoint per epoch. Units: the data come in `depth_scale` millimetres (the training data's
median depth, see train.data), so the paper's weights and the depth range [min_depth, max_depth]
mean the same on every dataset; the checkpoint stores depth_scale to convert back to mm.

Runs on CPU or CUDA, and under `torchrun` with DistributedDataParallel (gloo on CPU, nccl on
CUDA): every rank sees its share of each epoch, rank 0 alone writes the log and checkpoints.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import numpy as np
import torch

from endosim import EndosimError
from endosim.atomic import atomic_path, atomic_write_bytes
from endosim.progress import progress_bar
from train.config import TrainConfig, config_from_dict, config_to_dict, epoch_stride
from train.curves import CURVES_PNG, VAL_CSV
from train.data import TripletDataset, require_ground_truth
from train.lighting import Compensation, SpotLight
from train.losses import method_loss
from train.networks import DepthPoseModel, load_pretrained
from train.phases import PhaseTimer, no_timer

__all__ = [
    "method_loss", "CHECKPOINT", "LOG", "NonFiniteLoss", "train", "epoch_batches", "batch_compensation", "plot_log",
]

CHECKPOINT = "last.pt"
LOG = "log.jsonl"


class NonFiniteLoss(EndosimError):
    pass


def _distributed() -> tuple[int, int]:
    """(rank, world size); initialises the process group when launched by torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not torch.distributed.is_initialized():
        backend = "nccl" if torch.cuda.is_available() else "gloo"
        torch.distributed.init_process_group(backend)
    return (torch.distributed.get_rank(), world) if world > 1 else (0, 1)


def _device(name: str) -> torch.device:
    if name == "auto":
        if torch.cuda.is_available():
            local = int(os.environ.get("LOCAL_RANK", "0"))
            torch.cuda.set_device(local)
            return torch.device("cuda", local)
        return torch.device("cpu")
    return torch.device(name)


def _save_atomic(obj, path: Path) -> None:
    """torch.save through a file object: given a path, torch's zip names its records after the
    file (here the temporary ``.last.pt.tmp-<pid>``), so two identical runs differed in bytes;
    a file object's records are always ``archive/...``."""
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        torch.save(obj, f)


def _resumed(cfg: TrainConfig, ckpt_path: Path, given: dict[str, tuple[str, ...]] | None) -> tuple[TrainConfig, dict]:
    """(the saved run's config, its checkpoint) for --resume: refused when the checkpoint is
    missing or was trained with another method, other data or other explicit flags."""
    if not ckpt_path.is_file():
        raise EndosimError(f"{ckpt_path}: no checkpoint to resume from")
    state = torch.load(ckpt_path, map_location="cpu", weights_only=False)
    saved = config_from_dict(state["config"])
    if saved.method != cfg.method:
        raise EndosimError(f"{ckpt_path}: was trained with --method {saved.method}, not {cfg.method}")
    if _resolved(cfg.data) != _resolved(saved.data):
        raise EndosimError(f"{ckpt_path}: was trained on --data {' '.join(saved.data)}, not "
                           f"{' '.join(cfg.data)}; resume with the same --data, or start a new --out")
    for flag, names in (given or {}).items():
        ours, theirs = (tuple(getattr(c, n) for n in names) for c in (cfg, saved))
        if ours != theirs:
            shown = lambda v: "x".join(map(str, v))   # noqa: E731  (--size: WxH)
            raise EndosimError(f"{ckpt_path}: {flag} {shown(ours)} differs from the run's {shown(theirs)}; "
                               "--resume continues the run as it was started (only --epochs may grow): "
                               f"drop {flag}, or start a new --out")
    # resume exactly what was started; only the number of epochs may grow
    return dataclasses.replace(saved, epochs=max(cfg.epochs, saved.epochs)), state


def _make_model(cfg: TrainConfig, state: dict | None, dev: torch.device, timer: PhaseTimer | None) -> DepthPoseModel:
    """The networks on ``dev``, with the pretrained encoders on a fresh start and the timer's hooks."""
    model = DepthPoseModel(cfg.channels, cfg.scales, learned_light=cfg.light == "learned")
    if cfg.pretrained and not state:
        load_pretrained(model.depth.encoder, cfg.pretrained, frames=1)
        load_pretrained(model.pose.encoder, cfg.pretrained, frames=2)
    model.to(dev)
    if timer:
        timer.attach(model)
    return model


def _make_optimiser(cfg: TrainConfig, model: DepthPoseModel):
    """(Adam, its StepLR schedule); a learned light profile gets its own, larger lr."""
    nets = [p for name, p in model.named_parameters() if not name.startswith("light.")]
    groups = [{"params": nets}]
    if model.light is not None:
        groups.append({"params": list(model.light.parameters()), "lr": cfg.lr * cfg.light_lr_factor})
    # fused: one kernel over all parameters, a third of the per-tensor loop's time on the CPU
    # (the same update up to float32 rounding; docs/benchmarks.md, "Training speed")
    optimizer = torch.optim.Adam(groups, lr=cfg.lr, fused=True)
    scheduler = torch.optim.lr_scheduler.StepLR(optimizer, step_size=cfg.lr_decay_epoch, gamma=0.1)
    return optimizer, scheduler


@dataclass
class _Run:
    """What the epochs of one training run share, and the epoch, step and checkpoint that
    advance it. ``log`` and ``validate`` are rank 0's (None elsewhere)."""
    cfg: TrainConfig
    dataset: TripletDataset
    model: DepthPoseModel
    net: torch.nn.Module            # the model, or its DistributedDataParallel wrapper
    optimizer: torch.optim.Optimizer
    scheduler: torch.optim.lr_scheduler.StepLR
    dev: torch.device
    phase: Callable                 # phase name -> context manager: a PhaseTimer, or no_timer
    ckpt_path: Path
    rank: int
    world: int
    log: IO[str] | None
    validate: Callable[[int, int], None] | None    # a train.validation.Validator
    step: int
    last_terms: dict = field(default_factory=dict)

    def train_step(self, indices: list[int], epoch: int) -> dict:
        """One optimiser step on the triplets ``indices``; returns the loss terms. A non-finite
        loss stops the run (the checkpoint keeps the last good epoch)."""
        cfg, phase = self.cfg, self.phase
        with phase("data"):
            batch = _to(torch.utils.data.default_collate([self.dataset[i] for i in indices]), self.dev)
        with phase("forward"):
            disps, poses = self.net(batch)
        with phase("loss"):
            loss, terms = method_loss(cfg.method, batch, disps, poses, cfg.min_depth,
                                      cfg.max_depth, cfg.weights, batch_compensation(cfg, batch, self.model))
        bad = [k for k, v in terms.items() if not math.isfinite(v)]
        if bad or not torch.isfinite(loss):
            raise NonFiniteLoss(f"non-finite loss at step {self.step} (epoch {epoch + 1}) in term(s) "
                                f"{', '.join(bad) or 'total'}; {self.ckpt_path} keeps the last good epoch")
        with phase("backward"):
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
        with phase("optimiser"):
            self.optimizer.step()
        return terms

    def run_epoch(self, epoch: int, progress: bool) -> None:
        """This rank's steps of one epoch, each logged and (when due) validated, under a progress bar."""
        cfg = self.cfg
        batches = epoch_batches(self.dataset, cfg, epoch, self.rank, self.world)
        self.model.train()
        bar = progress_bar(len(batches), progress and self.rank == 0,
                           f"{cfg.method} epoch {epoch + 1}/{cfg.epochs}", "step")
        for indices in batches:
            terms = self.train_step(indices, epoch)
            self.step += 1
            self.last_terms = terms
            with self.phase("log"):
                if self.log:
                    self.log.write(json.dumps({"step": self.step, "epoch": epoch + 1,
                                               "lr": self.scheduler.get_last_lr()[0],
                                               "stride": self.dataset.stride, **terms}) + "\n")
                bar.set_postfix(loss=f"{terms['total']:.4f}")
                bar.update(1)
            if self.validate:
                with self.phase("validate"):
                    self.validate(self.step, cfg.epochs * len(batches))
        bar.close()

    def save(self, epoch: int) -> None:
        """Flush the log and write the checkpoint after epoch ``epoch`` (0-based)."""
        cfg = self.cfg
        self.log.flush()
        with self.phase("checkpoint"):
            _save_atomic({"model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
                          "scheduler": self.scheduler.state_dict(), "config": config_to_dict(cfg),
                          "method": cfg.method, "seed": cfg.seed, "epoch": epoch + 1, "step": self.step,
                          "depth_scale": self.dataset.depth_scale, "camera": self.dataset.camera_model,
                          "torch": torch.__version__}, self.ckpt_path)


def train(cfg: TrainConfig, out: str | Path, resume: bool = False, device: str = "auto",
          progress: bool = True, given: dict[str, tuple[str, ...]] | None = None,
          timer: PhaseTimer | None = None) -> dict:
    """Train cfg.method; writes out/last.pt each epoch, out/log.jsonl, out/losses.png, and with
    cfg.val the learning curve out/val.csv and out/curves.png (train.validation).

    With resume=True the run continues from out/last.pt with the config saved there (the log
    is cut back to that checkpoint's step). ``given``: flag -> the cfg fields it set (the CLI's
    explicit flags); on resume a flag whose value differs from the saved run's is refused, since
    the run continues with its own. ``timer``: a train.phases.PhaseTimer that times each phase
    of every step (benchmarks/train_speed.py). Returns a summary (epochs, steps, last terms)."""
    out = Path(out)
    rank, world = _distributed()
    dev = _device(device)
    ckpt_path = out / CHECKPOINT
    state = None
    if resume:
        cfg, state = _resumed(cfg, ckpt_path, given)
    elif ckpt_path.exists():
        raise EndosimError(f"{out}: holds a training run already; pass --resume or choose another --out")

    torch.manual_seed(cfg.seed)
    require_ground_truth(cfg.method, list(cfg.data))
    dataset = TripletDataset(list(cfg.data), size=(cfg.width, cfg.height), channels=cfg.channels,
                             depth_scale=state["depth_scale"] if state else None,
                             augment=cfg.augment, seed=cfg.seed, stride=cfg.stride,
                             light=cfg.light == "known")
    model = _make_model(cfg, state, dev, timer)
    optimizer, scheduler = _make_optimiser(cfg, model)
    start_epoch, step = 0, 0
    if state:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        start_epoch, step = state["epoch"], state["step"]
    # learning curves: rank 0 scores the networks after steps (RUN/val.csv, curves.png)
    validate = None
    if cfg.val and rank == 0:
        from train.validation import Validator  # here: it imports train.evaluate, which imports this module
        validate = Validator(cfg, out, model, dataset.depth_scale, dev, step)
    net = model
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(model, device_ids=[dev.index] if dev.type == "cuda" else None)

    created = not out.exists()
    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
        # rows past the checkpoint (all of them on a fresh start: a start killed before its
        # first checkpoint leaves a log that no run owns) would repeat steps
        _truncate_log(out / LOG, step)
    log = open(out / LOG, "a", buffering=1) if rank == 0 else None   # line-buffered: tail -f works
    run = _Run(cfg, dataset, model, net, optimizer, scheduler, dev, timer or no_timer, ckpt_path,
               rank, world, log, validate, step)
    completed = False
    try:
        for epoch in range(start_epoch, cfg.epochs):
            run.run_epoch(epoch, progress)
            scheduler.step()
            if rank == 0:
                run.save(epoch)
        completed = True
    finally:
        if log:
            log.close()
        if not completed and rank == 0 and not ckpt_path.exists():
            _remove_failed_start(out, created)
        if world > 1:
            torch.distributed.destroy_process_group()
    if rank == 0:
        plot_log(out / LOG, out / "losses.png")
    return {"epochs": cfg.epochs, "steps": run.step, "terms": run.last_terms, "depth_scale": dataset.depth_scale}


def _resolved(paths) -> list[str]:
    return [str(Path(p).resolve()) for p in paths]


def _remove_failed_start(out: Path, created: bool) -> None:
    """A run that failed before its first checkpoint leaves nothing behind: a log without a
    checkpoint is no run (and would make the next start refuse nothing, resume nothing)."""
    for name in (LOG, VAL_CSV, CURVES_PNG):
        (out / name).unlink(missing_ok=True)
    if created and out.is_dir() and not any(out.iterdir()):
        out.rmdir()


def _truncate_log(path: Path, step: int) -> None:
    """Drop log rows past the checkpoint's step (written by a run that died mid-epoch; step 0:
    a fresh start's leftovers)."""
    if path.exists():
        keep = [line for line in open(path) if line.strip() and json.loads(line)["step"] <= step]
        atomic_write_bytes(path, "".join(keep).encode())


def epoch_batches(dataset, cfg: TrainConfig, epoch: int, rank: int, world: int) -> list[list[int]]:
    """This rank's batches of one epoch: a shuffle seeded by (seed, epoch), so a resumed run
    sees the same order as an uninterrupted one, split across ranks like DistributedSampler."""
    dataset.set_epoch(epoch)
    dataset.set_stride(epoch_stride(cfg, epoch))
    order = np.random.default_rng([cfg.seed, epoch]).permutation(len(dataset))
    per_epoch = cfg.steps_per_epoch * cfg.batch_size * world if cfg.steps_per_epoch else len(order)
    order = np.resize(order, per_epoch) if per_epoch > len(order) else order[:per_epoch]
    mine = order[rank::world]
    n = len(mine) // cfg.batch_size
    if n == 0:
        raise EndosimError(f"{len(dataset)} triplets are fewer than one batch of {cfg.batch_size} per process")
    return [mine[i * cfg.batch_size:(i + 1) * cfg.batch_size].tolist() for i in range(n)]


def batch_compensation(cfg: TrainConfig, batch: dict, model: DepthPoseModel) -> Compensation | None:
    """The light model of this batch's photometric terms (None: light off)."""
    if cfg.light == "off":
        return None
    light = SpotLight.from_batch(batch) if cfg.light == "known" else model.light
    return Compensation(light, gain=cfg.light_gain, tone_knee=batch.get("tone_knee", 1.0),
                        tone_gamma=batch.get("tone_gamma", 1.0))


def _to(batch: dict, dev: torch.device) -> dict:
    return {k: v.to(dev) if torch.is_tensor(v) else v for k, v in batch.items()}



def plot_log(log_path: Path, png: Path) -> None:
    """Every logged term against the step, one panel per term, into a PNG."""
    rows = [json.loads(line) for line in open(log_path) if line.strip()]
    if not rows:
        return
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    keys = [k for k in rows[-1] if k not in ("step", "epoch", "lr", "stride")]
    fig, axes = plt.subplots(1, len(keys), figsize=(3.2 * len(keys), 2.8), squeeze=False)
    steps = [r["step"] for r in rows]
    for ax, k in zip(axes[0], keys):
        ax.plot(steps, [r.get(k, float("nan")) for r in rows], lw=0.8)
        ax.set_title(k, fontsize=9)
        ax.set_xlabel("step", fontsize=8)
        ax.tick_params(labelsize=7)
    fig.tight_layout()
    with atomic_path(png) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
