"""Simulated annotation: hide rewards at random, keep the truth for scoring."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from rewardprop.data.transitions import Transitions
from rewardprop.errors import InputError
from rewardprop.seeding import make_rng

F64 = npt.NDArray[np.float64]


def mask_rewards(
    t: Transitions, ratio: float, seed: int | None = 0
) -> tuple[Transitions, dict[str, np.ndarray]]:
    """Keep a random ``ratio`` of the given rewards and hide the rest.

    Returns the masked record and the truth: ``rewards`` (every original reward, NaN where
    the input had none), ``labelled`` (kept) and ``hidden`` (given in the input, now hidden).
    At least one reward is always kept.
    """
    if not 0.0 < ratio <= 1.0:
        raise InputError("ratio", f"got {ratio}", "give the share of rewards to keep, in (0, 1]")
    given = np.flatnonzero(t.labelled_mask)
    if given.size == 0:
        raise InputError("rewards", "no reward is given, so none can be hidden", "give rewards")
    n_keep = max(1, round(ratio * given.size))
    keep = make_rng(seed).choice(given, n_keep, replace=False)
    labelled = np.zeros(len(t), dtype=bool)
    labelled[keep] = True
    hidden = t.labelled_mask & ~labelled
    masked = t.with_rewards(np.where(labelled, t.rewards, np.nan), labelled=labelled)
    truth = {
        "rewards": np.array(t.rewards, dtype=np.float64),
        "labelled": labelled,
        "hidden": hidden,
    }
    return masked, truth


def score_rewards(predicted: F64, truth: dict[str, np.ndarray]) -> dict[str, Any]:
    """MSE and Pearson r of the predicted rewards on the hidden transitions."""
    from rewardprop.metrics import pearson

    for key in ("rewards", "hidden"):
        if key not in truth:
            raise InputError("TRUTH", f"has no {key!r} array", "use the file written by `mask`")
    hidden = np.asarray(truth["hidden"], dtype=bool)
    true = np.asarray(truth["rewards"], dtype=np.float64)
    pred = np.asarray(predicted, dtype=np.float64).reshape(-1)
    if pred.shape != true.shape:
        raise InputError(
            "OUT",
            f"has {pred.shape[0]} rewards but TRUTH has {true.shape[0]}",
            "score the file inferred from the masked dataset",
        )
    if not hidden.any():
        raise InputError("TRUTH", "no reward was hidden", "mask with a ratio below 1")
    p, y = pred[hidden], true[hidden]
    if np.any(np.isnan(p)):
        raise InputError("OUT", "has missing rewards where TRUTH hid them", "run infer first")
    return {
        "mse": float(np.mean((p - y) ** 2)),
        "pearson": pearson(p, y),
        "n_hidden": int(hidden.sum()),
        "true_variance": float(np.var(y)),
    }
