"""Test data builders shared by the test modules."""

from __future__ import annotations

import numpy as np

from rewardprop.data.transitions import Transitions


def smooth_dataset(
    n: int = 200,
    obs_dim: int = 4,
    act_dim: int = 2,
    label_ratio: float = 0.3,
    seed: int = 0,
    episode_len: int = 50,
) -> tuple[Transitions, np.ndarray]:
    """Random states and actions with a smooth reward; returns (masked record, true rewards)."""
    g = np.random.default_rng(seed)
    obs = g.normal(size=(n, obs_dim))
    act = g.uniform(-1, 1, size=(n, act_dim))
    true = np.sin(obs[:, 0]) + np.cos(obs[:, 1]) + 0.2 * act[:, 0]
    lab = g.random(n) < label_ratio
    lab[:2] = True  # at least two distinct labels
    rewards = np.where(lab, true, np.nan)
    ends = np.zeros(n, dtype=bool)
    ends[episode_len - 1 :: episode_len] = True
    ends[-1] = True
    t = Transitions(
        observations=obs,
        actions=act,
        rewards=rewards,
        terminals=np.zeros(n, dtype=bool),
        timeouts=ends,
        next_observations=np.roll(obs, -1, axis=0),
    )
    return t, true
