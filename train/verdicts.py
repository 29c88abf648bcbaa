"""The ablation's claims, each checked by a paired bootstrap interval (train.bootstrap).

A claim is one or more *differences*, each a signed sum of pooled metrics of (row, pool) cells,
oriented so that > 0 supports the claim (for an error such as rot_mean, write worse minus
better). Pools: "train" (the training-data row) and "unseen" (every other test set, pooled).
Verdict: `holds` if every difference's 95 % interval lies above 0, `reversed` if any lies below
0, else `not resolved`; a claim involving a row that was still improving when training stopped
(train.convergence) is `not resolved (row still improving)` whatever its intervals say, since
they compare networks that had not finished learning. A claim about pose (a POSE_BLOCK_KEYS metric)
involving a row whose pose network stayed at identity (train.convergence.POSE_RATIO) is
`not resolved (row's pose at identity)` likewise: it would compare a loss with an untrained
network, not with another loss. A claim whose rows are not in the run, or whose evaluations lack its
metric's per-frame errors, is skipped with a note.
Adding a claim is one entry in CLAIMS, e.g.
    Claim("self+light beats self on unseen subjects in depth a1", "a1",
          (((1, "self+light", UNSEEN), (-1, "self", UNSEEN)),)),
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from train.bootstrap import bootstrap
from train.pooling import POSE_BLOCK_KEYS, blocks, has_blocks

__all__ = ["Claim", "CLAIMS", "verdict", "judged", "verdict_lines"]

TRAIN, UNSEEN = "train", "unseen"
VERDICTS = ("holds", "reversed", "not resolved")

Term = tuple[float, str, str]          # (coefficient, row, pool)


@dataclass(frozen=True)
class Claim:
    text: str
    metric: str                         # a block metric of train.pooling: a1-a3, rot_mean, trans_mean, rpe_rot_mean
    differences: tuple[tuple[Term, ...], ...]


CLAIMS = (
    Claim("generalized beats direct on unseen subjects in depth a1", "a1",
          (((1, "generalized", UNSEEN), (-1, "direct", UNSEEN)),)),
    Claim("generalized beats direct on unseen subjects in rotation APE (rot_mean, lower is better)",
          "rot_mean", (((1, "direct", UNSEEN), (-1, "generalized", UNSEEN)),)),
    # the same question judged frame to frame: no Sim(3) alignment for the centres to get wrong
    Claim("generalized beats direct on unseen subjects in frame-to-frame rotation error "
          "(rpe_rot_mean, degrees, lower is better)",
          "rpe_rot_mean", (((1, "direct", UNSEEN), (-1, "generalized", UNSEEN)),)),
    Claim("direct is best on the training subjects in depth a1", "a1",
          (((1, "direct", TRAIN), (-1, "generalized", TRAIN)), ((1, "direct", TRAIN), (-1, "self", TRAIN)))),
    Claim("generalized loses less depth a1 from training to unseen subjects", "a1",
          (((1, "direct", TRAIN), (-1, "direct", UNSEEN), (-1, "generalized", TRAIN), (1, "generalized", UNSEEN)),)),
    # the paper's future work: does modelling the co-located light help on unseen subjects?
    Claim("self+light beats self on unseen subjects in depth a1", "a1",
          (((1, "self+light", UNSEEN), (-1, "self", UNSEEN)),)),
    Claim("self+light beats self on unseen subjects in rotation APE (rot_mean, lower is better)",
          "rot_mean", (((1, "self", UNSEEN), (-1, "self+light", UNSEEN)),)),
    Claim("self+light beats self on unseen subjects in frame-to-frame rotation error "
          "(rpe_rot_mean, degrees, lower is better)",
          "rpe_rot_mean", (((1, "self", UNSEEN), (-1, "self+light", UNSEEN)),)),
    Claim("generalized+light beats generalized on unseen subjects in depth a1", "a1",
          (((1, "generalized+light", UNSEEN), (-1, "generalized", UNSEEN)),)),
    Claim("generalized+light beats generalized on unseen subjects in rotation APE (rot_mean, lower is better)",
          "rot_mean", (((1, "generalized", UNSEEN), (-1, "generalized+light", UNSEEN)),)),
    Claim("generalized+light beats generalized on unseen subjects in frame-to-frame rotation error "
          "(rpe_rot_mean, degrees, lower is better)",
          "rpe_rot_mean", (((1, "generalized", UNSEEN), (-1, "generalized+light", UNSEEN)),)),
)


def verdict(intervals: list[tuple[float, float]]) -> str:
    """holds / reversed / not resolved from the (low, high) interval of each difference."""
    if any(hi < 0 for _, hi in intervals):
        return "reversed"
    if all(lo > 0 for lo, _ in intervals):
        return "holds"
    return "not resolved"


def judged(by_intervals: str, improving: list[str], at_identity: list[str] = ()) -> str:
    """The verdict's text: the intervals' verdict, unless a row still improving, or (for a pose
    claim) a row whose pose stayed at identity, leaves it open."""
    reasons = ([f"{', '.join(improving)} still improving"] if improving else []) + \
              [f"{row}'s pose at identity" for row in at_identity]
    if not reasons:
        return by_intervals
    return f"the intervals alone: {by_intervals}; not resolved ({'; '.join(reasons)})"


def _describe(metric: str, terms: tuple[Term, ...]) -> str:
    parts = []
    for k, (c, row, pool) in enumerate(terms):
        sign = ("-" if c < 0 else "+") if k else ("-" if c < 0 else "")
        coef = "" if abs(c) == 1 else f"{abs(c):g} "
        parts.append(f"{sign} {coef}{metric}({row}, {pool})".strip())
    return " ".join(parts)


def verdict_lines(evals: dict[str, list[dict[str, list[dict]]]], train_set: str,
                  claims=CLAIMS, still_improving: set[str] = frozenset(),
                  pose_at_identity: set[str] = frozenset()) -> list[str]:
    """One Markdown line per claim. evals: row -> per seed (the same count for every row) ->
    test set label -> the per-sequence entries evaluate() wrote; train_set: the label of the
    training-data row (every other set is `unseen`); still_improving: the rows some seed of
    which had not converged (their claims end `not resolved (... still improving)`);
    pose_at_identity: the rows some seed of whose pose networks stayed at identity (their pose
    claims end `not resolved (...'s pose at identity)`)."""
    lines = []
    for claim in claims:
        rows = sorted({row for d in claim.differences for _, row, _ in d})
        missing = [r for r in rows if r not in evals]
        if missing:
            lines.append(f"- {claim.text}: skipped, no `{'`, `'.join(missing)}` row in this run.")
            continue
        sets = {TRAIN: [train_set], UNSEEN: [s for s in evals[rows[0]][0] if s != train_set]}
        if not all(sets[p] for d in claim.differences for _, _, p in d):
            lines.append(f"- {claim.text}: skipped, no unseen test set in this run.")
            continue
        S = min(len(evals[r]) for r in rows)
        if not all(has_blocks(entries, claim.metric)
                   for r in rows for k in range(S) for entries in evals[r][k].values()):
            lines.append(f"- {claim.text}: skipped, these evaluations predate `{claim.metric}`'s per-frame "
                         "errors (evaluate the runs again).")
            continue
        cells, pools = {}, {}
        for row in rows:
            for pool, labels in sets.items():
                per_seed = [blocks([e for s in labels for e in evals[row][k][s]], claim.metric) for k in range(S)]
                cells[row, pool] = (np.stack([n for n, _ in per_seed]), np.stack([d for _, d in per_seed]))
                pools[row, pool] = pool
        parts, intervals = [], []
        for terms in claim.differences:
            used = {(row, pool) for _, row, pool in terms}

            def stat(v, terms=terms):
                return sum(c * v[row, pool] for c, row, pool in terms)
            est, lo, hi = bootstrap({k: cells[k] for k in used}, {k: pools[k] for k in used}, stat)
            intervals.append((lo, hi))
            parts.append(f"{_describe(claim.metric, terms)} = {est:+.4f} [95 % CI {lo:+.4f}, {hi:+.4f}]")
        lines.append(f"- {claim.text}: " + "; ".join(parts) + f" ({S} seed{'s' if S > 1 else ''}): "
                     + judged(verdict(intervals), [r for r in rows if r in still_improving],
                              [r for r in rows if r in pose_at_identity] if claim.metric in POSE_BLOCK_KEYS else []))
    return lines
