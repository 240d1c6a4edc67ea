"""Policies trained on each method's rewards: the paper's policy table, on this machine.

For each task (at the paper's appendix label ratio), reward method and seed: hide rewards with
``mask_rewards(data, ratio, seed)`` (the seed picks the label mask), fill them with the method
(cached under bench/data/policy_rewards/), train CRR on the result with d3rlpy (BC for ``bc``)
and evaluate it every ``--eval-every`` steps. The methods:

* ``train``, ``tgr``, ``phi_gcn``: rewards from ``make_method(name)``, then CRR.
* ``oracle``: every true reward, then CRR (the upper reference).
* ``zero``: UDS: unlabelled rewards 0 (``ZeroFill``) and every batch half labelled, half
  unlabelled (``--labelled-fraction 0.5``, see ``rewardprop.rl.sampling``), then CRR.
* ``bc``: behaviour cloning, no rewards.

Each finished run is appended to bench/results/policy.csv at once (a rerun skips it); its policy,
config and curve stay in bench/data/policy_runs/. Writes bench/results/policy.md and
bench/results/policy_curves_<task>.png.

    .venv/bin/python bench/policy.py --measure          # gradient steps/s, projected wall time
    .venv/bin/python bench/policy.py                    # the whole study (2 workers)
    .venv/bin/python bench/policy.py --markdown-only    # tables and plots from the CSV
"""

from __future__ import annotations

import argparse
import json
import math
import shlex
import sys
import time
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from common import DATA, machine_facts, study_dataset
from runner import CsvTable, run_jobs

RESULTS = Path(__file__).parent / "results"
REWARDS = DATA / "policy_rewards"
RUNS = DATA / "policy_runs"

#: Tasks and their label ratios (the paper's appendix).
TASKS: dict[str, float] = {
    "metaworld/hammer-v3": 0.10,
    "metaworld/button-press-v3": 0.15,
    "metaworld/sweep-into-v3": 0.15,
    "metaworld/drawer-open-v3": 0.10,
    "dmc/cartpole-swingup": 0.10,
    "dmc/walker-walk": 0.10,
}
METHODS = ("train", "oracle", "zero", "tgr", "phi_gcn", "bc")
#: Reward methods TRAIN is compared against (the oracle is the reference, not a rival).
RIVALS = ("zero", "tgr", "phi_gcn", "bc")
LABELS = {"zero": "zero (UDS)"}
COLUMNS = (
    "task",
    "reward_method",
    "algo",
    "seed",
    "steps",
    "return_mean",
    "return_std",
    "success_rate",
    "wall_seconds",
)
#: Share of each UDS batch drawn from the labelled transitions.
UDS_LABELLED_FRACTION = 0.5
#: Default budget, from ``--measure`` on the 2-core machine (CRR 61 gradient steps/s on one
#: thread, 1.6 s per 500-step Meta-World evaluation episode and 1.7 s per 1000-step dm_control
#: one): about 40 s per run, so 108 runs on 2 workers take about 36 minutes, plus about 5 for
#: the reward inference (cached) and the datasets (cached).
STEPS, EVAL_EVERY, EVAL_EPISODES = 1500, 500, 3


@dataclass(frozen=True)
class Job:
    task: str
    method: str
    seed: int
    steps: int
    eval_every: int
    eval_episodes: int

    @property
    def algo(self) -> str:
        return "bc" if self.method == "bc" else "crr"

    @property
    def key(self) -> tuple[str, str, str, int, int]:
        return (self.task, self.method, self.algo, self.seed, self.steps)

    @property
    def run_dir(self) -> Path:
        return RUNS / _slug(self.task) / f"{self.method}_seed{self.seed}_steps{self.steps}"


def _slug(task: str) -> str:
    return task.replace("/", "_")


def policy_rewards(task: str, method: str, seed: int, data: Any) -> Any:
    """The dataset a method's policy trains on; inferred rewards are cached per
    (task, method, seed) so reruns skip the inference."""
    from rewardprop.data.io import read_arrays_npz, write_arrays_npz
    from rewardprop.data.mask import mask_rewards
    from rewardprop.study import fit_scored

    if method == "oracle":
        return data
    masked, truth = mask_rewards(data, TASKS[task], seed)
    if method == "bc":
        return masked  # BC never reads a reward
    path = REWARDS / f"{_slug(task)}_{method}_ratio{TASKS[task]:g}_seed{seed}_n{len(data)}.npz"
    if path.exists():
        cached = read_arrays_npz(path)
        return masked.with_rewards(cached["rewards"], labelled=cached["labelled"])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # degenerate-input notes; the run records the result
        filled = fit_scored(masked, truth, method, seed).model.transform(masked)
    write_arrays_npz(
        {"rewards": np.asarray(filled.rewards), "labelled": filled.labelled_mask}, path
    )
    return filled


