"""Baselines without a graph: zero fill (UDS) and an MLP regressor on the labelled pairs."""

from __future__ import annotations

import numpy as np

from rewardprop.baselines.base import F64, BaselineModel
from rewardprop.baselines.nets import MLPConfig, train_mlp
from rewardprop.data.transitions import Transitions


class ZeroFill(BaselineModel):
    """Unlabelled rewards set to a constant, zero by default (the reward fill of UDS,
    Yu et al. 2022, which takes zero as the minimum reward)."""

    def __init__(self, value: float = 0.0) -> None:
        self.value = value

    def _fit_predict(self, X: F64, rewards: F64, lab: np.ndarray, t: Transitions) -> F64:
        return np.full(int((~lab).sum()), float(self.value))


class MLPRewards(BaselineModel):
    """An MLP regressor trained on the labelled state-action pairs, early stopping on 15 % of
    them held out; what most users would try first."""

    def __init__(self, config: MLPConfig | None = None, random_state: int = 0) -> None:
        self.config = config or MLPConfig()
        self.random_state = random_state

    def _fit_predict(self, X: F64, rewards: F64, lab: np.ndarray, t: Transitions) -> F64:
        model = train_mlp(X[lab], rewards[lab], config=self.config, seed=self.random_state)
        return model.predict(X[~lab])
