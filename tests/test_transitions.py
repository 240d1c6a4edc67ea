from __future__ import annotations

import numpy as np
import pytest

from rewardprop.data.transitions import Transitions
from rewardprop.errors import InputError


def make(n: int = 10, **overrides: object) -> Transitions:
    g = np.random.default_rng(0)
    kw: dict[str, object] = {
        "observations": g.normal(size=(n, 3)),
        "actions": g.normal(size=(n, 2)),
        "rewards": g.normal(size=n),
        "terminals": np.zeros(n, dtype=bool),
        "timeouts": np.r_[np.zeros(n - 1, dtype=bool), True],
    }
    kw.update(overrides)
    return Transitions(**kw)  # type: ignore[arg-type]


def test_valid_record_is_read_only_and_leaves_caller_arrays_writable() -> None:
    obs = np.random.default_rng(1).normal(size=(10, 3))
    t = make(observations=obs)
    assert obs.flags.writeable
    with pytest.raises(ValueError, match="read-only"):
        t.observations[0, 0] = 1.0
    assert t.n_transitions == 10
    assert "10" in repr(t)


@pytest.mark.parametrize(
    ("overrides", "field", "fragment"),
    [
        ({"observations": np.zeros((0, 3))}, "observations", "empty"),
        ({"actions": np.zeros((9, 2))}, "actions", "9 rows"),
        ({"observations": np.full((10, 3), np.nan)}, "observations", "NaN or inf"),
        ({"actions": np.full((10, 2), np.inf)}, "actions", "NaN or inf"),
        ({"observations": np.array([["a"] * 3] * 10)}, "observations", "not numeric"),
        ({"rewards": np.zeros(7)}, "rewards", "shape"),
        ({"rewards": np.full(10, np.inf)}, "rewards", "inf"),
        ({"terminals": np.zeros(3, dtype=bool)}, "terminals", "shape"),
        ({"next_observations": np.zeros((10, 5))}, "next_observations", "columns"),
    ],
)
def test_bad_fields_name_the_field(overrides: dict[str, object], field: str, fragment: str) -> None:
    with pytest.raises(InputError, match=fragment) as info:
        make(**overrides)
    assert info.value.field == field
    assert "Fix:" in str(info.value)


def test_labelled_key_masks_rewards_and_rejects_nan_given() -> None:
    lab = np.r_[np.ones(5, dtype=bool), np.zeros(5, dtype=bool)]
    t = make(labelled=lab)
    assert t.n_labelled == 5
    assert np.isfinite(t.rewards).all()  # kept: an output carries inferred values there
    rewards = np.r_[np.full(5, np.nan), np.zeros(5)]
    with pytest.raises(InputError) as info:
        make(rewards=rewards, labelled=lab)
    assert info.value.field == "labelled"


def test_episode_ids_follow_terminals_and_timeouts() -> None:
    t = make(
        terminals=np.array([0, 0, 1, 0, 0, 0, 0, 0, 0, 0], dtype=bool),
        timeouts=np.array([0, 0, 0, 0, 1, 0, 0, 0, 0, 1], dtype=bool),
    )
    assert t.episode_ids().tolist() == [0, 0, 0, 1, 1, 2, 2, 2, 2, 2]


def test_non_finite_rows_are_found_block_by_block(monkeypatch: pytest.MonkeyPatch) -> None:
    import rewardprop.data.transitions as tr

    monkeypatch.setattr(tr, "FINITE_BLOCK", 12)  # 4 rows of 3 columns per block
    obs = np.zeros((50, 3))
    obs[37, 1] = np.inf
    z = np.zeros(50, dtype=bool)
    with pytest.raises(InputError, match="first at row 37"):
        Transitions(obs, np.zeros((50, 2)), np.zeros(50), z, z)
