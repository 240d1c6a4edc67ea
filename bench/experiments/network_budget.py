"""How much of the networks' training budget the stack's members need: Phi_GCN after fewer
full-batch epochs than its 300, and the MLP with a shorter early-stopping patience than its 20,
each fitted as the stack fits its members (next state on, no validation hold-out) and scored
on the hidden rewards.

The data are the policy study's datasets (``common.study_dataset(task, behaviour="replay")``,
20,000 transitions each, made by bench/policy.py into bench/data/), outside the accuracy
study's, with ``mask_rewards(data, ratio, seed=mask)``; the mask seed seeds the network. The
question behind it: whether the stack's cost at 10k-200k transitions (two thirds of it the
networks' fits, ``docs/decisions.md#size-limits``) can fall without its accuracy. Rows go to
``bench/results/network_budget.csv`` as they finish (a rerun skips them); the seconds are one
fit on one torch thread, measured beside whatever else ran (``load_at_start``).

    .venv/bin/python bench/experiments/network_budget.py --ratios 0.1 0.01 --masks 0
    .venv/bin/python bench/experiments/network_budget.py --report-only
"""

from __future__ import annotations

import argparse
import os
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from common import DATA, code_version, cpu_model, study_dataset
from policy_config import CANDIDATES
from runner import CsvTable

RESULTS = Path(__file__).resolve().parents[1] / "results"
CSV = RESULTS / "network_budget.csv"
#: the budgets tried per member; the first of each is the member's default
BUDGETS: dict[str, tuple[int, ...]] = {
    "phi_gcn": (300, 200, 150, 100, 50, 450, 600),
    "mlp": (20, 10, 5, 40),
    "phi_gcn@lr0.02": (300, 150, 100),
}
#: a member's variants are compared with the member's default budget (``name@...``: ``name``)
COLUMNS = (
    "task", "label_ratio", "mask", "member", "budget", "mse", "seconds",
    "load_at_start", "machine", "code",
)  # fmt: skip


def key(r: dict[str, Any]) -> tuple[str, float, int, str, int]:
    return (r["task"], float(r["label_ratio"]), int(r["mask"]), r["member"], int(r["budget"]))


def family(r: dict[str, Any]) -> str:
    return str(r["member"]).split("@")[0]


def estimator(member: str, budget: int, seed: int) -> Any:
    """The member as the stack fits it (next state on, no hold-out) with this budget."""
    from rewardprop.baselines.nets import MLPConfig
    from rewardprop.baselines.semi import PhiGCN
    from rewardprop.baselines.simple import MLPRewards

    if member.startswith("phi_gcn"):
        lr = float(member.split("@lr")[1]) if "@lr" in member else 1e-2
        return PhiGCN(
            epochs=budget,
            lr=lr,
            random_state=seed,
            validation_fraction=0.0,
            next_observations=True,
        )
    return MLPRewards(
        config=MLPConfig(patience=budget),
        random_state=seed,
        validation_fraction=0.0,
        next_observations=True,
    )


def run_one(task: str, ratio: float, mask: int, member: str, budget: int) -> dict[str, Any]:
    from rewardprop.data.mask import mask_rewards, score_rewards

    load = os.getloadavg()[0]
    data = study_dataset(task, behaviour="replay", folder=DATA)
    masked, truth = mask_rewards(data, ratio, seed=mask)
    est = estimator(member, budget, mask)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        est.fit(masked)
    seconds = time.perf_counter() - t0
    score = score_rewards(est.transduction_, truth)
    return {
        "task": task, "label_ratio": ratio, "mask": mask, "member": member, "budget": budget,
        "mse": score["mse"], "seconds": round(seconds, 2), "load_at_start": round(load, 2),
        "machine": cpu_model(), "code": code_version(),
    }  # fmt: skip


def report(rows: list[dict[str, Any]]) -> list[str]:
    """Per member, budget and ratio: the geometric mean (and range) over the tasks and masks of
    the MSE and the seconds against the member's default budget."""
    base = {key(r)[:4]: r for r in rows if int(r["budget"]) == BUDGETS[r["member"]][0]}

    def default(r: dict[str, Any]) -> dict[str, Any] | None:
        return base.get((r["task"], float(r["label_ratio"]), int(r["mask"]), family(r)))

    out = [
        "| member | budget | labels | runs | MSE / default's: geometric mean (range) | "
        "seconds / default's |",
        "|---|---|---|---|---|---|",
    ]
    for member, budgets in BUDGETS.items():
        for budget in budgets[1:] if "@" not in member else budgets:
            for ratio in sorted({float(r["label_ratio"]) for r in rows}, reverse=True):
                pairs = [
                    (float(r["mse"]) / float(b["mse"]), float(r["seconds"]) / float(b["seconds"]))
                    for r in rows
                    if r["member"] == member
                    and int(r["budget"]) == budget
                    and float(r["label_ratio"]) == ratio
                    and (b := default(r)) is not None
                ]
                if not pairs:
                    continue
                m = np.array([p[0] for p in pairs])
                s = np.array([p[1] for p in pairs])
                out.append(
                    f"| {member} | {budget} | {ratio:.0%} | {len(pairs)} | "
                    f"{np.exp(np.log(m).mean()):.3f} ({m.min():.2f}-{m.max():.2f}) | "
                    f"{np.exp(np.log(s).mean()):.2f} |"
                )
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=list(CANDIDATES), choices=list(CANDIDATES))
    ap.add_argument("--ratios", nargs="+", type=float, default=[0.1, 0.01])
    ap.add_argument("--masks", nargs="+", type=int, default=[0])
    ap.add_argument("--members", nargs="+", default=list(BUDGETS), choices=list(BUDGETS))
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args()
    from rewardprop.threads import set_threads

    set_threads(1)
    table = CsvTable(CSV, COLUMNS, key=key)
    if not args.report_only:
        done = table.finished_keys()
        for task in args.tasks:
            for ratio in args.ratios:
                for mask in args.masks:
                    for member in args.members:
                        for budget in BUDGETS[member]:
                            job = (task, float(ratio), int(mask), member, int(budget))
                            if job in done:
                                continue
                            row = run_one(*job)
                            table.append(row)
                            print(f"{job}: MSE {row['mse']:.4g}, {row['seconds']} s", flush=True)
    print("\n".join(report(table.read())))


if __name__ == "__main__":
    main()
