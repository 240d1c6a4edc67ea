"""The policy study's report: policy.md and the learning curves, from policy.csv and the runs.

Only reads: the rows of ``policy.csv`` (given by ``bench/policy.py``, after a run or with
``--markdown-only``), each run's ``config.json`` (measured gradient steps/s) and learning curve
under ``<data>/policy_runs/``. Writes ``policy.md`` and ``policy_curves_<task>.png`` into
``--results``.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from common import machine_facts
from policy import LABELS, METHODS, RIVALS, TASKS, Job, _slug


def _stats(values: Sequence[float]) -> tuple[float, float, int]:
    arr = np.asarray(values, dtype=np.float64)
    return float(arr.mean()), float(arr.std()), int(arr.size)


def _cell(values: Sequence[float], digits: int = 1) -> str:
    if not values:
        return ""
    mean, std, n = _stats(values)
    return f"{mean:.{digits}f} ± {std:.{digits}f}" + ("" if n == 3 else f" (n={n})")


def verdict(by: dict[tuple[str, str], list[float]], tasks: Sequence[str]) -> list[str]:
    """The verdict paragraph, from the per-(task, method) final returns over seeds.

    TRAIN matches a rival on a task when its mean return is at least the rival's, or short of
    it by less than the larger of the two seed standard deviations.
    """
    wins, compared, ratios, lines = 0, 0, [], []
    for task in tasks:
        train = by.get((task, "train"), [])
        rivals = {m: by[(task, m)] for m in RIVALS if by.get((task, m))}
        if not train or len(rivals) < len(RIVALS):
            continue
        compared += 1
        t_mean, t_std, _ = _stats(train)
        lost = []
        for m, vals in rivals.items():
            r_mean, r_std, _ = _stats(vals)
            if t_mean < r_mean and r_mean - t_mean >= max(t_std, r_std):
                lost.append(LABELS.get(m, m))
        if not lost:
            wins += 1
        else:
            lines.append(f"{task} (behind {', '.join(lost)})")
        oracle = by.get((task, "oracle"), [])
        if oracle and _stats(oracle)[0] > 0:
            ratios.append(100.0 * t_mean / _stats(oracle)[0])
    if not compared:
        return ["Not enough finished runs for a verdict yet."]
    text = (
        f"TRAIN matches or beats every non-oracle baseline (zero/UDS, TGR, Phi_GCN, BC) on "
        f"{wins} of {compared} tasks (match: mean return at least the baseline's, or short of it "
        "by less than the larger seed standard deviation)"
    )
    text += "." if not lines else f"; it falls behind on {', '.join(lines)}."
    if ratios:
        text += (
            f" Its return averages {np.mean(ratios):.0f} % of the oracle's over "
            f"{len(ratios)} tasks (per task: {', '.join(f'{r:.0f} %' for r in ratios)})."
        )
    return [text, "", *why(by, tasks)]


def why(by: dict[tuple[str, str], list[float]], tasks: Sequence[str]) -> list[str]:
    """What the numbers say about the cause: does the reward signal reach the policy at all
    at this budget (spread of the CRR runs against the seed noise), and how BC compares."""
    crr = [m for m in METHODS if m != "bc"]
    spread: list[float] = []
    noise: list[float] = []
    bc_wins, oracle_best = 0, 0
    for task in tasks:
        means = [_stats(by[(task, m)])[0] for m in crr if by.get((task, m))]
        stds = [_stats(by[(task, m)])[1] for m in crr if by.get((task, m))]
        if len(means) < len(crr) or not by.get((task, "bc")):
            continue
        scale = max(abs(float(np.mean(means))), 1e-9)
        spread.append((max(means) - min(means)) / scale)
        noise.append(float(np.mean(stds)) / scale)
        bc_wins += _stats(by[(task, "bc")])[0] > max(means)
        oracle_best += _stats(by[(task, "oracle")])[0] >= max(means)
    if not spread:
        return []
    return [
        f"Why, from the measurements: across the five CRR runs of a task (TRAIN, oracle, UDS, "
        f"TGR, Phi_GCN rewards) the best and worst mean returns differ by "
        f"{100 * np.median(spread):.0f} % of their mean (median over tasks), against a seed "
        f"standard deviation of {100 * np.median(noise):.0f} %, and CRR on the *true* rewards "
        f"is the best CRR run on only {oracle_best} of {len(spread)} tasks; BC, which needs no "
        "critic, beats every "
        f"CRR run on {bc_wins} of {len(spread)} tasks. At this budget the critic has not yet "
        "turned any reward signal into a better policy, so the table cannot separate the "
        "reward methods; it shows the pipeline working end to end, not the paper's ranking. "
        "The datasets hold near-expert episodes (the behaviour mixture of `make-dataset`), "
        "which is what BC exploits. Reward accuracy per method is in reward_accuracy.md."
    ]


def _steps_per_second(rows: Sequence[dict[str, Any]], data: Path) -> dict[str, float]:
    """Mean measured gradient steps/s per algorithm, from the runs' config.json."""
    rates: dict[str, list[float]] = {}
    for r in rows:
        job = Job(r["task"], r["reward_method"], r["seed"], r["steps"], 1, 1, data=data)
        cfg = job.run_dir / "config.json"
        if cfg.exists():
            value = json.loads(cfg.read_text()).get("gradient_steps_per_second")
            if value:
                rates.setdefault(r["algo"], []).append(float(value))
    return {k: float(np.mean(v)) for k, v in rates.items()}


