"""rewardprop.study: one masked run equals masking, fitting and scoring by hand."""

from __future__ import annotations

import numpy as np

from helpers import smooth_dataset
from rewardprop.baselines import make_method
from rewardprop.data.mask import mask_rewards, score_rewards
from rewardprop.study import masked_run


def test_masked_run_equals_the_steps_by_hand() -> None:
    data, _ = smooth_dataset(n=300, label_ratio=1.0, seed=3)
    result = masked_run(data, "knn", 0.2, seed=1, validation_fraction=0.0)
    masked, truth = mask_rewards(data, 0.2, seed=1)
    model = make_method("knn", random_state=1)
    model.validation_fraction = 0.0
    model.fit(masked)
    score = score_rewards(model.transduction_, truth)
    assert result.mse == score["mse"]
    assert result.pearson == score["pearson"]
    np.testing.assert_array_equal(result.predicted, model.transduction_)
    assert result.n_labelled == masked.n_labelled == 60
    assert result.n_unlabelled == 240
    assert np.isnan(result.heldout_mse)  # no labels held out
    assert set(result.as_row()) == {
        "mse", "pearson", "heldout_mse", "n_labelled", "n_unlabelled", "seconds",
    }  # fmt: skip


def test_without_a_ratio_the_own_labels_are_kept_and_nothing_is_scored() -> None:
    data, _ = smooth_dataset(n=300, label_ratio=0.3, seed=3)
    result = masked_run(data, "knn", None, seed=0)
    assert result.truth is None
    assert np.isnan(result.mse) and np.isnan(result.pearson)
    assert np.isfinite(result.heldout_mse)
    assert result.n_labelled == data.n_labelled
