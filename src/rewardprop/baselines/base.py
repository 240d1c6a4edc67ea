"""Shared plumbing of the reward-inference baselines."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from rewardprop.data.transitions import Transitions
from rewardprop.errors import InputError
from rewardprop.factors import FactorSpec
from rewardprop.graph.features import FeatureLayout, build_layout
from rewardprop.seeding import make_rng
from rewardprop.threads import limited_threads

F64 = npt.NDArray[np.float64]


class BaselineModel:
    """Fit on a :class:`Transitions` record; ``transduction_`` keeps given rewards bit for bit.

    Subclasses implement :meth:`_fit_predict`, which sees standardised state-action features.
    Like :class:`RewardPropagator`, a fit holds out ``validation_fraction`` of the given rewards
    (when at least 10 are given), predicts them as if missing, and reports ``validation_``
    before the final fit on every label; set it to 0 to skip that second fit.
    """

    validation_fraction: float = 0.2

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
        self.validation_ = {"mse": float("nan"), "pearson": float("nan"), "n": 0}
        lab_idx = np.flatnonzero(lab)
        n_val = round(self.validation_fraction * lab_idx.size)
        if lab_idx.size >= 10 and n_val >= 1 and (~lab).any():
            from rewardprop.propagator import pearson

            seed = int(getattr(self, "random_state", 0) or 0)
            val = make_rng(seed).choice(lab_idx, n_val, replace=False)
            train = lab.copy()
            train[val] = False
            pred = np.array(out)
            pred[~train] = self._fit_predict(X, out, train, t)
            self.validation_ = {
                "mse": float(np.mean((pred[val] - out[val]) ** 2)),
                "pearson": pearson(pred[val], out[val]),
                "n": int(n_val),
            }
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
