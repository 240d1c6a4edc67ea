"""Wall time of fit plus inference at 100k transitions of 43 columns (39 state + 4 action),
10 % labels, on real Meta-World data, with the default RewardPropagator.

    .venv/bin/python bench/infer_speed.py [--episodes 200] [--repeats 2]

The dataset is generated once into bench/data/ (not committed). Results go to
bench/results/infer_speed.{csv,md}.
"""

from __future__ import annotations

import argparse
import csv
import time
import warnings
from pathlib import Path

from common import machine_facts, markdown_table, peak_rss_gib
from rewardprop.data.io import read_dataset, write_dataset
from rewardprop.data.mask import mask_rewards, score_rewards
from rewardprop.envs import make_dataset
from rewardprop.errors import DegenerateInputWarning
from rewardprop.propagator import RewardPropagator
from rewardprop.threads import set_threads

HERE = Path(__file__).parent
TASK = "metaworld/drawer-open-v3"


def dataset(episodes: int) -> Path:
    path = HERE / "data" / f"{TASK.replace('/', '_')}_{episodes}ep.npz"
    if not path.exists():
        path.parent.mkdir(exist_ok=True)
        write_dataset(make_dataset(TASK, episodes, seed=0), path)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--ratio", type=float, default=0.1)
    ap.add_argument("--repeats", type=int, default=2)
    args = ap.parse_args()
    set_threads(1)
    data = read_dataset(dataset(args.episodes))
    masked, truth = mask_rewards(data, args.ratio, seed=0)
    rows = []
    for rep in range(args.repeats):
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DegenerateInputWarning)
            model = RewardPropagator(random_state=rep).fit(masked)
        filled = model.transform(masked)
        seconds = time.perf_counter() - t0
        s = score_rewards(model.transduction_, truth)
        stages = model.diagnostics_["seconds"]
        rows.append(
            {
                "repeat": rep,
                "n": len(data),
                "columns": data.obs_dim + data.act_dim,
                "n_labelled": masked.n_labelled,
                "fit_plus_infer_s": round(seconds, 2),
                **{f"{k}_s": round(v, 2) for k, v in stages.items()},
                "solver": model.solver_,
                "n_iter": model.n_iter_,
                "residual": model.residual_,
                "mse_hidden": s["mse"],
                "mse_held_out": model.validation_["mse"],
                "peak_rss_mib": round(peak_rss_gib() * 1024),
            }
        )
        assert len(filled) == len(data)
        print(rows[-1], flush=True)
    out = HERE / "results"
    out.mkdir(exist_ok=True)
    with (out / "infer_speed.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    cols = list(rows[0])
    lines = [
        "# Fit plus inference at 100k transitions",
        "",
        f"Command: `.venv/bin/python bench/infer_speed.py --episodes {args.episodes} "
        f"--ratio {args.ratio} --repeats {args.repeats}`",
        "",
        f"Data: {TASK}, {args.episodes} episodes of the scripted-expert mixture "
        f"({len(data):,} transitions, {data.obs_dim}+{data.act_dim} columns), "
        f"{args.ratio:.0%} of rewards kept.",
        "",
        f"Machine: {machine_facts(1)}.",
        "",
        "Stage columns are seconds; `graph_s` includes `neighbours_s` (the graph's k-NN search).",
        "",
        *markdown_table(rows, cols),
    ]
    (out / "infer_speed.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