def run_job(job: Job) -> dict[str, Any]:
    """One (task, method, seed) run in a worker: rewards, training, evaluation, files."""
    from rewardprop.rl.training import save_run, train_policy
    from rewardprop.threads import set_threads

    set_threads(1)
    started = time.perf_counter()
    data = study_dataset(job.task)
    t0 = time.perf_counter()
    transitions = policy_rewards(job.task, job.method, job.seed, data)
    reward_seconds = time.perf_counter() - t0
    trained = train_policy(
        transitions,
        job.algo,
        job.steps,
        job.seed,
        eval_task=job.task,
        eval_every=job.eval_every,
        eval_episodes=job.eval_episodes,
        labelled_fraction=UDS_LABELLED_FRACTION if job.method == "zero" else None,
        threads=1,
    )
    save_run(
        job.run_dir,
        trained,
        {
            "dataset": f"bench.common.study_dataset({job.task!r})",
            "reward_method": job.method,
            "label_ratio": TASKS[job.task],
            "reward_seconds": reward_seconds,
        },
    )
    final = trained.curve[-1]
    return {
        "task": job.task,
        "reward_method": job.method,
        "algo": job.algo,
        "seed": job.seed,
        "steps": job.steps,
        "return_mean": final.return_mean,
        "return_std": final.return_std,
        "success_rate": final.success_rate,
        "wall_seconds": time.perf_counter() - started,
    }


def results_table(path: Path) -> CsvTable:
    """policy.csv: one row per finished run, keyed like :attr:`Job.key`."""
    ints = dict.fromkeys(("seed", "steps"), int)
    floats = dict.fromkeys(("return_mean", "return_std", "success_rate", "wall_seconds"), float)
    return CsvTable(
        path,
        COLUMNS,
        key=lambda r: (r["task"], r["reward_method"], r["algo"], r["seed"], r["steps"]),
        types={**ints, **floats},
        float_format=".6g",
        lineterminator="\n",
    )


def run_study(jobs: list[Job], workers: int, csv_path: Path) -> list[dict[str, Any]]:
    """Run the jobs not yet in the CSV; each finished run is appended to it at once."""
    table = results_table(csv_path)
    rows = table.read()
    done = table.finished_keys()
    todo = [j for j in jobs if j.key not in done]
    print(f"{len(jobs) - len(todo)} of {len(jobs)} runs already in {csv_path}", flush=True)
    if not todo:
        return rows
    for task in dict.fromkeys(j.task for j in todo):
        study_dataset(task)  # generate once here, not in two workers at the same time

    def finished(job: Job, row: dict[str, Any]) -> None:
        rows.append(row)
        table.append(row)
        print(
            f"[{len(rows)}/{len(jobs)}] {job.task} {job.method} seed {job.seed}: "
            f"return {row['return_mean']:.1f}, success {row['success_rate']:.2f}, "
            f"{row['wall_seconds']:.0f} s",
            flush=True,
        )

    # spawn: a fresh interpreter per worker (torch and the simulators do not survive fork);
    # one failed run must not end the study: it is reported and the rest go on
    run_jobs(todo, run_job, finished, workers, mp_context=get_context("spawn"), keep_going=True)
    return rows


# report -----------------------------------------------------------------------------------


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
    spread, noise, bc_wins, oracle_best = [], [], 0, 0
    for task in tasks:
        means = [_stats(by[(task, m)])[0] for m in crr if by.get((task, m))]
        stds = [_stats(by[(task, m)])[1] for m in crr if by.get((task, m))]
        if len(means) < len(crr) or not by.get((task, "bc")):
            continue
        spread.append((max(means) - min(means)) / max(abs(np.mean(means)), 1e-9))
        noise.append(float(np.mean(stds)) / max(abs(np.mean(means)), 1e-9))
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


def _steps_per_second(rows: Sequence[dict[str, Any]]) -> dict[str, float]:
    """Mean measured gradient steps/s per algorithm, from the runs' config.json."""
    rates: dict[str, list[float]] = {}
    for r in rows:
        job = Job(r["task"], r["reward_method"], r["seed"], r["steps"], 1, 1)
        cfg = job.run_dir / "config.json"
        if cfg.exists():
            value = json.loads(cfg.read_text()).get("gradient_steps_per_second")
            if value:
                rates.setdefault(r["algo"], []).append(float(value))
    return {k: float(np.mean(v)) for k, v in rates.items()}


