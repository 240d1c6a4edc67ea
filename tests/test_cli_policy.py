"""`train-policy` and `evaluate` through the CLI on a real Meta-World task, tiny budgets."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from helpers import smooth_dataset
from rewardprop.cli import app
from rewardprop.data.io import write_dataset

pytest.importorskip("d3rlpy")

runner = CliRunner()
TASK = "metaworld/reach-v3"


def run(*args: object) -> tuple[int, str]:
    result = runner.invoke(app, [str(a) for a in args])
    return result.exit_code, result.output


def run_json(*args: object) -> dict[str, object]:
    result = runner.invoke(app, [*(str(a) for a in args), "--json"])
    assert result.exit_code == 0, result.output
    parsed: dict[str, object] = json.loads(result.stdout)  # the progress bar is on stderr
    return parsed


@pytest.mark.sim
def test_train_policy_then_evaluate(tmp_path: Path) -> None:
    from rewardprop.envs import make_dataset

    data = tmp_path / "reach.npz"
    write_dataset(make_dataset(TASK, 3, seed=0, max_steps=100), data)
    out = tmp_path / "run"
    code, text = run(
        "train-policy", data, out, "--steps", 200, "--eval", TASK, "--eval-every", 100,
        "--eval-episodes", 1, "--eval-max-steps", 50, "--reward-method", "oracle",
    )  # fmt: skip
    assert code == 0, text
    assert "step 200" in text
    config = json.loads((out / "config.json").read_text())
    assert config["algo"] == "crr"
    assert config["reward_method"] == "oracle"
    assert config["d3rlpy_config"]["batch_size"] == 256
    lines = (out / "curve.csv").read_text().splitlines()
    assert lines[0] == "step,return_mean,return_std,success_rate,wall_seconds"
    assert [line.split(",")[0] for line in lines[1:]] == ["100", "200"]
    assert (out / "curve.png").stat().st_size > 0
    # one full-length episode (500 steps) with the saved policy
    result = run_json("evaluate", out, TASK, "--episodes", 1, "--seed", 2)
    assert result["episodes"] == 1
    assert result["success_rate"] in (0.0, 1.0)
    assert run_json("evaluate", out / "policy.d3", TASK, "--episodes", 1, "--seed", 2) == result
    code, text = run("evaluate", out, TASK, "--episodes", 1, "--max-steps", 20)
    assert code == 0, text
    assert "success rate" in text


def test_train_policy_errors(tmp_path: Path) -> None:
    t, _ = smooth_dataset(n=120, label_ratio=0.3, seed=0)
    data = tmp_path / "masked.npz"
    write_dataset(t, data)
    code, text = run("train-policy", data, tmp_path / "a", "--steps", 10)
    assert code == 2
    assert "rewards" in text and "missing" in text
    assert not (tmp_path / "a").exists()
    code, text = run("train-policy", data, tmp_path / "b", "--algo", "sac")
    assert code == 2
    assert "algo" in text
    code, text = run("train-policy", tmp_path / "nope.npz", tmp_path / "c")
    assert code == 2
    code, text = run("evaluate", tmp_path / "nope", TASK)
    assert code == 2
    assert "POLICY" in text
    # bc needs no rewards
    code, text = run("train-policy", data, tmp_path / "bc", "--algo", "bc", "--steps", 10)
    assert code == 0, text
    assert (tmp_path / "bc" / "policy.d3").exists()
