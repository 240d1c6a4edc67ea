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
    # no --tasks: the oracle check picks them
    assert (args.tasks, args.methods, args.seeds) == (None, list(policy.METHODS), [0, 1, 2, 3, 4])
    job = policy.Job(TASK, "train", 0, 2000, 1000, 5)
    assert job.run_dir == BENCH / "data" / "policy_runs" / "metaworld_drawer-open-v3" / (
        "replay_train_seed0_steps2000_eval1000x5"
    )
    assert policy.METHODS[0] == "oracle" and rewardprop.DEFAULT_METHOD in policy.METHODS
    assert "pessimistic" in policy.METHODS and policy.PESSIMISM_BETA == 1.0
    assert policy.STUDY_TASKS >= 8 and len(policy.CANDIDATES) >= policy.STUDY_TASKS
    assert len(policy.SEEDS) >= 5 and policy.STEPS >= 20_000
    assert policy.EVAL_EPISODES >= 10 and policy.STEPS // policy.EVAL_EVERY == 10
    assert policy.SCORE_LAST == 3
    assert {t.split("/")[0] for t in policy.CANDIDATES} == {"metaworld", "dmc"}
    assert all(0.10 <= r <= 0.15 for r in policy.CANDIDATES.values())


def _run(*extra: str, results: Path, data: Path) -> str:
    cmd = [
        sys.executable,
        str(BENCH / "policy.py"),
        "--tasks", TASK,
        "--methods", *METHODS,
        "--seeds", "0",
        "--steps", "50",
        "--eval-every", "25",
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
            / f"replay_{r['reward_method']}_seed0_steps50_eval25x1"
        )
        assert (run_dir / "config.json").exists() and (run_dir / "curve.csv").exists()
        # the score: the mean of the last SCORE_LAST evaluations (here both)
        curve = [
            float(line.split(",")[1]) for line in (run_dir / "curve.csv").read_text().split()[1:]
        ]
        assert len(curve) == 2 and float(r["return_mean"]) == pytest.approx(curve[-1], rel=1e-5)
        assert float(r["score"]) == pytest.approx(sum(curve) / 2, rel=1e-5)
        assert (r["eval_every"], r["eval_episodes"]) == ("25", "1")
        config = json.loads((run_dir / "config.json").read_text())
        assert config["hidden_units"] == list(policy.HIDDEN_UNITS)
        assert config["reward_scale"] == (None if r["algo"] == "bc" else 0.1)
        assert "behaviour='replay'" in config["dataset"]
        # --device auto: CUDA when torch sees a GPU
        assert config["device"] == ("cuda:0" if torch.cuda.is_available() else "cpu")

    md = (results / "policy.md").read_text()
    assert "## Score (mean ± std over seeds)" in md and "## Final evaluation" in md
    assert "## Success rate at the final evaluation (Meta-World)" in md and "## Verdict" in md
    assert "## The oracle check: which tasks" in md and "`make-dataset --behaviour replay`" in md
    assert "## Normalised scores over tasks" in md and "The plan: 8 tasks" in md
    refs = (results / "policy_reference.csv").read_text().splitlines()
    assert refs[0] == "task,transitions,episodes,return_mean,return_std".replace("std", "best")
    assert refs[1].startswith(f"{TASK},1000,2,")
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


def test_oracle_check_chooses_the_tasks() -> None:
    """A candidate joins when its first-seed oracle run beats the dataset's mean return (and on
    Meta-World succeeded once); the first STUDY_TASKS in CANDIDATES order are kept."""
    from policy_config import CANDIDATES, STUDY_TASKS, oracle_learned, select_tasks

    def row(task: str, score: float, success: float = 0.5) -> dict[str, object]:
        return {"task": task, "score": score, "return_mean": score, "success_rate": success}

    assert oracle_learned(row("dmc/walker-walk", 300.0, math.nan), 291.8)
    assert not oracle_learned(row("dmc/walker-walk", 117.0, math.nan), 291.8)
    assert not oracle_learned(row("metaworld/hammer-v3", 900.0, 0.0), 692.5)
    nan_score = {**row("metaworld/hammer-v3", math.nan), "return_mean": 800.0}
    assert oracle_learned(nan_score, 692.5)  # no score: the final evaluation
    tasks = list(CANDIDATES)
    refs = {t: {"return_mean": 100.0} for t in tasks}
    checks = {t: row(t, 50.0 if i % 3 == 1 else 200.0) for i, t in enumerate(tasks)}
    chosen = select_tasks(checks, refs)
    assert chosen == [t for i, t in enumerate(tasks) if i % 3 != 1][:STUDY_TASKS]


