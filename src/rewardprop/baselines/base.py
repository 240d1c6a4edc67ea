"""Shared plumbing of the reward-inference baselines."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
import numpy.typing as npt

from rewardprop.data.transitions import Transitions
from rewardprop.errors import InputError
from rewardprop.estimator import (
    BOOL,
    FRACTION,
    Constraint,
    Estimator,
    as_transitions,
    check_params,
    check_same_data,
    fingerprint,
    trivial_transduction,
)
from rewardprop.factors import parse_factor_spec
from rewardprop.graph.features import FeatureLayout, build_layout
from rewardprop.threads import limited_threads
from rewardprop.validation import HeldOutPredictions, Validation, hold_out

F64 = npt.NDArray[np.float64]


class BaselineModel(Estimator):
    """Fit on a :class:`Transitions` record; ``transduction_`` keeps given rewards bit for bit.

    Subclasses implement :meth:`_fit_predict`, which sees standardised state-action features
    (and the next state's with ``next_observations``), and take ``validation_fraction`` and
    ``next_observations`` as constructor arguments. Like
    :class:`RewardPropagator`, a fit holds out ``validation_fraction`` of the given rewards
    (when at least 10 are given), predicts them as if missing, and reports ``validation_``
    (their positions and predictions in ``heldout_``)
    before the final fit on every label; 0 skips that second fit. Degenerate input (every
    reward given, every given reward equal) gets the only possible answer, with a warning.
    """

    validation_fraction: float
    #: whether the state-action features also hold the next state (the state after the step)
    next_observations: bool
    parameter_constraints: ClassVar[dict[str, list[Constraint]]] = {
        "validation_fraction": FRACTION,
        "next_observations": [BOOL],
    }
    #: whether every inferred reward lies within the given ones (false for a fixed fill)
    bounded: ClassVar[bool] = True

    def fit(
        self,
        t: Transitions | np.ndarray,
        actions: np.ndarray | None = None,
        rewards: np.ndarray | None = None,
    ) -> BaselineModel:
        """Fit on a :class:`Transitions` record, or on observations, actions and rewards."""
        check_params(self)
        data: Transitions = as_transitions(t, actions, rewards)
        with limited_threads():
            return self._fit(data)

    def _fit(self, t: Transitions) -> BaselineModel:
        lab = t.labelled_mask
        out = np.array(t.rewards, dtype=np.float64)
        self.validation_ = Validation()
        self.heldout_ = HeldOutPredictions.empty()
        self.labelled_ = lab.copy()
        self.n_samples_ = len(t)
        self.fingerprint_ = fingerprint(t)
        trivial = trivial_transduction(out, lab, constant=self.bounded, stacklevel=4)
        if trivial is not None:
            self.transduction_ = trivial
            return self
        nxt = t.next_observations if self.next_observations else None
        if self.next_observations and nxt is None:
            raise InputError(
                "next_observations",
                "is set but the dataset has no next_observations",
                "drop the option, or store next_observations in the dataset",
            )
        spec = parse_factor_spec(
            "columns", t.obs_dim, t.act_dim, next_observations=self.next_observations
        )
        self.layout_: FeatureLayout = build_layout(spec, t.observations, t.actions, nxt)
        X = self.layout_.transform(t.observations, t.actions, nxt)
        held = hold_out(lab, self.validation_fraction, getattr(self, "random_state", 0), 5)
        if held.n_val:
            val = held.val
            train = lab.copy()
            train[val] = False
            pred = np.array(out)
            pred[~train] = self._predict_missing(X, out, train, t)
            self.validation_ = Validation.score(pred[val], out[val], folds=1)
            self.heldout_ = HeldOutPredictions(val.astype(np.int64), pred[val])
        out[~lab] = self._predict_missing(X, out, lab, t)
        self.transduction_ = out
        return self

    def _predict_missing(self, X: F64, rewards: F64, lab: np.ndarray, t: Transitions) -> F64:
        """The subclass's predictions, or the constant where the labels allow nothing else."""
        given = rewards[lab]
        if self.bounded and np.all(given == given[0]):
            return np.full(int((~lab).sum()), float(given[0]))
        return self._fit_predict(X, rewards, lab, t)

    def _fit_predict(self, X: F64, rewards: F64, lab: np.ndarray, t: Transitions) -> F64:
        raise NotImplementedError

    def transform(self, t: Transitions) -> Transitions:
        check_same_data(self, t)
        return t.with_rewards(
            np.where(t.labelled_mask, t.rewards, self.transduction_), labelled=t.labelled_mask
        )
