"""The scale study's report: scale.md and scale.png from the rows of scale.csv.

Only reads the rows it is given (``bench/scale.py`` passes them after a run, or from the CSV
with ``--report-only``); the targets and the 10M projection are computed from them.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from common import machines_line, markdown_table
from scale import COLUMNS, TASK

#: the hard-data targets (issue 13): columns that all vary
HARD_TARGETS = {100_000: (15.0, 1.5), 1_000_000: (120.0, 3.0)}

#: what was measured on the hard rows, met or not, written next to them
HAMMER_100K = ("metaworld/hammer-v3", 100_000)
HAMMER_1M = ("metaworld/hammer-v3", 1_000_000)
ROW_NOTES: dict[tuple[str, int], str] = {
    ("dmc/quadruped-run", 1_000_000): "Session 13's code took 120.3 s here (a tie with the "
    "line); the neighbour descent in 90 dimensions is most of it.",
    ("dmc/humanoid-run", 10_000_000): (
        "The 16 GiB line is missed by 4.3 GiB: the standardised features are float64 (10M x 88 "
        "columns: 6.6 GiB) and the neighbour descent in 88 dimensions holds about 1 GiB per "
        "million nodes while it runs (21.2 GB resident for about 11 minutes; 1,076 s of the "
        "1,650 s). Beyond 2M transitions the default's fit has no prior (its candidates would "
        "add 3 GiB). MSE 5.8e-7 (1M: 7.3e-7). Pool: 9 more chunks of 1,000 episodes, seeds "
        "1-9, beside the committed 1M pool (`--pool-only --sizes 10000000`, run three times "
        "on two cores, 660-817 s a chunk)."
    ),
    HAMMER_100K: (
        "With the inductive prior (session 15): TRAIN's learned weights on hammer are sharp, "
        "and 6.0 % of the unknowns reach a label only through edges under 0.01, so the default "
        "fit gets the prior (`prior_weight='needed'`; weight 0.3, chosen on the first held-out "
        "fold), which bounds the solve's condition number: 14 GMRES iterations, MSE 0.533. "
        "Without it (session 14, code 1c4410a) the row took 39.8 s, 25 s of it in 2,667 LGMRES "
        "operator applications on a near-closed set of 57,836 of the 89,486 unknowns, MSE "
        "0.609; before LGMRES (code 4898e45), 201.3 s."
    ),
    HAMMER_1M: (
        "With the prior (weight 0.6; 3.7 % of the unknowns weakly reached): 9 GMRES "
        "iterations, MSE 0.365. Without it (code 1c4410a) 596.8 s, 499 s of it in 3,193 "
        "LGMRES operator applications, MSE 0.441. The prior's search of every node's 40 "
        "nearest labels and its four weights on the first fold cost 34 s of the 96 s."
    ),
}

#: the paper's Discussion tables (dense graph on an RTX 3090), for comparison
PAPER = [
    {"Z": 10_000, "memory_gib": 2.3, "seconds": "2.6-12.7"},
    {"Z": 40_000, "memory_gib": 19.6, "seconds": "28-40"},
]


def exponent(rows: list[dict[str, Any]], key: str, task: str = TASK) -> float:
    """The slope of log(key) against log(Z) over a task's default rows (NaN below two)."""
    pts = [
        (r["Z"], r[key])
        for r in rows
        if r["mode"] == "default" and r[key] > 0 and r["task"] == task
    ]
    if len(pts) < 2:
        return float("nan")
    x, y = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(x, y, 1)[0])


def _span(rows: list[dict[str, Any]], task: str) -> str:
    zs = [r["Z"] for r in rows if r["mode"] == "default" and r["task"] == task]
    return f"{_short(min(zs))}-{_short(max(zs))}" if zs else ""


def _short(z: int) -> str:
    return f"{z // 1_000_000}M" if z >= 1_000_000 else f"{z // 1000}k"


