"""The d3rlpy boundary: `Transitions` to `d3rlpy.dataset.MDPDataset`.

d3rlpy's episode builder edits the caller's arrays and drops every step after the last
terminal or timeout flag. The adapter hands it fresh float32 copies and closes the last
episode itself, so every transition reaches the learner and the record is never touched.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rewardprop.data.transitions import Transitions
from rewardprop.errors import InputError


def mdp_arrays(t: Transitions) -> dict[str, np.ndarray]:
    """The five arrays of an ``MDPDataset``: float32 copies, the last episode closed.

    Raises :class:`InputError` if a reward is still missing (run ``rewardprop infer`` first).
    """
    rewards = np.asarray(t.rewards, dtype=np.float64)
    missing = np.isnan(rewards)
    if missing.any():
        raise InputError(
            "rewards",
            f"{int(missing.sum())} of {len(t)} rewards are missing",
            "fill them first (rewardprop infer) or use the oracle rewards",
        )
    terminals = np.array(t.terminals, dtype=np.float32)
    timeouts = np.array(t.timeouts, dtype=np.float32)
    if terminals[-1] == 0 and timeouts[-1] == 0:
        timeouts[-1] = 1.0  # d3rlpy would drop the unfinished last episode
    return {
        "observations": np.array(t.observations, dtype=np.float32),
        "actions": np.array(t.actions, dtype=np.float32),
        "rewards": np.array(rewards, dtype=np.float32).reshape(-1, 1),
        "terminals": terminals,
        "timeouts": timeouts,
    }


def to_mdp_dataset(t: Transitions) -> Any:
    """A d3rlpy ``MDPDataset`` holding copies of the record's arrays.

    Raises :class:`InputError` if a reward is still missing (run ``rewardprop infer`` first).
    """
    from d3rlpy.dataset import MDPDataset

    return MDPDataset(**mdp_arrays(t))
