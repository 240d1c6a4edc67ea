"""The policy study's aggregate over tasks: normalised scores, their IQM, the probability of
improvement between reward methods and the performance profiles, each with its 95 % stratified
bootstrap interval (:mod:`policy_stats`), and the verdict drawn from those intervals.

Normalisation, per task: ``(score - data) / (oracle - data)``, where ``data`` is the dataset's
mean episode return (``policy_reference.csv``) and ``oracle`` the oracle's mean score over its
seeds. A task whose oracle does not beat the dataset's mean has no scale and is left out of the
aggregate (the report names it).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from itertools import combinations
from pathlib import Path
from typing import Any

import numpy as np

import policy_stats as st
from policy_config import CONTENDERS, LABELS, RIVALS
from policy_plots import plot_improvement, plot_iqm, plot_profiles

F64 = st.F64
#: thresholds of the performance profiles (normalised score)
TAUS = np.linspace(-0.5, 1.5, 81)
#: the thresholds the profile table shows
TABLE_TAUS = (0.0, 0.5, 0.75, 1.0)
#: the fewest runs per task of both methods for a verdict between them: with one run per
#: task the stratified bootstrap has nothing to resample and every interval is one point
MIN_RUNS_PER_TASK = 2
PLOTS = {
    "iqm": "policy_iqm.png",
    "improvement": "policy_improvement.png",
    "profiles": "policy_profiles.png",
}


def label(method: str) -> str:
    return LABELS.get(method, method)


@dataclass
class Aggregate:
    """Normalised scores of the methods with runs on every aggregated task, and statistics.

    Attributes
    ----------
    tasks : the aggregated tasks; excluded : task to why it is left out
    scores : method to one array of normalised scores per task (in ``tasks`` order)
    missing : methods left out (runs missing on some aggregated task)
    iqm : method to (IQM, low, high); improvement : (X, Y) to (P(X > Y), low, high)
    profiles : method to (share above each of :data:`TAUS`, low, high)
    """

    tasks: list[str]
    excluded: dict[str, str]
    scores: dict[str, list[F64]]
    missing: list[str]
    iqm: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    improvement: dict[tuple[str, str], tuple[float, float, float]] = field(default_factory=dict)
    profiles: dict[str, tuple[F64, F64, F64]] = field(default_factory=dict)

    @property
    def runs(self) -> int:
        return sum(len(v) for s in self.scores.values() for v in s)

    def fewest(self, method: str) -> int:
        """The fewest runs of ``method`` on one aggregated task."""
        return min(len(v) for v in self.scores[method])


def normalise(
    by: Mapping[tuple[str, str], Sequence[float]],
    refs: Mapping[str, Mapping[str, Any]],
    tasks: Sequence[str],
    methods: Sequence[str],
) -> Aggregate:
    """The normalised scores (see the module's docstring) of ``methods`` on ``tasks``."""
    kept, excluded = [], {}
    for task in tasks:
        oracle = by.get((task, "oracle"), [])
        if task not in refs:
            excluded[task] = "no dataset reference in policy_reference.csv"
        elif not oracle:
            excluded[task] = "no oracle runs"
        elif float(np.mean(oracle)) <= refs[task]["return_mean"]:
            excluded[task] = (
                f"the oracle's mean score {np.mean(oracle):.1f} is not above the dataset's "
                f"mean episode return {refs[task]['return_mean']:.1f}"
            )
        else:
            kept.append(task)
    scores: dict[str, list[F64]] = {}
    missing = []
    for m in methods:
        if not kept or any(not by.get((t, m)) for t in kept):
            missing.append(m)
            continue
        scores[m] = []
        for t in kept:
            zero, one = float(refs[t]["return_mean"]), float(np.mean(by[(t, "oracle")]))
            raw = np.asarray(by[(t, m)], dtype=np.float64)
            scores[m].append((raw - zero) / (one - zero))
    return Aggregate(kept, excluded, scores, missing)


def estimate(agg: Aggregate) -> Aggregate:
    """Fill ``agg``'s IQM, pairwise probabilities of improvement and profiles."""
    for m, tasks in agg.scores.items():
        agg.iqm[m] = st.iqm_interval(tasks)
        agg.profiles[m] = st.profile_interval(tasks, TAUS)
    for a, b in combinations(agg.scores, 2):
        p, lo, hi = st.improvement_interval(agg.scores[a], agg.scores[b])
        agg.improvement[(a, b)] = (p, lo, hi)
        agg.improvement[(b, a)] = (1.0 - p, 1.0 - hi, 1.0 - lo)
    return agg


def _ci(e: tuple[float, float, float], digits: int = 2) -> str:
    return f"{e[0]:.{digits}f} [{e[1]:.{digits}f}, {e[2]:.{digits}f}]"


def _pairs(agg: Aggregate) -> list[tuple[str, str]]:
    """(contender, rival) for every contender and every other method with scores."""
    return [
        (c, r)
        for c in CONTENDERS
        if c in agg.scores
        for r in agg.scores
        if r != c and (r in RIVALS or r in CONTENDERS or r == "oracle")
    ]


def tables(agg: Aggregate, results: Path) -> list[str]:
    """The IQM, probability-of-improvement and profile tables, and the plots beside them."""
    if not agg.scores:
        return ["No method has runs on every aggregated task yet."]
    methods = list(agg.scores)
    thin = [label(m) for m in methods if agg.fewest(m) < MIN_RUNS_PER_TASK]
    lines = [
        f"Aggregated tasks ({len(agg.tasks)}): {', '.join(agg.tasks)}; {agg.runs} runs.",
        "",
        *(
            [
                f"One run per task for {', '.join(thin)}: the bootstrap has nothing to "
                "resample there, so those intervals are points, not uncertainty.",
                "",
            ]
            if thin
            else []
        ),
        "| rewards | IQM [95 % CI] | runs |",
        "|---|---|---|",
        *(
            f"| {label(m)} | {_ci(agg.iqm[m])} | {sum(len(v) for v in agg.scores[m])} |"
            for m in methods
        ),
        "",
        f"![IQM]({PLOTS['iqm']})",
        "",
        "### Probability of improvement",
        "",
        "P(row > column): the probability that a run of the row's rewards scores above a run "
        "of the column's on a task, averaged over the tasks, with its 95 % interval (X's and "
        "Y's runs resampled independently per task).",
        "",
        "| P(row > column) | " + " | ".join(label(m) for m in methods) + " |",
        "|---|" + "---|" * len(methods),
    ]
    for a in methods:
        cells = ["" if a == b else _ci(agg.improvement[(a, b)]) for b in methods]
        lines.append(f"| {label(a)} | " + " | ".join(cells) + " |")
    lines += ["", f"![Probability of improvement]({PLOTS['improvement']})", ""]
    lines += [
        "### Performance profiles",
        "",
        "Share of runs whose normalised score exceeds tau, with its 95 % interval:",
        "",
        "| rewards | " + " | ".join(f"tau {t:g}" for t in TABLE_TAUS) + " |",
        "|---|" + "---|" * len(TABLE_TAUS),
    ]
    for m in methods:
        dist, lo, hi = agg.profiles[m]
        idx = [int(np.argmin(np.abs(TAUS - t))) for t in TABLE_TAUS]
        lines.append(
            f"| {label(m)} | "
            + " | ".join(f"{dist[i]:.2f} [{lo[i]:.2f}, {hi[i]:.2f}]" for i in idx)
            + " |"
        )
    lines += ["", f"![Performance profiles]({PLOTS['profiles']})"]
    _plots(agg, results)
    return lines


def _plots(agg: Aggregate, results: Path) -> None:
    plot_iqm(results / PLOTS["iqm"], {label(m): e for m, e in agg.iqm.items()})
    pairs = {f"{label(a)} > {label(b)}": agg.improvement[(a, b)] for a, b in _pairs(agg)}
    if pairs:
        plot_improvement(results / PLOTS["improvement"], pairs)
    plot_profiles(
        results / PLOTS["profiles"],
        TAUS,
        {label(m): p for m, p in agg.profiles.items()},
        highlight=[label(c) for c in CONTENDERS],
    )


def _standing(e: tuple[float, float, float], runs: int) -> str:
    """The verdict of one pair from its interval, given the fewest runs per task of the two."""
    if runs < MIN_RUNS_PER_TASK:
        return "too few runs"
    if e[1] > 0.5:
        return "better"
    if e[2] < 0.5:
        return "worse"
    return "not separated"


def verdict(agg: Aggregate) -> list[str]:
    """Per contender: its IQM against the oracle's, and where it stands against every rival.

    Against a rival a contender is ``better`` when the 95 % interval of P(contender > rival)
    lies above 0.5, ``worse`` when below, else ``not separated``; ``too few runs`` while
    either has fewer than :data:`MIN_RUNS_PER_TASK` runs on some aggregated task.
    """
    contenders = [c for c in CONTENDERS if c in agg.scores]
    if not contenders:
        return ["No contender has runs on every aggregated task yet: no verdict."]
    rivals = [r for r in agg.scores if r in RIVALS or r == "oracle"]
    out = [
        "Rule: against each rival a contender is *better* when the 95 % interval of "
        "P(contender > rival) lies above 0.5, *worse* when below, *not separated* otherwise; "
        f"*too few runs* while either has fewer than {MIN_RUNS_PER_TASK} runs on a task.",
        "",
        "| rewards | IQM [95 % CI] | " + " | ".join(f"vs {label(r)}" for r in rivals) + " |",
        "|---|---|" + "---|" * len(rivals),
    ]
    summary = []
    for c in contenders:
        standing = {
            r: _standing(agg.improvement[(c, r)], min(agg.fewest(c), agg.fewest(r))) for r in rivals
        }
        cells = [f"{standing[r]} ({_ci(agg.improvement[(c, r)])})" for r in rivals]
        out.append(f"| {label(c)} | {_ci(agg.iqm[c])} | " + " | ".join(cells) + " |")
        kinds = {k: [label(r) for r in rivals if standing[r] == k]
                 for k in ("better", "worse", "not separated", "too few runs")}  # fmt: skip
        text = f"{label(c)}: IQM {_ci(agg.iqm[c])} of the oracle's improvement over the data"
        for k, names in kinds.items():
            if names:
                text += {
                    "not separated": f"; not separated from {', '.join(names)}",
                    "too few runs": f"; too few runs to compare with {', '.join(names)}",
                }.get(k, f"; {k} than {', '.join(names)}")
        summary.append(text + ".")
    return [*summary, "", *out]
