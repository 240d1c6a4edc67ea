"""The annotator's file: the transitions `suggest` picked, and the rewards a person filled in.

`suggest` writes one row per picked transition: its ``index`` in the dataset, its ``episode``
and ``step`` within the episode, the strategy's ``score``, an empty ``reward`` to fill in, the
``observations``, ``actions`` (and ``next_observations``) to judge it by, the ``dataset`` it was
picked from (a digest of :func:`rewardprop.estimator.fingerprint`, which covers the given
rewards and label flags) and a ``check`` per row (a hash of the digest and the index). As
NPZ, arrays under those names; as CSV, one line per row with the arrays flattened into
``obs_0, obs_1, ...``, ``act_0, ...``, ``next_obs_0, ...`` (every float written exactly).

:func:`merge_labels` puts the filled rewards back into the dataset and refuses, naming the
row: a file picked from another dataset or from this one before its labels changed, a row
whose index or actions were edited or added by hand (its check or actions do not match), an
index that is out of range, repeated, or already labelled. Rows left blank (NaN) are skipped.
Given rewards never change.
"""

from __future__ import annotations

import csv
import hashlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from rewardprop.data.transitions import Transitions
from rewardprop.errors import InputError
from rewardprop.estimator import fingerprint

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

#: per-row columns, in the CSV's order (the arrays' columns follow)
ROW_KEYS = ("index", "episode", "step", "score", "reward", "check")
SUFFIXES = (".npz", ".csv")
_ARRAY_PREFIX = {"observations": "obs_", "actions": "act_", "next_observations": "next_obs_"}


def dataset_digest(t: Transitions) -> str:
    """16 hex digits that tell this dataset (with these given rewards) from another one."""
    fp = np.ascontiguousarray(fingerprint(t))
    h = hashlib.sha256(np.asarray(fp.shape, dtype=np.int64).tobytes() + fp.tobytes())
    h.update(str(len(t)).encode())
    return h.hexdigest()[:16]


def row_checks(digest: str, index: I64) -> npt.NDArray[np.uint64]:
    """A check per row: splitmix64 of the index mixed with the dataset digest."""
    with np.errstate(over="ignore"):
        z = np.asarray(index, dtype=np.uint64) ^ np.uint64(int(digest, 16))
        z = z + np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        out: npt.NDArray[np.uint64] = z ^ (z >> np.uint64(31))
    return out


def annotation_arrays(t: Transitions, index: I64, score: F64) -> dict[str, np.ndarray]:
    """The annotator's rows for the transitions at ``index`` (in that order)."""
    index = np.asarray(index, dtype=np.int64)
    ids = t.episode_ids()
    starts = t.episode_starts()
    digest = dataset_digest(t)
    out: dict[str, np.ndarray] = {
        "index": index,
        "episode": ids[index],
        "step": index - starts[ids[index]],
        "score": np.asarray(score, dtype=np.float64),
        "reward": np.full(index.size, np.nan),
        "check": row_checks(digest, index),
        "observations": np.asarray(t.observations[index]),
        "actions": np.asarray(t.actions[index]),
    }
    if t.next_observations is not None:
        out["next_observations"] = np.asarray(t.next_observations[index])
    out["dataset"] = np.array(digest)
    out["n_transitions"] = np.array(len(t), dtype=np.int64)
    return out


def check_suffix(path: Path, field: str) -> str:
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise InputError(field, f"{path} is neither .npz nor .csv", "name the file *.npz or *.csv")
    return suffix


def write_annotations(arrays: dict[str, np.ndarray], path: Path) -> None:
    """Write the rows as NPZ or CSV (by the suffix), atomically."""
    from rewardprop.data.atomic import atomic_path
    from rewardprop.data.io import write_arrays_npz

    if check_suffix(path, "OUT") == ".npz":
        write_arrays_npz(arrays, path)
        return
    header = [*ROW_KEYS, "dataset"]
    blocks = []
    for key, prefix in _ARRAY_PREFIX.items():
        if key in arrays:
            block = np.asarray(arrays[key], dtype=np.float64).reshape(arrays["index"].size, -1)
            header += [f"{prefix}{j}" for j in range(block.shape[1])]
            blocks.append(block)
    values = np.concatenate(blocks, axis=1)
    digest = str(arrays["dataset"])
    with atomic_path(path) as tmp, tmp.open("w", newline="") as fh:
        writer = csv.writer(fh, lineterminator="\n")
        writer.writerow(header)
        for r in range(arrays["index"].size):
            score = float(arrays["score"][r])
            writer.writerow(
                [
                    int(arrays["index"][r]),
                    int(arrays["episode"][r]),
                    int(arrays["step"][r]),
                    "" if score != score else repr(score),
                    "",
                    int(arrays["check"][r]),
                    digest,
                    *map(repr, values[r].tolist()),
                ]
            )


@dataclass(frozen=True)
class Labels:
    """What an annotator file holds: its rows' indices, rewards (NaN = left blank), checks,
    actions, and the digest of the dataset it was picked from."""

    index: I64
    reward: F64
    check: npt.NDArray[np.uint64]
    actions: F64
    dataset: str


def _number(text: str, row: int, column: str, field: str) -> float:
    try:
        return float(text) if text.strip() else float("nan")
    except ValueError:
        raise InputError(
            field, f"row {row}: {column} is {text!r}, not a number", "fix that cell"
        ) from None


