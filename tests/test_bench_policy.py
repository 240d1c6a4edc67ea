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
#: the default of ``infer`` (the stack, K + 1 fits of three members) runs the same code path as
#: ``train`` (``policy_rewards``) and would triple this test's time: it is left to the study
METHODS = ("oracle", "train", "zero", "bc")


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
    assert "0 of 4 runs already in" in out

    with (results / "policy.csv").open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["reward_method"] for r in rows] == list(METHODS)
    assert [r["algo"] for r in rows] == ["crr", "crr", "crr", "bc"]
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
    assert "4 of 4 runs already in" in _run(results=results, data=data)
    assert (results / "policy.csv").read_bytes() == before
    (results / "policy.md").unlink()
    _run("--markdown-only", results=results, data=data)
    assert (results / "policy.md").read_text() == md


def test_verdict_and_oracle_check_from_rows() -> None:
    """The verdict's standings and shares are computed from the rows: a contender level with
    a baseline within the seed std, ahead or behind beyond it; the oracle check counts the
    tasks where the oracle beats both BC and UDS."""
    from policy_report import oracle_check, verdict

    tasks = ["metaworld/drawer-open-v3", "dmc/cartpole-swingup"]
    by: dict[tuple[str, str], list[float]] = {}
    for task, base in zip(tasks, (1000.0, 100.0), strict=True):
        by[(task, "oracle")] = [base * 2] * 3
        by[(task, "bc")] = [base * 1.0] * 3
        by[(task, "zero")] = [base * 1.2] * 3
        by[(task, "tgr")] = [base * 1.5] * 3
        by[(task, "phi_gcn")] = [base * 1.8, base * 2.0, base * 2.2]  # std base * 0.16
        by[(task, "train")] = [base * 1.9] * 3  # 95 % of the oracle, level with phi_gcn
        by[(task, rewardprop.DEFAULT_METHOD)] = [base * 1.4] * 3  # behind tgr
    by[(tasks[1], "bc")] = [300.0] * 3  # the oracle (200) loses to BC on cartpole
    text = "\n".join(oracle_check(by, tasks))
    assert "beats both BC and UDS in mean return on 1 of 2 tasks" in text
    assert "| dmc/cartpole-swingup | 200.0 | 300.0 (behind) | 120.0 (ahead) |" in text
    out = "\n".join(verdict(by, tasks))
    assert "train's rewards matches or beats every non-oracle baseline (zero/UDS, TGR, " in out
    assert "on 1 of 2 tasks and reaches 95 % of the oracle's return on average" in out
    assert "(only 2 tasks compared so far)" in out and "is not met" in out
    row = "| metaworld/drawer-open-v3 | train | ahead (+700.0) | ahead (+400.0) | level (-100.0)"
    assert row in out
    assert f"{rewardprop.DEFAULT_METHOD} (default)'s rewards matches or beats" in out
