"""The stack's answer for the networks beyond ``FULL_STACK_MAX``: refitted on every label
(``final="refit"``, one seed there) against the mean of their fold fits (``final="bag"``),
which is what the nested estimate scores.

Refits the default with ``final="bag"`` on the scale-accuracy study's inputs (its
``scale_accuracy_work`` files, made by bench/scale_accuracy.py) and compares with that study's
default rows (``final="refit"``) for the same task, size, ratio and mask. Rows are appended to
``bench/results/large_final.csv`` as they finish; a rerun skips the finished ones.

An experiment behind one decision (``docs/decisions.md#refit-and-seeds``).

    .venv/bin/python bench/experiments/large_final.py --tasks metaworld/hammer-v3 \\
        dmc/humanoid-run --sizes 100000 --ratios 0.1 0.01 --masks 0 1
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
CSV = RESULTS / "large_final.csv"
#: the variants: name to (``make_method`` name, parameters)
VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    "default/bag": ("stack", {"final": "bag"}),
}


def report(rows: list[dict[str, Any]]) -> None:
    """Each variant's MSE and estimate against the study's default row of the same input."""
    study = {key(r)[:4]: r for r in study_table().read() if r["method"] == "default"}
    print("| task | Z | ratio | mask | variant | MSE / refit's | estimate / true | s (refit s) |")
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        base = study.get(key(r)[:4])
        if base is None or r["status"] != "ok":
            continue
        mse, est = float(r["mse"]), float(r["estimate_mse"])
        print(
            f"| {r['task']} | {int(r['transitions']):,} | {r['label_ratio']} | {r['mask']} | "
            f"{r['method']} | {mse / float(base['mse']):.3f} | {est / mse:.2f} "
            f"(refit {float(base['estimate_mse']) / float(base['mse']):.2f}) | "
            f"{float(r['fit_s']):.1f} ({float(base['fit_s']):.1f}) |"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=["metaworld/hammer-v3", "dmc/humanoid-run"])
    ap.add_argument("--sizes", nargs="+", type=int, default=[100_000])
    ap.add_argument("--ratios", nargs="+", type=float, default=[0.1, 0.01])
    ap.add_argument("--masks", nargs="+", type=int, default=[0, 1])
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    args = ap.parse_args()
    table = CsvTable(CSV, COLUMNS, key=key)
    done = {key(r) for r in table.read()}
    for task in args.tasks:
        for z in args.sizes:
            for ratio in args.ratios:
                for mask in args.masks:
                    for v in args.variants:
                        if (task, z, float(ratio), mask, v) in done:
                            continue
                        make_input(task, z, ratio, mask)
                        row = run_one(task, z, ratio, mask, v, VARIANTS)
                        table.append(row)
                        print(row["task"], z, ratio, mask, v, row["mse"], flush=True)
    report(table.read())


if __name__ == "__main__":
    main()