def read_labels(path: Path, field: str = "LABELS") -> Labels:
    """Read an annotator file written by `suggest` (NPZ or CSV) with its rewards filled in."""
    from rewardprop.data.io import read_arrays_npz

    if not path.exists():
        raise InputError(field, f"{path} does not exist", "give the file `suggest` wrote")
    if check_suffix(path, field) == ".npz":
        arr = read_arrays_npz(path, field)
        missing = [k for k in ("index", "reward", "check", "actions", "dataset") if k not in arr]
        if missing:
            raise InputError(field, f"has no {missing[0]!r} array", "give the file `suggest` wrote")
        n = np.asarray(arr["index"]).size
        return Labels(
            index=np.asarray(arr["index"], dtype=np.int64).reshape(-1),
            reward=np.asarray(arr["reward"], dtype=np.float64).reshape(-1),
            check=np.asarray(arr["check"]).astype(np.uint64).reshape(-1),
            actions=np.asarray(arr["actions"], dtype=np.float64).reshape(n, -1),
            dataset=str(arr["dataset"]),
        )
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise InputError(field, f"{path} is empty", "give the file `suggest` wrote")
    header = rows[0]
    need = [*ROW_KEYS, "dataset"]
    missing = [k for k in need if k not in header]
    if missing:
        raise InputError(field, f"has no {missing[0]!r} column", "give the file `suggest` wrote")
    pos = {name: j for j, name in enumerate(header)}
    act_cols = [j for j, name in enumerate(header) if name.startswith("act_")]
    body = rows[1:]
    digests = {r[pos["dataset"]] for r in body if len(r) == len(header)}
    bad = [i for i, r in enumerate(body, start=2) if len(r) != len(header)]
    if bad:
        raise InputError(
            field, f"line {bad[0]} has another number of cells than the header", "fix that line"
        )
    if len(digests) > 1:
        raise InputError(
            field, "mixes rows picked from several datasets", "merge each file on its own"
        )

    def col(name: str) -> list[str]:
        return [r[pos[name]] for r in body]

    try:
        index = np.asarray([int(v) for v in col("index")], dtype=np.int64)
        check = np.asarray([int(v) for v in col("check")], dtype=np.uint64)
    except (ValueError, OverflowError):
        raise InputError(
            field, "an index or check cell is not a whole number", "restore those cells"
        ) from None
    reward = np.asarray(
        [_number(v, i, "reward", field) for i, v in enumerate(col("reward"), start=2)]
    )
    actions = np.asarray(
        [[_number(r[j], i, header[j], field) for j in act_cols] for i, r in enumerate(body, 2)],
        dtype=np.float64,
    ).reshape(len(body), len(act_cols))
    return Labels(index, reward, check, actions, digests.pop() if digests else "")


@dataclass(frozen=True)
class Merged:
    """The dataset with the new labels, and what happened."""

    transitions: Transitions
    n_labelled: int
    n_blank: int


def merge_labels(t: Transitions, labels: Labels, field: str = "LABELS") -> Merged:
    """Put the filled rewards of ``labels`` into ``t`` (see the module's docstring). Interval
    arrays of an earlier `infer` are dropped: the labels changed."""
    from rewardprop.uncertainty import with_intervals

    n = labels.index.size
    if n == 0:
        raise InputError(field, "has no rows", "give the file `suggest` wrote")
    if labels.dataset != dataset_digest(t):
        raise InputError(
            field,
            "was suggested for another dataset, or for this one before its labels changed",
            "give the IN that `suggest` read (or run `suggest` on this one again)",
        )

    def refuse(rows: np.ndarray, problem: str) -> None:
        r = int(np.flatnonzero(rows)[0])
        raise InputError(
            field,
            f"row {r + 1} (index {int(labels.index[r])}) {problem}",
            "keep the rows `suggest` wrote as they are; only fill in their rewards",
        )

    out_of_range = (labels.index < 0) | (labels.index >= len(t))
    if out_of_range.any():
        refuse(out_of_range, f"is outside the dataset's {len(t)} transitions")
    _, first = np.unique(labels.index, return_index=True)
    repeated = np.ones(n, dtype=bool)
    repeated[first] = False
    if repeated.any():
        refuse(repeated, "repeats an earlier row")
    wrong = labels.check != row_checks(labels.dataset, labels.index)
    if wrong.any():
        refuse(wrong, "was not suggested (its check does not match its index)")
    if labels.actions.shape[1] != t.act_dim:
        raise InputError(
            field,
            f"has {labels.actions.shape[1]} action columns but IN has {t.act_dim}",
            "give the file `suggest` wrote for IN",
        )
    acts = np.asarray(t.actions[labels.index], dtype=np.float64).reshape(n, -1)
    moved = ~np.all(acts == labels.actions, axis=1)
    if moved.any():
        refuse(moved, "has other actions than IN's transition at that index")
    given = np.asarray(t.labelled_mask)[labels.index]
    if given.any():
        refuse(given, "already has a given reward, which is never changed")
    if np.isinf(labels.reward).any():
        refuse(np.isinf(labels.reward), "has an infinite reward")
    filled = ~np.isnan(labels.reward)
    if not filled.any():
        raise InputError(field, "has no reward filled in", "fill in the reward column")
    rewards = np.array(t.rewards, dtype=np.float64)
    lab = np.array(t.labelled_mask, dtype=bool)
    rewards[labels.index[filled]] = labels.reward[filled]
    lab[labels.index[filled]] = True
    merged = with_intervals(t.with_rewards(rewards, labelled=lab), None)
    return Merged(merged, int(filled.sum()), int(n - filled.sum()))
