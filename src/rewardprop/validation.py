"""Held-out labels: how every method estimates its own accuracy, in one place.

Part of the given rewards is held out, predicted as if missing and scored; the estimate a
user sees is that MSE and Pearson r (the user has no ground truth for the missing rewards).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator, Mapping
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from rewardprop.errors import DegenerateInputWarning
from rewardprop.metrics import pearson
from rewardprop.seeding import make_rng

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
#: fewest labels for which part is held out to estimate the accuracy
MIN_LABELS_FOR_VALIDATION = 10
#: folds are added until this many labels have been held out (or the fold limit is reached)
MIN_HELD_OUT = 5_000


@dataclass(frozen=True)
class Validation(Mapping[str, Any]):
    """The held-out estimate: ``mse``, ``pearson``, ``n`` labels over ``folds`` folds
    (NaN and 0 without). Reads like a dict (``v["mse"]``) for reports and JSON."""

    mse: float = float("nan")
    pearson: float = float("nan")
    n: int = 0
    folds: int = 0

    @classmethod
    def score(cls, pred: F64, truth: F64, folds: int) -> Validation:
        return cls(float(np.mean((pred - truth) ** 2)), pearson(pred, truth), int(pred.size), folds)

    def __getitem__(self, key: str) -> Any:
        return asdict(self)[key]

    def __iter__(self) -> Iterator[str]:
        return iter(asdict(self))

    def __len__(self) -> int:
        return 4


@dataclass(frozen=True)
class HeldOutPredictions:
    """The held-out given rewards behind a :class:`Validation`, for calibration (intervals).

    ``index``: their positions in the dataset; ``pred``: each one's prediction from a fit that
    did not see it. Empty (``HeldOutPredictions.empty()``) when nothing was held out.
    """

    index: I64
    pred: F64

    @classmethod
    def empty(cls) -> HeldOutPredictions:
        return cls(np.empty(0, dtype=np.int64), np.empty(0))

    def __len__(self) -> int:
        return int(self.index.size)


@dataclass(frozen=True)
class HeldOut:
    """A random order of the labelled nodes: the first ``n_val`` are held out of the fit."""

    order: I64
    n_val: int

    @property
    def val(self) -> I64:
        out: I64 = np.sort(self.order[: self.n_val])
        return out

    @property
    def train(self) -> I64:
        out: I64 = np.sort(self.order[self.n_val :])
        return out

    def folds(self, max_folds: int) -> list[I64]:
        """Fold 0 (the fit's own hold-out), then further folds of the same size from the
        training labels, only while the held-out labels are too few for a stable estimate
        (none with ``max_folds`` 0)."""
        if not self.n_val or max_folds < 1:
            return []
        rest = self.order[self.n_val :]
        n = self.n_val
        n_folds = min(max_folds, 1 + rest.size // n, -(-MIN_HELD_OUT // n))
        return [self.val] + [np.sort(rest[i * n : (i + 1) * n]) for i in range(n_folds - 1)]


def hold_out(lab: BoolArray, fraction: float, seed: int | None, stacklevel: int = 3) -> HeldOut:
    """Hold out ``fraction`` of the labels (at least one) when there are at least
    :data:`MIN_LABELS_FOR_VALIDATION`; warn when there are too few."""
    lab_idx = np.flatnonzero(lab)
    n_val = 0
    if lab_idx.size >= MIN_LABELS_FOR_VALIDATION and fraction > 0:
        n_val = max(1, round(fraction * lab_idx.size))
    elif fraction > 0:
        warnings.warn(
            f"only {lab_idx.size} given rewards: too few to hold some out, so no accuracy "
            "estimate is made",
            DegenerateInputWarning,
            stacklevel=stacklevel,
        )
    order: I64 = make_rng(seed).permutation(lab_idx)
    return HeldOut(order, n_val)


def solve_folds(
    graph: Any,
    folds: list[I64],
    lab: BoolArray,
    rewards: F64,
    fallback: Any,
    values: F64,
    searched: bool,
    tol: float,
) -> dict[str, Any]:
    """Each fold's labels solved for as if missing, on the fitted graph (fold 0 is the fit's
    own hold-out; the others were seen by the fit through 1 of thousands of terms), warm-
    started from the full solve. With ``searched``, fold 0 chose the energy's scale, so the
    estimate comes from the other folds when there are any."""
    if not folds:
        return {"n": 0}
    used = (folds[1:] or folds) if searched else folds
    preds, truths = [], []
    for fold in used:
        mask = lab.copy()
        mask[fold] = False
        res = graph.solve(mask, rewards, fallback, x0=values, tol=tol)
        preds.append(res.values[fold])
        truths.append(rewards[fold])
    return {
        "n": int(sum(f.size for f in used)),
        "folds": len(used),
        "scale_fold_reused": bool(searched and len(used) == 1 and len(folds) == 1),
        "index": np.concatenate(used).astype(np.int64),
        "pred": np.concatenate(preds),
        "truth": np.concatenate(truths),
    }
