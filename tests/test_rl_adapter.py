"""The d3rlpy adapter keeps every transition and never touches the record."""

from __future__ import annotations

import numpy as np
import pytest

from helpers import smooth_dataset
from rewardprop.errors import InputError

pytest.importorskip("d3rlpy")

from rewardprop.rl.adapter import to_mdp_dataset


def test_round_trip_keeps_counts_and_inputs() -> None:
    t, true = smooth_dataset(n=230, label_ratio=1.0, seed=0, episode_len=50)
    # an unfinished last episode: d3rlpy alone would drop its 30 steps
    t = t.with_rewards(true)
    timeouts = np.asarray(t.timeouts).copy()
    timeouts[-1] = False
    from dataclasses import replace

    t = replace(t, timeouts=timeouts, labelled=None)
    before = {
        k: np.array(getattr(t, k))
        for k in ("observations", "actions", "rewards", "terminals", "timeouts")
    }
    ds = to_mdp_dataset(t)
    assert len(ds.episodes) == 5
    assert sum(len(ep.rewards) for ep in ds.episodes) == 230  # every step kept
    # d3rlpy samples no transition from the last step of a timed-out episode (no next state)
    assert ds.transition_count == 230 - 5
    np.testing.assert_allclose(ds.episodes[0].rewards.ravel(), true[:50], rtol=1e-6)
    for key, value in before.items():
        np.testing.assert_array_equal(getattr(t, key), value)


def test_missing_rewards_are_refused() -> None:
    t, _ = smooth_dataset(n=100, label_ratio=0.3, seed=1)
    with pytest.raises(InputError, match="missing"):
        to_mdp_dataset(t)
