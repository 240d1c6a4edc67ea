"""The `Transitions` record: one offline RL dataset with possibly missing rewards."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Any

import numpy as np
import numpy.typing as npt

from rewardprop.data.mapped import release_rows
from rewardprop.errors import InputError

FloatArray = npt.NDArray[np.floating[Any]]
BoolArray = npt.NDArray[np.bool_]

CORE_KEYS = ("observations", "actions", "rewards", "terminals", "timeouts", "next_observations")


@dataclass(frozen=True)
class ArrayLayout:
    """dtype and shape an array had in the source file, restored when writing."""

    dtype: np.dtype[Any]
    shape: tuple[int, ...]


def _as_float_matrix(name: str, value: Any, n: int | None) -> FloatArray:
    arr = np.asarray(value)
    if arr.dtype.kind not in "fiub":
        raise InputError(
            name,
            f"dtype {arr.dtype} is not numeric",
            "store it as a float array (e.g. float32)",
        )
    if arr.ndim == 1:
        arr = arr.reshape(-1, 1)
    elif arr.ndim > 2:
        arr = arr.reshape(arr.shape[0], -1)
    elif arr.ndim == 0:
        raise InputError(name, "is a scalar", "give one row per transition")
    if arr.dtype.kind != "f":
        # integers (pixels are uint8) are exact in float32 up to 2**24, at half the memory
        small = arr.dtype.itemsize <= 2 or arr.dtype.kind == "b"
        arr = arr.astype(np.float32 if small else np.float64)
    if n is not None and arr.shape[0] != n:
        raise InputError(
            name,
            f"has {arr.shape[0]} rows but observations has {n}",
            "give every array one row per transition (same first dimension)",
        )
    if arr.shape[1] == 0:
        raise InputError(name, "has zero columns", "give at least one column")
    # in row blocks, each handed back to the OS once checked when the array is a file
    # mapping: a 10M x 39 float32 input is 1.6 GB of pages, and its bool mask 0.4 GB more
    step = max(1, FINITE_BLOCK // max(1, arr.shape[1]))
    for lo in range(0, arr.shape[0], step):
        part = arr[lo : lo + step]
        if not np.all(np.isfinite(part)):
            bad = lo + int(np.argwhere(~np.isfinite(part))[0, 0])
            raise InputError(
                name,
                f"contains NaN or inf (first at row {bad})",
                "remove or repair those transitions; only rewards may be NaN (missing)",
            )
        release_rows(arr, lo, min(arr.shape[0], lo + step))
    return arr


#: elements checked for NaN and inf at once
FINITE_BLOCK = 1 << 24


def _as_flags(name: str, value: Any, n: int) -> BoolArray:
    arr = np.asarray(value)
    if arr.dtype.kind not in "fiub":
        raise InputError(name, f"dtype {arr.dtype} is not numeric or boolean", "store 0/1 flags")
    arr = arr.reshape(-1) if arr.ndim > 1 and arr.size == arr.shape[0] else arr
    if arr.ndim != 1 or arr.shape[0] != n:
        raise InputError(
            name,
            f"has shape {arr.shape}, expected ({n},)",
            "give one flag per transition",
        )
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise InputError(name, "contains NaN or inf", "store 0/1 flags")
    if arr.dtype.kind != "b":
        odd = np.flatnonzero((arr != 0) & (arr != 1))
        if odd.size:
            # a flag of 2 or -1 would come back as 1: refuse rather than change it silently
            values = ", ".join(map(str, np.unique(arr[odd])[:5].tolist()))
            raise InputError(
                name,
                f"holds values other than 0 and 1 ({values}; first at row {int(odd[0])})",
                "store 0/1 (or boolean) flags",
            )
    return arr.astype(bool)


def _frozen(arr: np.ndarray) -> np.ndarray:
    view = arr.view()
    view.setflags(write=False)
    return view


@dataclass(frozen=True, eq=False, repr=False)
class Transitions:
    """A flat offline RL dataset of Z transitions (D4RL layout).

    Attributes
    ----------
    observations : ndarray of shape (Z, obs_dim)
    actions : ndarray of shape (Z, act_dim)
    rewards : ndarray of shape (Z,), float64; NaN where the reward is missing (or, in an
        output, the inferred value where ``labelled`` is False)
    terminals : ndarray of shape (Z,), bool
    timeouts : ndarray of shape (Z,), bool
    next_observations : ndarray of shape (Z, obs_dim) or None
    labelled : ndarray of shape (Z,), bool; which rewards are given (default: the finite ones)
    extras : every other array of the source, keyed by its path (``infos/success``), untouched
    observation_fields : names and widths of the observation's keys when it was a Dict
    layouts : dtype and shape of each core array in the source, restored by the writers
    metadata : format-specific facts carried to the writer (HDF5 attributes, Minari spaces)
    """

    observations: FloatArray
    actions: FloatArray
    rewards: FloatArray
    terminals: BoolArray
    timeouts: BoolArray
    next_observations: FloatArray | None = None
    labelled: BoolArray | None = None
    extras: Mapping[str, np.ndarray] = field(default_factory=dict)
    observation_fields: tuple[tuple[str, int], ...] | None = None
    layouts: Mapping[str, ArrayLayout] = field(default_factory=dict)
    metadata: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        obs = np.asarray(self.observations)
        if obs.ndim == 0 or obs.shape[0] == 0:
            raise InputError(
                "observations", "the dataset is empty (0 transitions)", "give at least one row"
            )
        obs = _as_float_matrix("observations", obs, None)
        n = obs.shape[0]
        act = _as_float_matrix("actions", self.actions, n)
        rew = np.asarray(self.rewards)
        if rew.dtype.kind not in "fiub":
            raise InputError("rewards", f"dtype {rew.dtype} is not numeric", "store floats")
        if rew.ndim > 1 and rew.size == rew.shape[0]:
            rew = rew.reshape(-1)
        if rew.ndim != 1 or rew.shape[0] != n:
            raise InputError(
                "rewards",
                f"has shape {rew.shape}, expected ({n},)",
                "give one reward per transition (NaN where missing)",
            )
        rew = rew.astype(np.float64)
        if np.any(np.isinf(rew)):
            raise InputError("rewards", "contains inf", "use NaN for a missing reward")
        if self.labelled is None:
            lab = ~np.isnan(rew)
        else:
            lab = _as_flags("labelled", self.labelled, n)
            if np.any(np.isnan(rew[lab])):
                raise InputError(
                    "labelled",
                    "marks transitions whose reward is NaN as given",
                    "set labelled to False where the reward is missing",
                )
        term = _as_flags("terminals", self.terminals, n)
        tout = _as_flags("timeouts", self.timeouts, n)
        nxt = None
        if self.next_observations is not None:
            nxt = _as_float_matrix("next_observations", self.next_observations, n)
            if nxt.shape[1] != obs.shape[1]:
                raise InputError(
                    "next_observations",
                    f"has {nxt.shape[1]} columns but observations has {obs.shape[1]}",
                    "store next_observations with the observation's width",
                )
        if self.observation_fields is not None:
            width = sum(w for _, w in self.observation_fields)
            if width != obs.shape[1]:
                raise InputError(
                    "observation_fields",
                    f"widths sum to {width} but observations has {obs.shape[1]} columns",
                    "list every observation key with its flattened width",
                )
        # read-only views: the record is frozen, and the caller's arrays keep their flags
        obs, act, rew, term, tout, lab = (_frozen(a) for a in (obs, act, rew, term, tout, lab))
        if nxt is not None:
            nxt = _frozen(nxt)
        object.__setattr__(self, "observations", obs)
        object.__setattr__(self, "actions", act)
        object.__setattr__(self, "rewards", rew)
        object.__setattr__(self, "terminals", term)
        object.__setattr__(self, "timeouts", tout)
        object.__setattr__(self, "next_observations", nxt)
        object.__setattr__(self, "labelled", lab)
        object.__setattr__(self, "extras", MappingProxyType(dict(self.extras)))
        object.__setattr__(self, "layouts", MappingProxyType(dict(self.layouts)))
        object.__setattr__(self, "metadata", MappingProxyType(dict(self.metadata)))

    @property
    def n_transitions(self) -> int:
        return int(self.observations.shape[0])

    def __len__(self) -> int:
        return self.n_transitions

    @property
    def obs_dim(self) -> int:
        return int(self.observations.shape[1])

    @property
    def act_dim(self) -> int:
        return int(self.actions.shape[1])

    @property
    def labelled_mask(self) -> BoolArray:
        """Which rewards are given, as a (Z,) bool array (never None after construction)."""
        assert self.labelled is not None  # set in __post_init__
        return self.labelled

    @property
    def n_labelled(self) -> int:
        return int(self.labelled_mask.sum())

    @property
    def task(self) -> str | None:
        """The task id the data came from (``metadata["task"]``, set by the readers from a
        0-d ``task`` array or an HDF5 ``task`` attribute), for ``--factors preset``."""
        task = self.metadata.get("task")
        if isinstance(task, bytes):
            task = task.decode()
        return str(task) if task else None

    def episode_ids(self) -> npt.NDArray[np.int64]:
        """Episode index of each transition; an episode ends at a terminal or timeout flag."""
        ends = self.terminals | self.timeouts
        ids = np.zeros(self.n_transitions, dtype=np.int64)
        ids[1:] = np.cumsum(ends[:-1])
        return ids

    def episode_starts(self) -> npt.NDArray[np.int64]:
        """Row index of the first transition of each episode."""
        ids = self.episode_ids()
        out: npt.NDArray[np.int64] = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]])
        return out

    def with_observations_from(self, key: str) -> Transitions:
        """A copy whose observations are the extra array ``key`` flattened per transition
        (e.g. the ``pixels`` of ``make-dataset --pixels``); next observations are dropped."""
        if key not in self.extras:
            raise InputError(
                "observations",
                f"the dataset has no array {key!r}",
                f"use one of {sorted(self.extras)}",
            )
        arr = np.asarray(self.extras[key])
        if arr.ndim < 1 or arr.shape[0] != self.n_transitions:
            raise InputError(
                key, f"has shape {arr.shape}", "use an array with one row per transition"
            )
        return replace(
            self,
            observations=arr.reshape(self.n_transitions, -1),
            next_observations=None,
            observation_fields=None,
            layouts={},
            metadata={**self.metadata, "task": None},
        )

    def with_rewards(self, rewards: FloatArray, labelled: BoolArray | None = None) -> Transitions:
        """A copy with new rewards; `labelled` defaults to the finite entries."""
        return replace(self, rewards=rewards, labelled=labelled)

    def __repr__(self) -> str:
        nxt = "" if self.next_observations is None else ", next_observations"
        extras = f", extras={sorted(self.extras)}" if self.extras else ""
        return (
            f"Transitions(n={self.n_transitions}, observations={self.obs_dim}-d "
            f"{self.observations.dtype}, actions={self.act_dim}-d {self.actions.dtype}, "
            f"labelled={self.n_labelled}{nxt}{extras})"
        )