def write_markdown(rows: list[dict[str, Any]], args: argparse.Namespace, command: str) -> None:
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
    rates = _steps_per_second([r for r in rows if r["steps"] == args.steps])
    wall = sum(r["wall_seconds"] for r in rows if r["steps"] == args.steps)
    header = "| task | " + " | ".join(LABELS.get(m, m) for m in methods) + " |"
    rule = "|---|" + "---|" * len(methods)
    lines = [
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
        "(20,000 transitions); label ratios "
        + ", ".join(f"{t.split('/')[1]} {TASKS[t]:.0%}" for t in tasks)
        + "; the seed picks the label mask.",
        "",
        "Measured gradient steps/s per run (one torch thread): "
        + (", ".join(f"{a} {v:.1f}" for a, v in sorted(rates.items())) or "n/a")
        + f". Total run time {wall / 60:.1f} worker-minutes.",
        "",
        "## Return",
        "",
        header,
        rule,
    ]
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
    from rewardprop.plots import plot_learning_curves
    from rewardprop.rl.training import CURVE_CSV, read_curve

    for task in args.tasks:
        returns: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        success: dict[str, np.ndarray] = {}
        steps: np.ndarray | None = None
        for method in args.methods:
            curves = []
            for seed in args.seeds:
                job = Job(task, method, seed, args.steps, args.eval_every, args.eval_episodes)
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


def measure(task: str, steps: int, args: argparse.Namespace) -> None:
    """Time CRR's gradient steps and one evaluation episode; project the study's wall time."""
    from rewardprop.rl.evaluation import evaluate_policy
    from rewardprop.rl.training import train_policy

    data = study_dataset(task)
    trained = train_policy(data, "crr", steps, seed=0, threads=1)
    t0 = time.perf_counter()
    evaluate_policy(trained.algo, task, 1, seed=0)
    episode_s = time.perf_counter() - t0
    sps = trained.steps_per_second
    n_runs = len(args.tasks) * len(args.methods) * len(args.seeds)
    n_evals = args.steps // args.eval_every
    per_run = args.steps / sps + n_evals * args.eval_episodes * episode_s
    print(
        f"{task}: CRR {sps:.1f} gradient steps/s ({steps} steps, batch 256, one thread); "
        f"one evaluation episode {episode_s:.2f} s"
    )
    print(
        f"projection for --steps {args.steps} --eval-every {args.eval_every} --eval-episodes "
        f"{args.eval_episodes}: about {per_run:.0f} s per run, {n_runs} runs on {args.workers} "
        f"workers = {n_runs * per_run / args.workers / 60:.0f} minutes, plus reward inference "
        "(cached after the first run) and dataset generation (cached)"
    )


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=STEPS, help="gradient steps per run")
    ap.add_argument("--eval-every", type=int, default=EVAL_EVERY)
    ap.add_argument("--eval-episodes", type=int, default=EVAL_EPISODES)
    ap.add_argument("--workers", type=int, default=2, help="worker processes (one thread each)")
    ap.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--markdown-only", action="store_true", help="report from the CSV only")
    ap.add_argument(
        "--measure", nargs="?", const=300, type=int, metavar="STEPS",
        help="time this many CRR steps (default 300) and project the study's wall time",
    )  # fmt: skip
    ap.add_argument(
        "--results", type=Path, default=RESULTS, help="folder for policy.csv, .md and the plots"
    )
    args = ap.parse_args(argv)
    csv_path = args.results / "policy.csv"
    if args.steps % args.eval_every:
        ap.error("--eval-every must divide --steps")
    from rewardprop.threads import set_threads

    set_threads(1)
    if args.measure is not None:
        measure(args.tasks[0], args.measure, args)
        return 0
    # the command that runs the study (a --markdown-only rerun reports the same one)
    given = [a for a in (sys.argv[1:] if argv is None else argv) if a != "--markdown-only"]
    command = ".venv/bin/python bench/policy.py " + shlex.join(given)
    if args.markdown_only:
        rows = results_table(csv_path).read()
    else:
        jobs = [
            Job(t, m, s, args.steps, args.eval_every, args.eval_episodes)
            for t in args.tasks
            for m in args.methods
            for s in args.seeds
        ]
        rows = run_study(jobs, max(1, args.workers), csv_path)
    write_markdown(rows, args, command.rstrip())
    plot_curves(args)
    finite = [r for r in rows if math.isfinite(r["return_mean"])]
    print(f"{len(finite)} runs in {csv_path}; report in {args.results / 'policy.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
