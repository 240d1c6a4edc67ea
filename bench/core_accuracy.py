"""Default sparse path against exact (dense) mode on real Meta-World data, and the honesty of
the held-out estimate.

For each task: generate episodes with the scripted-expert mixture, keep 10 % of the rewards,
fit the default RewardPropagator and exact mode, and compare the MSE on the hidden rewards and
the held-out estimate with the true MSE. Writes bench/results/core_accuracy.{csv,md}.

    .venv/bin/python bench/core_accuracy.py [--episodes 40] [--seeds 0 1 2]
"""

from __future__ import annotations

import argparse
import time
import warnings
from pathlib import Path

from common import machine_facts
from rewardprop.data.mask import mask_rewards, score_rewards
from rewardprop.envs import make_dataset
from rewardprop.errors import DegenerateInputWarning
from rewardprop.propagator import RewardPropagator
from rewardprop.threads import set_threads
from runner import CsvTable

RESULTS = Path(__file__).parent / "results"
TASKS = ("metaworld/drawer-open-v3", "metaworld/hammer-v3", "metaworld/button-press-v3")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--ratio", type=float, default=0.1)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1])
    ap.add_argument("--tasks", nargs="+", default=list(TASKS))
    args = ap.parse_args()
    set_threads(1)
    RESULTS.mkdir(exist_ok=True)
    csv_path = RESULTS / "core_accuracy.csv"
    table = results_table(csv_path)
    rows = table.read()
    done = {(r["task"], int(r["seed"])) for r in rows if r["mode"] == "sparse_exact_weights"}
    for task in args.tasks:
        if all((task, seed) in done for seed in args.seeds):
            continue
        data = make_dataset(task, args.episodes, seed=0)
        for seed in args.seeds:
            if (task, seed) in done:
                continue  # resumable: finished (task, seed) rows are kept
            masked, truth = mask_rewards(data, args.ratio, seed)
            exact_weights = None
            for mode in ("default", "exact", "sparse_exact_weights"):
                params: dict[str, object] = {"random_state": seed}
                if mode == "exact":
                    # one fold: each extra fold is another dense O(Z^3) solve
                    params.update(exact=True, validation_folds=1)
                if mode == "sparse_exact_weights":
                    # the k-NN truncation alone: the sparse graph with exact mode's weights
                    params["factor_weights"] = exact_weights
                t0 = time.perf_counter()
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", DegenerateInputWarning)
                    m = RewardPropagator(**params).fit(masked)  # type: ignore[arg-type]
                if mode == "exact":
                    exact_weights = m.factor_weights_
                seconds = time.perf_counter() - t0
                s = score_rewards(m.transduction_, truth)
                rows.append(
                    {
                        "task": task,
                        "seed": seed,
                        "mode": mode,
                        "n": len(data),
                        "n_labelled": masked.n_labelled,
                        "mse_hidden": s["mse"],
                        "pearson_hidden": s["pearson"],
                        "mse_held_out": m.validation_["mse"],
                        "n_held_out": m.validation_["n"],
                        "estimate_ratio": m.validation_["mse"] / s["mse"],
                        "seconds": seconds,
                    }
                )
                print(
                    {k: (round(v, 4) if isinstance(v, float) else v) for k, v in rows[-1].items()},
                    flush=True,
                )
            for row in rows[-3:]:  # the three modes of this (task, seed)
                table.append(row)
    write_markdown(rows, args)


#: the columns of core_accuracy.csv
COLUMNS = (
    "task",
    "seed",
    "mode",
    "n",
    "n_labelled",
    "mse_hidden",
    "pearson_hidden",
    "mse_held_out",
    "n_held_out",
    "estimate_ratio",
    "seconds",
)


def results_table(path: Path) -> CsvTable:
    """core_accuracy.csv: three rows (the modes) per finished (task, seed)."""
    ints = dict.fromkeys(("seed", "n", "n_labelled", "n_held_out"), int)
    floats = ("mse_hidden", "pearson_hidden", "mse_held_out", "estimate_ratio", "seconds")
    return CsvTable(path, COLUMNS, types={**ints, **dict.fromkeys(floats, float)})


def write_markdown(rows: list[dict[str, object]], args: argparse.Namespace) -> None:
    lines = [
        "# Default sparse path against exact mode on Meta-World",
        "",
        f"Command: `.venv/bin/python bench/core_accuracy.py --episodes {args.episodes} "
        f"--ratio {args.ratio} --seeds {' '.join(map(str, args.seeds))}`",
        "",
        f"Machine: {machine_facts(1)}.",
        "",
        "`default`: the sparse default end to end (its own learned weights). `exact`: the dense "
        "paper-faithful computation (its own weights, trained on the full labelled graph; one "
        "held-out fold, since each fold is another dense solve). "
        "`sparse, exact weights`: the sparse k = 32 graph with exact mode's weights, i.e. the "
        "cost of the neighbour truncation alone. Held-out: the estimate the default prints.",
        "",
        "| task | seed | Z | labels | default MSE | exact MSE | default / exact | "
        "sparse, exact weights / exact | held-out MSE | held-out / true | default s | exact s |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    by_key: dict[tuple[object, object], dict[str, dict[str, object]]] = {}
    for r in rows:
        by_key.setdefault((r["task"], r["seed"]), {})[str(r["mode"])] = r
    for (task, seed), modes in by_key.items():
        d, e, w = modes["default"], modes["exact"], modes["sparse_exact_weights"]
        exact_mse = float(e["mse_hidden"])  # type: ignore[arg-type]
        lines.append(
            f"| {task} | {seed} | {d['n']} | {d['n_labelled']} | {d['mse_hidden']:.4f} | "
            f"{exact_mse:.4f} | {float(d['mse_hidden']) / exact_mse:.3f} | "  # type: ignore[arg-type]
            f"{float(w['mse_hidden']) / exact_mse:.3f} | "  # type: ignore[arg-type]
            f"{d['mse_held_out']:.4f} | {d['estimate_ratio']:.2f} | {d['seconds']:.1f} | "
            f"{e['seconds']:.1f} |"
        )
    (RESULTS / "core_accuracy.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
