"""Shared plumbing of the reward-inference baselines."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from rewardprop.data.transitions import Transitions
from rewardprop.errors import InputError
from rewardprop.factors import FactorSpec
from rewardprop.graph.features import FeatureLayout, build_layout
from rewardprop.threads import limited_threads

F64 = npt.NDArray[np.float64]


class BaselineModel:
    """Fit on a :class:`Transitions` record; ``transduction_`` keeps given rewards bit for bit.

    Subclasses implement :meth:`_fit_predict`, which sees standardised state-action features.
    """

    def fit(self, t: Transitions) -> BaselineModel:
        with limited_threads():
            return self._fit(t)

    def _fit(self, t: Transitions) -> BaselineModel:
        lab = t.labelled_mask
        if not lab.any():
            raise InputError("rewards", "no reward is given", "annotate some transitions")
        spec = FactorSpec.per_column(t.obs_dim, t.act_dim)
        self.layout_: FeatureLayout = build_layout(spec, t.observations, t.actions, None)
        X = self.layout_.transform(t.observations, t.actions, None)
        out = np.array(t.rewards, dtype=np.float64)
        if (~lab).any():
            out[~lab] = self._fit_predict(X, out, lab, t)
        self.transduction_ = out
        self.labelled_ = lab.copy()
        self.n_samples_ = len(t)
        return self

    def _fit_predict(self, X: F64, rewards: F64, lab: np.ndarray, t: Transitions) -> F64:
        raise NotImplementedError

    def transform(self, t: Transitions) -> Transitions:
        return t.with_rewards(
            np.where(t.labelled_mask, t.rewards, self.transduction_), labelled=t.labelled_mask
        )

    def get_params(self) -> dict[str, Any]:
        return {k: v for k, v in vars(self).items() if not k.endswith("_")}
