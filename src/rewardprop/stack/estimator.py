"""The stacked estimator: cross-fit the members, choose or blend the candidates by
held-out error, fill the missing rewards, and estimate the answer's error nested."""

from __future__ import annotations

import time
import warnings
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
import numpy.typing as npt

from rewardprop.data.transitions import Transitions
from rewardprop.errors import DegenerateInputWarning, InputError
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
from rewardprop.metrics import mse, reward_unit
from rewardprop.seeding import make_rng
from rewardprop.stack.alone import fit_alone
from rewardprop.stack.choice import SELECTIONS, STACK, STACK_GRAPH, Choice, choice_name
from rewardprop.stack.combiner import Combiner
from rewardprop.stack.crossfit import Refits, cross_fit, refit_means, submit_refits
from rewardprop.stack.graphs import TrainResolves
from rewardprop.stack.members import (
    DEFAULT_MEMBERS,
    Member,
    Settled,
    as_members,
    check_members,
    settle,
)
from rewardprop.stack.nested import Outer, nested_estimate, outer_choices
from rewardprop.stack.pool import MEMORY_SHARE, FitPool, MemoryGate
from rewardprop.stack.predictors import Kept, keep_predictors, predict_pairs
from rewardprop.stack.run import Run, record_fold_fits
from rewardprop.stack.sizes import SizePlan, plan
from rewardprop.stack.units import in_reward_units
from rewardprop.threads import limited_threads
from rewardprop.validation import HeldOutPredictions

F64 = npt.NDArray[np.float64]
BoolArray = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]

#: below this many given rewards the folds are too small to weigh members: the first member
#: is fitted alone (``docs/decisions.md#size-limits``)
MIN_LABELS = 30
#: above this many transitions the first member is fitted alone: the stack's scalable members
#: (:mod:`rewardprop.stack.sizes`) are measured up to here (``docs/decisions.md#size-limits``)
MAX_TRANSITIONS = 10_000_000


