"""The public Dataset (train/dataset.py): the README's runnable loop runs as written on a
tiny sequence, every key an item carries is documented, and the optional channels are refused
in one line where a sequence lacks them."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch

import train.dataset as public
from endosim import EndosimError

DOC = Path(__file__).resolve().parents[1] / "README.md"
EXAMPLE_SEQ = "out/stomach_seed1"


def example() -> str:
    """The python block of the README's training loop on endosim data."""
    section = DOC.read_text(encoding="utf-8").split("Your own training loop on endosim data", 1)[1]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_the_readme_example_runs_on_a_tiny_sequence(tiny_seq, capsys):
    code = example()
    assert EXAMPLE_SEQ in code and len(code.splitlines()) <= 25
    exec(compile(code.replace(EXAMPLE_SEQ, str(tiny_seq)), str(DOC), "exec"), {})
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 1 and lines[0].endswith("mm") and float(lines[0].split()[1]) > 0


def test_every_key_of_an_item_is_documented(tiny_seq):
    ds = public.TripletDataset([tiny_seq], channels="gray", stride=2, depth_scale=1.0, augment=True)
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=2)))
    documented = set(re.findall(r"[A-Za-z_]+", public.__doc__))
    assert set(batch) <= documented, sorted(set(batch) - documented)
    assert batch["target"].shape == (2, 1, 64, 64) and batch["T_prev_t"].shape == (2, 4, 4)
    assert (batch["depth"][batch["depth"] > 0] > 5).all()          # depth_scale=1: millimetres


def test_missing_ground_truth_channels_are_refused(tiny_seq):
    with pytest.raises(EndosimError, match="has no normals channel"):
        public.TripletDataset([tiny_seq], ground_truth=("normals",))
    with pytest.raises(EndosimError, match="ground_truth: depth is not one of"):
        public.TripletDataset([tiny_seq], ground_truth=("depth",))
