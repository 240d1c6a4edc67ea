"""bench/policy.py end to end on a tiny budget: rows, report and curves, then a resumed rerun."""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

import rewardprop

BENCH = Path(__file__).resolve().parents[1] / "bench"
sys.path.insert(0, str(BENCH))

import policy  # noqa: E402  (bench/ is not a package)
from common import DATA, STUDY_TRANSITIONS  # noqa: E402

TASK = "metaworld/drawer-open-v3"
METHODS = ("oracle", "train", rewardprop.DEFAULT_METHOD, "zero", "bc")


def test_defaults_run_the_committed_study() -> None:
    args = policy.parser().parse_args([])
    assert args.results == BENCH / "results"
    assert args.data == DATA == BENCH / "data"
    assert args.transitions == STUDY_TRANSITIONS
    assert (args.steps, args.eval_every, args.eval_episodes) == (
        policy.STEPS,
        policy.EVAL_EVERY,
        policy.EVAL_EPISODES,
    )
    assert (args.tasks, args.methods, args.seeds) == (
        list(policy.TASKS),
        list(policy.METHODS),
        [0, 1, 2],
    )
    job = policy.Job(TASK, "train", 0, 2000, 1000, 5)
    assert job.run_dir == BENCH / "data" / "policy_runs" / "metaworld_drawer-open-v3" / (
        "replay_train_seed0_steps2000"
    )
    assert policy.METHODS[0] == "oracle" and rewardprop.DEFAULT_METHOD in policy.METHODS
    assert len(policy.TASKS) >= 4 and policy.STEPS >= 20_000
    assert {t.split("/")[0] for t in policy.TASKS} == {"metaworld", "dmc"}
    assert all(0.10 <= r <= 0.15 for r in policy.TASKS.values())


def _run(*extra: str, results: Path, data: Path) -> str:
    cmd = [
        sys.executable,
        str(BENCH / "policy.py"),
        "--tasks", TASK,
        "--methods", *METHODS,
        "--seeds", "0",
        "--steps", "50",
        "--eval-every", "50",
        "--eval-episodes", "1",
        "--workers", "1",
        "--transitions", "1000",  # two Meta-World episodes
        "--results", str(results),
        "--data", str(data),
        *extra,
    ]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300, check=False)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
    return proc.stdout


@pytest.mark.sim
@pytest.mark.slow
def test_policy_study_end_to_end(tmp_path: Path) -> None:
    pytest.importorskip("d3rlpy")
    pytest.importorskip("metaworld")
    import torch

    results, data = tmp_path / "results", tmp_path / "data"
    out = _run(results=results, data=data)
    assert "0 of 5 runs already in" in out

    with (results / "policy.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["reward_method"] for r in rows] == list(METHODS)
    assert [r["algo"] for r in rows] == ["crr", "crr", "crr", "crr", "bc"]
    assert {(r["task"], r["seed"], r["steps"]) for r in rows} == {(TASK, "0", "50")}
    for r in rows:
        assert math.isfinite(float(r["return_mean"]))
        assert 0.0 <= float(r["success_rate"]) <= 1.0
        run_dir = (
            data
            / "policy_runs"
            / "metaworld_drawer-open-v3"
            / f"replay_{r['reward_method']}_seed0_steps50"
        )
        assert (run_dir / "config.json").exists() and (run_dir / "curve.csv").exists()
        config = json.loads((run_dir / "config.json").read_text())
        assert config["hidden_units"] == list(policy.HIDDEN_UNITS)
        assert config["reward_scale"] == (None if r["algo"] == "bc" else 0.1)
        assert "behaviour='replay'" in config["dataset"]
        # --device auto: CUDA when torch sees a GPU
        assert config["device"] == ("cuda:0" if torch.cuda.is_available() else "cpu")

    md = (results / "policy.md").read_text()
    assert "## Return" in md and "## Success rate (Meta-World)" in md and "## Verdict" in md
    assert "## Can the study rank rewards?" in md and "`make-dataset --behaviour replay`" in md
    assert f"| {TASK} | " in md and "zero (UDS)" in md and "(1,000 transitions of" in md
    assert "--transitions 1000" in md
    assert (results / f"policy_curves_{TASK.replace('/', '_')}.png").stat().st_size > 0

    # a rerun finds every row done and leaves the CSV as it was; --markdown-only rewrites the
    # same report
    before = (results / "policy.csv").read_bytes()
    assert "5 of 5 runs already in" in _run(results=results, data=data)
    assert (results / "policy.csv").read_bytes() == before
    (results / "policy.md").unlink()
    _run("--markdown-only", results=results, data=data)
    assert (results / "policy.md").read_text() == md
