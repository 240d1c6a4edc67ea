"""Cross-fitting: every member fitted K times, each time with one fold of the given rewards
hidden, and once more on every given reward (the refits).

Reasons for the fold count and the seed means:
``docs/decisions.md#out-of-fold-predictions-and-folds`` and
``docs/decisions.md#refit-and-seeds``.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

import rewardprop.stack.members as _members
from rewardprop.data.transitions import Transitions
from rewardprop.stack.graphs import slow_graph
from rewardprop.stack.members import Settled, is_network, is_train, on_train_graph
from rewardprop.stack.pool import FitJob, FitPool, FitResult
from rewardprop.stack.sizes import fit_memory

F64 = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]


@dataclass
class CrossFit:
    """The members' fold fits.

    ``oof``: (members, Z), each member's out-of-fold prediction of each given reward (the
    fold fit that did not see the reward's fold), NaN at the missing ones. ``values[m][k]``:
    member m's fold-k fit's answer at every transition (the mean over its seeds).
    ``estimators[m][k]``: that fit (its first seed). ``graphs``: TRAIN's fold graphs handed
    to the members on TRAIN's graph (None where a fold has none), None without such members.
    """

    oof: F64
    values: list[list[F64]]
    estimators: list[list[Any]]
    seconds: dict[str, float]
    warnings: list[warnings.WarningMessage]
    n_fits: int
    slow: str = ""
    graphs: list[Any] | None = None
    labels_seen: list[list[IntArray]] = field(default_factory=list)


def fold_views(t: Transitions, folds: Sequence[IntArray]) -> list[Transitions]:
    """``t`` with each fold's rewards hidden (NaN, unlabelled): what its fold fits see."""
    lab = np.asarray(t.labelled_mask, dtype=bool)
    rewards = np.asarray(t.rewards, dtype=np.float64)
    views = []
    for fold in folds:
        keep = lab.copy()
        keep[fold] = False
        views.append(t.with_rewards(np.where(keep, rewards, np.nan), labelled=keep))
    return views


def cross_fit(
    members: Sequence[Settled],
    t: Transitions,
    folds: Sequence[IntArray],
    pool: FitPool,
    seed: int,
    fold_seeds: int = 1,
) -> CrossFit:
    """Fit every member once per fold with that fold's rewards hidden and return the
    out-of-fold matrix (:class:`CrossFit`).

    A network member's fold fit is the mean of ``fold_seeds`` fits seeded ``seed``,
    ``seed + 1``, ... . Members on TRAIN's graph (``PhiGCN(graph=TRAIN_GRAPH)``) are fitted
    after the first TRAIN member's fold fits, each over the graph of the same fold (none
    where TRAIN's graph is too slow to solve again: :func:`slow_graph`)."""
    views = fold_views(t, folds)
    K, M = len(folds), len(members)
    on_graph = [on_train_graph(m.estimator) for m in members]
    first = [(k, m) for k in range(K) for m in range(M) if not on_graph[m]]
    later = [(k, m) for k in range(K) for m in range(M) if on_graph[m]]
    fits: dict[tuple[int, int], FitResult] = {}
    extra: dict[tuple[int, int], list[FitResult]] = {}
    wait_extra = _submit(pool, members, views, first, seed, fold_seeds, None, fits, extra)
    trains = [m for m in range(M) if is_train(members[m].estimator)]
    slow = slow_graph([fits[k, m][0] for k in range(K) for m in trains])
    graphs = None
    if later:
        graphs = [
            None if slow else getattr(fits[k, trains[0]][0], "graph_", None) for k in range(K)
        ]
        wait_later = _submit(pool, members, views, later, seed, fold_seeds, graphs, fits, extra)
        wait_later()
    wait_extra()
    return _collect(members, t, folds, fits, extra, slow, graphs)


