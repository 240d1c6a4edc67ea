"""Behaviour mixtures by name (``make-dataset --behaviour``): the default and ``replay``."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from rewardprop.cli import app
from rewardprop.envs import behaviour_mixture, make_dataset, write_card
from rewardprop.envs.behaviour import (
    BEHAVIOURS,
    DEFAULT_BEHAVIOUR,
    METAWORLD_NOISE,
    METAWORLD_REPLAY_NOISE,
    behaviour_kind,
    classify_noise,
    make_behaviour,
    replay_stage_weights,
)
from rewardprop.envs.registry import make_env, parse_task_id
from rewardprop.errors import InputError

MW = "metaworld/reach-v3"


def test_names_and_the_default() -> None:
    assert DEFAULT_BEHAVIOUR == "mixture" and list(BEHAVIOURS) == ["mixture", "replay"]
    assert behaviour_kind("mixture").metaworld_noise == METAWORLD_NOISE
    with pytest.raises(InputError) as err:
        behaviour_kind("expert")
    assert err.value.field == "behaviour" and "replay" in err.value.fix


def test_replay_is_mostly_poor_episodes() -> None:
    np.testing.assert_allclose(replay_stage_weights(4), [0.4, 0.3, 0.2, 0.1])
    assert replay_stage_weights(1).tolist() == [1.0]
    for suite in ("metaworld", "dmc"):
        comps = behaviour_kind("replay").noise(suite)
        weights = {c.name: c.weight for c in comps}
        # the last component is the good one, and it is the rarest
        assert comps[-1].weight == min(weights.values()) <= 0.15
        assert abs(sum(weights.values()) - 1.0) < 1e-12


@pytest.mark.sim
def test_replay_dataset_and_card(tmp_path: Path) -> None:
    t = make_dataset(MW, 6, seed=4, max_steps=20, behaviour="replay")
    assert t.metadata["behaviour"] == "replay" and t.metadata["task"] == MW
    stds = np.asarray(t.extras["noise_std"])[t.episode_starts()]
    assert all(classify_noise(float(s), METAWORLD_REPLAY_NOISE) >= 0 for s in stds)
    mixture = behaviour_mixture(MW, behaviour="replay")
    assert mixture["name"] == "replay"
    assert [c["name"] for c in mixture["components"]] == [c.name for c in METAWORLD_REPLAY_NOISE]
    card = json.loads(write_card(tmp_path / "r.npz", t, MW, 4, mixture, 1.0, "replay").read_text())
    assert card["behaviour"] == "replay" and card["policy_mixture"]["name"] == "replay"
    assert [c["name"] for c in card["by_component"]] == ["near_random", "medium", "good"]
    assert sum(c["episodes"] for c in card["by_component"]) == 6
    with pytest.raises(InputError) as err:
        make_dataset(MW, 1, seed=0, max_steps=5, behaviour="nope")
    assert err.value.field == "behaviour"


@pytest.mark.sim
def test_dmc_replay_draws_early_stages_more_often() -> None:
    task = "dmc/cartpole-swingup"
    env = make_env(task, 0, 5)
    try:
        spec = parse_task_id(task)
        uniform = make_behaviour(spec, env)
        replay = make_behaviour(spec, env, behaviour="replay")
    finally:
        env.close()
    n = len(replay.describe()["stages"])
    np.testing.assert_allclose(uniform._stage_p, np.full(n, 1 / n))
    np.testing.assert_allclose(replay._stage_p, replay_stage_weights(n))
    described = behaviour_mixture(task, behaviour="replay")
    assert [s["weight"] for s in described["stages"]] == pytest.approx(replay_stage_weights(n))


@pytest.mark.sim
def test_make_dataset_command_takes_a_behaviour(tmp_path: Path) -> None:
    runner = CliRunner()
    args = ["make-dataset", MW, str(tmp_path / "r.npz"), "--episodes", "2", "--max-steps", "10"]
    result = runner.invoke(app, [*args, "--behaviour", "replay"])
    assert result.exit_code == 0, result.output
    card = json.loads((tmp_path / "r.card.json").read_text())
    assert card["behaviour"] == "replay"
    result = runner.invoke(app, [*args[:2], str(tmp_path / "d.npz"), *args[3:]])
    assert result.exit_code == 0, result.output
    assert json.loads((tmp_path / "d.card.json").read_text())["behaviour"] == "mixture"
    result = runner.invoke(app, [*args[:2], str(tmp_path / "x.npz"), *args[3:], "--behaviour", "x"])
    assert result.exit_code == 2 and "behaviour" in result.output
    assert not (tmp_path / "x.npz").exists()
