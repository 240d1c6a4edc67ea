"""Block maps on every core: the same results in block order, never nested in a pool lane."""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from rewardprop.graph import edges
from rewardprop.threads import map_blocks, usable_cores


def test_map_blocks_keeps_block_order_and_uses_worker_threads_from_main() -> None:
    names: list[str] = []

    def work(i: int) -> int:
        names.append(threading.current_thread().name)
        return i * i

    assert map_blocks(work, range(9)) == [i * i for i in range(9)]
    if usable_cores() > 1:
        assert all(n.startswith("rewardprop-block") for n in names)


def test_map_blocks_stays_in_a_pool_lane() -> None:
    def lane() -> list[str]:
        return map_blocks(lambda _: threading.current_thread().name, range(4))

    with ThreadPoolExecutor(1, thread_name_prefix="lane") as pool:
        names = pool.submit(lane).result()
    assert all(n.startswith("lane") for n in names)


@pytest.mark.parametrize("p", [2.0, 1.5])
def test_edge_energies_are_the_same_on_any_number_of_cores(
    p: float, monkeypatch: pytest.MonkeyPatch
) -> None:
    rng = np.random.default_rng(1)
    X = rng.normal(size=(400, 9))
    nb = rng.integers(0, 400, size=(400, 12))
    starts = np.array([0, 3, 4, 8])
    energy = edges.linear_energy(rng.random(4) + 0.2)
    monkeypatch.setattr(edges, "CHUNK_ELEMENTS", 9 * 12 * 7)  # 58 blocks of 7 rows
    threaded = edges.edge_energies(X, X, nb, starts, p, energy)
    monkeypatch.setattr("rewardprop.threads.usable_cores", lambda: 1)
    serial = edges.edge_energies(X, X, nb, starts, p, energy)
    np.testing.assert_array_equal(threaded, serial)
