"""Dataset generation against the real simulators, at tiny sizes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from rewardprop.data.transitions import Transitions
from rewardprop.envs import behaviour_mixture, make_dataset, write_card
from rewardprop.envs.behaviour import METAWORLD_NOISE, NoiseComponent, NumpyActor
from rewardprop.envs.registry import make_env
from rewardprop.envs.sac import Actor, save_actor
from rewardprop.errors import InputError
from rewardprop.factors import DMC_OBSERVATION_FIELDS, FactorSpec

pytestmark = pytest.mark.sim

MW = "metaworld/reach-v3"
EXPERT = (NoiseComponent("expert", 1.0, 0.05, 0.05),)
RANDOM = (NoiseComponent("random", 1.0, 1.0, 1.0, 1.0, 1.0),)


def _arrays(t: Transitions) -> dict[str, np.ndarray]:
    out = {
        "observations": t.observations,
        "actions": t.actions,
        "rewards": t.rewards,
        "terminals": t.terminals,
        "timeouts": t.timeouts,
    }
    assert t.next_observations is not None
    out["next_observations"] = t.next_observations
    out.update({f"extras/{k}": v for k, v in t.extras.items()})
    return out


def _check_layout(t: Transitions, n_episodes: int, length: int, obs_dim: int, act_dim: int) -> None:
    z = n_episodes * length
    assert t.n_transitions == z
    assert t.observations.shape == (z, obs_dim)
    assert t.observations.dtype == np.float32
    assert t.actions.shape == (z, act_dim)
    assert t.actions.dtype == np.float32
    assert t.next_observations is not None
    assert t.next_observations.shape == (z, obs_dim)
    assert t.next_observations.dtype == np.float32
    assert t.rewards.shape == (z,)
    assert np.all(np.isfinite(t.rewards))
    assert t.n_labelled == z  # every reward kept
    assert t.terminals.dtype == np.bool_
    assert t.timeouts.dtype == np.bool_
    assert t.timeouts[-1] or t.terminals[-1]  # the last transition closes an episode
    ends = np.flatnonzero(t.terminals | t.timeouts)
    np.testing.assert_array_equal(ends, np.arange(length - 1, z, length))
    ids = t.episode_ids()
    assert ids[-1] == n_episodes - 1
    same = ids[1:] == ids[:-1]
    np.testing.assert_array_equal(t.next_observations[:-1][same], t.observations[1:][same])
    assert np.all(np.abs(t.actions) <= 1.0)
    for k, v in t.extras.items():
        assert v.shape[0] == z, k
    assert t.extras["noise_std"].dtype == np.float32
    assert t.extras["random_action"].dtype == np.bool_


def test_metaworld_dataset_layout_rewards_and_success() -> None:
    done: list[int] = []
    t = make_dataset(MW, 2, seed=0, max_steps=80, noise=EXPERT, progress=done.append)
    assert done == [1, 2]
    _check_layout(t, 2, 80, 39, 4)
    assert np.all(t.timeouts == (np.arange(160) % 80 == 79))
    assert not t.terminals.any()
    assert t.rewards.std() > 0.1
    assert len(np.unique(t.rewards)) > 50
    success = t.extras["success"]
    assert success.dtype == np.bool_
    ids = t.episode_ids()
    assert all(success[ids == e].any() for e in range(2))  # the near-noiseless expert succeeds
    assert not t.extras["random_action"].any()
    np.testing.assert_allclose(t.extras["noise_std"], 0.05)
    assert t.observation_fields is None
    assert t.metadata["task"] == MW
    FactorSpec.preset("metaworld", t.obs_dim, t.act_dim).validate(t.obs_dim, t.act_dim, True)

    failed = make_dataset(MW, 1, seed=0, max_steps=80, noise=RANDOM)
    assert not failed.extras["success"].any()
    assert failed.extras["random_action"].all()
    assert failed.rewards.sum() < t.rewards[:80].sum()


def test_default_mixture_gives_successes_and_failures() -> None:
    t = make_dataset("metaworld/drawer-open-v3", 8, seed=0, max_steps=150)
    ids = t.episode_ids()
    per_episode = np.asarray([t.extras["success"][ids == e].any() for e in range(8)])
    assert per_episode.any()
    assert not per_episode.all()
    stds = np.unique(t.extras["noise_std"])
    assert len(stds) == 8
    assert stds.min() >= 0.05
    assert stds.max() <= 1.5


def test_same_seed_same_arrays_different_seed_different() -> None:
    a = _arrays(make_dataset(MW, 2, seed=11, max_steps=30))
    b = _arrays(make_dataset(MW, 2, seed=11, max_steps=30))
    c = _arrays(make_dataset(MW, 2, seed=12, max_steps=30))
    assert a.keys() == b.keys() == c.keys()
    for k in a:
        assert a[k].dtype == b[k].dtype
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert not np.array_equal(a["observations"], c["observations"])
    assert not np.array_equal(a["actions"], c["actions"])


def test_bad_arguments() -> None:
    with pytest.raises(InputError, match="episodes"):
        make_dataset(MW, 0, seed=0)
    with pytest.raises(InputError, match="task"):
        make_dataset("metaworld/no-such-task-v3", 1, seed=0)
    with pytest.raises(InputError, match="mixture"):
        make_dataset(MW, 1, seed=0, max_steps=2, noise=(NoiseComponent("x", 1.0, 0.5, 0.1),))


def test_dmc_without_checkpoints_names_the_training_command(tmp_path: Path) -> None:
    with pytest.raises(InputError, match=r"bench/train_sac\.py cheetah-run"):
        make_dataset("dmc/cheetah-run", 1, seed=0, max_steps=5, checkpoint_dir=tmp_path)


def _fake_checkpoints(folder: Path, task: str, n_stages: int) -> None:
    env = make_env(task, 0)
    slug = task.split("/", 1)[1]
    for k in range(1, n_stages + 1):
        actor = Actor(env.observation_dim, env.action_dim, (16, 16))
        save_actor(
            folder / slug / f"stage{k}.pt",
            actor,
            env.action_low,
            env.action_high,
            task=task,
            stage=k,
            env_steps=100 * k,
            eval_return=float(k),
        )


def test_dmc_dataset_from_stage_checkpoints(tmp_path: Path) -> None:
    task = "dmc/walker-walk"
    _fake_checkpoints(tmp_path, task, 2)
    t = make_dataset(task, 3, seed=1, max_steps=20, checkpoint_dir=tmp_path)
    _check_layout(t, 3, 20, 24, 6)
    assert t.observation_fields == DMC_OBSERVATION_FIELDS["walker"]
    assert "success" not in t.extras
    assert set(np.unique(t.extras["stage"])) <= {1, 2}
    assert t.rewards.std() > 0
    again = make_dataset(task, 3, seed=1, max_steps=20, checkpoint_dir=tmp_path)
    for k, v in _arrays(t).items():
        np.testing.assert_array_equal(v, _arrays(again)[k], err_msg=k)
    spec = FactorSpec.from_fields(t.observation_fields, t.act_dim)
    assert [f.name for f in spec.factors][:3] == ["orientations", "height", "velocity"]


def test_numpy_actor_matches_torch(tmp_path: Path) -> None:
    import torch

    env = make_env("dmc/cartpole-swingup", 0)
    actor = Actor(env.observation_dim, env.action_dim, (32, 32))
    path = save_actor(tmp_path / "a.pt", actor, env.action_low, env.action_high, stage=1)
    assert path.stat().st_size < 1_000_000
    loaded = NumpyActor.load(path)
    obs = np.random.default_rng(0).normal(size=(5, env.observation_dim))
    with torch.no_grad():
        mean, _ = actor(torch.as_tensor(obs, dtype=torch.float32))
    for i in range(5):
        np.testing.assert_allclose(loaded(obs[i]), np.tanh(mean[i].numpy()), atol=1e-5)
    assert loaded.meta["stage"] == 1


def test_write_card(tmp_path: Path) -> None:
    t = make_dataset(MW, 2, seed=3, max_steps=40)
    path = write_card(tmp_path / "reach.npz", t, MW, 3, behaviour_mixture(MW), 1.25)
    assert path == tmp_path / "reach.card.json"
    card = json.loads(path.read_text())
    assert card["task"] == MW
    assert card["seed"] == 3
    assert card["episodes"] == 2
    assert card["transitions"] == 80
    assert 0.0 <= card["success_rate"] <= 1.0
    assert card["return_min"] <= card["return_mean"] <= card["return_max"]
    assert card["generation_seconds"] == 1.25
    assert card["generator_version"]
    assert [c["name"] for c in card["policy_mixture"]["components"]] == [
        c.name for c in METAWORLD_NOISE
    ]
    assert sum(c["episodes"] for c in card["by_component"]) == 2
    assert card["factor_preset"] == "metaworld"


def test_quadruped_steps_on_numpy_2_4(tmp_path: Path) -> None:
    """dm_control's quadruped calls np.in1d (removed in numpy 2.4): the env factory supplies
    it, so a quadruped dataset can be made."""
    task = "dmc/quadruped-run"
    _fake_checkpoints(tmp_path, task, 1)
    data = make_dataset(task, 1, seed=0, max_steps=5, checkpoint_dir=tmp_path)
    assert len(data) == 5 and data.observations.shape[1] == 78
    assert np.all(np.isfinite(data.rewards))
