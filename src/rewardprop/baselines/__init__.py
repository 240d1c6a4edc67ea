"""Baselines behind the same interface as `RewardPropagator` (fit, transduction_, transform).

``make_method(name)`` builds any reward-inference method by the name used in the CLI's
``--method`` and in the benchmark tables.
"""

from __future__ import annotations

from typing import Any

from rewardprop.baselines.base import BaselineModel
from rewardprop.baselines.knn import KNNRewards
from rewardprop.baselines.semi import TGR, GaussianLP, PhiGCN
from rewardprop.baselines.simple import MLPRewards, ZeroFill
from rewardprop.errors import InputError

METHODS = ("train", "knn", "mlp", "gaussian_lp", "zero", "tgr", "phi_gcn", "stack")
_BASELINES: dict[str, type[BaselineModel]] = {
    "knn": KNNRewards,
    "mlp": MLPRewards,
    "gaussian_lp": GaussianLP,
    "zero": ZeroFill,
    "tgr": TGR,
    "phi_gcn": PhiGCN,
}


def make_method(name: str, random_state: int = 0, **params: Any) -> Any:
    """A reward-inference estimator by name (``train`` is :class:`RewardPropagator`,
    ``stack`` is :class:`rewardprop.ensemble.StackedRewards`)."""
    if name == "train":
        from rewardprop.propagator import RewardPropagator

        return RewardPropagator(random_state=random_state, **params)
    if name == "stack":
        from rewardprop.ensemble import StackedRewards

        unknown = sorted(set(params) - set(StackedRewards.param_names()))
        if unknown:
            raise InputError(
                unknown[0],
                f"is not a parameter of {name}",
                f"use one of {StackedRewards.param_names()}",
            )
        return StackedRewards(random_state=random_state, **params)
    if name not in _BASELINES:
        raise InputError("method", f"unknown method {name!r}", f"use one of {METHODS}")
    cls = _BASELINES[name]
    if "random_state" in cls.param_names():
        params["random_state"] = random_state
    unknown = sorted(set(params) - set(cls.param_names()))
    if unknown:
        raise InputError(
            unknown[0], f"is not a parameter of {name}", f"use one of {cls.param_names()}"
        )
    return cls(**params)


__all__ = [
    "METHODS",
    "TGR",
    "BaselineModel",
    "GaussianLP",
    "KNNRewards",
    "MLPRewards",
    "PhiGCN",
    "ZeroFill",
    "make_method",
]
