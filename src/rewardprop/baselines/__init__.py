"""Baselines behind the same interface as `RewardPropagator` (fit, transduction_, transform)."""

from rewardprop.baselines.base import BaselineModel
from rewardprop.baselines.knn import KNNRewards

__all__ = ["BaselineModel", "KNNRewards"]
