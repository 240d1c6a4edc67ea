"""Policies: UDS batch shares, BC without rewards, refusals, save and reload, the eval loop."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from helpers import smooth_dataset
from rewardprop.data.transitions import Transitions
from rewardprop.errors import InputError

pytest.importorskip("d3rlpy")

from rewardprop.rl.evaluation import evaluate_policy
from rewardprop.rl.sampling import UDSDataset, n_labelled_per_batch, uds_batch_rows
from rewardprop.rl.training import (
    CONFIG_FILE,
    CURVE_CSV,
    POLICY_FILE,
    load_policy,
    read_curve,
    save_run,
    train_policy,
)


def _zero_filled(label_ratio: float = 0.1, n: int = 400) -> Transitions:
    """Labelled rewards 1, unlabelled 0 (UDS's fill): a batch's reward sum counts its labels."""
    t, _ = smooth_dataset(n=n, label_ratio=label_ratio, seed=2)
    lab = t.labelled_mask
    return t.with_rewards(lab.astype(np.float64), labelled=lab)


def test_uds_rows_hold_the_set_share(rng: np.random.Generator) -> None:
    labelled, unlabelled = np.arange(10), np.arange(10, 1000)
    rows = uds_batch_rows(rng, labelled, unlabelled, 256, 0.5)
    assert rows.shape == (256,)
    assert np.isin(rows[:128], labelled).all()
    assert np.isin(rows[128:], unlabelled).all()
    assert n_labelled_per_batch(256, 0.25) == 64
    assert n_labelled_per_batch(10, 0.01) == 1  # never a batch without labels
    assert n_labelled_per_batch(10, 0.99) == 9  # nor one without unlabelled transitions


@pytest.mark.parametrize("fraction", [0.5, 0.25])
def test_uds_dataset_batches_hold_the_share(fraction: float) -> None:
    t = _zero_filled(label_ratio=0.1)
    ds = UDSDataset(t, fraction, seed=0)
    # at a 10 % label ratio uniform batches would hold about 26 labels out of 256
    for _ in range(3):
        batch = ds.sample_transition_batch(256)
        assert float(np.sum(batch.rewards)) == round(fraction * 256)
    # no row that d3rlpy cannot sample (the last step of a timed-out episode)
    ends = np.flatnonzero(np.asarray(t.timeouts))
    assert not np.isin(ends, ds.labelled_rows_).any()
    assert not np.isin(ends, ds.unlabelled_rows_).any()
    assert ds.labelled_rows_.size + ds.unlabelled_rows_.size == len(t) - ends.size


def test_uds_needs_both_parts_and_a_valid_share() -> None:
    t = _zero_filled()
    with pytest.raises(InputError, match="labelled_fraction"):
        UDSDataset(t, 1.0, seed=0)
    full = t.with_rewards(np.asarray(t.rewards), labelled=np.ones(len(t), dtype=bool))
    with pytest.raises(InputError, match="unlabelled"):
        UDSDataset(full, 0.5, seed=0)


def test_bc_trains_without_rewards() -> None:
    t, _ = smooth_dataset(n=200, label_ratio=0.2, seed=1)
    assert np.isnan(t.rewards).any()
    trained = train_policy(t, "bc", steps=20, seed=0)
    assert trained.config["algo"] == "bc"
    actions = trained.algo.predict(np.asarray(t.observations[:5], dtype=np.float32))
    assert actions.shape == (5, 2)
    assert np.all(np.abs(actions) <= 1.0)


@pytest.mark.parametrize("algo", ["crr", "iql", "td3bc"])
def test_reward_algos_refuse_missing_rewards(algo: str) -> None:
    t, _ = smooth_dataset(n=100, label_ratio=0.3, seed=1)
    with pytest.raises(InputError, match=r"rewards: .* missing"):
        train_policy(t, algo, steps=10)
    with pytest.raises(InputError, match=r"rewards: .* missing"):
        train_policy(t, algo, steps=10, labelled_fraction=0.5)


def test_bad_settings_are_refused() -> None:
    t = _zero_filled()
    with pytest.raises(InputError, match="algo"):
        train_policy(t, "sac", steps=10)
    with pytest.raises(InputError, match="eval_every"):
        train_policy(t, "crr", steps=10, eval_every=3)
    with pytest.raises(InputError, match="task"):
        train_policy(t, "crr", steps=10, eval_task="metaworld/nope-v3")
    with pytest.raises(InputError, match="POLICY"):
        load_policy("/nonexistent/run")


def test_saved_policy_reloads_to_the_same_actions(tmp_path: Path) -> None:
    import torch

    t = _zero_filled()
    trained = train_policy(t, "crr", steps=40, seed=3, labelled_fraction=0.5)
    assert trained.config["d3rlpy_config"]["batch_size"] == 256
    assert trained.config["d3rlpy_config"]["max_weight"] == 20.0
    run = save_run(tmp_path / "run", trained, {"dataset": "tiny", "reward_method": "zero"})
    assert {p.name for p in run.iterdir()} == {POLICY_FILE, CONFIG_FILE, CURVE_CSV}
    assert len(read_curve(run / CURVE_CSV)) == 1
    loaded = load_policy(run)
    x = np.asarray(t.observations[:16], dtype=np.float32)
    # CRR acts by sampling among candidate actions (critic-weighted), so seed both calls
    torch.manual_seed(0)
    a = trained.algo.predict(x)
    torch.manual_seed(0)
    b = loaded.predict(x)
    np.testing.assert_array_equal(a, b)


@pytest.mark.sim
def test_evaluation_is_deterministic_for_a_seed() -> None:
    gain = np.random.default_rng(0).normal(size=(39, 4)) * 0.3

    def policy(obs: np.ndarray) -> np.ndarray:
        return np.tanh(obs @ gain)

    task = "metaworld/reach-v3"
    a = evaluate_policy(policy, task, episodes=2, seed=5, max_steps=30)
    b = evaluate_policy(policy, task, episodes=2, seed=5, max_steps=30)
    c = evaluate_policy(policy, task, episodes=2, seed=6, max_steps=30)
    assert a == b
    assert a.returns != c.returns
    assert a.success_rate is not None
    assert len(a.returns) == 2
    dmc = evaluate_policy(lambda obs: np.zeros(1), "dmc/cartpole-swingup", 1, seed=0, max_steps=20)
    assert dmc.success_rate is None
    with pytest.raises(InputError, match="episodes"):
        evaluate_policy(policy, task, episodes=0, seed=0)