def _check_n_jobs(value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not (value == -1 or value >= 1):
        raise ValueError("n_jobs must be -1 (one thread per core) or a positive int")


def _check_member_params(value: Any) -> None:
    if value is None:
        return
    if not isinstance(value, dict) or not all(isinstance(v, dict) for v in value.values()):
        raise ValueError("member_params must map a member name to a dict of parameters")


class StackedRewards(Estimator):
    """Combine reward-inference methods per dataset by their out-of-fold error.

    Every member is fitted K times, each time with one fold of the given rewards hidden
    (:func:`rewardprop.stack.crossfit.cross_fit`), so every given reward gets an
    out-of-fold (OOF) prediction from every member. The candidates are each member alone,
    ``stack`` (non-negative weights on the members' OOF predictions plus a free intercept)
    and ``stack_graph`` (the stack plus its OOF residuals propagated on TRAIN's learned
    graph), each scored by K-fold cross-validation over the OOF predictions
    (:class:`rewardprop.stack.combiner.Combiner`); the answer is made from their errors by
    ``selection`` (:func:`rewardprop.stack.choice.choose`). The unlabelled rewards come
    from each member fitted once more on every given reward (the first TRAIN member instead
    re-solves each fold's graph with every given reward, and averages), combined as the
    choice says, each candidate clipped to the range of the given rewards. The held-out
    estimate is nested (:mod:`rewardprop.stack.nested`). Beyond ``FULL_STACK_MAX`` transitions
    the same runs with the members that scale and fewer refit seeds, and names the members
    it left out and why in ``diagnostics_["left_out"]`` (:mod:`rewardprop.stack.sizes`).
    Beyond ``max_transitions`` (or with
    fewer than ``MIN_LABELS`` given rewards) the first member is fitted alone with its own
    held-out estimate, with a warning and a ``diagnostics_["degraded"]`` entry. The reasons
    for the defaults: ``docs/decisions.md#members`` and the sections after it.

    Parameters
    ----------
    members : sequence of (name, estimator) pairs, default ``DEFAULT_MEMBERS``
        Each estimator is cloned for every fit (:mod:`rewardprop.stack.members` says which
        parameters the stack sets on the clones); the name labels it in ``chosen_``. A name
        of ``NAMED_MEMBERS`` (``"train/prior"``, ``"mlp-next"``, ...) stands for its pair.
        The first TRAIN member's graph carries the ``stack_graph`` candidate and the graph
        of the members on TRAIN's graph; without one that candidate is left out.
    n_folds : int, default 3
        K; at least 3 (the nested estimate cross-validates among the other K-1 folds).
        ``docs/decisions.md#out-of-fold-predictions-and-folds``.
    graph_residuals : bool, default True
        Whether the ``stack_graph`` candidate competes.
    train_subfolds : int, default 1
        TRAIN's OOF predictions: 1 is the fold fit's own answer, as every other member's;
        above 1 each fold's graph is solved this many times, each time with one part of the
        fold hidden and every other given reward known
        (``docs/decisions.md#out-of-fold-predictions-and-folds``).
    final : {"bag", "refit", "mean"}, default "refit"
        The missing rewards of every member but the first TRAIN one: one more fit on every
        given reward, the mean of their K fold fits, or the mean of both
        (``docs/decisions.md#refit-and-seeds``); ``"refit"`` is ``"bag"`` beyond
        ``FULL_STACK_MAX`` (``stack.sizes.LARGE_FINAL``; ``final_``).
    refit_seeds : int, default 3
        The refit of every network member is the mean of this many fits, seeded
        ``random_state``, ``random_state + 1``, ... (``docs/decisions.md#refit-and-seeds``);
        at most ``LARGE_REFIT_SEEDS`` beyond ``FULL_STACK_MAX`` (``refit_seeds_``).
    fold_seeds : int, default 1
        Each network member's fold fit is the mean of this many fits, seeded alike.
    max_transitions : int or None, default 10000000
        Above this many transitions only the first member is fitted, with a warning; None
        never degrades. That fit uses ``next_observations`` only when they were asked for
        (True), and a TRAIN member fitted alone (here or with too few labels) gets
        ``prior_weight=ALONE_PRIOR`` (up to ``ALONE_PRIOR_MAX`` transitions, 0 beyond)
        unless ``member_params`` set one (``docs/decisions.md#size-limits``).
    member_params : dict or None
        Extra parameters per method name or member name, e.g. ``{"train": {"k": 16}}``.
    next_observations : bool or None, default None
        For every member whose ``next_observations`` is ``FROM_STACK``: None uses them
        whenever the dataset has them (``next_observations_`` says what was used); True
        requires them (``docs/decisions.md#the-next-state``).
    validation_fraction : float, default 0.2
        Any value above 0 reports the nested K-fold estimate over every given reward; 0
        skips it. Passed to the first member when it runs alone.
    selection : {"argmin", "one_se", "mean_within_se", "blend"}, default "blend"
        How the answer is made from the candidates' cross-validated errors; the nested
        estimate replays the same rule on the outer folds (``docs/decisions.md#selection``).
    keep_candidates : bool, default False
        Keep every candidate's answer and cross-validated predictions in ``candidates_``;
        costs the re-solves and refits the chosen candidate may not need.
    n_jobs : int, default -1
        Threads for the members' fits, each fit a job of its own (-1: one per usable
        core); the answer is the same for any value.
    random_state : int or None, default 0

    Attributes
    ----------
    transduction_ : (Z,) every reward, given ones bit for bit, the rest within their range
    labelled_ : (Z,) bool
    validation_ : ``mse``, ``pearson``, ``n``, ``folds`` of the nested estimate; ``mse`` is the
        fold pipelines' error ``mse_folds`` less their ``fold_spread`` around the answer
        (:func:`rewardprop.stack.nested.nested_estimate`)
    heldout_ : the nested estimate's predictions of the given rewards (``HeldOutPredictions``)
    refit_seeds_ : the refit seeds used (``refit_seeds``, fewer at large sizes)
    final_ : the ``final`` used (``"bag"`` for ``"refit"`` at large sizes)
    chosen_ : the candidate used: a member name, ``"stack"`` or ``"stack_graph"``, or a mix of
        several (``choice_name``)
    choice_ : candidate name to its weight in the answer
    weights_ : member name to stacking weight, and ``"intercept"`` (for a stack)
    cv_mse_ : candidate to its K-fold cross-validated error on the given rewards
    folds_ : list of K arrays of the given rewards' indices, one per fold
    oof_ : (members, given rewards) each member's out-of-fold prediction of each given reward
    member_labels_seen_ : per member, per fold, the indices of the rewards its fit was given
    predict_weights_ : the members :meth:`predict` uses for new pairs to their weight, and
        ``"intercept"``
    alone_ : the first member's estimator, fitted, when the stack was not run (``degraded``)
    candidates_ : with ``keep_candidates``: ``missing`` (candidate to its answer at the missing
        rewards), ``fold_predictions`` (``"cand|i,j|k"`` to the candidate fitted on folds i, j
        predicting fold k's given rewards) and ``folds``; else None
    diagnostics_ : seconds per stage, fits and solves counted, each outer fold's choice, the
        members' warnings, ``left_out`` (member name to why) and ``size`` (one line) beyond
        ``FULL_STACK_MAX``, and ``degraded`` when the stack was not run
    """

    parameter_constraints: ClassVar[dict[str, list[Constraint]]] = {
        "members": [Check(check_members, "a non-empty tuple of (name, estimator) pairs or names")],
        "n_folds": positive_int(3),
        "graph_residuals": [BOOL],
        "train_subfolds": positive_int(1),
        "final": [Options(("bag", "refit", "mean"))],
        "refit_seeds": positive_int(1),
        "fold_seeds": positive_int(1),
        "max_transitions": [NONE, *positive_int(1)],
        "member_params": [
            NONE,
            Check(_check_member_params, "None or a dict of member name to a dict of parameters"),
        ],
        "next_observations": [NONE, BOOL],
        "validation_fraction": FRACTION,
        "selection": [Options(SELECTIONS)],
        "keep_candidates": [BOOL],
        "n_jobs": [Check(_check_n_jobs, "-1 or a positive int")],
        "random_state": SEED,
    }

    def __init__(
        self,
        members: Sequence[Member | str] = DEFAULT_MEMBERS,
        n_folds: int = 3,
        graph_residuals: bool = True,
        train_subfolds: int = 1,
        final: str = "refit",
        refit_seeds: int = 3,
        fold_seeds: int = 1,
        max_transitions: int | None = MAX_TRANSITIONS,
        member_params: dict[str, dict[str, Any]] | None = None,
        next_observations: bool | None = None,
        validation_fraction: float = 0.2,
        selection: str = "blend",
        keep_candidates: bool = False,
        n_jobs: int = -1,
        random_state: int | None = 0,
    ) -> None:
        self.members = members
        self.n_folds = n_folds
        self.graph_residuals = graph_residuals
        self.train_subfolds = train_subfolds
        self.final = final
        self.refit_seeds = refit_seeds
        self.fold_seeds = fold_seeds
        self.max_transitions = max_transitions
        self.member_params = member_params
        self.next_observations = next_observations
        self.validation_fraction = validation_fraction
        self.selection = selection
        self.keep_candidates = keep_candidates
        self.n_jobs = n_jobs
        self.random_state = random_state

    # -- parameters: the members' own as ``<member name>__<parameter>`` ----------------------
    def get_params(self, deep: bool = True) -> dict[str, Any]:
        out = super().get_params(deep=False)
        if deep and not isinstance(self.members, str):
            for name, est in as_members(self.members):
                out.update((f"{name}__{k}", v) for k, v in est.get_params(deep=False).items())
        return out

    def set_params(self, **params: Any) -> StackedRewards:
        """The stack's parameters, and a member's as ``<member name>__<parameter>`` (the
        member's estimator is replaced by a copy with it: the given one is not changed)."""
        own = {k: v for k, v in params.items() if "__" not in k}
        super().set_params(**own)
        nested = {k: v for k, v in params.items() if "__" in k}
        if nested:
            from rewardprop.stack.members import clone

            pairs = [(n, clone(e)) for n, e in as_members(self.members)]
            by_name = dict(pairs)
            for key, value in nested.items():
                name, _, sub = key.rpartition("__")
                if name not in by_name:
                    raise InputError(key, "names no member", f"use one of {list(by_name)}")
                by_name[name].set_params(**{sub: value})
            self.members = tuple(pairs)
        return self

    # ------------------------------------------------------------------------------------
    def fit(self, t: Transitions) -> StackedRewards:
        check_params(self)
        with limited_threads():
            return self._fit(t)

    def _fit(self, t: Transitions) -> StackedRewards:
        started = time.perf_counter()
        lab = np.array(t.labelled_mask, dtype=bool)
        rewards = np.array(t.rewards, dtype=np.float64)
        members = self._reset(t, lab)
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
                f"fitted {members[0].name} alone"
            )
        elif n_lab < MIN_LABELS:
            reason = f"only {n_lab} given rewards (< {MIN_LABELS}): fitted {members[0].name} alone"
        if reason is not None:
            fit_alone(self, t, seed, reason, started)
            return self
        members = self._size(plan(members, len(t), int(self.refit_seeds), str(self.final)))
        # the members and the combination see the rewards in their unit (a power of two:
        # ordinary rewards give the same answer to the bit), so that rewards of 1e300 do
        # not overflow in a square nor rewards of 1e-300 underflow; ``given`` keeps the
        # caller's, and the attributes are made in the caller's units at the end
        unit = reward_unit(rewards[lab])
        self._unit = unit
        scaled = rewards / unit
        K = int(self.n_folds)
        folds = [np.sort(f) for f in np.array_split(rng.permutation(np.flatnonzero(lab)), K)]
        self.folds_ = folds
        run = Run(
            t.with_rewards(scaled, labelled=lab), lab, scaled, rewards, unit, seed, members,
            folds, [], started,
        )  # fmt: skip
        run.graph_member = next((m for m, ok in enumerate(run.is_train) if ok), None)
        # the sub-fold parts, drawn up front in fold order
        run.perms = [rng.permutation(f.size) for f in folds] if run.graph_member is not None else []
        self._stack(run)
        return self

    def _reset(self, t: Transitions, lab: BoolArray) -> tuple[Settled, ...]:
        """The fitted attributes of a stack not (yet) run, and the members for ``t``."""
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
        self.alone_: Any = None
        self.obs_dim_, self.act_dim_ = t.obs_dim, t.act_dim
        self.predict_weights_: dict[str, float] = {}
        self._new_pairs: list[Kept] = []
        self._unit = 1.0
        self.candidates_: dict[str, Any] | None = None
        self.chosen_ = "trivial"
        self.choice_: Choice = {}
        self.weights_: dict[str, float] = {}
        self.cv_mse_: dict[str, float] = {}
        self.folds_ = []
        self.refit_seeds_ = int(self.refit_seeds)
        self.final_ = str(self.final)
        self.next_observations_ = (
            t.next_observations is not None
            if self.next_observations is None
            else bool(self.next_observations)
        )
        members = settle(self.members, self.next_observations_, self.member_params)
        self.oof_: F64 = np.empty((len(members), 0))
        self.member_labels_seen_: list[list[IntArray]] = []
        self.diagnostics_: dict[str, Any] = {"members": [m.name for m in members], "seconds": {}}
        return members

    def _size(self, size: SizePlan) -> tuple[Settled, ...]:
        """The members and refit seeds for the dataset's size, and what it left out."""
        self.refit_seeds_ = size.refit_seeds
        self.final_ = size.final
        if size.large:
            self.diagnostics_["members"] = [m.name for m in size.members]
            self.diagnostics_["left_out"] = dict(size.left_out)
            self.diagnostics_["size"] = size.note()  # the summary's "at this size" row
        return size.members

    def _stack(self, run: Run) -> None:
        """Cross-fit, combine, answer and estimate (the stack run in full)."""
        with FitPool(self.n_jobs) as pool:
            cf = cross_fit(run.members, run.t, run.folds, pool, run.seed, int(self.fold_seeds))
            run.cf = cf
            refits = submit_refits(
                run.members, run.t, pool, run.seed, int(self.refit_seeds_),
                run.graph_member, cf.graphs,
            ) if self.final_ != "bag" else Refits([], [], lambda: [])  # fmt: skip
            record_fold_fits(run, self.diagnostics_, int(self.train_subfolds))
            self.member_labels_seen_ = cf.labels_seen
            self.oof_ = cf.oof[:, run.lab]
            t0 = time.perf_counter()
            combiner, candidates = self._candidates(run)
            outer, preds = self._outer(combiner, candidates)
            resolves = self._resolves(run, combiner)
            self._fill_bag(run, combiner, refits, resolves)
        # after the pool: while it ran, its threads held the warning hooks
        self._rewarn(cf.warnings)
        self._memory_note(pool.gate)
        answer = self._answer(run, combiner, candidates)
        if outer:
            self.heldout_, self.validation_ = nested_estimate(
                combiner, outer, preds, answer, run.fold_miss, run.is_train, resolves
            )
        if STACK in self.choice_ or STACK_GRAPH in self.choice_:
            w, b = combiner.weights(list(range(len(run.folds))))
            self.weights_ = {**dict(zip(run.names, map(float, w), strict=True)), "intercept": b}
        self.diagnostics_["seconds"]["combine"] = time.perf_counter() - t0
        self._report(run, combiner)

    def _memory_note(self, gate: MemoryGate) -> None:
        """Say so where fits waited for each other's memory (the summary's size row)."""
        if not gate.waits or gate.budget is None:
            return
        line = (
            f"{gate.waits} fits waited for memory: TRAIN's fold fits side by side would "
            f"exceed {gate.budget / 2**30:.1f} GiB ({MEMORY_SHARE:.0%} of the memory available)"
        )
        self.diagnostics_["memory"] = line
        size = self.diagnostics_.get("size")
        self.diagnostics_["size"] = f"{size}; {line}" if size else line

    def _candidates(self, run: Run) -> tuple[Combiner, list[str]]:
        """The combiner over the OOF predictions, the candidates that compete, and the
        choice among them by cross-validation over every fold."""
        assert run.cf is not None
        gm = run.graph_member
        # the first TRAIN member's fold graphs carry the graph candidate
        graphs = run.t_graphs[gm] if gm is not None else []
        combiner = Combiner(run.rewards, run.lab, run.folds, run.cf.oof, run.names, graphs)
        candidates = [*run.names, STACK]
        run.has_graph = gm is not None and all(g is not None for g in graphs)
        all_folds = list(range(len(run.folds)))
        # TRAIN's re-solves carry its prior and stay; the residuals' plain solves may not
        costly = ""
        if self.graph_residuals and run.has_graph:
            costly = combiner.residual_solves_cost(all_folds, self.validation_fraction > 0)
        if self.graph_residuals and run.has_graph and not costly:
            candidates.append(STACK_GRAPH)
        elif self.graph_residuals:
            self.diagnostics_["stack_graph"] = "left out: " + (
                run.cf.slow or costly or "no TRAIN member with a sparse graph"
            )
        self.cv_mse_ = {c: combiner.cv_mse(c, all_folds) for c in candidates}
        choice = combiner.choose(candidates, all_folds, self.selection)
        self.chosen_ = choice_name(choice)
        self.choice_ = choice
        return combiner, candidates

    def _outer(self, combiner: Combiner, candidates: list[str]) -> tuple[list[Outer], list[F64]]:
        """Each outer fold's choice and predictions (none when no estimate is asked for)."""
        if self.validation_fraction <= 0:
            return [], []
        outer, preds, records = outer_choices(combiner, candidates, self.selection)
        self.diagnostics_["outer_folds"] = records
        return outer, preds

    def _resolves(self, run: Run, combiner: Combiner) -> TrainResolves:
        return TrainResolves(
            list(run.names), run.t_graphs, run.t_answers, run.t_priors, run.lab,
            run.rewards, combiner.solve, combiner.failed_solves,
        )  # fmt: skip

    def _fill_bag(
        self, run: Run, combiner: Combiner, refits: Refits, resolves: TrainResolves
    ) -> None:
        """Each member's answer at the missing rewards, where the answer (or the kept
        record) uses it: TRAIN's re-solves, the refits; and what :meth:`predict` keeps."""
        assert run.cf is not None
        keep_all, miss, gm = bool(self.keep_candidates), ~run.lab, run.graph_member
        if gm is not None and run.has_graph and (keep_all or self._uses(combiner, gm)):
            run.bag[gm, miss] = np.mean([resolves(gm, k) for k in range(len(run.folds))], axis=0)
        refitted = refits.wait()
        seconds = self.diagnostics_["seconds"]
        for m, name, full, fit_s in refit_means(refits, refitted, miss):
            if keep_all or self._uses(combiner, m):
                bag = run.bag
                bag[m, miss] = full if self.final_ == "refit" else 0.5 * (bag[m, miss] + full)
            seconds[f"refit {name}"] = fit_s
        self._new_pairs, weights = keep_predictors(combiner, gm, run.cf, refits, refitted, run.bag)
        if weights:
            self.predict_weights_ = weights

    def _uses(self, combiner: Combiner, m: int) -> bool:
        """Whether the choice uses member m (alone, or with a weight in a stack)."""
        if combiner.members[m] in self.choice_:
            return True
        if STACK in self.choice_ or STACK_GRAPH in self.choice_:
            w, _ = combiner.weights(list(range(len(combiner.folds))))
            return bool(w[m] > 0)
        return False

    def _answer(self, run: Run, combiner: Combiner, candidates: list[str]) -> F64:
        """``transduction_`` (and ``candidates_``); returns the answer at the missing rewards
        in the rewards' unit."""
        lab, miss, unit = run.lab, ~run.lab, run.unit
        lo, hi = float(run.rewards[lab].min()), float(run.rewards[lab].max())
        keep_all = bool(self.keep_candidates)
        # each candidate the answer (or the kept record) needs, clipped to the given range
        at_missing = {
            c: np.clip(combiner.predict_missing(c, run.bag), lo, hi)
            for c in (candidates if keep_all else self.choice_)
        }
        out = run.given.copy()
        out[miss] = np.asarray(sum(w * at_missing[c] for c, w in self.choice_.items())) * unit
        out[lab] = run.given[lab]
        self.transduction_ = out
        if keep_all:
            self.candidates_ = {
                "folds": run.folds,
                "missing": at_missing,
                "fold_predictions": {
                    f"{c}|{','.join(map(str, ids))}|{test}": pred
                    for (c, ids, test), pred in combiner.fold_predictions().items()
                },
            }
        answer: F64 = out[miss] / unit
        return answer

    def _report(self, run: Run, combiner: Combiner) -> None:
        """Warn of the solves that failed or left nodes unreachable; the diagnostics, and
        every attribute in the rewards' own units."""
        assert run.cf is not None and run.subfolds is not None
        if combiner.failed_solves:
            self.diagnostics_["failed_solves"] = list(combiner.failed_solves)
            warnings.warn(
                f"{len(combiner.failed_solves)} of the stack's solves on TRAIN's graphs reached "
                "no usable residual and were left out of the answer (each TRAIN re-solve kept "
                "its fold fit's own answer; the graph residuals are the mean over the graphs "
                "that answered, none where none did): " + "; ".join(combiner.failed_solves),
                DegenerateInputWarning,
                stacklevel=6,
            )
        n_solves = combiner.n_solves + run.subfolds.n_solves
        n_unreach = combiner.n_unreachable + run.subfolds.n_unreachable
        if n_unreach:
            warnings.warn(
                f"{n_unreach} of the stack's {n_solves} extra solves on TRAIN's graphs left "
                "unlabelled nodes without a path to a known value; those got the fold fit's "
                "answer (sub-fold solves) or the mean residual (residual solves)",
                DegenerateInputWarning,
                stacklevel=6,
            )
        in_reward_units(self, run.unit)
        self.diagnostics_["seconds"]["total"] = time.perf_counter() - run.started
        lab = run.lab
        self.diagnostics_.update(
            n_folds=len(run.folds),
            fits=run.cf.n_fits,
            solves=n_solves,
            solves_with_unreachable=n_unreach,
            train_subfolds=self.train_subfolds,
            chosen=self.chosen_,
            cv_mse=self.cv_mse_,
            member_oof_mse={
                name: mse(run.cf.oof[m, lab] * run.unit, run.given[lab])
                for m, name in enumerate(run.names)
            },
        )

    def _rewarn(self, caught: list[warnings.WarningMessage]) -> None:
        """The members' warnings, once each (the fold fits repeat them)."""
        unique: dict[tuple[type, str], None] = {}
        for w in caught:
            unique.setdefault((w.category, str(w.message)), None)
        self.diagnostics_["member_warnings"] = [msg for _, msg in unique]
        for category, msg in unique:
            warnings.warn(f"in a fold fit: {msg}", category, stacklevel=6)

    def predict(
        self,
        observations: np.ndarray,
        actions: np.ndarray,
        next_observations: np.ndarray | None = None,
    ) -> F64:
        """Rewards of new pairs (the signature of :meth:`RewardPropagator.predict`): the
        stack of the members that predict new pairs
        (:func:`rewardprop.stack.predictors.predict_pairs`)."""
        return predict_pairs(self, observations, actions, next_observations)

    def transform(self, t: Transitions) -> Transitions:
        check_same_data(self, t)
        return t.with_rewards(
            np.where(t.labelled_mask, t.rewards, self.transduction_), labelled=t.labelled_mask
        )
