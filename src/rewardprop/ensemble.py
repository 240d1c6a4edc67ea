"""Stacked rewards: TRAIN, the MLP and Phi_GCN combined per dataset by out-of-fold error.

No single method wins on every dataset (``bench/results/reward_accuracy.md``), but the given
rewards are good at telling which one wins on a given dataset. :class:`StackedRewards` fits
every member K times, each time with one fold of the given rewards hidden, so every given
reward gets an out-of-fold (OOF) prediction from every member. Candidates for the answer:

* each member alone;
* ``stack``: non-negative weights on the members' OOF predictions plus a free intercept
  (``scipy.optimize.nnls`` on centred columns);
* ``stack_graph``: the stack, plus its OOF residuals propagated on TRAIN's learned graph
  (the harmonic solution of the residuals, added to the stack).

Each candidate is scored by K-fold cross-validation over the OOF predictions (its weights
fitted on K-1 folds, scored on the remaining one; the graph of the fold's own TRAIN fit),
and the lowest error wins. The unlabelled rewards come from each member fitted once more on
every given reward (the super learner's refit; TRAIN instead re-solves each fold's graph
with every given reward and averages), combined as the chosen candidate says, then clipped
to the range of the given rewards.

The held-out estimate is nested: for each outer fold o the choice and the weights are made
from the other folds alone (by the same cross-validation among them) and scored on fold o,
whose predictions come from member fits that never saw fold o's rewards. ``validation_``
pools those scores over every given reward.

TRAIN's OOF predictions are refined cheaply: each fold's graph (learned without the fold) is
solved ``train_subfolds`` times, each time with one part of the fold hidden and the rest of
the given rewards known, so they see nearly the label density of the final solve; no
prediction ever uses its own label.

Cost: K + 1 fits of every member (K for TRAIN), and K * train_subfolds + K^2 + 2K sparse
solves. With the
defaults (K = 3, three members) about 17-30 s at 10,000 transitions on a 2-core machine at
one thread (Phi_GCN's fits take about 40 % of it). Beyond
``max_transitions`` (or with fewer than ``MIN_LABELS`` given rewards) the first member is
fitted alone with its own held-out estimate, with a warning and a ``diagnostics_["degraded"]``
entry that says so.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt
from scipy.optimize import nnls

from rewardprop.baselines import METHODS, make_method
from rewardprop.data.transitions import Transitions
from rewardprop.errors import DegenerateInputWarning
from rewardprop.estimator import (
    BOOL,
    FRACTION,
    NONE,
    SEED,
    Check,
    Constraint,
    Estimator,
    Options,
    check_params,
    check_same_data,
    fingerprint,
    positive_int,
    trivial_transduction,
)
from rewardprop.metrics import pearson
from rewardprop.seeding import make_rng
from rewardprop.threads import limited_threads
from rewardprop.validation import HeldOutPredictions

F64 = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

#: the members of the default method
DEFAULT_MEMBERS = ("train", "mlp", "phi_gcn")
#: below this many given rewards the folds are too small to weigh members: the first member
#: is fitted alone
MIN_LABELS = 30
#: above this many transitions the first member is fitted alone: the stack's cost grows about
#: linearly (dmc/cheetah-run: 35 s at 20k, 77 s at 40k on 2 cores, so about 95 s here;
#: ``bench/results/default_accuracy.md``), while TRAIN alone meets the 1M scale limits
MAX_TRANSITIONS = 50_000
#: a TRAIN fold fit whose solve took longer than this (seconds) gets no extra solves
SLOW_SOLVE_SECONDS = 3.0
#: the candidates besides the members themselves
STACK, STACK_GRAPH = "stack", "stack_graph"


#: a member name may end in one of these: with (``+next``) or without (``-next``) the next
#: state, whatever ``next_observations`` says for the others
NEXT_SUFFIXES = {"+next": True, "-next": False}


def split_member(name: str) -> tuple[str, bool | None]:
    """``"mlp-next"`` -> ``("mlp", False)``; ``"mlp"`` -> ``("mlp", None)`` (the stack's own
    ``next_observations``)."""
    for suffix, flag in NEXT_SUFFIXES.items():
        if name.endswith(suffix):
            return name[: -len(suffix)], flag
    return name, None


def _check_members(value: Any) -> None:
    if isinstance(value, str) or not isinstance(value, (tuple, list)) or not value:
        raise ValueError("members must be a non-empty tuple of method names")
    allowed = [m for m in METHODS if m != "stack"]
    for name in value:
        if not isinstance(name, str) or split_member(name)[0] not in allowed:
            raise ValueError(
                f"unknown member {name!r}: use a method name, optionally with +next or -next"
            )
    if len(set(value)) != len(value):
        raise ValueError("members repeat")


def _check_member_params(value: Any) -> None:
    if value is None:
        return
    if not isinstance(value, dict) or not all(isinstance(v, dict) for v in value.values()):
        raise ValueError("member_params must map a member name to a dict of parameters")


class StackedRewards(Estimator):
    """Combine reward-inference methods per dataset by their out-of-fold error.

    Parameters
    ----------
    members : tuple of str, default ("train", "mlp", "phi_gcn")
        Method names (as for :func:`rewardprop.baselines.make_method`). TRAIN's graph carries
        the ``stack_graph`` candidate; without ``"train"`` that candidate is left out.
    n_folds : int, default 3
        K: each member is fitted K times, each with one fold of the given rewards hidden.
        At least 3 (the nested estimate cross-validates among the other K-1 folds).
    graph_residuals : bool, default True
        Whether the ``stack_graph`` candidate (the stack plus its residuals propagated on
        TRAIN's graph) competes.
    train_subfolds : int, default 3
        TRAIN's out-of-fold predictions: each fold's graph (learned without the fold) is
        solved this many times, each time with one part of the fold hidden and every other
        given reward known, so its OOF predictions see nearly the label density of the
        final solve (1 = the fold fit's own answer, with the whole fold hidden).
    final : {"bag", "refit", "mean"}, default "refit"
        The missing rewards of the MLP-like members (every member but TRAIN, whose graph is
        re-solved with every given reward): one more fit on every given reward, the mean of
        their K fold fits (no extra fit, but each saw only (K-1)/K of the labels), or the mean
        of both. Measured at 1 % labels (15 tasks x 3 masks): refit 0.90x the bag's MSE
        (median; 0.53x on coffee-button), at 10 % 0.98x (``bench/results/default_accuracy.md``).
    max_transitions : int or None, default 50000
        Above this many transitions only the first member is fitted (with its own held-out
        estimate), with a warning; None never degrades.
    member_params : dict or None
        Extra parameters per member name, e.g. ``{"train": {"k": 16}}``.
    next_observations : bool or None, default None
        Passed to every member: each also sees the next state (Meta-World and dm_control
        compute the reward on it). None uses them whenever the dataset has
        ``next_observations`` (``next_observations_`` says what was used); True requires them.
        Measured on the study's 10 % rows: the stack with them was better on every task.
    validation_fraction : float, default 0.2
        Any value above 0 reports the nested K-fold estimate over every given reward (every
        label is held out once; the folds are the stack's own, so the value itself does not
        change them); 0 skips it. Passed to the first member when it runs alone.
    random_state : int or None, default 0

    Attributes
    ----------
    transduction_ : (Z,) every reward, given ones bit for bit, the rest within their range
    labelled_ : (Z,) bool
    validation_ : ``mse``, ``pearson``, ``n``, ``folds`` of the nested estimate
    heldout_ : the nested estimate's predictions of the given rewards (``HeldOutPredictions``)
    chosen_ : the candidate used: a member name, ``"stack"`` or ``"stack_graph"``
    weights_ : member name to stacking weight, and ``"intercept"`` (for a stack)
    cv_mse_ : candidate to its K-fold cross-validated error on the given rewards
    folds_ : list of K arrays of the given rewards' indices, one per fold
    oof_ : (members, given rewards) each member's out-of-fold prediction of each given reward
        (in the order of the given rewards' indices); none depends on its own reward
    member_labels_seen_ : per member, per fold, the indices of the rewards its fit was given
    diagnostics_ : seconds per stage, fits and solves counted, each outer fold's choice, the
        members' warnings, and ``degraded`` when the stack was not run
    """

    parameter_constraints: ClassVar[dict[str, list[Constraint]]] = {
        "members": [Check(_check_members, "a non-empty tuple of distinct names from METHODS")],
        "n_folds": positive_int(3),
        "graph_residuals": [BOOL],
        "train_subfolds": positive_int(1),
        "final": [Options(("bag", "refit", "mean"))],
        "max_transitions": [NONE, *positive_int(1)],
        "member_params": [
            NONE,
            Check(_check_member_params, "None or a dict of member name to a dict of parameters"),
        ],
        "next_observations": [NONE, BOOL],
        "validation_fraction": FRACTION,
        "random_state": SEED,
    }

    def __init__(
        self,
        members: Sequence[str] = DEFAULT_MEMBERS,
        n_folds: int = 3,
        graph_residuals: bool = True,
        train_subfolds: int = 3,
        final: str = "refit",
        max_transitions: int | None = MAX_TRANSITIONS,
        member_params: dict[str, dict[str, Any]] | None = None,
        next_observations: bool | None = None,
        validation_fraction: float = 0.2,
        random_state: int | None = 0,
    ) -> None:
        self.members = members
        self.n_folds = n_folds
        self.graph_residuals = graph_residuals
        self.train_subfolds = train_subfolds
        self.final = final
        self.max_transitions = max_transitions
        self.member_params = member_params
        self.next_observations = next_observations
        self.validation_fraction = validation_fraction
        self.random_state = random_state

    # ------------------------------------------------------------------------------------
    def fit(self, t: Transitions) -> StackedRewards:
        check_params(self)
        with limited_threads():
            return self._fit(t)

    def _member(self, name: str, seed: int, validation_fraction: float) -> Any:
        base, flag = split_member(name)
        extra = self.member_params or {}
        params = {
            "next_observations": self.next_observations_ if flag is None else flag,
            **extra.get(base, {}),
            **(extra.get(name, {}) if name != base else {}),
        }
        return make_method(
            base, random_state=seed, validation_fraction=validation_fraction, **params
        )

    def _effective_members(self) -> tuple[str, ...]:
        """The members, less those that repeat an earlier one once ``next_observations`` is
        settled (``mlp-next`` beside ``mlp`` on a dataset without next states)."""
        out: list[str] = []
        seen: set[tuple[str, bool]] = set()
        for name in self.members:
            base, flag = split_member(name)
            config = (base, self.next_observations_ if flag is None else flag)
            if config not in seen:
                seen.add(config)
                out.append(name)
        return tuple(out)

    def _fit(self, t: Transitions) -> StackedRewards:
        started = time.perf_counter()
        lab = np.array(t.labelled_mask, dtype=bool)
        rewards = np.array(t.rewards, dtype=np.float64)
        self.labelled_ = lab
        self.n_samples_ = len(t)
        self.fingerprint_ = fingerprint(t)
        self.validation_: dict[str, Any] = {
            "mse": float("nan"),
            "pearson": float("nan"),
            "n": 0,
            "folds": 0,
        }
        self.heldout_ = HeldOutPredictions.empty()
        self.chosen_ = "trivial"
        self.weights_: dict[str, float] = {}
        self.cv_mse_: dict[str, float] = {}
        self.folds_: list[IntArray] = []
        self.next_observations_ = (
            t.next_observations is not None
            if self.next_observations is None
            else bool(self.next_observations)
        )
        members = self._effective_members()
        # the first TRAIN member's graphs carry the graph candidate and the re-solves
        graph_member = next((m for m in members if split_member(m)[0] == "train"), None)
        self.oof_: F64 = np.empty((len(members), 0))
        self.member_labels_seen_: list[list[IntArray]] = []
        self.diagnostics_: dict[str, Any] = {"members": list(members), "seconds": {}}
        trivial = trivial_transduction(rewards, lab, stacklevel=4)
        if trivial is not None:
            self.transduction_ = trivial
            return self
        rng = make_rng(self.random_state)
        seed = (
            int(self.random_state)
            if self.random_state is not None
            else int(rng.integers(2**31 - 1))
        )
        n_lab = int(lab.sum())
        reason = None
        if self.max_transitions is not None and len(t) > self.max_transitions:
            reason = (
                f"{len(t):,} transitions > max_transitions={self.max_transitions:,}: "
                f"fitted {members[0]} alone"
            )
        elif n_lab < MIN_LABELS:
            reason = f"only {n_lab} given rewards (< {MIN_LABELS}): fitted {members[0]} alone"
        if reason is not None:
            return self._fit_alone(t, members[0], seed, reason, started)

        K = int(self.n_folds)
        folds = [np.sort(f) for f in np.array_split(rng.permutation(np.flatnonzero(lab)), K)]
        self.folds_ = folds
        fold_of = np.full(len(t), -1, dtype=np.int64)
        for k, f in enumerate(folds):
            fold_of[f] = k

        M = len(members)
        Z = len(t)
        oof = np.full((M, Z), np.nan)  # out-of-fold predictions at the given rewards
        bag = np.zeros((M, Z))  # the fold fits' predictions, averaged, at the missing ones
        graphs: list[Any] = []  # TRAIN's graph and answer of each fold fit
        answers: list[F64] = []
        seen: list[list[IntArray]] = [[] for _ in members]
        self._n_subfold_solves = 0
        self._n_solves_unreachable = 0
        slow = ""
        seconds = self.diagnostics_["seconds"]
        caught: list[warnings.WarningMessage] = []
        for fold in folds:
            keep = lab.copy()
            keep[fold] = False
            t_k = t.with_rewards(np.where(keep, rewards, np.nan), labelled=keep)
            for m, name in enumerate(members):
                est = self._member(name, seed, 0.0)
                t0 = time.perf_counter()
                with warnings.catch_warnings(record=True) as got:
                    warnings.simplefilter("always")
                    est.fit(t_k)
                caught.extend(got)
                seconds[f"fit {name}"] = seconds.get(f"fit {name}", 0.0) + (
                    time.perf_counter() - t0
                )
                values = np.asarray(est.transduction_, dtype=np.float64)
                seen[m].append(np.flatnonzero(est.labelled_))
                oof[m, fold] = values[fold]
                bag[m, ~lab] += values[~lab] / K
                if name == graph_member:
                    graph = getattr(est, "graph_", None)
                    solve_s = float(est.diagnostics_.get("seconds", {}).get("solve", 0.0))
                    if graph is not None and solve_s > SLOW_SOLVE_SECONDS:
                        # an ill-conditioned graph (the exact factorisation at every solve):
                        # the extra solves would cost minutes, so none is made
                        slow = (
                            f"TRAIN's solve took {solve_s:.1f} s (> {SLOW_SOLVE_SECONDS:g} s): "
                            "no sub-fold solves, no stack_graph candidate, TRAIN's answer "
                            "averaged over its fold fits"
                        )
                        self.diagnostics_["slow_graph"] = slow
                    graphs.append(None if slow else graph)
                    answers.append(values)
                    if graph is not None and not slow and self.train_subfolds > 1:
                        t1 = time.perf_counter()
                        oof[m, fold] = self._subfold_oof(graph, lab, rewards, fold, values, rng)
                        seconds["sub-fold solves"] = seconds.get("sub-fold solves", 0.0) + (
                            time.perf_counter() - t1
                        )
        self.member_labels_seen_ = seen
        self.oof_ = oof[:, lab]
        self._rewarn(caught)

        t0 = time.perf_counter()
        combiner = _Combiner(rewards, lab, folds, oof, members, graphs)
        candidates = [*members, STACK]
        has_graph = graph_member is not None and all(g is not None for g in graphs)
        if self.graph_residuals and has_graph:
            candidates.append(STACK_GRAPH)
        elif self.graph_residuals:
            self.diagnostics_["stack_graph"] = "left out: " + (
                slow or "no TRAIN member with a sparse graph"
            )
        all_folds = list(range(K))
        self.cv_mse_ = {c: combiner.cv_mse(c, all_folds) for c in candidates}
        chosen = min(candidates, key=lambda c: self.cv_mse_[c])
        self.chosen_ = chosen

        if self.validation_fraction > 0:
            preds, truths, choices = [], [], []
            for o in all_folds:
                inner = [i for i in all_folds if i != o]
                scores = {c: combiner.cv_mse(c, inner) for c in candidates}
                c_o = min(candidates, key=lambda c: scores[c])
                preds.append(combiner.predict_fold(c_o, inner, o))
                truths.append(rewards[folds[o]])
                choices.append(
                    {
                        "fold": o,
                        "chosen": c_o,
                        "inner_mse": scores,
                        "weighted_on": np.concatenate([folds[i] for i in inner]),
                    }
                )
            pred, truth = np.concatenate(preds), np.concatenate(truths)
            self.heldout_ = HeldOutPredictions(np.concatenate([folds[o] for o in all_folds]), pred)
            self.validation_ = {
                "mse": float(np.mean((pred - truth) ** 2)),
                "pearson": pearson(pred, truth),
                "n": int(pred.size),
                "folds": K,
            }
            self.diagnostics_["outer_folds"] = choices

        # the missing rewards: TRAIN re-solved with every given reward on each fold's graph
        # (the unreachable nodes keep the fold fit's own fallback)
        if has_graph and self._uses(chosen, members, combiner, str(graph_member)):
            m_t = members.index(str(graph_member))
            bag[m_t, ~lab] = 0.0
            for g, ans in zip(graphs, answers, strict=True):
                bag[m_t, ~lab] += combiner.solve(g, lab, rewards, fallback=ans)[~lab] / K
        if self.final != "bag":
            for m, name in enumerate(members):
                if name == graph_member or not self._uses(chosen, members, combiner, name):
                    continue
                t1 = time.perf_counter()
                est = self._member(name, seed, 0.0)
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # the fold fits reported them already
                    est.fit(t)
                full = np.asarray(est.transduction_, dtype=np.float64)[~lab]
                bag[m, ~lab] = full if self.final == "refit" else 0.5 * (bag[m, ~lab] + full)
                seconds[f"refit {name}"] = time.perf_counter() - t1
        out = rewards.copy()
        out[~lab] = combiner.predict_missing(chosen, bag)
        lo, hi = float(rewards[lab].min()), float(rewards[lab].max())
        out[~lab] = np.clip(out[~lab], lo, hi)
        out[lab] = rewards[lab]
        self.transduction_ = out
        if chosen in (STACK, STACK_GRAPH):
            w, b = combiner.weights(list(all_folds))
            self.weights_ = {**dict(zip(members, map(float, w), strict=True)), "intercept": b}
        seconds["combine"] = time.perf_counter() - t0
        n_solves = combiner.n_solves + self._n_subfold_solves
        n_unreach = combiner.n_unreachable + self._n_solves_unreachable
        if n_unreach:
            warnings.warn(
                f"{n_unreach} of the stack's {n_solves} extra solves on TRAIN's graphs left "
                "unlabelled nodes without a path to a known value; those got the fold fit's "
                "answer (sub-fold solves) or the mean residual (residual solves)",
                DegenerateInputWarning,
                stacklevel=4,
            )
        seconds["total"] = time.perf_counter() - started
        self.diagnostics_.update(
            n_folds=K,
            fits=K * M,
            solves=n_solves,
            solves_with_unreachable=n_unreach,
            train_subfolds=self.train_subfolds,
            chosen=chosen,
            cv_mse=self.cv_mse_,
            member_oof_mse={
                name: float(np.mean((oof[m, lab] - rewards[lab]) ** 2))
                for m, name in enumerate(members)
            },
        )
        return self

    @staticmethod
    def _uses(chosen: str, members: tuple[str, ...], combiner: _Combiner, name: str) -> bool:
        if chosen == name:
            return True
        if chosen in (STACK, STACK_GRAPH):
            w, _ = combiner.weights(list(range(len(combiner.folds))))
            return bool(w[members.index(name)] > 0)
        return False

    def _subfold_oof(
        self,
        graph: Any,
        lab: BoolArray,
        rewards: F64,
        fold: IntArray,
        fallback: F64,
        rng: np.random.Generator,
    ) -> F64:
        """TRAIN's out-of-fold predictions at ``fold`` with every other given reward known:
        the graph's weights were learned without the fold, and each part of the fold is
        solved for with the fold's other parts given (cheap, and close to the density of the
        final solve, where every given reward is known; the other members' folds cost a fit)."""
        from rewardprop.solve import harmonic_solve

        out = np.empty(fold.size)
        parts = np.array_split(rng.permutation(fold.size), self.train_subfolds)
        for part in parts:
            known = lab.copy()
            known[fold[part]] = False
            with warnings.catch_warnings(record=True) as got:
                warnings.simplefilter("always")
                res = harmonic_solve(graph, known, rewards, fallback=fallback, x0=fallback)
            self._n_solves_unreachable += bool(got)
            out[part] = res.values[fold[part]]
            self._n_subfold_solves += 1
        return out

    def _fit_alone(
        self, t: Transitions, name: str, seed: int, reason: str, started: float
    ) -> StackedRewards:
        # too few labels is degenerate input; too many transitions is a stated cost limit
        category = UserWarning if "max_transitions" in reason else DegenerateInputWarning
        warnings.warn(f"stack degraded: {reason}", category, stacklevel=4)
        est = self._member(name, seed, self.validation_fraction)
        est.fit(t)
        self.transduction_ = np.asarray(est.transduction_, dtype=np.float64)
        val = dict(est.validation_)
        val.setdefault("folds", 1 if val.get("n") else 0)
        self.validation_ = val
        self.heldout_ = est.heldout_
        self.chosen_ = name
        self.diagnostics_["degraded"] = reason
        self.diagnostics_["member_diagnostics"] = {
            k: v for k, v in getattr(est, "diagnostics_", {}).items() if k != "seconds"
        }
        self.diagnostics_["seconds"] = {
            f"fit {name}": time.perf_counter() - started,
            "total": time.perf_counter() - started,
        }
        return self

    def _rewarn(self, caught: list[warnings.WarningMessage]) -> None:
        """The members' warnings, once each (the fold fits repeat them)."""
        unique: dict[tuple[type, str], None] = {}
        for w in caught:
            unique.setdefault((w.category, str(w.message)), None)
        self.diagnostics_["member_warnings"] = [msg for _, msg in unique]
        for category, msg in unique:
            warnings.warn(f"in a fold fit: {msg}", category, stacklevel=5)

    def transform(self, t: Transitions) -> Transitions:
        check_same_data(self, t)
        return t.with_rewards(
            np.where(t.labelled_mask, t.rewards, self.transduction_), labelled=t.labelled_mask
        )


class _Combiner:
    """The candidates, fitted and scored on out-of-fold predictions by fold numbers."""

    def __init__(
        self,
        rewards: F64,
        lab: BoolArray,
        folds: list[IntArray],
        oof: F64,
        members: tuple[str, ...],
        graphs: list[Any],
    ) -> None:
        self.rewards = rewards
        self.lab = lab
        self.folds = folds
        self.oof = oof
        self.members = members
        self.graphs = graphs
        self.n_solves = 0
        self.n_unreachable = 0  # solves that left nodes without a path to a known value
        self._cache: dict[tuple[str, tuple[int, ...], int], F64] = {}

    def rows(self, fold_ids: Sequence[int]) -> IntArray:
        return np.concatenate([self.folds[i] for i in fold_ids])

    def weights(self, fold_ids: Sequence[int]) -> tuple[F64, float]:
        """Non-negative member weights and a free intercept, least squares on those folds."""
        rows = self.rows(fold_ids)
        X = self.oof[:, rows].T
        y = self.rewards[rows]
        xm, ym = X.mean(axis=0), float(y.mean())
        w, _ = nnls(X - xm, y - ym)
        return w, ym - float(w @ xm)

    def solve(self, graph: Any, known: BoolArray, values: F64, fallback: F64 | None = None) -> F64:
        from rewardprop.solve import harmonic_solve

        self.n_solves += 1
        with warnings.catch_warnings(record=True) as got:
            warnings.simplefilter("always")  # counted, reported once by the estimator
            out: F64 = harmonic_solve(graph, known, values, fallback=fallback).values
        self.n_unreachable += bool(got)
        return out

    def predict_fold(self, cand: str, train_ids: Sequence[int], test: int) -> F64:
        """The candidate fitted on the folds ``train_ids``, predicting fold ``test``: weights
        from those folds' OOF predictions, residuals propagated on fold ``test``'s graph (the
        TRAIN fit that did not see it) from those folds' rewards only."""
        key = (cand, tuple(sorted(train_ids)), test)
        if key in self._cache:
            return self._cache[key]
        target = self.folds[test]
        if cand in self.members:
            out: F64 = self.oof[self.members.index(cand), target]
        else:
            w, b = self.weights(train_ids)
            out = w @ self.oof[:, target] + b
            if cand == STACK_GRAPH:
                rows = self.rows(train_ids)
                known = np.zeros(self.lab.size, dtype=bool)
                known[rows] = True
                resid = np.zeros(self.lab.size)
                resid[rows] = self.rewards[rows] - (w @ self.oof[:, rows] + b)
                out = out + self.solve(self.graphs[test], known, resid)[target]
        self._cache[key] = out
        return out

    def cv_mse(self, cand: str, fold_ids: Sequence[int]) -> float:
        """Cross-validated error among the folds ``fold_ids`` (each predicted from the others)."""
        sq = [
            (
                self.predict_fold(cand, [j for j in fold_ids if j != i], i)
                - self.rewards[self.folds[i]]
            )
            ** 2
            for i in fold_ids
        ]
        return float(np.mean(np.concatenate(sq)))

    def predict_missing(self, cand: str, bag: F64) -> F64:
        """The chosen candidate at the missing rewards, fitted on every fold."""
        miss = ~self.lab
        if cand in self.members:
            out: F64 = bag[self.members.index(cand), miss]
            return out
        all_ids = list(range(len(self.folds)))
        w, b = self.weights(all_ids)
        out = w @ bag[:, miss] + b
        if cand == STACK_GRAPH:
            rows = self.rows(all_ids)
            resid = np.zeros(self.lab.size)
            resid[rows] = self.rewards[rows] - (w @ self.oof[:, rows] + b)
            prop = np.zeros(int(miss.sum()))
            for g in self.graphs:
                prop += self.solve(g, self.lab, resid)[miss] / len(self.graphs)
            out = out + prop
        return out