def _header(
    args: argparse.Namespace, command: str, tasks: Sequence[str], rows: list[dict[str, Any]]
) -> list[str]:
    """The command, the machine, the budget and the data of the study."""
    rates = _steps_per_second([r for r in rows if r["steps"] == args.steps], args.data)
    wall = sum(r["wall_seconds"] for r in rows if r["steps"] == args.steps)
    return [
        "# Policies trained on each method's rewards",
        "",
        f"Command: `{command}`",
        "",
        f"Machine: {machine_facts(1)}; worker processes: {args.workers}.",
        "",
        f"Budget: {args.steps:,} gradient steps per run (CRR, d3rlpy 2.8 defaults, batch 256; "
        f"BC for `bc`), evaluated every {args.eval_every:,} steps (episodes per evaluation: "
        f"{args.eval_episodes}; the run's seed seeds the evaluation episodes, so every method "
        "meets the same goals and initial states). Cells: the final evaluation's mean return, "
        "mean ± std over "
        f"seeds {' '.join(map(str, args.seeds))}. Datasets: `bench/common.study_dataset(task)` "
        f"({args.transitions:,} transitions); label ratios "
        + ", ".join(f"{t.split('/')[1]} {TASKS[t]:.0%}" for t in tasks)
        + "; the seed picks the label mask.",
        "",
        "Measured gradient steps/s per run (one torch thread): "
        + (", ".join(f"{a} {v:.1f}" for a, v in sorted(rates.items())) or "n/a")
        + f". Total run time {wall / 60:.1f} worker-minutes.",
        "",
    ]


def write_markdown(rows: list[dict[str, Any]], args: argparse.Namespace, command: str) -> None:
    """policy.md: header, return and success tables, the verdict, the curves' file names."""
    from rewardprop.data.io import write_text

    tasks = [t for t in args.tasks if any(r["task"] == t for r in rows)]
    methods = [m for m in args.methods if any(r["reward_method"] == m for r in rows)]
    returns: dict[tuple[str, str], list[float]] = {}
    success: dict[tuple[str, str], list[float]] = {}
    for r in rows:
        if r["steps"] != args.steps:
            continue
        returns.setdefault((r["task"], r["reward_method"]), []).append(r["return_mean"])
        success.setdefault((r["task"], r["reward_method"]), []).append(r["success_rate"])
    header = "| task | " + " | ".join(LABELS.get(m, m) for m in methods) + " |"
    rule = "|---|" + "---|" * len(methods)
    lines = [*_header(args, command, tasks, rows), "## Return", "", header, rule]
    for task in tasks:
        cells = [_cell(returns.get((task, m), [])) for m in methods]
        lines.append(f"| {task} | " + " | ".join(cells) + " |")
    mw = [t for t in tasks if t.startswith("metaworld/")]
    if mw:
        lines += ["", "## Success rate (Meta-World)", "", header, rule]
        for task in mw:
            cells = [_cell(success.get((task, m), []), 2) for m in methods]
            lines.append(f"| {task} | " + " | ".join(cells) + " |")
    lines += ["", "## Verdict", "", *verdict(returns, tasks), ""]
    lines += [
        "Learning curves (mean over seeds, band ± std): "
        + ", ".join(f"`policy_curves_{_slug(t)}.png`" for t in tasks),
        "",
    ]
    write_text(args.results / "policy.md", "\n".join(lines))


def plot_curves(args: argparse.Namespace) -> None:
    """policy_curves_<task>.png: each method's learning curve, mean ± std over seeds."""
    from rewardprop.plots import plot_learning_curves
    from rewardprop.rl.training import CURVE_CSV, read_curve

    for task in args.tasks:
        returns: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        success: dict[str, np.ndarray] = {}
        steps: np.ndarray | None = None
        for method in args.methods:
            curves = []
            for seed in args.seeds:
                job = Job(
                    task,
                    method,
                    seed,
                    args.steps,
                    args.eval_every,
                    args.eval_episodes,
                    data=args.data,
                )
                if (job.run_dir / CURVE_CSV).exists():
                    curves.append(read_curve(job.run_dir / CURVE_CSV))
            if not curves or len({len(c) for c in curves}) != 1:
                continue
            steps = np.array([p.step for p in curves[0]], dtype=np.float64)
            ret = np.array([[p.return_mean for p in c] for c in curves])
            returns[LABELS.get(method, method)] = (ret.mean(axis=0), ret.std(axis=0))
            succ = np.array([[p.success_rate for p in c] for c in curves])
            success[LABELS.get(method, method)] = succ.mean(axis=0)
        if steps is None:
            continue
        has_success = task.startswith("metaworld/")
        plot_learning_curves(
            args.results / f"policy_curves_{_slug(task)}.png",
            steps,
            returns,
            task,
            success=success if has_success else None,
        )
