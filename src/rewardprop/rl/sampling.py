"""Mini-batches by array indexing; UDS batches, which hold labelled transitions in a fixed share.

UDS (Yu et al. 2022, "How to leverage unlabeled data in offline RL") gives every unlabelled
transition the minimum reward (zero) and then reweights the shared data so that the zero
rewards do not swamp the labelled part. What is implemented here is that reweighting as
batch rebalancing: each batch of ``B`` transitions holds ``round(labelled_fraction * B)``
transitions drawn uniformly (with replacement) from the labelled ones and the rest drawn
uniformly from the unlabelled ones, whatever the label ratio of the dataset. At a 10 % label
ratio and ``labelled_fraction=0.5`` that weights each labelled transition 9 times as much as an
unlabelled one, the same as duplicating the labelled part until both halves are equal. The
zero rewards themselves come from the ``zero`` reward method (``ZeroFill``); this module only
decides which rows a batch holds.

Both samplers are d3rlpy ``MDPDataset`` objects whose ``sample_transition_batch`` is replaced,
so d3rlpy's own ``fit``/``fitter`` trains on them unchanged: :class:`ArrayBatches` draws rows
uniformly (every algorithm's default) and gathers them from flat arrays, :class:`UDSDataset`
draws them in the fixed shares.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt
from d3rlpy.dataset import MDPDataset, TransitionMiniBatch

from rewardprop.data.transitions import Transitions
from rewardprop.errors import InputError
from rewardprop.rl.adapter import mdp_arrays
from rewardprop.seeding import make_rng

IntArray = npt.NDArray[np.int64]


def n_labelled_per_batch(batch_size: int, labelled_fraction: float) -> int:
    """How many of a batch's transitions are labelled: the fraction, rounded, and at least one
    of each part, so neither is ever left out of a batch."""
    return min(batch_size - 1, max(1, round(labelled_fraction * batch_size)))


def uds_batch_rows(
    rng: np.random.Generator,
    labelled_rows: IntArray,
    unlabelled_rows: IntArray,
    batch_size: int,
    labelled_fraction: float,
) -> IntArray:
    """Dataset rows of one UDS batch: the labelled share first, then the unlabelled rest."""
    n_lab = n_labelled_per_batch(batch_size, labelled_fraction)
    return np.concatenate(
        [
            rng.choice(labelled_rows, n_lab, replace=True),
            rng.choice(unlabelled_rows, batch_size - n_lab, replace=True),
        ]
    )


def sampleable_rows(t: Transitions) -> tuple[IntArray, IntArray]:
    """Episode index and step within the episode of every row, with -1 where d3rlpy cannot
    sample the row (the last step of an episode that timed out has no next observation)."""
    ids = t.episode_ids()
    step = np.arange(len(t)) - t.episode_starts()[ids]
    last = np.r_[ids[1:] != ids[:-1], True]
    closed_by_terminal = np.asarray(t.terminals, dtype=bool)
    episode = np.where(last & ~closed_by_terminal, -1, ids)
    return episode.astype(np.int64), step.astype(np.int64)


class ArrayBatches(MDPDataset):  # type: ignore[misc]  # d3rlpy ships no type information
    """An ``MDPDataset`` whose mini-batches are gathered from flat arrays by numpy indexing.

    d3rlpy's own ``sample_transition_batch`` builds a batch with a Python loop over its
    transitions (4.1 ms per batch of 256 on the 2-core machine, a sixth to a third of a CRR
    step); indexing precomputed arrays gives the same batch contents, d3rlpy's rules
    included: the last step of an episode that timed out is never drawn (d3rlpy has no next
    observation for it), a terminal step's next observation and action are zeros, intervals
    are 1. The batches carry no ``Transition`` objects (only return-to-go algorithms such as
    Cal-QL read them, none of :data:`~rewardprop.rl.training.ALGOS`).

    Parameters
    ----------
    transitions : every reward filled
    seed : seeds the batch draws (a generator of its own, not numpy's global state)

    Attributes
    ----------
    rows_ : ndarray of shape (n,), the sampleable rows
    """

    def __init__(self, transitions: Transitions, seed: int) -> None:
        arrays = mdp_arrays(transitions)
        super().__init__(**arrays)
        episode_of, _ = sampleable_rows(transitions)
        self.rows_ = np.flatnonzero(episode_of >= 0).astype(np.int64)
        n = len(transitions)
        terminal = np.asarray(transitions.terminals, dtype=bool)[:, None]
        following = np.minimum(np.arange(n) + 1, n - 1)
        self._obs = arrays["observations"]
        self._act = arrays["actions"]
        self._rew = arrays["rewards"]
        self._next_obs = np.where(terminal, np.float32(0), self._obs[following])
        self._next_act = np.where(terminal, np.float32(0), self._act[following])
        self._term = terminal.astype(np.float32)
        self._rng = make_rng(seed)

    def batch_rows(self, batch_size: int) -> IntArray:
        """The rows of the next batch: uniform over :attr:`rows_`, with replacement."""
        out: IntArray = self.rows_[self._rng.integers(0, self.rows_.size, batch_size)]
        return out

    def sample_transition_batch(self, batch_size: int) -> Any:
        rows = self.batch_rows(batch_size)
        return TransitionMiniBatch(
            observations=self._obs[rows],
            actions=self._act[rows],
            rewards=self._rew[rows],
            next_observations=self._next_obs[rows],
            next_actions=self._next_act[rows],
            terminals=self._term[rows],
            intervals=np.ones((rows.size, 1), dtype=np.float32),
            transitions=[],
        )


class UDSDataset(ArrayBatches):
    """Batches that hold a fixed share of labelled transitions (:func:`uds_batch_rows`).

    Parameters
    ----------
    transitions : every reward filled (unlabelled ones with zero for UDS); ``labelled`` marks
        the given ones, and both parts must be non-empty
    labelled_fraction : share of each batch drawn from the labelled transitions, in (0, 1)
    seed : seeds the batch draws (a generator of its own, not numpy's global state)

    Attributes
    ----------
    labelled_rows_, unlabelled_rows_ : ndarray of shape (n,), the sampleable rows of each part
    """

    def __init__(self, transitions: Transitions, labelled_fraction: float, seed: int) -> None:
        if not 0.0 < labelled_fraction < 1.0:
            raise InputError(
                "labelled_fraction",
                f"is {labelled_fraction}",
                "give the share of each batch taken from labelled transitions, in (0, 1)",
            )
        super().__init__(transitions, seed)
        lab = transitions.labelled_mask[self.rows_]
        self.labelled_rows_ = self.rows_[lab]
        self.unlabelled_rows_ = self.rows_[~lab]
        if self.labelled_rows_.size == 0 or self.unlabelled_rows_.size == 0:
            raise InputError(
                "labelled",
                f"{self.labelled_rows_.size} labelled and {self.unlabelled_rows_.size} "
                "unlabelled transitions can be sampled",
                "UDS batches need both parts: keep the labelled mask of `infer`, or drop "
                "--labelled-fraction",
            )
        self.labelled_fraction = float(labelled_fraction)

    def batch_rows(self, batch_size: int) -> IntArray:
        return uds_batch_rows(
            self._rng,
            self.labelled_rows_,
            self.unlabelled_rows_,
            batch_size,
            self.labelled_fraction,
        )