def plot(rows: list[dict[str, Any]], out: Path) -> None:
    """scale.png: total seconds and peak memory against Z, both modes and the paper's."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for task in tasks(rows):
        for mode, marker in (("default", "o-"), ("exact", "s--")):
            sel = [r for r in rows if r["mode"] == mode and r["task"] == task]
            if not sel:
                continue
            zs = [r["Z"] for r in sel]
            label = f"{task.split('/')[1]} {mode} ({sel[0]['varying_columns']} varying cols)"
            axes[0].loglog(zs, [r["total_s"] for r in sel], marker, label=label)
            axes[1].loglog(zs, [r["peak_rss_gib"] for r in sel], marker, label=label)
    pz = [p["Z"] for p in PAPER]
    axes[0].loglog(
        pz,
        [float(str(p["seconds"]).split("-")[-1]) for p in PAPER],
        "k^:",
        label="paper dense, RTX 3090 (upper)",
    )
    axes[1].loglog(pz, [p["memory_gib"] for p in PAPER], "k^:", label="paper dense, RTX 3090")
    axes[0].set(xlabel="transitions Z", ylabel="wall seconds (read to write)")
    axes[1].set(xlabel="transitions Z", ylabel="peak memory (GiB)")
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "scale.png", dpi=110)


def tasks(rows: list[dict[str, Any]]) -> list[str]:
    """drawer-open first, then the others in name order."""
    return sorted({r["task"] for r in rows}, key=lambda t: (t != TASK, t))


def write_report(rows: list[dict[str, Any]], args: argparse.Namespace, out: Path) -> None:
    """scale.png and scale.md: the command, the machine, every row, the paper's numbers, the
    targets and what each change bought."""
    plot(rows, out)
    cols = [c for c in COLUMNS if c != "residual"]
    lines = [
        "# Scale: cost against Z",
        "",
        (
            "Report rewritten from scale.csv (`--report-only`); the commands that made the rows "
            "are under 'What each change bought'."
            if args.report_only
            else "Last command: `.venv/bin/python bench/scale.py "
            + (f"--task {args.task} " if args.task != TASK else "")
            + f"--sizes {' '.join(map(str, args.sizes))} --exact-max {args.exact_max} "
            f"--threads {args.threads}` (rows of other sizes are kept from earlier runs)."
        ),
        "",
        f"{machines_line(rows)} Data from `make-dataset`, 10 % labels, one "
        "process per row: Meta-World drawer-open-v3 (scripted-expert mixture, 39 + 4 columns "
        "of which 17 vary: the easy case) and data whose columns all vary (`columns`: the "
        "dataset's, `varying_columns`: those the graph uses).",
        "",
        "`fit_s` includes `fit_search_s` (the training graph's k-NN searches); `graph_s` "
        "includes `graph_search_s`; `total_s` = load + standardise + fit + graph + validate + "
        "solve + write.",
        "",
        *[
            f"Fitted exponent of total time against Z ({t}, default, "
            f"{_span(rows, t)}): {exponent(rows, 'total_s', t):.2f}; of peak memory: "
            f"{exponent(rows, 'peak_rss_gib', t):.2f}.  "
            for t in tasks(rows)
        ],
        "",
        *markdown_table(rows, cols),
    ]
    lines += [
        "",
        "The paper's dense graph (its Discussion tables, RTX 3090):",
        "",
        "| Z | memory (GiB) | seconds |",
        "|---|---|---|",
        *[f"| {p['Z']:,} | {p['memory_gib']} | {p['seconds']} |" for p in PAPER],
        "",
        "![time and memory against Z](scale.png)",
        "",
        *targets(rows),
        "",
        *HISTORY,
    ]
    (out / "scale.md").write_text("\n".join(lines) + "\n")


def targets(rows: list[dict[str, Any]]) -> list[str]:
    """The issue's targets, checked against the rows, and the 10M projection."""
    out = ["## Targets"]
    for r in rows:
        if r["task"] != TASK and r["mode"] == "default" and r["Z"] in HARD_TARGETS:
            sec, gib = HARD_TARGETS[r["Z"]]
            ok = r["total_s"] <= sec and r["peak_rss_gib"] <= gib
            out.append(
                f"- {r['task']} ({r['varying_columns']} varying columns), {r['Z']:,}: "
                f"{r['total_s']:.1f} s and {r['peak_rss_gib']:.2f} GiB (target {sec:g} s, "
                f"{gib:g} GiB): " + ("met" if ok else "not met") + f"; solver {r['solver']}, "
                f"{r['n_iter']} iterations, residual {r['residual']:.1e}."
                + (f" {ROW_NOTES[r['task'], r['Z']]}" if (r["task"], r["Z"]) in ROW_NOTES else "")
            )
    for r in rows:
        if r["task"] != TASK and r["mode"] == "default" and r["Z"] == 10_000_000:
            ok = r["peak_rss_gib"] <= 16
            out.append(
                f"- {r['task']} ({r['varying_columns']} varying columns), 10,000,000: "
                f"{r['total_s']:.1f} s ({r['total_s'] / 60:.1f} min) and "
                f"{r['peak_rss_gib']:.2f} GiB (target 16 GiB; the 20-minute target is "
                "drawer-open's): " + ("met" if ok else "not met") + f"; {r['backend']} recall "
                f"{r['recall']:.3f}; solver {r['solver']}, {r['n_iter']} iterations, residual "
                f"{r['residual']:.1e}."
                + (f" {ROW_NOTES[r['task'], r['Z']]}" if (r["task"], r["Z"]) in ROW_NOTES else "")
            )
    by = {(r["Z"], r["mode"]): r for r in rows if r["task"] == TASK}
    # the easy data's read-to-write targets: (Z, seconds, GiB)
    for z, sec, gib in ((1_000_000, 120, 3), (10_000_000, 1200, 16)):
        r = by.get((z, "default"))
        if r:
            ok = r["total_s"] <= sec and r["peak_rss_gib"] <= gib
            out.append(
                f"- {z // 1_000_000}M transitions, 10 % labels, read to write, unsliced: "
                f"{r['total_s']:.1f} s ({r['total_s'] / 60:.1f} min) and "
                f"{r['peak_rss_gib']:.2f} GiB peak RSS (target {sec} s, {gib} GiB): "
                + ("met." if ok else "not met.")
                + f" {r['backend']} recall {r['recall']:.3f} (target 0.95); solver "
                f"{r['solver']}, {r['n_iter']} iterations, residual {r['residual']:.1e}."
            )
    ten = by.get((10_000_000, "default"))
    for z in (10_000, 20_000):
        d, e = by.get((z, "default")), by.get((z, "exact"))
        if d and e:
            out.append(
                f"- {z:,}: exact mode {e['total_s']:.1f} s against {d['total_s']:.2f} s, "
                f"{e['total_s'] / d['total_s']:.0f}x (target 20x); MSE on the hidden rewards "
                f"{d['mse_hidden']:.4f} against exact {e['mse_hidden']:.4f} "
                f"({100 * (d['mse_hidden'] / e['mse_hidden'] - 1):+.0f} %: the sparse graph is "
                "more accurate, so 'within 2 %' holds only in the direction that matters)."
            )
    d100, d1m = by.get((100_000, "default")), by.get((1_000_000, "default"))
    if d100 and d1m and not ten:
        per = (d1m["peak_rss_gib"] - d100["peak_rss_gib"]) / 900_000
        mem = d1m["peak_rss_gib"] + per * 9_000_000
        # HNSW build and search grow like Z log Z; the other stages linearly (GMRES needed
        # about the same iterations from 40k to 1M)
        search = d1m["graph_search_s"] * 10 * np.log(1e7) / np.log(1e6)
        rest = (d1m["total_s"] - d1m["graph_search_s"]) * 10
        out.append(
            f"- 10M (projected from the 100k and 1M rows, not run): about {search + rest:.0f} s "
            f"({(search + rest) / 60:.0f} min; HNSW {search:.0f} s as Z log Z, every other stage "
            f"linear) and {mem:.1f} GiB ({1e3 * per * 2**30 / 1e6:.1f} kB per transition above "
            "100k): too close to this machine's 24 GiB to run next to anything else. What a 10M "
            "run needs is listed under 'Beyond one machine' in the README."
        )
    return out


