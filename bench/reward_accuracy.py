"""Reward accuracy: TRAIN against every baseline, over label ratios, norms and factorisations.

For each task, one benchmark dataset (``common.study_dataset``: the scripted-expert or SAC
behaviour mixture, ``--transitions`` transitions) is masked to each label ratio with each seed
(the seed draws the mask and seeds the method), every method fills the hidden rewards, and the
MSE and Pearson r on the hidden transitions are recorded. Jobs:

* ``grid``: every method at every ratio and seed (norm 2, factorisation method1);
* ``ablation``: TRAIN at 10 % over norms 1, 1.5, 2.5 and factorisations method2-4;
* ``options``: TRAIN at 10 % with each improvement option against the paper-faithful default,
  written to ``reward_accuracy_options.csv`` (its own ``option`` column).

Resumable: rows already in the CSV files are skipped. Writes
``bench/results/reward_accuracy{.csv,_options.csv,_diagnostics.csv,.md}`` and PNG plots.

    .venv/bin/python bench/reward_accuracy.py --workers 2
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import os
import sys
import time
import warnings
from collections import defaultdict
from collections.abc import Iterable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any

import numpy as np

from common import DATA, machine_facts, markdown_table, study_dataset

RESULTS = Path(__file__).parent / "results"
CSV_MAIN = RESULTS / "reward_accuracy.csv"
CSV_OPTIONS = RESULTS / "reward_accuracy_options.csv"
CSV_DIAG = RESULTS / "reward_accuracy_diagnostics.csv"
PREDS = DATA / "accuracy_preds"
TRANSITIONS = 10_000

METAWORLD = (
    "hammer-v3",
    "button-press-v3",
    "sweep-into-v3",
    "drawer-open-v3",
    "door-open-v3",
    "window-open-v3",
    "reach-v3",
    "push-v3",
    "coffee-button-v3",
    "plate-slide-v3",
)
DMC = ("cheetah-run", "walker-walk", "fish-swim", "humanoid-run", "cartpole-swingup")
TASKS = tuple(f"metaworld/{t}" for t in METAWORLD) + tuple(f"dmc/{t}" for t in DMC)
METHODS = ("train", "knn", "mlp", "gaussian_lp", "zero", "tgr", "phi_gcn")
RATIOS = (0.01, 0.05, 0.1, 0.15, 0.2)
NORMS = (1.0, 1.5, 2.0, 2.5)
FACTORISATIONS = ("method1", "method2", "method3", "method4")

#: improvement options of TRAIN (parameters on top of the paper-faithful default)
OPTIONS: dict[str, dict[str, Any]] = {
    "default": {},
    "scale_search": {"scale_search": True},
    "episode_edges": {"episode_edges": True},
    "next_obs": {"next_observations": True},
    "k16": {"k": 16},
    "k64": {"k": 64},
    "preset_blocks": {"factors": "preset"},
    "mlp_f": {"f": "mlp"},
    # with one factor per column every factor is 1-D and the p-norm of a 1-D difference is
    # |x| for every p; the norm only matters for multi-column factors such as the presets
    "preset_blocks_p1": {"factors": "preset", "norm": 1.0},
    "preset_blocks_p1.5": {"factors": "preset", "norm": 1.5},
    "preset_blocks_p2.5": {"factors": "preset", "norm": 2.5},
}
#: options too slow for every mask: run on the first seed only
FIRST_SEED_ONLY = ("mlp_f",)

#: how the committed results were made (the script is resumable, so they came in steps)
RUN_NOTE = (
    "The committed rows came in three steps: `--workers 2 --jobs grid ablation` (the grid; "
    "stopped during the ablation), then, after two solver changes (GMRES before the sparse LU, "
    "then only when it reaches the full tolerance), every ablation row again and the options "
    "with `--workers 2 --jobs ablation options`, humanoid-run left out of the options (its "
    "10k graph is ill-conditioned and each fit spends about a minute in the exact "
    "factorisation; its ablation rows are partial), and `--markdown-only` for this file. "
    "The solutions do not depend on the solver beyond its tolerance; the `seconds` of grid "
    "rows on dm_control tasks include the slower sparse LU of the time."
)

COLS = (
    "task",
    "method",
    "label_ratio",
    "seed",
    "norm",
    "factorization",
    "mse",
    "pearson",
    "n_labelled",
    "n_unlabelled",
    "seconds",
)
OPTION_COLS = ("option", *COLS)
DIAG_COLS = (
    "task",
    "label_ratio",
    "seed",
    "norm",
    "factorization",
    "option",
    "heldout_mse",
    "true_mse",
    "bound_violation",
    "given_min",
    "given_max",
    "pred_min",
    "pred_max",
    "residual",
    "n_iter",
    "solver",
    "n_unreachable",
    "theta",
)

Job = dict[str, Any]


# ----------------------------------------------------------------------------------------
def jobs(kind: str, tasks: Iterable[str], ratios: Iterable[float], seeds: list[int]) -> list[Job]:
    out: list[Job] = []
    for task in tasks:
        for seed in seeds:
            if kind == "grid":
                for ratio in ratios:
                    for m in METHODS:
                        out.append(_job(task, m, ratio, seed))
            elif kind == "ablation":
                for norm in NORMS:
                    if norm != 2.0:
                        out.append(_job(task, "train", 0.1, seed, norm=norm))
                for fac in FACTORISATIONS[1:]:
                    out.append(_job(task, "train", 0.1, seed, factorization=fac))
            elif kind == "options":
                for name in OPTIONS:
                    if name not in FIRST_SEED_ONLY or seed == min(seeds):
                        norm = float(OPTIONS[name].get("norm", 2.0))
                        out.append(_job(task, "train", 0.1, seed, norm=norm, option=name))
    return out


def _job(
    task: str,
    method: str,
    ratio: float,
    seed: int,
    norm: float = 2.0,
    factorization: str = "method1",
    option: str | None = None,
) -> Job:
    return {
        "task": task,
        "method": method,
        "label_ratio": ratio,
        "seed": seed,
        "norm": norm,
        "factorization": factorization,
        "option": option,
    }


def key(row: dict[str, Any]) -> tuple[str, ...]:
    parts = [str(row["task"]), str(row["method"]), f"{float(row['label_ratio']):g}"]
    parts += [str(int(row["seed"])), f"{float(row['norm']):g}", str(row["factorization"])]
    if row.get("option"):
        parts.append(str(row["option"]))
    return tuple(parts)


# ----------------------------------------------------------------------------------------
_DATASETS: dict[str, Any] = {}


def _init_worker() -> None:
    from rewardprop.threads import set_threads

    set_threads(1)
    try:
        import faiss

        faiss.omp_set_num_threads(1)
    except ImportError:
        pass
    warnings.simplefilter("ignore")


def run_job(job: Job, transitions: int) -> tuple[Job, dict[str, Any], dict[str, Any] | None]:
    from rewardprop.baselines import make_method
    from rewardprop.data.mask import mask_rewards, score_rewards

    task = job["task"]
    if task not in _DATASETS:
        _DATASETS[task] = study_dataset(task, transitions)
    data = _DATASETS[task]
    seed = int(job["seed"])
    masked, truth = mask_rewards(data, float(job["label_ratio"]), seed=seed)
    params: dict[str, Any] = {}
    if job["method"] == "train":
        # one held-out fold: the estimate is kept as a diagnostic, five would triple the solves
        params = {
            # the package default splits per column; methodN keeps that split scheme
            "factors": f"columns:{job['factorization']}",
            "validation_folds": 1,
            **OPTIONS[job["option"] or "default"],
            "norm": job["norm"],
        }
    est = make_method(job["method"], random_state=seed, **params)
    if job["method"] != "train":
        est.validation_fraction = 0.0  # the study scores the hidden rewards directly
    start = time.perf_counter()
    est.fit(masked)
    seconds = time.perf_counter() - start
    pred = np.asarray(est.transduction_, dtype=np.float64)
    score = score_rewards(pred, truth)
    lab = truth["labelled"]
    row = {
        **{c: job[c] for c in ("task", "method", "label_ratio", "seed", "norm", "factorization")},
        "option": job["option"],
        "mse": score["mse"],
        "pearson": score["pearson"],
        "n_labelled": int(lab.sum()),
        "n_unlabelled": int((~lab).sum()),
        "seconds": round(seconds, 3),
    }
    diag = None
    hidden = truth["hidden"]
    if job["method"] == "train":
        given = truth["rewards"][lab]
        d = est.diagnostics_
        diag = {
            **{c: job[c] for c in ("task", "label_ratio", "seed", "norm", "factorization")},
            "option": job["option"] or "",
            "heldout_mse": est.validation_["mse"],
            "true_mse": score["mse"],
            "bound_violation": d.get("max_bound_violation", float("nan")),
            "given_min": float(given.min()),
            "given_max": float(given.max()),
            "pred_min": float(pred[hidden].min()),
            "pred_max": float(pred[hidden].max()),
            "residual": est.residual_,
            "n_iter": est.n_iter_,
            "solver": est.solver_,
            "n_unreachable": est.n_unreachable_,
            "theta": json.dumps({k: round(v, 4) for k, v in est.factor_weights_.items()}),
        }
    first = job["label_ratio"] == 0.1 and seed == 0 and job["norm"] == 2.0
    if first and not job["option"] and job["factorization"] == "method1":
        PREDS.mkdir(parents=True, exist_ok=True)
        name = f"{task.replace('/', '_')}_{job['method']}.npz"
        np.savez(PREDS / name, pred=pred[hidden], true=truth["rewards"][hidden])
    return job, row, diag


# ----------------------------------------------------------------------------------------
def read_csv(path: Path) -> list[dict[str, Any]]:
    if not path.exists():
        return []
    with path.open() as fh:
        return list(csv.DictReader(fh))


def append_row(path: Path, cols: tuple[str, ...], row: dict[str, Any]) -> None:
    new = not path.exists()
    with path.open("a", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols, extrasaction="ignore")
        if new:
            w.writeheader()
        w.writerow(row)
        fh.flush()
        os.fsync(fh.fileno())


def run(todo: list[Job], transitions: int, workers: int) -> None:
    done = 0
    t0 = time.perf_counter()
    with ProcessPoolExecutor(workers, initializer=_init_worker) as pool:
        pending = set()
        it: Iterator[Job] = iter(todo)
        for job in it:
            pending.add(pool.submit(run_job, job, transitions))
            if len(pending) >= 2 * workers:
                break
        while pending:
            finished, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in finished:
                job, row, diag = fut.result()
                append_row(
                    CSV_OPTIONS if job["option"] else CSV_MAIN,
                    OPTION_COLS if job["option"] else COLS,
                    row,
                )
                if diag is not None:
                    append_row(CSV_DIAG, DIAG_COLS, diag)
                done += 1
                el = time.perf_counter() - t0
                print(
                    f"[{done}/{len(todo)} {el:.0f}s] {job['task']} {job['method']} "
                    f"r={job['label_ratio']} s={job['seed']} p={job['norm']} "
                    f"{job['factorization']} {job['option'] or ''}: mse {row['mse']:.4g} "
                    f"({row['seconds']:.1f}s)",
                    flush=True,
                )
                nxt = next(it, None)
                if nxt is not None:
                    pending.add(pool.submit(run_job, nxt, transitions))


# ----------------------------------------------------------------------------------------
def _num(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    out = []
    for r in rows:
        r = dict(r)
        for c in ("label_ratio", "norm", "mse", "pearson", "seconds"):
            r[c] = float(r[c])
        r["seed"] = int(r["seed"])
        out.append(r)
    return out


def _short(task: str) -> str:
    return task.split("/", 1)[1].removesuffix("-v3")


def _mean_std(values: list[float]) -> tuple[float, float]:
    a = np.asarray(values, dtype=np.float64)
    return float(a.mean()), float(a.std())


def summarise(tasks: list[str], args: argparse.Namespace) -> None:
    from rewardprop.plots import plot_heatmap, plot_pred_vs_true

    rows = _num(read_csv(CSV_MAIN))
    opt_rows = _num(read_csv(CSV_OPTIONS))
    diag = read_csv(CSV_DIAG)
    tasks = [t for t in tasks if any(r["task"] == t for r in rows)]
    if not tasks:
        return
    by: dict[tuple[Any, ...], list[float]] = defaultdict(list)
    pear: dict[tuple[Any, ...], list[float]] = defaultdict(list)
    secs: dict[str, list[float]] = defaultdict(list)
    for r in rows:
        k = (r["task"], r["method"], r["label_ratio"], r["norm"], r["factorization"])
        by[k].append(r["mse"])
        pear[k].append(r["pearson"])
        if r["norm"] == 2.0 and r["factorization"] == "method1":
            secs[r["method"]].append(r["seconds"])
    var = {}
    for t in tasks:
        f = PREDS / f"{t.replace('/', '_')}_zero.npz"
        var[t] = float(np.var(np.load(f)["true"])) if f.exists() else float("nan")

    lines = [
        "# Reward accuracy: TRAIN against the baselines",
        "",
        f"Machine: {machine_facts(1)}; {args.workers} worker processes.",
        "",
        "Command: `.venv/bin/python bench/reward_accuracy.py "
        + " ".join(sys.argv[1:]).replace("--markdown-only", "").strip()
        + "`",
        "",
        RUN_NOTE,
        "",
        f"Data: one dataset per task from `make-dataset`'s behaviour mixture, {args.transitions} "
        "transitions each (Meta-World: scripted experts with the noise mixture; dm_control: the "
        "SAC checkpoints). Each seed draws a different label mask and seeds the method. MSE on "
        "the hidden rewards, mean ± std over seeds. TRAIN: the package default, which is "
        "the paper's method (norm 2, Method 1 with one factor per state and per action "
        "column, linear f, k = 32), one held-out fold; Methods 2-4 keep the per-column split. "
        "Baselines run on the same masks.",
        "",
    ]
    # ---- 10 % comparison table
    ratio = 0.1
    wins = 0
    head = ["task", "Var(r)", *METHODS, "best"]
    table = []
    losses = []
    for t in tasks:
        row: dict[str, Any] = {"task": _short(t), "Var(r)": var[t]}
        means = {}
        for m in METHODS:
            v = by.get((t, m, ratio, 2.0, "method1"))
            if v:
                mu, sd = _mean_std(v)
                means[m] = mu
                row[m] = f"{mu:.4g} ± {sd:.2g}"
        if means:
            best = min(means, key=lambda m: means[m])
            row["best"] = best
            row[best] = f"**{row[best]}**"
            if best == "train":
                wins += 1
            elif "train" in means:
                losses.append((t, best, means["train"] / means[best]))
        table.append(row)
    lines += [
        f"## Every method at 10 % labels (MSE, mean ± std over {len(args.seeds)} masks)",
        "",
        *markdown_table(table, head),
        "",
        f"TRAIN has the lowest MSE on **{wins} of {len(tasks)}** tasks "
        f"(goal: at least {int(np.ceil(0.8 * len(tasks)))}).",
    ]
    if losses:
        lines.append(
            "Where it loses: "
            + "; ".join(f"{_short(t)} to {b} (TRAIN/best = {q:.2f})" for t, b, q in losses)
            + "."
        )
    lines.append("")
    # ---- wins per ratio
    ratios = sorted({r["label_ratio"] for r in rows if r["method"] == "train"})
    win_rows = []
    for q in ratios:
        counts: dict[str, int] = defaultdict(int)
        for t in tasks:
            means = {
                m: float(np.mean(by[(t, m, q, 2.0, "method1")]))
                for m in METHODS
                if by.get((t, m, q, 2.0, "method1"))
            }
            if means:
                counts[min(means, key=lambda m: means[m])] += 1
        win_rows.append({"label ratio": f"{q:.0%}", **{m: counts.get(m, 0) for m in METHODS}})
    lines += [
        "## Tasks won by each method, per label ratio",
        "",
        *markdown_table(win_rows, ["label ratio", *METHODS]),
        "",
        "Mean fit time per run (s): "
        + ", ".join(f"{m} {np.mean(secs[m]):.1f}" for m in METHODS if secs.get(m))
        + ".",
        "",
    ]
    # ---- TRAIN by ratio
    rel, ratio_rows = _train_grid(
        tasks, by, var, [(f"{q:.0%}", (q, 2.0, "method1")) for q in ratios]
    )
    lines += [
        "## TRAIN by label ratio (MSE)",
        "",
        *markdown_table(ratio_rows, ["task", *(f"{q:.0%}" for q in ratios)]),
        "",
    ]
    plot_heatmap(
        RESULTS / "reward_accuracy_ratio_heatmap.png",
        rel,
        [_short(t) for t in tasks],
        [f"{q:.0%}" for q in ratios],
        "TRAIN: MSE / Var(true reward), by task and label ratio",
        "label ratio",
        log=True,
    )
    # ---- norms and factorisations
    norm_heat, norm_rows = _train_grid(
        tasks, by, var, [(f"p={p:g}", (0.1, p, "method1")) for p in NORMS]
    )
    fac_heat, fac_rows = _train_grid(
        tasks, by, var, [(fac, (0.1, 2.0, fac)) for fac in FACTORISATIONS]
    )
    abl_rows = [{**a, **b} for a, b in zip(norm_rows, fac_rows, strict=True)]
    lines += [
        "## TRAIN at 10 % by norm and by factorisation (MSE)",
        "",
        *markdown_table(abl_rows, ["task", *(f"p={p:g}" for p in NORMS), *FACTORISATIONS]),
        "",
    ]
    plot_heatmap(
        RESULTS / "reward_accuracy_norm_heatmap.png",
        norm_heat,
        [_short(t) for t in tasks],
        [f"p={p:g}" for p in NORMS],
        "TRAIN at 10 %: MSE / Var(true reward), by task and norm",
        "norm",
        log=True,
    )
    plot_heatmap(
        RESULTS / "reward_accuracy_factorisation_heatmap.png",
        fac_heat,
        [_short(t) for t in tasks],
        list(FACTORISATIONS),
        "TRAIN at 10 %: MSE / Var(true reward), by task and factorisation",
        "factorisation",
        log=True,
    )
    # ---- options
    ob: dict[tuple[str, str], list[float]] = defaultdict(list)
    for r in opt_rows:
        ob[(r["task"], r["option"])].append(r["mse"])
    if opt_rows:
        names = [o for o in OPTIONS if any(k[1] == o for k in ob)]
        opt_table = []
        better: dict[str, int] = defaultdict(int)
        worse: dict[str, int] = defaultdict(int)
        for t in tasks:
            orow: dict[str, Any] = {"task": _short(t)}
            base = ob.get((t, "default"))
            for o in names:
                v = ob.get((t, o))
                if v:
                    orow[o] = f"{np.mean(v):.4g}"
                    if base and o != "default" and np.mean(v) < 0.98 * np.mean(base):
                        better[o] += 1
                    if base and o != "default" and np.mean(v) > 1.02 * np.mean(base):
                        worse[o] += 1
            opt_table.append(orow)
        lines += [
            "## Improvement options for TRAIN at 10 % (MSE, mean over masks)",
            "",
            "`default` is the paper-faithful configuration above; each other column changes one "
            "thing (or two, joined by +): `scale_search` picks a global factor for the learned "
            "energy by the held-out labels' error on the whole graph (the fit's leave-one-out "
            "loss only sees the labelled nodes, whose neighbours are far sparser), "
            "`next_obs` adds every state factor again on the next observation, "
            "`episode_edges` adds an edge to the previous and next transition of the same "
            "episode to every node (weighted by the same learned energy), `mlp_f` the "
            "Linear-ReLU-Linear energy (first mask only: it is slow), `k16`/`k64` the neighbour "
            "count, `preset_blocks` the "
            "task's named blocks (Meta-World: hand, gripper, objects, goal; dm_control: the "
            "observation keys) as factors instead of one factor per column.",
            "",
            *markdown_table(opt_table, ["task", *names]),
            "",
            "Tasks on which the option beats the default by more than 2 % (and loses by more "
            "than 2 %): "
            + ", ".join(
                f"{o} {better.get(o, 0)} ({worse.get(o, 0)})" for o in names if o != "default"
            )
            + f" of {len([t for t in tasks if ob.get((t, 'default'))])}.",
            "",
        ]
    # ---- claims
    lines += ["## The paper's claims on our data", ""]
    lines += claims(tasks, by, ratios, var, diag, ob)
    # ---- scatter plots
    for t in tasks:
        preds = {}
        true = None
        for m in METHODS:
            f = PREDS / f"{t.replace('/', '_')}_{m}.npz"
            if f.exists():
                z = np.load(f)
                preds[m] = z["pred"]
                true = z["true"]
        if true is not None and "train" in preds:
            show = {m: preds[m] for m in ("train", "mlp", "knn", "tgr") if m in preds}
            plot_pred_vs_true(
                RESULTS / f"reward_accuracy_scatter_{t.replace('/', '_')}.png",
                true,
                show,
                title=f"{t}, 10 % labels, mask seed 0 (hidden rewards)",
            )
    lines += [
        "Plots: `reward_accuracy_ratio_heatmap.png`, `reward_accuracy_norm_heatmap.png`, "
        "`reward_accuracy_factorisation_heatmap.png`, `reward_accuracy_scatter_<task>.png` "
        "(predicted against true on the hidden rewards, seed 0, 10 %). Heatmap colours (log "
        "scale) and values are MSE divided by the variance of the true rewards so tasks of "
        "different reward scales share one scale; the tables give raw MSE.",
        "",
    ]
    (RESULTS / "reward_accuracy.md").write_text("\n".join(lines) + "\n")


def _train_grid(
    tasks: list[str],
    by: dict[tuple[Any, ...], list[float]],
    var: dict[str, float],
    columns: list[tuple[str, tuple[float, float, str]]],
) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """TRAIN's mean MSE per task and column (label, (ratio, norm, factorisation)): the
    MSE / Var(r) matrix for a heatmap and one table row of raw MSE per task."""
    heat = np.full((len(tasks), len(columns)), np.nan)
    rows = []
    for i, t in enumerate(tasks):
        row: dict[str, Any] = {"task": _short(t)}
        for j, (label, (q, p, fac)) in enumerate(columns):
            v = by.get((t, "train", q, p, fac))
            if v:
                heat[i, j] = np.mean(v) / var[t]
                row[label] = f"{np.mean(v):.4g}"
        rows.append(row)
    return heat, rows


def claims(
    tasks: list[str],
    by: dict[tuple[Any, ...], list[float]],
    ratios: list[float],
    var: dict[str, float],
    diag: list[dict[str, Any]],
    opt: dict[tuple[str, str], list[float]],
) -> list[str]:
    out = []
    # 1. MSE falls with the label ratio
    mono = 0
    drops = []
    for t in tasks:
        m = [
            np.mean(by[(t, "train", q, 2.0, "method1")])
            for q in ratios
            if by.get((t, "train", q, 2.0, "method1"))
        ]
        if len(m) == len(ratios):
            drops.append(m[-1] / m[0])
            if all(b <= a * 1.05 for a, b in itertools.pairwise(m)):
                mono += 1
    if drops:
        out.append(
            f"- **MSE falls as the label ratio grows**: holds on {mono} of {len(drops)} tasks "
            f"monotonically (within 5 % noise); the MSE at {ratios[-1]:.0%} is "
            f"{np.median(drops):.2f}x the MSE at {ratios[0]:.0%} (median over tasks). "
            + (
                "Verdict: confirmed."
                if mono >= 0.8 * len(drops)
                else "Verdict: mostly, not always."
            )
        )
    # 2. the norm matters little
    spreads = []
    for t in tasks:
        m = [
            np.mean(by[(t, "train", 0.1, p, "method1")])
            for p in NORMS
            if by.get((t, "train", 0.1, p, "method1"))
        ]
        if len(m) == len(NORMS):
            spreads.append(max(m) / min(m))
    if spreads:
        best_p = defaultdict(int)
        for t in tasks:
            m = {
                p: np.mean(by[(t, "train", 0.1, p, "method1")])
                for p in NORMS
                if by.get((t, "train", 0.1, p, "method1"))
            }
            if len(m) == len(NORMS):
                best_p[min(m, key=lambda p: m[p])] += 1
        out.append(
            f"- **The norm matters little**: worst/best MSE over p in {list(NORMS)} is "
            f"{np.median(spreads):.2f}x (median over tasks, max {max(spreads):.2f}x); best p: "
            + ", ".join(f"{p:g} on {c}" for p, c in sorted(best_p.items()))
            + ". With one factor per column every factor is one-dimensional and |x|^p^(1/p) "
            "= |x| for every p, so only the candidate search differs (p != 2 re-ranks 2k "
            "candidates). Verdict for per-column factors: "
            + ("confirmed (within 10 %)." if np.median(spreads) < 1.1 else "the norm does matter.")
        )
    block = defaultdict(dict)
    for (t, o), v in opt.items():
        if o == "preset_blocks" or o.startswith("preset_blocks_p"):
            block[t][o] = float(np.mean(v))
    bs = [max(m.values()) / min(m.values()) for m in block.values() if len(m) == 4]
    if bs:
        out.append(
            f"- On the preset blocks (multi-column factors, where p does change rho), worst/best "
            f"MSE over the four norms is {np.median(bs):.2f}x (median over {len(bs)} tasks, max "
            f"{max(bs):.2f}x). Verdict: "
            + ("confirmed (within 10 %)." if np.median(bs) < 1.1 else "the norm does matter.")
        )
    # 3. method1 beats the others
    fac_best: dict[str, int] = defaultdict(int)
    n_fac = 0
    for t in tasks:
        m = {
            f: np.mean(by[(t, "train", 0.1, 2.0, f)])
            for f in FACTORISATIONS
            if by.get((t, "train", 0.1, 2.0, f))
        }
        if len(m) == len(FACTORISATIONS):
            n_fac += 1
            fac_best[min(m, key=lambda f: m[f])] += 1
    if n_fac:
        out.append(
            "- **Method 1 beats Methods 2, 3 and 4**: lowest MSE on "
            + ", ".join(f"{f} {fac_best.get(f, 0)}" for f in FACTORISATIONS)
            + f" of {n_fac} tasks. Verdict: "
            + (
                "confirmed."
                if fac_best.get("method1", 0) >= 0.8 * n_fac
                else "not confirmed on most tasks."
                if fac_best.get("method1", 0) < 0.5 * n_fac
                else "partly confirmed."
            )
        )
    # 4. within range, 5. fixed point
    if diag:
        viol = [float(d["bound_violation"]) for d in diag]
        width = [float(d["given_max"]) - float(d["given_min"]) for d in diag]
        rel_v = max(v / w if w > 0 else 0.0 for v, w in zip(viol, width, strict=True))
        rel_all = np.array([v / w if w > 0 else 0.0 for v, w in zip(viol, width, strict=True)])
        n_big = int(np.sum(rel_all > 1e-6))
        out.append(
            f"- **Inferred rewards stay within the range of the given ones**: the output always "
            f"does (it is clipped to the given range). Before the clip, the solver's answer left "
            f"the range by more than 1e-6 of it in {n_big} of {len(diag)} TRAIN runs, by at most "
            f"{rel_v:.2e} of the range. "
            + (
                "Verdict: confirmed (the maximum principle; the excursions are the solver's "
                "tolerance)."
                if n_big == 0
                else "Verdict: holds for the exact solution, not always for the computed one: "
                "where the learned weights make rows nearly one-hot (edge weights down to "
                "1e-263 on window-open), the sparse LU is accurate to a 1e-15 residual yet its "
                "answer is rounding noise for a few nodes. An absorption check that sends such "
                "nodes to the fallback was tried and made the one case measured worse (MSE "
                "0.161 to 0.212), so it was not kept."
            )
        )
        res = [float(d["residual"]) for d in diag]
        unreach = sum(int(d["n_unreachable"]) for d in diag)
        solvers = sorted({d["solver"] for d in diag})
        out.append(
            f"- **The iteration reaches the fixed point**: every solve of {len(diag)} ended with a "
            f"relative residual at most {max(res):.1e} (solvers: {', '.join(solvers)}); "
            f"{unreach} unlabelled nodes in all runs had no path to a label (for them the fixed "
            "point is not unique; they got the inductive fallback). Verdict: confirmed where "
            "every node reaches a label."
        )
        ho = [
            (float(d["heldout_mse"]), float(d["true_mse"]))
            for d in diag
            if d["option"] in ("", "default") and d["heldout_mse"] not in ("", "nan")
        ]
        ho = [(a, b) for a, b in ho if np.isfinite(a) and b > 0]
        if ho:
            q = np.array([a / b for a, b in ho])
            out.append(
                f"- Honesty of the held-out estimate (one fold, {len(ho)} runs): held-out / true "
                f"MSE median {np.median(q):.2f}, 10-90 % range {np.quantile(q, 0.1):.2f}-"
                f"{np.quantile(q, 0.9):.2f}."
            )
    out.append("")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--tasks", nargs="+", default=list(TASKS))
    ap.add_argument("--ratios", type=float, nargs="+", default=list(RATIOS))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument(
        "--jobs",
        nargs="+",
        default=["grid", "ablation", "options"],
        choices=["grid", "ablation", "options"],
    )
    ap.add_argument("--transitions", type=int, default=TRANSITIONS)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--markdown-only", action="store_true")
    args = ap.parse_args()
    RESULTS.mkdir(exist_ok=True)
    if not args.markdown_only:
        for t in args.tasks:  # generate the datasets once, before the workers fork
            study_dataset(t, args.transitions)
        seen = {key(r) for r in read_csv(CSV_MAIN)} | {key(r) for r in read_csv(CSV_OPTIONS)}
        todo = []
        for kind in args.jobs:
            todo += [
                j for j in jobs(kind, args.tasks, args.ratios, args.seeds) if key(j) not in seen
            ]
        print(f"{len(todo)} runs to do", flush=True)
        run(todo, args.transitions, args.workers)
    summarise(list(args.tasks), args)


if __name__ == "__main__":
    main()
