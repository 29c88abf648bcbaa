"""The smoke-training measure of tests/test_trainer.py and tests/test_fisheye_training.py, in
one place so that benchmarks/stack_drift.py measures its margins with the tests' own code:
the method's loss on one fixed batch of every triplet, before and after a short `train` run."""

from __future__ import annotations

from pathlib import Path

import torch


def loss_on_all_triplets(cfg, state_dict=None) -> float:
    """The method's loss on one fixed batch of every triplet (train-mode forward, no update)."""
    from train.data import TripletDataset
    from train.losses import method_loss
    from train.networks import DepthPoseModel
    ds = TripletDataset(list(cfg.data), size=(cfg.width, cfg.height), channels=cfg.channels,
                        stride=cfg.stride)
    batch = torch.utils.data.default_collate([ds[i] for i in range(len(ds))])
    torch.manual_seed(cfg.seed)                       # the trainer's initial weights
    model = DepthPoseModel(cfg.channels, cfg.scales)
    if state_dict is not None:
        model.load_state_dict(state_dict)
    with torch.no_grad():
        disps, poses = model(batch)
        return float(method_loss(cfg.method, batch, disps, poses, cfg.min_depth, cfg.max_depth)[0])


# A smoke run that descends its measured loss: one epoch of 4 steps, each on all 8 triplets
SMOKE_DESCENT = dict(epochs=1, steps=4, batch_size=8, lr=1e-4)


def loss_ratio(method: str, seq: Path, seed: int, run: Path, epochs: int = 6, steps: int = 4,
               **overrides) -> float:
    """after / before of a smoke run of `epochs` x `steps` steps (lr 3e-4 unless given) on `seq`:
    1 when nothing was learnt."""
    from train import config as train_config, trainer
    cfg = train_config.make_config(method, [str(seq)], "smoke", epochs=epochs, steps_per_epoch=steps,
                              lr=overrides.pop("lr", 3e-4), seed=seed, **overrides)
    summary = trainer.train(cfg, run, progress=False)
    assert summary["steps"] == epochs * steps
    after = loss_on_all_triplets(cfg, torch.load(run / trainer.CHECKPOINT, weights_only=False)["model"])
    return after / loss_on_all_triplets(cfg)


def tiny_sequence(out: Path) -> Path:
    """10 flat-lit frames at 64 x 64 (the tiny_seq fixture): 8 triplets, seconds to train on."""
    from conftest import small_config
    from sim.generate import generate_sequence
    generate_sequence(small_config("stomach_flat", 64, 64, spp=2), 2, out, 10, progress=False)
    return out
