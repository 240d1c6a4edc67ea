"""Variants of the default beyond ``FULL_STACK_MAX``, each refitted on the scale-accuracy
study's inputs (its ``scale_accuracy_work`` files, made by bench/scale_accuracy.py) and
compared with that study's default row for the same task, size, ratio and mask.

* ``default/refit``: the networks refitted on every label with one seed (``final="refit"``).
  Its rows are the study's default rows of commits 2863ba0 to a77f00f, copied here when the
  default became the bag (they were made by bench/scale_accuracy.py itself).
* ``default/bag``: the networks' answer the mean of their fold fits (``final="bag"``), run
  by this script at 4e58dc5 before it became the default there.
* ``default/+phi_gcn``: TRAIN, the MLP and Phi_GCN (over the trajectory edges, with the
  next state) beyond ``FULL_STACK_MAX`` (not ``phi_gcn/graph``), run at d2e103e with
  Phi_GCN kept there by a patch of the size rules. Up to ``stack.sizes.TRAJECTORY_GCN_MAX``
  this is the default's own plan, so the variant needs no patch.

Rows are appended to ``bench/results/large_variants.csv`` as they finish; a rerun skips
the finished ones. An experiment behind ``docs/decisions.md#size-limits``.

    .venv/bin/python bench/experiments/large_variants.py --variants default/+phi_gcn \\
        --tasks dmc/cheetah-run metaworld/drawer-open-v3 metaworld/hammer-v3 dmc/humanoid-run
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from runner import CsvTable
from scale_accuracy import COLUMNS, key, make_input, run_one
from scale_accuracy import table as study_table

RESULTS = Path(__file__).resolve().parents[1] / "results"
CSV = RESULTS / "large_variants.csv"
#: the variants this script runs: name to (``make_method`` name, parameters)
VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "default/bag": ("stack", {"final": "bag"}),
    "default/+phi_gcn": ("stack", {"members": ("train/prior", "mlp", "phi_gcn")}),
}


def report(rows: list[dict[str, Any]]) -> None:
    """Each variant's MSE and estimate against the study's default row of the same input."""
    study = {key(r)[:4]: r for r in study_table().read() if r["method"] == "default"}
    cols = ("task", "Z", "ratio", "mask", "variant", "MSE / default's", "estimate / true")
    print("| " + " | ".join((*cols, "s (default s)")) + " |")
    print("|---|---|---|---|---|---|---|---|")
    for r in sorted(rows, key=lambda r: (key(r)[:4], r["method"])):
        base = study.get(key(r)[:4])
        if base is None or r["status"] != "ok":
            continue
        mse, est = float(r["mse"]), float(r["estimate_mse"])
        print(
            f"| {r['task']} | {int(r['transitions']):,} | {r['label_ratio']} | {r['mask']} | "
            f"{r['method']} | {mse / float(base['mse']):.3f} | {est / mse:.2f} | "
            f"{float(r['fit_s']):.1f} ({float(base['fit_s']):.1f}) |"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=["metaworld/hammer-v3", "dmc/humanoid-run"])
    ap.add_argument("--sizes", nargs="+", type=int, default=[100_000])
    ap.add_argument("--ratios", nargs="+", type=float, default=[0.1, 0.01])
    ap.add_argument("--masks", nargs="+", type=int, default=[0, 1])
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args()
    table = CsvTable(CSV, COLUMNS, key=key)
    done = {key(r) for r in table.read()}
    jobs = [
        (task, z, float(ratio), mask, v)
        for v in args.variants
        for task in args.tasks
        for z in args.sizes
        for ratio in args.ratios
        for mask in args.masks
    ]
    for task, z, ratio, mask, v in [] if args.report_only else jobs:
        if (task, z, ratio, mask, v) in done:
            continue
        make_input(task, z, ratio, mask)
        row = run_one(task, z, ratio, mask, v, VARIANTS)
        table.append(row)
        print(row["task"], z, ratio, mask, v, row["mse"], row["fit_s"], flush=True)
    report(table.read())


if __name__ == "__main__":
    main()
