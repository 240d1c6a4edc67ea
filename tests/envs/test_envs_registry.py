"""Task registry, environment wrappers and factor presets against the real simulators."""

from __future__ import annotations

import numpy as np
import pytest

from rewardprop.envs import list_tasks, make_env, parse_task_id, preset_for
from rewardprop.envs.registry import (
    DMC_BENCHMARK_TASKS,
    DMC_TASKS,
    METAWORLD_BENCHMARK_TASKS,
    METAWORLD_TASKS,
)
from rewardprop.envs.wrappers import DMCEnv, MetaWorldEnv
from rewardprop.errors import InputError
from rewardprop.factors import (
    DMC_ACTION_DIMS,
    DMC_OBSERVATION_FIELDS,
    METAWORLD_ACTION_BLOCKS,
    METAWORLD_STATE_BLOCKS,
    FactorSpec,
    preset_blocks,
)

FIVE_DOMAINS = ("cheetah", "walker", "fish", "humanoid", "cartpole")


def test_ids_are_namespaced_and_unique() -> None:
    ids = list_tasks()
    assert len(ids) == len(set(ids)) == 50 + len(DMC_TASKS)
    assert len(list_tasks("metaworld")) == 50
    assert all(t.startswith("metaworld/") and t.endswith("-v3") for t in list_tasks("metaworld"))
    assert all(t.startswith("dmc/") for t in list_tasks("dmc"))
    for t in (*DMC_BENCHMARK_TASKS, *METAWORLD_BENCHMARK_TASKS):
        assert t in ids
    spec = parse_task_id("dmc/ball_in_cup-catch")
    assert (spec.suite, spec.domain, spec.task, spec.slug) == (
        "dmc",
        "ball_in_cup",
        "catch",
        "ball_in_cup-catch",
    )
    assert parse_task_id("metaworld/drawer-open-v3").name == "drawer-open-v3"


def test_unknown_task_id_fails_clearly() -> None:
    with pytest.raises(InputError, match=r"metaworld/drawer-open-v3") as info:
        parse_task_id("metaworld/drawer-opn-v3")
    assert info.value.field == "task"
    assert "unknown task id" in str(info.value)
    with pytest.raises(InputError, match=r"dmc/cheetah-run"):
        make_env("cheetah-run", 0)  # bare name: the message suggests the namespaced id
    with pytest.raises(InputError, match=r"list_tasks"):
        parse_task_id("gym/zzzzzzzzzz")
    with pytest.raises(InputError):
        list_tasks("atari")  # type: ignore[arg-type]


def test_presets() -> None:
    assert preset_for("metaworld/hammer-v3") == "metaworld"
    for task in DMC_BENCHMARK_TASKS:
        preset = preset_for(task)
        assert preset == f"dmc/{parse_task_id(task).domain}"
        state, _ = preset_blocks(preset)
        assert list(state) == [k for k, _ in DMC_OBSERVATION_FIELDS[parse_task_id(task).domain]]


def test_metaworld_state_blocks_cover_39_columns() -> None:
    covered = sorted(c for lo, hi in METAWORLD_STATE_BLOCKS.values() for c in range(lo, hi))
    assert covered == list(range(39))
    act = sorted(c for lo, hi in METAWORLD_ACTION_BLOCKS.values() for c in range(lo, hi))
    assert act == list(range(4))


@pytest.mark.sim
def test_task_lists_match_installed_packages() -> None:
    import metaworld
    from dm_control import suite
    from metaworld.policies import ENV_POLICY_MAP

    assert list(METAWORLD_TASKS) == list(metaworld.env_dict.ALL_V3_ENVIRONMENTS)
    assert set(METAWORLD_TASKS) == set(ENV_POLICY_MAP)
    assert set(METAWORLD_TASKS) == set(metaworld.MT1.ENV_NAMES)
    assert tuple(DMC_TASKS) == tuple(suite.ALL_TASKS)


