"""Policies: UDS batch shares, BC without rewards, refusals, save and reload, the eval loop."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from helpers import smooth_dataset
from rewardprop.data.transitions import Transitions
from rewardprop.errors import InputError

pytest.importorskip("d3rlpy")

from rewardprop.rl.evaluation import evaluate_policy
from rewardprop.rl.sampling import (
    ArrayBatches,
    UDSDataset,
    n_labelled_per_batch,
    sampleable_rows,
    uds_batch_rows,
)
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


def test_crr_config_is_the_reproductions_with_scalers() -> None:
    from d3rlpy.preprocessing import MultiplyRewardScaler, StandardObservationScaler

    from rewardprop.rl.training import CRR_SETTINGS, algo_config, reward_scale_for

    crr = algo_config("crr", reward_scale_for("metaworld/drawer-open-v3"), (64, 32), 128)
    assert (crr.weight_type, crr.advantage_type, crr.target_update_type) == (
        "binary",
        "mean",
        "soft",
    )
    assert {k: getattr(crr, k) for k in CRR_SETTINGS} == CRR_SETTINGS
    assert crr.batch_size == 128 and crr.actor_encoder_factory.hidden_units == [64, 32]
    assert isinstance(crr.observation_scaler, StandardObservationScaler)
    assert isinstance(crr.reward_scaler, MultiplyRewardScaler)
    assert crr.reward_scaler.multiplier == 0.1
    assert reward_scale_for("dmc/cartpole-swingup") == 1.0 and reward_scale_for(None) == 1.0
    bc = algo_config("bc")
    assert bc.reward_scaler is None and isinstance(bc.observation_scaler, StandardObservationScaler)
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(InputError) as err:
            algo_config("crr", bad)
        assert err.value.field == "reward_scale"
    with pytest.raises(InputError) as err:
        algo_config("crr", hidden_units=())
    assert err.value.field == "hidden_units"


def test_reward_scale_comes_from_the_task_and_is_recorded() -> None:
    from dataclasses import replace

    t, _ = smooth_dataset(n=300, label_ratio=1.0, seed=1)
    mw = replace(t, metadata={"task": "metaworld/reach-v3"})
    cfg = train_policy(mw, "crr", steps=4, seed=0, hidden_units=(16, 16)).config
    assert (cfg["reward_scale"], cfg["hidden_units"]) == (0.1, [16, 16])
    assert "metaworld/reach-v3" in cfg["reward_scale_source"]
    assert cfg["d3rlpy_config"]["reward_scaler"]["params"]["multiplier"] == 0.1
    # the fitted observation scaler (the dataset's mean and std) is part of the saved config
    scaler = cfg["d3rlpy_config"]["observation_scaler"]
    assert scaler["type"] == "standard" and len(scaler["params"]["mean"]) == t.obs_dim
    given = train_policy(mw, "crr", steps=4, seed=0, reward_scale=0.5, hidden_units=(16,))
    assert given.config["reward_scale"] == 0.5 and given.config["reward_scale_source"] == "given"
    assert train_policy(t, "bc", steps=4, seed=0).config["reward_scale"] is None


@pytest.mark.sim
@pytest.mark.slow
def test_crr_on_true_rewards_beats_a_random_policy() -> None:
    """CRR as configured here learns: on 40 replay-like drawer-open episodes (the policy
    study's data), CRR on the true rewards evaluated after 2,000, 4,000 and 6,000 steps
    reaches more than twice a uniform random policy's return on the same seeded episodes at
    its best evaluation. A CRR that does not learn stays near 400 at every evaluation (d3rlpy's
    defaults without the scalers: 400-405 at 3k-12k steps, issue 14; 2,000 steps on 20
    episodes of the default mixture: 415 against the random policy's 638), while the budget
    curves of bench/policy_budget.py reached 1,906 / 957 / 2,794 at 2.5k / 5k / 7.5k steps."""
    pytest.importorskip("metaworld")
    # in a fresh interpreter: in the full suite, state left by earlier tests (thread counts,
    # global generators) changed CRR's numerics enough that it did not learn (410 against
    # the random policy's 500-840 in one clean-clone CI run; it learns when run alone)
    code = """
import json, numpy as np
from rewardprop.envs import make_dataset
from rewardprop.rl.evaluation import evaluate_policy
from rewardprop.rl.training import train_policy
task = "metaworld/drawer-open-v3"
data = make_dataset(task, 40, seed=0, behaviour="replay")
trained = train_policy(data, "crr", steps=6000, seed=0, eval_task=task, eval_every=2000,
                       eval_episodes=3, hidden_units=(64, 64))
rng = np.random.default_rng(0)
uniform = evaluate_policy(lambda obs: rng.uniform(-1, 1, 4), task, 3, seed=0)
print(json.dumps({"scale": trained.config["reward_scale"],
                  "curve": [p.return_mean for p in trained.curve],
                  "uniform": uniform.return_mean}))
"""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    env.pop("MUJOCO_GL", None)
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=False
    )
    assert done.returncode == 0, done.stderr[-2000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["scale"] == 0.1  # from the dataset's task
    assert max(out["curve"]) > 2 * out["uniform"], out


def test_array_batches_match_d3rlpys_own_transitions() -> None:
    """The vectorised batches hold what d3rlpy's transition picker gives for the same rows,
    with an episode that ends in a terminal (zero next observation) and ones that time out."""
    from dataclasses import replace

    t, _ = smooth_dataset(n=300, label_ratio=1.0, seed=3)
    terminals = np.asarray(t.terminals).copy()
    timeouts = np.asarray(t.timeouts).copy()
    terminals[99], timeouts[99] = True, False
    t = replace(t, terminals=terminals, timeouts=timeouts)
    ds = ArrayBatches(t, seed=0)
    episode_of, step_of = sampleable_rows(t)
    assert ds.rows_.tolist() == np.flatnonzero(episode_of >= 0).tolist()
    assert 99 in ds.rows_  # a terminal step is drawn, a timed-out last step is not
    batch = ds.sample_transition_batch(64)
    rows = ArrayBatches(t, seed=0).batch_rows(64)  # the same seed draws the same rows
    for i, r in enumerate(rows):
        tr = ds._transition_picker(ds.episodes[episode_of[r]], int(step_of[r]))
        np.testing.assert_array_equal(batch.observations[i], tr.observation)
        np.testing.assert_array_equal(batch.actions[i], tr.action)
        np.testing.assert_array_equal(batch.rewards[i], tr.reward)
        np.testing.assert_array_equal(batch.next_observations[i], tr.next_observation)
        np.testing.assert_array_equal(batch.next_actions[i], tr.next_action)
        assert batch.terminals[i, 0] == tr.terminal and batch.intervals[i, 0] == tr.interval
    # the terminal row as a batch of its own: zeros follow it, as in d3rlpy
    ds.batch_rows = lambda n: np.full(n, 99)  # type: ignore[method-assign]
    only = ds.sample_transition_batch(2)
    tr = ds._transition_picker(ds.episodes[episode_of[99]], int(step_of[99]))
    assert tr.terminal == 1.0 and not np.any(tr.next_observation)
    assert only.terminals[0, 0] == 1.0 and not np.any(only.next_observations)
    np.testing.assert_array_equal(only.observations[0], tr.observation)
