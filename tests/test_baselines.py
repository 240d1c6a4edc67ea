from __future__ import annotations

import numpy as np
import pytest

from helpers import smooth_dataset
from rewardprop.baselines import KNNRewards
from rewardprop.errors import InputError


def test_knn_beats_zero_fill_and_keeps_given_rewards() -> None:
    t, true = smooth_dataset(n=800, seed=1, label_ratio=0.2)
    m = KNNRewards(k=5).fit(t)
    hidden = ~t.labelled_mask
    mse = np.mean((m.transduction_[hidden] - true[hidden]) ** 2)
    assert mse < np.mean(true[hidden] ** 2)
    np.testing.assert_array_equal(m.transduction_[~hidden], t.rewards[~hidden])
    d = KNNRewards(k=5, weights="distance").fit(t)
    assert np.mean((d.transduction_[hidden] - true[hidden]) ** 2) < np.mean(true[hidden] ** 2)
    out = m.transform(t)
    assert np.isfinite(out.rewards).all()


def test_knn_rejects_bad_input() -> None:
    t, _ = smooth_dataset(n=50, seed=1)
    with pytest.raises(InputError):
        KNNRewards().fit(t.with_rewards(np.full(50, np.nan)))
    with pytest.raises(InputError):
        KNNRewards(weights="gaussian").fit(t)
