"""Accuracy and cost of the default against the single methods as the dataset grows past the
stack's ``FULL_STACK_MAX``: tasks x sizes x label ratios x masks x methods.

Each row is one fit, read to write (read the masked file, fit, write the filled file), in its
own process so that its peak RSS (VmHWM) is its own, with the MSE and Pearson r on the hidden
rewards, the method's own held-out estimate, the stack's choice and what it left out, the
load average when the row started (``os.getloadavg``: other work on the machine inflates the
seconds) and the machine and commit. The data are the first Z transitions of a task's pool
(``bench/scale.py``'s, generated once into bench/data/, not committed); the mask is drawn
with the mask seed, which also seeds the method. Rows go to
bench/results/scale_accuracy.csv (resumable: finished keys are skipped); the report,
``scale_accuracy.md`` with its plot and ``docs/benchmarks/scale_accuracy.md``, is written by
bench/scale_accuracy_report.py after every run.

    .venv/bin/python bench/scale_accuracy.py --tasks metaworld/hammer-v3 dmc/humanoid-run \\
        --sizes 100000 --ratios 0.1 0.01 --masks 0
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import warnings
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from common import code_version, cpu_model, peak_rss_gib
from runner import RESULT_PREFIX, CsvTable, emit_result, run_jobs
from scale import make_pool, pool_prefix

HERE = Path(__file__).parent
CSV = HERE / "results" / "scale_accuracy.csv"
WORK = HERE / "data" / "scale_accuracy_work"
#: the methods compared: name to (``make_method`` name, parameters)
METHODS: dict[str, tuple[str, dict[str, Any]]] = {
    "default": ("stack", {}),
    "train": ("train", {}),
    "train+next": ("train", {"next_observations": True}),
    "mlp": ("mlp", {}),
    "mlp+next": ("mlp", {"next_observations": True}),
    "phi_gcn": ("phi_gcn", {}),
    "phi_gcn+next": ("phi_gcn", {"next_observations": True}),
    "knn": ("knn", {}),
}
COLUMNS = (
    "task",
    "transitions",
    "label_ratio",
    "mask",
    "method",
    "status",
    "mse",
    "pearson",
    "estimate_mse",
    "chosen",
    "members",
    "left_out",
    "seconds",
    "fit_s",
    "peak_rss_gib",
    "load_at_start",
    "machine",
    "code",
)


def key(row: Any) -> tuple[str, int, float, int, str]:
    return (
        str(row["task"]),
        int(row["transitions"]),
        float(row["label_ratio"]),
        int(row["mask"]),
        str(row["method"]),
    )


def table() -> CsvTable:
    return CsvTable(CSV, COLUMNS, key=key)


def paths(task: str, z: int, ratio: float, mask: int) -> tuple[Path, Path]:
    tag = f"{task.replace('/', '_')}_{z}_{ratio:g}_{mask}"
    return WORK / f"in_{tag}.npz", WORK / f"truth_{tag}.npz"


def make_input(task: str, z: int, ratio: float, mask: int) -> None:
    """The first ``z`` transitions of the task's pool, ``ratio`` of their rewards kept (mask
    drawn with ``mask``), and the hidden rewards, written once."""
    from rewardprop.data.io import write_dataset
    from rewardprop.data.mask import mask_rewards

    src, truth = paths(task, z, ratio, mask)
    if src.exists():
        return
    WORK.mkdir(parents=True, exist_ok=True)
    masked, hidden = mask_rewards(pool_prefix(make_pool(task, z), z), ratio, seed=mask)
    write_dataset(masked, src)
    np.savez(truth, **hidden)


def run_one(
    task: str,
    z: int,
    ratio: float,
    mask: int,
    method: str,
    methods: dict[str, tuple[str, dict[str, Any]]] = METHODS,
) -> dict[str, Any]:
    """In a fresh process: read, fit, write, then score against the hidden rewards
    (``methods``: the method names, ``METHODS`` or an experiment's own)."""
    from rewardprop.data.io import read_dataset, write_dataset
    from rewardprop.data.mask import score_rewards
    from rewardprop.study import fit_scored

    load = os.getloadavg()[0]
    code = code_version()
    src, truth_path = paths(task, z, ratio, mask)
    name, params = methods[method]
    t0 = time.perf_counter()
    data = read_dataset(src)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fitted = fit_scored(data, None, name, mask, params)
    model = fitted.model
    write_dataset(model.transform(data), WORK / f"out_{os.getpid()}.npz")
    seconds = time.perf_counter() - t0
    (WORK / f"out_{os.getpid()}.npz").unlink()
    with np.load(truth_path) as f:
        score = score_rewards(model.transduction_, {k: f[k] for k in f.files})
    d = getattr(model, "diagnostics_", {})
    return {
        "task": task,
        "transitions": z,
        "label_ratio": ratio,
        "mask": mask,
        "method": method,
        "status": "ok",
        "mse": score["mse"],
        "pearson": score["pearson"],
        "estimate_mse": model.validation_.get("mse", float("nan")),
        "chosen": getattr(model, "chosen_", ""),
        "members": " ".join(d.get("members", [])) if name == "stack" else "",
        "left_out": "; ".join(f"{k}: {v}" for k, v in d.get("left_out", {}).items()),
        "seconds": round(seconds, 2),
        "fit_s": round(fitted.seconds, 2),
        "peak_rss_gib": round(peak_rss_gib(), 3),
        "load_at_start": round(load, 2),
        "machine": cpu_model(),
        "code": code,
    }


def child(job: tuple[str, int, float, int, str], limit: int) -> dict[str, Any]:
    """One row in its own process; a row past ``limit`` seconds is recorded as a timeout."""
    task, z, ratio, mask, method = job
    make_input(task, z, ratio, mask)
    cmd = [sys.executable, __file__, "--one", task, str(z), str(ratio), str(mask), method]
    load = os.getloadavg()[0]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=limit, check=False)
    except subprocess.TimeoutExpired:
        return {
            "task": task, "transitions": z, "label_ratio": ratio, "mask": mask,
            "method": method, "status": f"timeout {limit} s", "seconds": limit,
            "load_at_start": round(load, 2), "machine": cpu_model(), "code": code_version(),
        }  # fmt: skip
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith(RESULT_PREFIX)]
    if proc.returncode != 0 or not lines:
        print(proc.stdout[-2000:], proc.stderr[-4000:], file=sys.stderr)
        raise SystemExit(f"{job} failed")
    row: dict[str, Any] = json.loads(lines[-1].removeprefix(RESULT_PREFIX))
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=["metaworld/hammer-v3", "dmc/humanoid-run"])
    ap.add_argument("--sizes", nargs="+", type=int, default=[100_000])
    ap.add_argument("--ratios", nargs="+", type=float, default=[0.1, 0.01])
    ap.add_argument("--masks", nargs="+", type=int, default=[0])
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    ap.add_argument("--limit", type=int, default=1800, help="seconds per row before timeout")
    ap.add_argument("--one", nargs=5, help=argparse.SUPPRESS)
    ap.add_argument("--report-only", action="store_true")
    args = ap.parse_args()
    if args.one:
        task, z, ratio, mask, method = args.one
        emit_result(run_one(task, int(z), float(ratio), int(mask), method))
        return
    from scale_accuracy_report import write_report

    out = table()
    if not args.report_only:
        done = out.finished_keys()
        jobs = [
            (task, z, ratio, mask, method)
            for task in args.tasks
            for z in args.sizes
            for ratio in args.ratios
            for mask in args.masks
            for method in args.methods
        ]
        todo = [j for j in jobs if key(dict(zip(COLUMNS[:5], j, strict=True))) not in done]

        def record(job: Any, row: dict[str, Any]) -> None:
            out.append(row)
            print(row, flush=True)

        # one row at a time: rows running side by side would share the 2 cores
        run_jobs(todo, partial(child, limit=args.limit), record, workers=1)
    write_report(out.read())


if __name__ == "__main__":
    main()