@pytest.mark.sim
def test_metaworld_env_interface_and_layout() -> None:
    env = make_env("metaworld/drawer-open-v3", seed=3, max_steps=7)
    assert isinstance(env, MetaWorldEnv)
    assert (env.observation_dim, env.action_dim, env.max_episode_steps) == (39, 4, 7)
    assert env.observation_fields is None
    np.testing.assert_array_equal(env.action_low, -np.ones(4))
    np.testing.assert_array_equal(env.action_high, np.ones(4))
    assert make_env("metaworld/drawer-open-v3", seed=3).max_episode_steps == 500
    obs = env.reset()
    assert obs.dtype == np.float64
    assert obs.shape == (39,)
    raw = env.raw
    # the factor preset's layout, checked against the simulator's own state
    np.testing.assert_allclose(obs[0:3], raw.get_endeff_pos(), atol=1e-6)
    np.testing.assert_allclose(obs[7:11], raw._get_quat_objects()[:4], atol=1e-6)
    np.testing.assert_allclose(obs[4:7], raw._get_pos_objects()[:3], atol=1e-6)
    np.testing.assert_allclose(obs[36:39], raw._target_pos, atol=1e-6)
    np.testing.assert_array_equal(obs[18:36], obs[0:18])  # previous frame at reset
    prev = obs
    truncs = []
    for _ in range(7):
        nxt, reward, terminated, truncated, info = env.step(np.array([0.0, 1.0, 0.0, -1.0]))
        assert nxt.dtype == np.float64
        assert isinstance(reward, float)
        assert terminated is False
        assert isinstance(info["success"], bool)
        np.testing.assert_allclose(nxt[18:36], prev[0:18], atol=1e-6)
        np.testing.assert_allclose(nxt[0:3], raw.get_endeff_pos(), atol=1e-6)
        prev = nxt
        truncs.append(truncated)
    assert truncs == [False] * 6 + [True]
    with pytest.raises(InputError, match="action"):
        env.step(np.zeros(3))


@pytest.mark.sim
def test_metaworld_goal_varies_across_episodes() -> None:
    env = make_env("metaworld/reach-v3", seed=0, max_steps=2)
    goals = set()
    for _ in range(6):
        obs = env.reset()
        goals.add(tuple(np.round(obs[36:39], 6)))
    assert env.n_goals == 50
    assert len(goals) >= 4


@pytest.mark.sim
@pytest.mark.parametrize("domain", FIVE_DOMAINS)
def test_dmc_fields_match_native_spec(domain: str) -> None:
    task = next(t for t in DMC_BENCHMARK_TASKS if parse_task_id(t).domain == domain)
    env = make_env(task, seed=0, max_steps=3)
    assert isinstance(env, DMCEnv)
    spec = env.raw.observation_spec()
    native = tuple((k, int(np.prod(v.shape))) for k, v in spec.items())
    assert env.observation_fields == native == DMC_OBSERVATION_FIELDS[domain]
    assert env.action_dim == DMC_ACTION_DIMS[domain]
    assert env.observation_dim == sum(w for _, w in native)
    assert make_env(task, seed=0).max_episode_steps == 1000
    obs = env.reset()
    assert obs.dtype == np.float64
    assert obs.shape == (env.observation_dim,)
    # flattened in native key order, not sorted
    ts = env.raw.step(np.zeros(env.action_dim))
    flat = np.concatenate([np.asarray(ts.observation[k], float).ravel() for k, _ in native])
    assert list(ts.observation) == [k for k, _ in native]
    np.testing.assert_array_equal(env._flatten(ts.observation), flat)
    # a factor spec built from the preset fits the observation width
    fs = FactorSpec.preset(preset_for(task), env.observation_dim, env.action_dim)
    fs.validate(env.observation_dim, env.action_dim, has_next=True)
    env.reset()
    flags = [env.step(np.zeros(env.action_dim))[2:4] for _ in range(3)]
    assert flags == [(False, False), (False, False), (False, True)]


@pytest.mark.sim
def test_seeding_reproduces_envs() -> None:
    a = make_env("dmc/cartpole-swingup", seed=5)
    b = make_env("dmc/cartpole-swingup", seed=5)
    c = make_env("dmc/cartpole-swingup", seed=6)
    oa, ob, oc = a.reset(), b.reset(), c.reset()
    np.testing.assert_array_equal(oa, ob)
    assert not np.array_equal(oa, oc)
    m1 = make_env("metaworld/reach-v3", seed=1)
    m2 = make_env("metaworld/reach-v3", seed=1)
    np.testing.assert_array_equal(m1.reset(), m2.reset())