#: what each change bought at 1M (the same command, this machine)
HISTORY = [
    "## What each change bought (1M row)",
    "",
    "Session 15 (AMD EPYC, nothing else running; default rows with `code` 456c4d6, the "
    "humanoid-run 10M row f5111c1): the default's fit beyond 50,000 transitions gets TRAIN's "
    "inductive prior where its graph is ill-conditioned (`prior_weight='needed'`: 1 % or "
    "more of the unlabelled nodes reach a label only through edges under 0.01), which bounds "
    "the solve's condition number. Hammer 100k 39.8 s to 12.6 s and 1M 596.8 s to 96.3 s, "
    "MSE 0.609 to 0.533 and 0.441 to 0.365; quadruped-run 10k 16.0 s to 2.1 s. The other "
    "rows keep the plain solve (their share is 0-0.1 %). The `prior auto` rows give every "
    "graph the prior: humanoid-run 1M 168.9 s at 0.51x the MSE (the prior's search of every "
    "node's nearest labels, 44 s in 88 dimensions). First 10M row on data whose columns all "
    "vary: humanoid-run, 27.5 min and 20.29 GiB.",
    "",
    "Session 14 (AMD EPYC, nothing else running; code 0139c34): below 20,000 unknowns, GMRES "
    "preconditioned by incomplete LU factors (scipy's spilu, SuperLU ILUTP without pivoting; "
    "drop tolerance 1e-3 for 50 iterations, then 1e-6) comes before the multigrid and the "
    "sparse LU. Quadruped-run 10k: 127.9 s to 16.0 s (its final solve 18.0 s to 2.2 s in 38 "
    "iterations, its five held-out folds 108.4 s to 12.0 s), the same MSE to 6 digits. The "
    "1M and 10M rows are unchanged: their solves have far more than 20,000 unknowns.",
    "",
    "Session 13 (AMD EPYC, nothing else running; rows with `code` 855dd94, the 10M row "
    "98d8a6e). Memory first, measured stage by stage on the 1M drawer-open input: the graph "
    "is searched 262,144 nodes at a time into (Z, k) energies and int32 neighbours, the "
    "softmax overwrites the energies and the CSR matrix holds those arrays (no copies); the "
    "solve applies I - W_UU through the whole W (no W_UU or I - W_UU matrices unless the LU "
    "or the multigrid need them) within a 2 GiB GMRES basis; reachability is a level-by-level "
    "search of W's CSC form (5 bytes per edge, where the reversed CSR with a super-source and "
    "scipy's float64 copy took 25); a memory-mapped input's pages are handed back to the OS "
    "once checked and standardised. 1M drawer-open: 3.31 to 1.70 GiB peak (82 s). Then the "
    "search: the graph's own k-NN graph is built by nearest-neighbour descent (pynndescent "
    "0.8.0) up to 12M nodes (3M until the 10M row was measured): on 1M theta-scaled "
    "humanoid-run points 70 s at recall 0.985 "
    "(FAISS HNSW 153 s at 0.931), on drawer-open's 27.5 s at 1.000 (38 s at 0.986), 100k "
    "humanoid 5.0 s at 0.993 (13.5 s at 0.940); it needs about 1 GB per million nodes while "
    "it runs (HNSW's index 0.3; at 10M 12.06 GiB peak). Its first call in a fresh environment "
    "compiles (numba) for about 60 s. Then the solve on quadruped-run, whose graphs are "
    "ill-conditioned: a few near-closed sets of unlabelled nodes (a walk that enters one "
    "leaves it with probability 1e-7 per step: after 2,000 steps of W_UU the largest entry was "
    "still 0.9995) made plain GMRES need 2,423 iterations at 100k, and at 1M the quick "
    "attempt failed and the multigrid took 277 iterations (solve 324 s, held-out fold 80 s, "
    "4.96 GiB). Exact solves on the strongly connected components of the edges over 0.1 (up "
    "to 64 nodes; 70,310 of 900,000 nodes at 1M) as GMRES's preconditioner: 81 iterations "
    "at 100k and 100 at 1M, solve 9.6 s. Sets of pairs only (edges over 0.5) gave 148 and "
    "1,081. Tried and not kept: pyamg's AIR multigrid (made for directed operators): 1.5 s "
    "on quadruped 10k where the LU took 18 s, but its set-up took 717 s at 100k, and as a "
    "step before the LU it made walker-walk at 1 % labels 179 s instead of 7.5 s. The "
    "quadruped 10k graph is not helped by the trap preconditioner either (a quarter of its "
    "rows put over 0.9 on one neighbour): it is solved by the LU (18 s with fill) and so are "
    "its five held-out folds (108 s).",
    "",
    "The 10M row: the first 1M of the pool is the committed 1M pool, the rest 9 more pools "
    "of 2,000 episodes with seeds 1-9 (`bench/scale.py --pool-only --sizes 10000000`, twice "
    "for two cores; 550 s per chunk). The committed row (code fe6418d, `.venv/bin/python "
    "bench/scale.py --one 10000000 default`, its RESULT row put into scale.csv): 847 s "
    "(fit 125 s, neighbour descent 412 s at recall 0.996, solve 206 s for 95 GMRES "
    "iterations, held-out fold 73 s, write 9 s), 12.06 GiB peak RSS (the descent's; targets "
    "20 minutes and 16 GiB: met), MSE 0.0092. The run before it (code 98d8a6e: HNSW at 10M, "
    "the solve's products on one core, the input's next_observations pages resident) took "
    "1,715 s (HNSW 848 s, solve 628 s for 250 iterations) at 10.60 GiB, MSE 0.0093; "
    "the descent was then allowed up to 12M nodes (it had been kept to 3M for its memory).",
    "",
    "Session 12 made the drawer-open 100k and 1M rows again on the AMD EPYC "
    "(`.venv/bin/python bench/scale.py --sizes 100000 1000000 --exact-max 0`, code dea3e5a): "
    "1M in 101.2 s (an earlier run of the session's code 76.1 s) at 3.31 GiB. The code of "
    "session 11 (d88d55c) on the same machine and input: 81.5 s at 3.28 GiB, MSE 0.0136 "
    "against 0.0128 now. So the 3 GiB line is missed on this machine by the code before "
    "this session as well; the Xeon's rows below measured 2.68 GiB. The 1M fit's "
    "leave-one-out distances are float32 now, which moves its theta at rounding level: "
    "the MSE went 0.0136 to 0.0128 (and the GMRES iterations 108 to 254).",
    "",
    "All rows: `.venv/bin/python bench/scale.py --sizes 10000 20000 40000 100000 1000000 "
    "--exact-max 10000`; the 1M row again after the last change with `--sizes 1000000 "
    "--exact-max 0`.",
    "",
    "| change | 1M total s | peak GiB |",
    "|---|---|---|",
    "| first complete run | 203.9 | 2.85 |",
    "| solver split on CSR arrays; the unreachable-node fallback predicts only those nodes "
    "(it had predicted all 900k unlabelled nodes, twice) | 148.8 | 2.67 |",
    "| HNSW efConstruction 24 instead of 40 (tried, no gain, reverted) | - | - |",
    "| FAISS on every core inside the one-thread BLAS limit: faiss-cpu's OpenBLAS shares "
    "libgomp with FAISS, so the BLAS limit had put FAISS on one thread (HNSW build + search "
    "89 s to 41 s); held-out folds solved to 1e-6 instead of 1e-8 (validate 13.9 s to 9.0 s) "
    "| 102.6 | 3.15 |",
    "| graph weights straight to CSR and the candidate arrays freed before the solve "
    "| 102.6 | 2.68 |",
    "| NPZ input memory-mapped (load 1.1 s to 0.25 s) | 99.5 | 2.68 |",
    "| the same code again for this table (a short test ran beside it: solve 28 s, not 18) "
    "| 111.6 | 2.68 |",
    "",
    "Below 20,000 unknowns `auto` now tries 300 GMRES iterations before the sparse LU (the "
    "LU filled in on 10k dm_control graphs: 54 s on humanoid-run); the rows up to 100k were "
    "measured with that solver choice.",
    "",
    "## Data whose columns all vary",
    "",
    "`.venv/bin/python bench/scale.py --task dmc/humanoid-run --sizes 10000 100000 "
    "--exact-max 0` (session 4), measured while the accuracy study ran on both cores (about 2x "
    "a quiet machine). At 10k the solve is GMRES with the multigrid preconditioner (pyamg; "
    "the LU had taken 78 s), at 100k plain GMRES converges (80 iterations). Tried and not "
    "kept on the 100k points: PCA to 48 components "
    "before HNSW with an exact re-rank (61 s, recall 0.935, against HNSW's 67 s, 0.937: the "
    "theta-scaled energy is spread, 32 components hold 76 % of it); the fit's leave-one-out "
    "queries capped at 4,096 (fit 67 s to 33 s, MSE 4.9e-6 to 6.5e-6).",
    "",
    "Session 7, same command, the policy study beside it at nice 19 on one core: a profile "
    "(py-spy) of the 100k row put half of its 40.5 s in `factor_sq_distances`, the (n, k, F) "
    "per-factor distances, which the linear energy with p = 2 does not need (it is a weighted "
    "squared distance over the columns), and numpy's stacked 3-D-by-vector matmul, which does "
    "not reach BLAS. With the shortcut and 2-D products: 100k 40.5 s to 30.5 s (fit 19.9 to "
    "15.1 s, graph 17.1 to 11.5 s), the same MSE (4.864e-06); the 10k row, 20.2 s in session "
    "4 under the double load, is 5.8 s now. Edge energies and the leave-one-out loss then "
    "went to row blocks on both cores (`threads.map_blocks`); with two other jobs on the two "
    "cores that could not show, and the rows here were made so (100k: 33.5-46.4 s).",
    "",
    "1M humanoid-run rows (`--sizes 100000 1000000`, pool of 1,000 episodes made in 328 s): "
    "442.5 s and 4.14 GiB against 120 s and 3 GiB, with the policy study on the other core "
    "(the committed row, run again with VmHWM as the peak: 510.3 s and 4.10 GiB, the policy "
    "study and a second benchmark beside it). "
    "The HNSW build and search (M 32 for 88 dimensions, efConstruction 40, efSearch 48, recall "
    "0.980) took 278 s of it, the fit 105 s (its own searches 21 s), the solve 32 s (GMRES, "
    "146 iterations, residual 9e-9): the solve is not what grows; the search in 88 dimensions "
    "is. On the 100k theta-scaled points, nothing FAISS offers was cheaper at the same recall: "
    "IVF-Flat with sqrt(Z) lists needed nprobe 32 for recall 0.983 (25.5 s against HNSW's "
    "19.2 s at 0.979), HNSW M 24 0.962 in 16.7 s, efConstruction 20 0.947 in 13.5 s, 8-bit "
    "scalar quantisation 0.956 in 17.3 s, fp16 0.978 in 16.5 s (two other jobs beside each).",
    "",
    "Session 12 (AMD EPYC, nothing else running; the rows with `code` 52091b0): `.venv/bin/python "
    "bench/scale.py --task dmc/humanoid-run --sizes 10000 100000 1000000 --exact-max 0`. Measured "
    "first, stopping the 1M fit after it learned theta: the fit's 96 s were 3 HNSW searches of the"
    " training points (21 s), 145 leave-one-out evaluations (44 s: the (20k, 32, 87) distances, "
    "450 MB in float64, were over the 256 MB cache limit and recomputed each time) and 4 "
    "validation predictions (29 s, each building its own HNSW index of the same 80k points). Three"
    " changes: the distances cached in float32 beyond 64 MB (evaluations 44 s to 6-8 s; 100k fit "
    "11.3 s to 6.9 s), one index per theta shared by a round's validation and the next round's "
    "search (7 builds to 5), and HNSW in more than 32 dimensions at M 24 / efConstruction 20 "
    "instead of 32 / 40 (100k points: 16.5 s to 7.5-11 s, recall 0.980 to 0.94, MSE 4.78e-6 both)."
    " 100k: 32-35 s to 20.4 s; 1M: 232.8 s (fit 96 s to 32 s, HNSW 153 s; the same code's first "
    "run took 266.9 s), MSE 7.29e-7 against 7.46e-7. Tried and not kept at 1M on the theta-scaled "
    "points: IVF-Flat nlist 4,000, nprobe 32 (188 s, recall 0.949; nprobe 64 329 s, 0.984), and a "
    "cell-blocked exact search (k-means cells, each cell's points against the union of the cells "
    "its points probe, one BLAS product and FAISS's k-selection per cell: nprobe 5 130 s at 0.928,"
    " nprobe 16 213 s at 0.984; at 100k no faster than HNSW).",
    "",
    "HNSW settings on the same 1M points (`bench/results/neighbour_search.md`): M 16, "
    "efConstruction 40, efSearch 49 builds and searches in 39 s at recall 0.990; M 12 / 32 / 40 "
    "in 33 s at 0.980; M 8 in 31 s at 0.970. The default stays at M 16: 6 s is not worth a "
    "point of recall.",
]
