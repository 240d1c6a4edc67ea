"""The policy study's budget: CRR's speed per setting, and learning curves of CRR and BC.

Two measurements, each resumable (a finished row is kept and skipped on a rerun):

* ``--speed``: CRR gradient steps/s on one torch thread for network widths and batch sizes
  (``policy_budget_speed.csv``), on the study's first task.
* the curves (default): CRR on the *true* rewards and BC on the study's ``replay`` datasets,
  evaluated every ``--eval-every`` steps with the one evaluation loop, until ``--steps``
  (``policy_budget.csv``, one row per evaluation, and ``policy_budget_<task>.png``). The
  study's step count is read off these: where CRR's return stops improving.

    .venv/bin/python bench/policy_budget.py --speed --tasks metaworld/drawer-open-v3
    .venv/bin/python bench/policy_budget.py --tasks metaworld/drawer-open-v3 dmc/cartpole-swingup
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from common import DATA, STUDY_TRANSITIONS, machine_facts, markdown_table, study_dataset
from policy_config import BEHAVIOUR, CANDIDATES, HIDDEN_UNITS
from runner import CsvTable

RESULTS = Path(__file__).parent / "results"
CURVE_COLUMNS = (
    "task",
    "algo",
    "hidden",
    "batch_size",
    "seed",
    "step",
    "return_mean",
    "return_std",
    "success_rate",
    "steps_per_second",
)
SPEED_COLUMNS = ("task", "hidden", "batch_size", "sampler", "steps", "steps_per_second")


def _hidden(text: str) -> tuple[int, ...]:
    return tuple(int(h) for h in text.split("x"))


def curve_table(results: Path) -> CsvTable:
    return CsvTable(
        results / "policy_budget.csv",
        CURVE_COLUMNS,
        key=lambda r: (r["task"], r["algo"], r["hidden"], int(r["batch_size"]), int(r["seed"])),
        types={
            "batch_size": int,
            "seed": int,
            "step": int,
            **dict.fromkeys(
                ("return_mean", "return_std", "success_rate", "steps_per_second"), float
            ),
        },
        float_format=".6g",
        lineterminator="\n",
    )


def run_curves(args: argparse.Namespace) -> None:
    """CRR on true rewards and BC per task; every evaluation becomes a row."""
    from rewardprop.rl.training import train_policy

    table = curve_table(args.results)
    done = table.finished_keys()
    hidden = "x".join(map(str, args.hidden))
    for task in args.tasks:
        data = study_dataset(task, args.transitions, folder=args.data, behaviour=BEHAVIOUR)
        for algo in args.algos:
            key = (task, algo, hidden, args.batch_size, args.seed)
            if key in done:
                continue
            t0 = time.perf_counter()
            trained = train_policy(
                data,
                algo,
                args.steps,
                args.seed,
                eval_task=task,
                eval_every=args.eval_every,
                eval_episodes=args.eval_episodes,
                threads=1,
                hidden_units=args.hidden,
                batch_size=args.batch_size,
            )
            rows = [
                {
                    "task": task,
                    "algo": algo,
                    "hidden": hidden,
                    "batch_size": args.batch_size,
                    "seed": args.seed,
                    "step": p.step,
                    "return_mean": p.return_mean,
                    "return_std": p.return_std,
                    "success_rate": p.success_rate,
                    "steps_per_second": trained.steps_per_second,
                }
                for p in trained.curve
            ]
            for r in rows:
                table.append(r)
            best = max(rows, key=lambda r: r["return_mean"])
            print(
                f"{task} {algo} {hidden} b{args.batch_size}: final {rows[-1]['return_mean']:.1f}, "
                f"best {best['return_mean']:.1f} at {best['step']}, "
                f"{trained.steps_per_second:.1f} steps/s, {time.perf_counter() - t0:.0f} s",
                flush=True,
            )
    plot(args)


def _columns(
    rows: list[dict[str, Any]], steps: np.ndarray, names: tuple[str, ...]
) -> dict[str, np.ndarray]:
    """Each named column of a run's rows on the ``steps`` axis, NaN where it has no row."""
    by_step = {float(r["step"]): r for r in rows}
    return {n: np.array([by_step[s][n] if s in by_step else np.nan for s in steps]) for n in names}


def plot(args: argparse.Namespace) -> None:
    """policy_budget_<task>.png: return (and success) against steps for every measured run."""
    from rewardprop.plots import plot_learning_curves

    rows = curve_table(args.results).read()
    for task in sorted({r["task"] for r in rows}):
        runs: dict[str, list[dict[str, Any]]] = {}
        for r in rows:
            if r["task"] == task:
                label = f"{r['algo']} {r['hidden']} b{r['batch_size']} seed {r['seed']}"
                runs.setdefault(label, []).append(r)
        # one axis for runs of different lengths: a run is NaN (no point) past its last step
        steps = np.array(sorted({r["step"] for rs in runs.values() for r in rs}), dtype=float)
        returns, success = {}, {}
        for label, rs in runs.items():
            cols = _columns(rs, steps, ("return_mean", "return_std", "success_rate"))
            returns[label] = (cols["return_mean"], cols["return_std"])
            success[label] = cols["success_rate"]
        plot_learning_curves(
            args.results / f"policy_budget_{task.replace('/', '_')}.png",
            steps,
            returns,
            f"{task} ({BEHAVIOUR} data, true rewards)",
            success=success if task.startswith("metaworld/") else None,
        )
    write_markdown(args)


