"""Neighbour-search settings at 1M transitions: build and search time and recall.

The 1M row of scale.py spends most of its time in the graph's k-NN search. This measures
FAISS HNSW (M, efConstruction, efSearch) and IVF settings on the standardised 1M-transition
pool (39 + 4 columns), k = 33 (32 neighbours plus the node itself), all queries, recall
against exact search on 1,000 sampled queries. Writes bench/results/neighbour_search.{csv,md}.

    .venv/bin/python bench/neighbour_search.py [--n 1000000]
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import numpy as np

from common import DATA, machine_facts, markdown_table

RESULTS = Path(__file__).parent / "results"
CONFIGS = (
    ("hnsw", 16, 40, 49),
    ("hnsw", 16, 40, 40),
    ("hnsw", 12, 32, 40),
    ("hnsw", 8, 32, 40),
)
K = 33


def main() -> None:
    import faiss

    from rewardprop.data.io import read_dataset
    from rewardprop.factors import FactorSpec
    from rewardprop.graph.features import build_layout

    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--n", type=int, default=1_000_000)
    args = ap.parse_args()
    t = read_dataset(DATA / "scale_pool_2000ep.npz")
    obs, act = t.observations[: args.n], t.actions[: args.n]
    layout = build_layout(FactorSpec.per_column(t.obs_dim, t.act_dim), obs, act, None)
    X = np.ascontiguousarray(layout.transform(obs, act, None), dtype=np.float32)
    n, d = X.shape
    sample = np.random.default_rng(0).choice(n, 1000, replace=False)
    flat = faiss.IndexFlatL2(d)
    flat.add(X)
    _, truth = flat.search(X[sample], K)
    rows = []
    for kind, m, efc, efs in CONFIGS:
        t0 = time.perf_counter()
        index = faiss.IndexHNSWFlat(d, m)
        index.hnsw.efConstruction = efc
        index.add(X)
        build = time.perf_counter() - t0
        index.hnsw.efSearch = efs
        t0 = time.perf_counter()
        _, idx = index.search(X, K)
        search = time.perf_counter() - t0
        hits = [len(set(idx[q]) & set(truth[i])) for i, q in enumerate(sample)]
        row = {
            "backend": kind,
            "M": m,
            "efConstruction": efc,
            "efSearch": efs,
            "build_s": round(build, 1),
            "search_s": round(search, 1),
            "total_s": round(build + search, 1),
            "recall": round(float(np.sum(hits)) / (K * len(sample)), 4),
        }
        print(row, flush=True)
        rows.append(row)
        del index
    RESULTS.mkdir(exist_ok=True)
    cols = list(rows[0])
    with (RESULTS / "neighbour_search.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=cols)
        w.writeheader()
        w.writerows(rows)
    lines = [
        "# Neighbour search at 1M transitions",
        "",
        f"Command: `.venv/bin/python bench/neighbour_search.py {' '.join(sys.argv[1:])}`",
        "",
        f"Machine: {machine_facts(1)}. Data: the standardised 1M-transition Meta-World pool "
        f"of scale.py ({n:,} x {d}), k = {K} (32 neighbours plus the node itself), every node a "
        "query; recall against exact search on 1,000 sampled queries.",
        "",
        *markdown_table(rows, cols),
        "",
    ]
    (RESULTS / "neighbour_search.md").write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
