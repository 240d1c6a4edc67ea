"""UDS batches: every mini-batch draws labelled and unlabelled transitions in a fixed share.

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

The sampler is a d3rlpy ``MDPDataset`` whose ``sample_transition_batch`` is replaced, so
d3rlpy's own ``fit``/``fitter`` trains on it unchanged.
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


class UDSDataset(MDPDataset):  # type: ignore[misc]  # d3rlpy ships no type information
    """An ``MDPDataset`` whose batches hold a fixed share of labelled transitions.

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
        super().__init__(**mdp_arrays(transitions))
        self._episode_of, self._step_of = sampleable_rows(transitions)
        ok = self._episode_of >= 0
        lab = transitions.labelled_mask
        self.labelled_rows_ = np.flatnonzero(ok & lab).astype(np.int64)
        self.unlabelled_rows_ = np.flatnonzero(ok & ~lab).astype(np.int64)
        if self.labelled_rows_.size == 0 or self.unlabelled_rows_.size == 0:
            raise InputError(
                "labelled",
                f"{self.labelled_rows_.size} labelled and {self.unlabelled_rows_.size} "
                "unlabelled transitions can be sampled",
                "UDS batches need both parts: keep the labelled mask of `infer`, or drop "
                "--labelled-fraction",
            )
        self.labelled_fraction = float(labelled_fraction)
        self._rng = make_rng(seed)

    def sample_transition_batch(self, batch_size: int) -> Any:
        rows = uds_batch_rows(
            self._rng,
            self.labelled_rows_,
            self.unlabelled_rows_,
            batch_size,
            self.labelled_fraction,
        )
        episodes = self.episodes
        return TransitionMiniBatch.from_transitions(
            [
                self._transition_picker(episodes[self._episode_of[r]], int(self._step_of[r]))
                for r in rows
            ]
        )