def test_checked_tasks_runs_the_oracle_first(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Without --tasks the study runs only the oracle, first seed, a batch of candidates at a
    time, until STUDY_TASKS learned."""
    from policy_config import CANDIDATES, STUDY_TASKS

    args = policy.parser().parse_args(["--results", str(tmp_path)])
    failing = {"dmc/cartpole-swingup", "dmc/walker-walk", "metaworld/hammer-v3"}
    batches: list[list[str]] = []

    def fake_run(jobs: list[policy.Job], workers: int, csv_path: Path) -> list[dict[str, object]]:
        batches.append([j.task for j in jobs])
        assert {(j.method, j.seed) for j in jobs} == {("oracle", 0)}
        table = policy.results_table(csv_path)
        for j in jobs:
            value = 10.0 if j.task in failing else 500.0
            table.append({
                "task": j.task, "reward_method": "oracle", "algo": "crr", "seed": 0,
                "steps": j.steps, "eval_every": j.eval_every, "eval_episodes": j.eval_episodes,
                "score": value, "return_mean": value, "return_std": 0.0, "success_rate": 1.0,
                "wall_seconds": 1.0,
            })  # fmt: skip
        return []

    def fake_refs(tasks: list[str], *_: object) -> dict[str, dict[str, float]]:
        return {t: {"return_mean": 100.0} for t in CANDIDATES}

    monkeypatch.setattr(policy, "run_study", fake_run)
    monkeypatch.setattr(policy, "ensure_references", fake_refs)
    chosen = policy.checked_tasks(args, tmp_path / "policy.csv")
    assert chosen == [t for t in CANDIDATES if t not in failing][:STUDY_TASKS]
    assert batches[0] == list(CANDIDATES)[:STUDY_TASKS]
    assert sum(len(b) for b in batches) == STUDY_TASKS + 3  # each failure costs one more run


def test_pessimistic_rewards_in_the_study(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """``pessimistic``: the default's fill minus PESSIMISM_BETA of its std on the inferred
    rewards, the given ones untouched; the default's cache keeps the std for the rerun."""
    import numpy as np

    from helpers import smooth_dataset
    from rewardprop.data.mask import mask_rewards

    masked, truth = smooth_dataset(n=300, label_ratio=1.0, seed=0)
    data = masked.with_rewards(truth)
    monkeypatch.setattr(policy, "DEFAULT_METHOD", "train")  # fast; the same code path
    pess = policy.policy_rewards(TASK, "pessimistic", 0, data, tmp_path)
    default = policy.policy_rewards(TASK, "train", 0, data, tmp_path)  # from the cache
    std = np.asarray(default.extras["reward_std"])
    inferred = ~default.labelled_mask
    given = mask_rewards(data, policy.LABEL_RATIOS[TASK], 0)[0]
    np.testing.assert_array_equal(pess.labelled_mask, given.labelled_mask)
    np.testing.assert_array_equal(
        pess.rewards[inferred], default.rewards[inferred] - policy.PESSIMISM_BETA * std[inferred]
    )
    assert pess.rewards[~inferred].tobytes() == data.rewards[~inferred].tobytes()
    assert (std[inferred] > 0).all() and len(list((tmp_path / "policy_rewards").iterdir())) == 1


def test_aggregate_and_verdict_from_rows(tmp_path: Path) -> None:
    """Normalisation per task (0: the data's mean return, 1: the oracle's mean), the rliable
    statistics on it, and the verdict's rule (interval of P(X > Y) above / below 0.5)."""
    import numpy as np

    import policy_stats as st
    from policy_aggregate import estimate, normalise, verdict

    tasks = ["metaworld/drawer-open-v3", "dmc/cartpole-swingup", "dmc/walker-walk"]
    refs = {t: {"return_mean": 100.0} for t in tasks}
    by: dict[tuple[str, str], list[float]] = {}
    for t in tasks[:2]:
        by[(t, "oracle")] = [200.0, 300.0, 400.0]  # mean 300: scale 200
        by[(t, "bc")] = [80.0, 90.0, 100.0]
        by[(t, "train")] = [500.0, 520.0, 540.0]
        by[(t, rewardprop.DEFAULT_METHOD)] = [210.0, 300.0, 390.0]
    by[(tasks[2], "oracle")] = [50.0]  # below the data: left out
    agg = estimate(normalise(by, refs, tasks, ["oracle", "bc", "train", rewardprop.DEFAULT_METHOD]))
    assert agg.tasks == tasks[:2] and "not above the dataset's mean" in agg.excluded[tasks[2]]
    np.testing.assert_allclose(agg.scores["train"][0], [2.0, 2.1, 2.2])
    np.testing.assert_allclose(agg.scores["oracle"][1], [0.5, 1.0, 1.5])
    assert agg.iqm["train"][0] == pytest.approx(2.1)
    assert agg.iqm["train"][1] <= 2.1 <= agg.iqm["train"][2]
    assert agg.improvement[("train", "bc")][:3] == (1.0, 1.0, 1.0)
    assert agg.improvement[("bc", "train")] == (0.0, 0.0, 0.0)
    assert agg.improvement[(rewardprop.DEFAULT_METHOD, "oracle")][0] == pytest.approx(0.5)
    text = "\n".join(verdict(agg))
    assert "train: IQM 2.10" in text and "better than oracle, bc" in text
    assert (
        f"{rewardprop.DEFAULT_METHOD} (default): IQM" in text
        and "not separated from oracle" in text
    )
    # one run per task: every bootstrap interval is a point, so no verdict is drawn
    one = {k: v[:1] for k, v in by.items() if k[0] in tasks[:2]}
    thin = estimate(normalise(one, refs, tasks[:2], ["oracle", "bc", "train"]))
    assert thin.improvement[("train", "bc")] == (1.0, 1.0, 1.0)
    thin_text = "\n".join(verdict(thin))
    assert "too few runs to compare with oracle, bc" in thin_text
    assert "better (" not in thin_text and "worse (" not in thin_text
    # closed forms: IQM trims a quarter from each end; P(X > Y) counts ties half
    assert st.iqm(np.arange(8.0)) == pytest.approx(3.5)
    x, y = [np.array([1.0, 2.0])], [np.array([2.0, 0.0])]
    assert st.probability_of_improvement(x, y) == pytest.approx((0 + 1 + 0.5 + 1) / 4)
    dist, lo, hi = st.profile_interval([np.array([0.0, 1.0, 2.0, 3.0])], np.array([1.5]))
    assert dist[0] == 0.5 and lo[0] <= 0.5 <= hi[0]
