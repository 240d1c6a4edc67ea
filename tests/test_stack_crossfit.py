"""The stack's cross-fitting (``rewardprop.stack.crossfit.cross_fit``), exactly: a member
whose answer is the mean of the rewards it is given has a closed-form out-of-fold matrix."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from helpers import smooth_dataset
from rewardprop.data.transitions import Transitions
from rewardprop.estimator import Estimator
from rewardprop.stack.crossfit import cross_fit, fold_views, refit_means, submit_refits
from rewardprop.stack.members import Settled
from rewardprop.stack.pool import FitJob, FitPool


class MeanOfGiven(Estimator):
    """Every missing reward is the mean of the given ones, plus ``shift`` per seed above 0."""

    def __init__(self, shift: float = 0.0, random_state: int = 0) -> None:
        self.shift = shift
        self.random_state = random_state

    def fit(self, t: Transitions) -> MeanOfGiven:
        lab = np.asarray(t.labelled_mask, dtype=bool)
        rewards = np.asarray(t.rewards, dtype=np.float64)
        assert np.all(np.isnan(rewards[~lab]))  # a hidden fold's rewards are not in the record
        self.labelled_ = lab.copy()
        self.transduction_ = np.where(
            lab, rewards, float(rewards[lab].mean()) + self.shift * self.random_state
        )
        return self


def _setup(n_folds: int = 3) -> tuple[Transitions, list[np.ndarray]]:
    t, _ = smooth_dataset(n=120, label_ratio=0.3, seed=3)
    lab_idx = np.flatnonzero(t.labelled_mask)
    rng = np.random.default_rng(0)
    folds = [np.sort(f) for f in np.array_split(rng.permutation(lab_idx), n_folds)]
    return t, folds


@pytest.mark.parametrize("n_jobs", [1, 2])
def test_the_oof_matrix_is_each_folds_prediction_by_a_fit_without_it(n_jobs: int) -> None:
    t, folds = _setup()
    rewards = np.asarray(t.rewards, dtype=np.float64)
    members = [Settled("mean", MeanOfGiven()), Settled("shifted", MeanOfGiven(shift=1.0))]
    with FitPool(n_jobs) as pool:
        cf = cross_fit(members, t, folds, pool, seed=2)
    lab = np.asarray(t.labelled_mask)
    expected = np.full((2, len(t)), np.nan)
    for fold in folds:
        rest = np.setdiff1d(np.flatnonzero(lab), fold)
        expected[0, fold] = rewards[rest].mean()
        expected[1, fold] = rewards[rest].mean() + 2.0  # the stack's seed reaches the clone
    np.testing.assert_array_equal(cf.oof, expected)  # NaN at the missing rewards too
    assert cf.n_fits == 2 * len(folds) and cf.graphs is None and cf.slow == ""
    for m in range(2):
        for k, fold in enumerate(folds):
            seen = cf.labels_seen[m][k]
            np.testing.assert_array_equal(seen, np.setdiff1d(np.flatnonzero(lab), fold))
            assert not np.shares_memory(cf.estimators[m][k].labelled_, lab)
            np.testing.assert_array_equal(cf.values[m][k], cf.estimators[m][k].transduction_)
    # the members' own estimators are cloned, never fitted
    assert not hasattr(members[0].estimator, "transduction_")


def test_the_folds_of_a_view_hide_exactly_that_fold() -> None:
    t, folds = _setup(4)
    lab = np.asarray(t.labelled_mask)
    for fold, view in zip(folds, fold_views(t, folds), strict=True):
        expected = lab.copy()
        expected[fold] = False
        np.testing.assert_array_equal(view.labelled_mask, expected)
        assert np.all(np.isnan(np.asarray(view.rewards)[~expected]))


def test_network_fold_fits_and_refits_are_seed_means(monkeypatch: pytest.MonkeyPatch) -> None:
    """A network member's fold fit is the mean of ``fold_seeds`` seeded fits, its refit the
    mean of ``refit_seeds`` on every given reward."""
    from rewardprop.stack import members as stack_members

    monkeypatch.setattr(stack_members, "NETWORK_CLASSES", (MeanOfGiven,))
    t, folds = _setup()
    rewards = np.asarray(t.rewards, dtype=np.float64)
    lab = np.asarray(t.labelled_mask)
    members = [Settled("net", MeanOfGiven(shift=1.0))]
    with FitPool(1) as pool:
        cf = cross_fit(members, t, folds, pool, seed=4, fold_seeds=3)
        refits = submit_refits(members, t, pool, 4, 2, None, None)
        means = refit_means(refits, refits.wait(), ~lab)
    for fold in folds:
        rest = np.setdiff1d(np.flatnonzero(lab), fold)
        # seeds 4, 5, 6: shifts 4, 5, 6, mean 5
        np.testing.assert_allclose(cf.oof[0, fold], rewards[rest].mean() + 5.0, rtol=1e-15)
    assert cf.n_fits == 3 * len(folds)
    ((m, name, full, _),) = means
    assert (m, name) == (0, "net")
    np.testing.assert_allclose(full, rewards[lab].mean() + 4.5, rtol=1e-15)  # seeds 4, 5


class MeetsAnother(MeanOfGiven):
    """A fit that waits at a barrier for a second fit: it returns only when two fits run at
    the same time (a broken barrier raises)."""

    barrier: threading.Barrier | None = None

    def fit(self, t: Transitions) -> MeetsAnother:
        assert MeetsAnother.barrier is not None
        MeetsAnother.barrier.wait()
        super().fit(t)
        return self


def test_a_members_fold_fits_run_side_by_side() -> None:
    """Each fold fit is a job of its own: with two threads, two folds of one member meet."""
    t, folds = _setup(n_folds=2)
    MeetsAnother.barrier = threading.Barrier(2, timeout=20)
    member = Settled("meets", MeetsAnother(), {})
    with FitPool(2) as pool:
        cf = cross_fit([member], t, folds, pool, seed=0)
    assert np.isfinite(cf.oof[0, np.concatenate(folds)]).all()


def test_one_thread_runs_the_jobs_one_after_another() -> None:
    """With one thread two jobs never run at once: the barrier that needs both breaks."""
    t, _ = _setup()
    MeetsAnother.barrier = threading.Barrier(2, timeout=0.5)
    jobs = [FitJob(MeetsAnother(), t) for _ in range(2)]
    with FitPool(1) as pool, pytest.raises(threading.BrokenBarrierError):
        pool.submit(jobs, keep_warnings=False)()


class Holds(MeanOfGiven):
    """A fit that records how many fits run at once (``running``, ``most``)."""

    lock = threading.Lock()
    running = 0
    most = 0

    def fit(self, t: Transitions) -> Holds:
        with Holds.lock:
            Holds.running += 1
            Holds.most = max(Holds.most, Holds.running)
        time.sleep(0.1)
        super().fit(t)
        with Holds.lock:
            Holds.running -= 1
        return self


@pytest.mark.parametrize(("memory", "budget"), [(6, 10), (20, 10)])
def test_fits_wait_for_each_others_memory(memory: int, budget: int) -> None:
    """With two threads, fits whose estimated bytes together exceed the budget never run at
    once; a fit over the budget alone still runs; the gate counts the fits that waited."""
    t, _ = _setup()
    Holds.running = Holds.most = 0
    jobs = [FitJob(Holds(), t, memory) for _ in range(4)]
    with FitPool(2, memory_budget=budget) as pool:
        done = pool.submit(jobs, keep_warnings=False)()
    assert len(done) == 4 and Holds.most == 1
    assert pool.gate.peak == memory and pool.gate.used == 0 and pool.gate.waits > 0


def test_fits_within_the_memory_budget_run_side_by_side() -> None:
    t, _ = _setup()
    MeetsAnother.barrier = threading.Barrier(2, timeout=20)
    jobs = [FitJob(MeetsAnother(), t, 5) for _ in range(2)]
    with FitPool(2, memory_budget=10) as pool:
        pool.submit(jobs, keep_warnings=False)()
    assert pool.gate.peak == 10 and pool.gate.waits == 0


def test_train_fits_are_estimated_to_grow_with_size_and_columns() -> None:
    from rewardprop import RewardPropagator
    from rewardprop.stack.sizes import TRAIN_PRIOR_BYTES, fit_memory

    t, _ = _setup()
    plain = fit_memory(RewardPropagator(prior_weight=0.0), t)
    assert plain == len(t) * (1_600 + 16 * (t.obs_dim + t.act_dim))
    assert fit_memory(RewardPropagator(prior_weight=0.1), t) == plain + len(t) * TRAIN_PRIOR_BYTES
    assert fit_memory(MeanOfGiven(), t) == 0