def _submit(
    pool: FitPool,
    members: Sequence[Settled],
    views: list[Transitions],
    pairs: list[tuple[int, int]],
    seed: int,
    fold_seeds: int,
    graphs: list[Any] | None,
    fits: dict[tuple[int, int], FitResult],
    extra: dict[tuple[int, int], list[FitResult]],
) -> Callable[[], None]:
    """Fit the ``(fold, member)`` pairs into ``fits`` (waited for here) and queue their
    extra seeds; the returned function waits for those and puts them into ``extra``."""

    def job(k: int, m: int, s: int) -> FitJob:
        graph = None if graphs is None else graphs[k]
        est = _members.build(members[m], s, graph=graph)
        return FitJob(est, views[k], fit_memory(est, views[k]))

    wait_first = pool.submit([job(k, m, seed) for k, m in pairs], keep_warnings=True)
    more = [
        (k, m, seed + j)
        for k, m in pairs
        if is_network(members[m].estimator)
        for j in range(1, int(fold_seeds))
    ]
    wait_more = pool.submit([job(*x) for x in more], keep_warnings=False)
    for pair, fitted in zip(pairs, wait_first(), strict=True):
        fits[pair] = fitted

    def wait() -> None:
        for (k, m, _), fitted in zip(more, wait_more(), strict=True):
            extra.setdefault((k, m), []).append(fitted)

    return wait


def _collect(
    members: Sequence[Settled],
    t: Transitions,
    folds: Sequence[IntArray],
    fits: dict[tuple[int, int], FitResult],
    extra: dict[tuple[int, int], list[FitResult]],
    slow: str,
    graphs: list[Any] | None,
) -> CrossFit:
    """The out-of-fold matrix and each fold fit's seed mean, fold by fold."""
    K, M = len(folds), len(members)
    oof = np.full((M, len(t)), np.nan)
    values: list[list[F64]] = [[] for _ in members]
    ests: list[list[Any]] = [[] for _ in members]
    seen: list[list[IntArray]] = [[] for _ in members]
    seconds: dict[str, float] = {}
    caught: list[warnings.WarningMessage] = []
    for k, fold in enumerate(folds):
        for m, member in enumerate(members):
            est, fit_s, got = fits[k, m]
            caught.extend(got)
            more = extra.get((k, m), [])
            fit_s += sum(secs for _, secs, _ in more)
            seconds[member.name] = seconds.get(member.name, 0.0) + fit_s
            v = np.mean(
                [
                    np.asarray(e.transduction_, dtype=np.float64)
                    for e in (est, *(e for e, _, _ in more))
                ],
                axis=0,
            )
            values[m].append(v)
            ests[m].append(est)
            seen[m].append(np.flatnonzero(est.labelled_))
            oof[m, fold] = v[fold]
    n_fits = K * M + sum(len(v) for v in extra.values())
    return CrossFit(oof, values, ests, seconds, caught, n_fits, slow, graphs, seen)


@dataclass
class Refits:
    """The members' refits on every given reward, queued on the pool."""

    todo: list[tuple[int, str]]
    n_seeds: list[int]
    wait: Callable[[], list[FitResult]]


def submit_refits(
    members: Sequence[Settled],
    t: Transitions,
    pool: FitPool,
    seed: int,
    refit_seeds: int,
    skip: int | None,
    graphs: list[Any] | None,
) -> Refits:
    """Queue one fit on every given reward of each member but ``skip`` (the member whose
    fold graphs are re-solved instead); a network's refit is the mean of ``refit_seeds``
    fits seeded ``seed``, ``seed + 1``, ..., and seed j of a member on TRAIN's graph
    propagates over fold j's graph (fold j mod K)."""
    todo, n_seeds, jobs = [], [], []
    order = [m for m in range(len(members)) if not on_train_graph(members[m].estimator)]
    order += [m for m in range(len(members)) if on_train_graph(members[m].estimator)]
    for m in order:
        member = members[m]
        if m == skip or (on_train_graph(member.estimator) and graphs is None):
            continue
        n = int(refit_seeds) if is_network(member.estimator) else 1
        todo.append((m, member.name))
        n_seeds.append(n)
        for j in range(n):
            graph = None if graphs is None else graphs[j % len(graphs)]
            jobs.append(FitJob(_members.build(member, seed + j, graph=graph), t))
    return Refits(todo, n_seeds, pool.submit(jobs, keep_warnings=False))


def refit_means(
    refits: Refits, fits: list[FitResult], miss: npt.NDArray[np.bool_]
) -> list[tuple[int, str, F64, float]]:
    """``(member index, name, mean prediction over its seeds at the missing rewards,
    seconds)`` per refitted member, from the refits' results ``fits``."""
    out = []
    starts = np.r_[0, np.cumsum(refits.n_seeds)].astype(int)
    for i, (m, name) in enumerate(refits.todo):
        runs = fits[starts[i] : starts[i + 1]]
        full = np.mean(
            [np.asarray(est.transduction_, dtype=np.float64)[miss] for est, _, _ in runs], axis=0
        )
        out.append((m, name, full, sum(fit_s for _, fit_s, _ in runs)))
    return out
