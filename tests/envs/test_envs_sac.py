"""The lean SAC: a tiny run writes stage checkpoints, a curve and a resumable state."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from rewardprop.envs import DMC_BENCHMARK_TASKS, make_dataset, make_env
from rewardprop.envs.behaviour import NumpyActor, default_checkpoint_dir, stage_paths
from rewardprop.envs.sac import SAC, ReplayBuffer, SACConfig, train
from rewardprop.errors import InputError

pytestmark = pytest.mark.sim


def test_update_changes_the_networks() -> None:
    torch.manual_seed(0)
    agent = SAC(3, 2, SACConfig(hidden=16, batch_size=8))
    buf = ReplayBuffer(3, 2, 32)
    rng = np.random.default_rng(0)
    for _ in range(32):
        obs, act, nxt = rng.normal(size=3), rng.uniform(-1, 1, 2), rng.normal(size=3)
        buf.add(obs, act, float(rng.normal()), nxt, False)
    before = [p.detach().clone() for p in agent.actor.parameters()]
    closs, aloss = agent.update(buf.sample(rng, 8))
    assert np.isfinite(closs)
    assert np.isfinite(aloss)
    assert any(not torch.equal(a, b) for a, b in zip(before, agent.actor.parameters(), strict=True))
    a, logp = agent.actor.sample(torch.zeros(4, 3))
    assert a.shape == (4, 2)
    assert torch.all(a.abs() <= 1)
    assert torch.all(torch.isfinite(logp))


def test_tiny_training_run_and_resume(tmp_path: Path) -> None:
    out, state = tmp_path / "ck" / "cartpole-swingup", tmp_path / "state"
    cfg = SACConfig(hidden=32, batch_size=32, start_steps=100)
    logs: list[str] = []
    kwargs = {
        "out_dir": out,
        "state_dir": state,
        "n_stages": 2,
        "eval_every": 150,
        "eval_episodes": 1,
        "stage_eval_episodes": 1,
        "checkpoint_every": 150,
        "config": cfg,
        "log": logs.append,
    }
    res = train("dmc/cartpole-swingup", 300, **kwargs)  # type: ignore[arg-type]
    assert res.env_steps == 300
    assert [p.name for p in stage_paths("cartpole-swingup", tmp_path / "ck")] == [
        "stage1.pt",
        "stage2.pt",
    ]
    assert all(p.stat().st_size < 1_000_000 for p in out.glob("stage*.pt"))
    with (out / "curve.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert [int(r["env_steps"]) for r in rows] == [150, 300]
    meta = json.loads((out / "stages.json").read_text())
    assert [s["env_steps"] for s in meta["stages"]] == [150, 300]
    assert (state / "state.pt").is_file()
    # resuming a finished run does nothing more
    again = train("dmc/cartpole-swingup", 300, **kwargs)  # type: ignore[arg-type]
    assert again.env_steps == 300
    assert any("resumed" in m for m in logs)
    with pytest.raises(InputError, match="resume"):
        train("dmc/cartpole-swingup", 600, **kwargs)  # type: ignore[arg-type]
    # the checkpoints drive the dm_control behaviour
    ck = tmp_path / "ck"
    t = make_dataset("dmc/cartpole-swingup", 2, seed=0, max_steps=10, checkpoint_dir=ck)
    assert t.n_transitions == 20
    assert set(np.unique(t.extras["stage"])) <= {1, 2}


@pytest.mark.parametrize("task", DMC_BENCHMARK_TASKS)
def test_committed_checkpoints_fit_their_task(task: str) -> None:
    slug = task.split("/", 1)[1]
    paths = stage_paths(slug)
    if not paths:
        pytest.skip(f"no checkpoints for {task} in {default_checkpoint_dir()}")
    env = make_env(task, 0)
    for p in paths:
        assert p.stat().st_size < 1_000_000
        actor = NumpyActor.load(p)
        assert (actor.obs_dim, actor.act_dim) == (env.observation_dim, env.action_dim)
        a = actor(env.reset())
        assert a.shape == (env.action_dim,)
        assert np.all(np.abs(a) <= 1.0)
