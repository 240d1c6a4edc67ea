"""The report of bench/scale_accuracy.py: bench/results/scale_accuracy.md, its plot
(scale_accuracy.png: MSE and seconds against size per task and label ratio) and the page
docs/benchmarks/scale_accuracy.md, all from bench/results/scale_accuracy.csv."""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path
from typing import Any

from common import machines_line

HERE = Path(__file__).parent
MD = HERE / "results" / "scale_accuracy.md"
PNG = HERE / "results" / "scale_accuracy.png"
PAGE = HERE.parent / "docs" / "benchmarks" / "scale_accuracy.md"
ORDER = ("default", "train", "train+next", "mlp", "mlp+next", "phi_gcn", "phi_gcn+next", "knn")


def _num(value: Any) -> float:
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def _cell(row: dict[str, Any] | None, best: float) -> str:
    if row is None:
        return ""
    if row.get("status") != "ok":
        return str(row.get("status"))
    mse, s = _num(row["mse"]), _num(row["seconds"])
    text = f"{mse:.4g} ({s:.0f} s, {_num(row['peak_rss_gib']):.2f} GiB)"
    return f"**{text}**" if mse == best else text


def grid(rows: list[dict[str, Any]]) -> list[str]:
    """One line per (task, size, ratio, mask): each method's MSE, seconds and peak RSS, the
    best in bold; then the default's choice, its estimate and the load at its start."""
    groups: dict[tuple[str, int, float, int], dict[str, dict[str, Any]]] = defaultdict(dict)
    for r in rows:
        g = (str(r["task"]), int(r["transitions"]), float(r["label_ratio"]), int(r["mask"]))
        groups[g][str(r["method"])] = r
    methods = [m for m in ORDER if any(m in g for g in groups.values())]
    head = ["task", "Z", "labels", "mask", *methods, "default / best"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (task, z, ratio, mask), by in sorted(groups.items()):
        ok = [_num(r["mse"]) for r in by.values() if r.get("status") == "ok"]
        best = min(ok) if ok else math.nan
        d = by.get("default")
        rel = _num(d["mse"]) / best if d is not None and d.get("status") == "ok" else math.nan
        cells = [_cell(by.get(m), best) for m in methods]
        ratio_text = "-" if math.isnan(rel) else f"{rel:.2f}x"
        lines.append(
            f"| {task} | {z:,} | {ratio:g} | {mask} | " + " | ".join(cells) + f" | {ratio_text} |"
        )
    return lines


def mean_grid(rows: list[dict[str, Any]]) -> list[str]:
    """One line per (task, size, ratio): each method's MSE averaged over the masks that
    every method finished, the lowest in bold, and the default's mean over the best other
    method's (the issue's measure: the lowest mean MSE)."""
    groups: dict[tuple[str, int, float], dict[str, dict[int, float]]] = defaultdict(
        lambda: defaultdict(dict)
    )
    for r in rows:
        if r.get("status") == "ok":
            g = (str(r["task"]), int(r["transitions"]), float(r["label_ratio"]))
            groups[g][str(r["method"])][int(r["mask"])] = _num(r["mse"])
    methods = [m for m in ORDER if any(m in g for g in groups.values())]
    head = ["task", "Z", "labels", "masks", *methods, "default / best other"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (task, z, ratio), by in sorted(groups.items()):
        masks = sorted(set.intersection(*(set(v) for v in by.values())))
        if not masks:
            continue
        means = {m: sum(by[m][k] for k in masks) / len(masks) for m in by}
        best = min(means.values())
        others = [v for m, v in means.items() if m != "default"]
        rel = means["default"] / min(others) if "default" in means and others else math.nan
        cells = [
            ""
            if m not in means
            else (f"**{means[m]:.4g}**" if means[m] == best else f"{means[m]:.4g}")
            for m in methods
        ]
        rel_text = "-" if math.isnan(rel) else f"{rel:.2f}x"
        lines.append(
            f"| {task} | {z:,} | {ratio:g} | {' '.join(map(str, masks))} | "
            + " | ".join(cells)
            + f" | {rel_text} |"
        )
    return lines


def default_rows(rows: list[dict[str, Any]]) -> list[str]:
    head = ["task", "Z", "labels", "chosen", "MSE", "estimate", "left out", "s", "GiB", "load"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        if r["method"] != "default" or r.get("status") != "ok":
            continue
        lines.append(
            f"| {r['task']} | {int(r['transitions']):,} | {float(r['label_ratio']):g} | "
            f"{r['chosen']} | {_num(r['mse']):.4g} | {_num(r['estimate_mse']):.4g} | "
            f"{r['left_out'] or '-'} | {_num(r['seconds']):.1f} | "
            f"{_num(r['peak_rss_gib']):.2f} | {_num(r['load_at_start']):.2f} |"
        )
    return lines


def plot(rows: list[dict[str, Any]]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = sorted({(str(r["task"]), float(r["label_ratio"])) for r in rows})
    fig, axes = plt.subplots(2, len(panels), figsize=(4 * len(panels), 6.5), squeeze=False)
    for c, (task, ratio) in enumerate(panels):
        for m in ORDER:
            pts = sorted(
                (int(r["transitions"]), _num(r["mse"]), _num(r["seconds"]))
                for r in rows
                if (r["task"], float(r["label_ratio"]), r["method"]) == (task, ratio, m)
                and r.get("status") == "ok"
                and int(r["mask"]) == 0
            )
            if not pts:
                continue
            z, mse, s = zip(*pts, strict=True)
            style = {"lw": 2.5, "color": "k"} if m == "default" else {"lw": 1}
            axes[0, c].plot(z, mse, "o-", label=m, **style)
            axes[1, c].plot(z, s, "o-", label=m, **style)
        axes[0, c].set_title(f"{task}, {ratio:g} labels", fontsize=9)
        for ax in axes[:, c]:
            ax.set_xscale("log")
            ax.set_yscale("log")
        axes[1, c].set_xlabel("transitions")
    axes[0, 0].set_ylabel("MSE (hidden rewards)")
    axes[1, 0].set_ylabel("seconds, read to write")
    axes[0, -1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(PNG, dpi=110)
    plt.close(fig)


def commands(rows: list[dict[str, Any]]) -> list[str]:
    """The commands that make the rows: one per size, over the tasks, ratios, masks and
    methods that size has."""
    out = []
    for z in sorted({int(r["transitions"]) for r in rows}):
        at = [r for r in rows if int(r["transitions"]) == z]

        def values(col: str, at: list[dict[str, Any]] = at) -> str:
            seen = dict.fromkeys(str(r[col]) for r in at)
            return " ".join(seen)

        methods = {str(r["method"]) for r in at}
        chosen = "" if methods >= set(ORDER) else f" --methods {values('method')}"
        out.append(
            f"python bench/scale_accuracy.py --tasks {values('task')} --sizes {z} "
            f"--ratios {values('label_ratio')} --masks {values('mask')}{chosen}"
        )
    return out


def write_report(rows: list[dict[str, Any]]) -> None:
    """The report, the plot and the page from ``rows``, with the commands that make them
    (:func:`commands`)."""
    if not rows:
        return
    cmds = commands(rows)
    body = [
        "Each row: one fit read to write (read the masked file, fit, write the filled file), "
        "in its own process, threads as each method's default (2 cores). Cells: MSE on the "
        "hidden rewards (seconds, peak RSS); the lowest MSE in bold; `default / best` is the "
        "default's MSE over the best method's. `load` is the 1-minute load average at the "
        "row's start; it still counts the previous row's processes, so rows run one after "
        "another start at about 1.5-2 on 2 cores, and above about 2.5 the machine was shared.",
        "",
        *grid(rows),
        "",
        "Mean MSE over the masks every method finished (the lowest in bold); `default / best "
        "other` is the default's mean over the lowest mean of the other methods.",
        "",
        *mean_grid(rows),
        "",
        "The default's own rows: what it chose by out-of-fold error, its nested held-out "
        "estimate of the MSE, the members it left out and why.",
        "",
        *default_rows(rows),
        "",
        machines_line(rows),
        "",
        "Commits: " + ", ".join(sorted({str(r["code"]) for r in rows})) + ".",
        "",
    ]
    MD.write_text(
        "\n".join(
            ["# The default against single methods beyond 50,000 transitions", "", "Commands:",
             "", *(f"    .venv/bin/{c}" for c in cmds), "", *body,
             "![MSE and seconds against size](scale_accuracy.png)", ""]
        )
    )  # fmt: skip
    PAGE.write_text(
        "\n".join(
            [
                "# Scale accuracy: the default beyond 50,000 transitions",
                "",
                "**What it measures.** The default (`stack`) against TRAIN, the MLP and Phi_GCN "
                "(each with and without the next state) and k-NN on datasets larger than the "
                "stack's `FULL_STACK_MAX`, generated with `make_dataset` "
                "([decisions](../decisions.md#size-limits)). The rows are in "
                "[`scale_accuracy.csv`](../../bench/results/scale_accuracy.csv); the report "
                "with the plot is [`scale_accuracy.md`](../../bench/results/scale_accuracy.md). "
                "This page is generated from the CSV by `bench/scale_accuracy_report.py`.",
                "",
                "**Commands.**",
                "",
                *(f"    .venv/bin/{c}" for c in cmds),
                "",
                *body,
            ]
        )
    )
    plot(rows)