def speed_table(results: Path) -> CsvTable:
    return CsvTable(
        results / "policy_budget_speed.csv",
        SPEED_COLUMNS,
        key=lambda r: (r["task"], r["hidden"], int(r["batch_size"]), r["sampler"], int(r["steps"])),
        types={"batch_size": int, "steps": int, "steps_per_second": float},
        float_format=".4g",
        lineterminator="\n",
    )


def write_markdown(args: argparse.Namespace) -> None:
    """policy_budget.md: the speed table and, per run, the return at every evaluation."""
    from rewardprop.data.io import write_text

    lines = [
        "# The policy study's budget",
        "",
        "Written by `bench/policy_budget.py` from policy_budget.csv and policy_budget_speed.csv.",
        f"Machine: {machine_facts(1)} (shared with other jobs while measured).",
        "",
        "## CRR gradient steps/s (one torch thread, no evaluations)",
        "",
        *markdown_table(speed_table(args.results).read(), SPEED_COLUMNS),
        "",
        f"## Learning curves on the `{BEHAVIOUR}` data (true rewards for CRR)",
        "",
        "Mean return over the evaluation episodes at each step (curves: "
        "`policy_budget_<task>.png`).",
        "",
    ]
    rows = curve_table(args.results).read()
    runs: dict[tuple[str, str, str, int, int], dict[int, float]] = {}
    for r in rows:
        key = (r["task"], r["algo"], r["hidden"], r["batch_size"], r["seed"])
        runs.setdefault(key, {})[r["step"]] = r["return_mean"]
    steps = sorted({r["step"] for r in rows})
    if runs:
        head = "| task | algo | hidden | batch | seed | " + " | ".join(map(str, steps))
        lines.append(head + " |")
        lines.append("|---|---|---|---|---|" + "---|" * len(steps))
        for key, by_step in runs.items():
            cells = [f"{by_step[s]:.0f}" if s in by_step else "" for s in steps]
            lines.append("| " + " | ".join(map(str, key)) + " | " + " | ".join(cells) + " |")
    write_text(args.results / "policy_budget.md", "\n".join(lines) + "\n")


def run_speed(args: argparse.Namespace) -> None:
    """CRR gradient steps/s per (widths, batch size) on one thread, without evaluations."""
    from rewardprop.rl.training import train_policy

    if args.sampler == "d3rlpy":
        # the "before" of the speed table: d3rlpy's own per-transition batch loop in place of
        # ArrayBatches' indexing (the same rows' contents, tests/test_rl_policy.py)
        from d3rlpy.dataset import MDPDataset

        from rewardprop.rl.sampling import ArrayBatches

        ArrayBatches.sample_transition_batch = MDPDataset.sample_transition_batch
    elif args.sampler != "arrays":
        raise SystemExit("--sampler: use arrays (rewardprop's) or d3rlpy (d3rlpy's own loop)")
    table = speed_table(args.results)
    done = table.finished_keys()
    task = args.tasks[0]
    data = study_dataset(task, args.transitions, folder=args.data, behaviour=BEHAVIOUR)
    settings = [((256, 256), 256), ((128, 128), 256), ((256, 256), 128), ((64, 64), 256)]
    for hidden, batch in settings:
        name = "x".join(map(str, hidden))
        if (task, name, batch, args.sampler, args.speed) in done:
            continue
        trained = train_policy(
            data, "crr", args.speed, 0, threads=1, hidden_units=hidden, batch_size=batch
        )
        row = {
            "task": task,
            "hidden": name,
            "batch_size": batch,
            "sampler": args.sampler,
            "steps": args.speed,
            "steps_per_second": trained.steps_per_second,
        }
        table.append(row)
        print(row, flush=True)
    write_markdown(args)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", nargs="+", default=list(CANDIDATES)[:2])
    ap.add_argument("--algos", nargs="+", default=["crr", "bc"], choices=["crr", "bc"])
    ap.add_argument("--steps", type=int, default=40_000)
    ap.add_argument("--eval-every", type=int, default=2_500)
    ap.add_argument("--eval-episodes", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--hidden", type=_hidden, default=HIDDEN_UNITS, help="e.g. 256x256")
    ap.add_argument("--batch-size", type=int, default=256)
    ap.add_argument(
        "--speed", nargs="?", const=500, type=int, metavar="STEPS",
        help="time this many CRR steps per setting instead of the curves",
    )  # fmt: skip
    ap.add_argument(
        "--sampler", default="arrays",
        help="batch sampler to time: arrays (rewardprop.rl.sampling.ArrayBatches, what training "
        "uses) or d3rlpy (d3rlpy's own per-transition loop, the before)",
    )  # fmt: skip
    ap.add_argument("--plot-only", action="store_true")
    ap.add_argument("--transitions", type=int, default=STUDY_TRANSITIONS)
    ap.add_argument("--results", type=Path, default=RESULTS)
    ap.add_argument("--data", type=Path, default=DATA)
    args = ap.parse_args(argv)
    from rewardprop.threads import set_threads

    set_threads(1)
    if args.speed is not None:
        run_speed(args)
    elif args.plot_only:
        plot(args)
    else:
        run_curves(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
