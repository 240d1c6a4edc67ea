"""The stack at large sizes: which members run beyond ``FULL_STACK_MAX`` transitions, how
their answer at the missing rewards is made, and what is left out and why.

Up to ``FULL_STACK_MAX`` every member runs as given. Beyond it the stack still cross-fits,
chooses by out-of-fold error and reports its nested estimate, but only with the members
whose cost grows with the labels or linearly with a sparse graph: TRAIN (its neighbour
search, learning on the labels and sparse solves) and the MLP (minibatches of the labelled
pairs), and up to ``TRAJECTORY_GCN_MAX`` Phi_GCN over the trajectory edges. A network
trained full-batch on every transition or every learned edge each epoch (TGR, Phi_GCN over
TRAIN's graph, Phi_GCN beyond that size) is left out, with the reason in
``diagnostics_["left_out"]``; a network's answer at the missing
rewards is the mean of its fold fits (``final="bag"``) instead of a refit; TRAIN beyond
``ALONE_PRIOR_MAX`` solves without its prior, as it does alone. The reasons and the
measurements: ``docs/decisions.md#size-limits``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

from rewardprop.baselines.semi import TGR, PhiGCN
from rewardprop.data.transitions import Transitions
from rewardprop.stack.alone import ALONE_PRIOR_MAX
from rewardprop.stack.members import Settled, is_train

#: up to this many transitions the stack runs every member as given; beyond it, the
#: members that scale (``docs/decisions.md#size-limits``)
FULL_STACK_MAX = 50_000
#: beyond ``FULL_STACK_MAX``, members of these classes are left out: each epoch of their
#: full-batch training passes every transition, for a fixed number of epochs; so is Phi_GCN
#: over a learned graph (``phi_gcn/graph``), whose epochs pass every edge of that graph
#: (``docs/decisions.md#size-limits``)
WHOLE_DATA_NETWORKS: tuple[type, ...] = (TGR,)
#: Phi_GCN over the trajectory edges still runs up to this many transitions: at 100k it gave
#: the default 0.96x the MSE (geometric mean of 16 runs, 0.74-1.19x) for 4-54 s more; a
#: cost rule beyond that, each epoch passing every transition (``docs/decisions.md#size-limits``)
TRAJECTORY_GCN_MAX = 200_000
#: beyond ``FULL_STACK_MAX`` a network's refit is the mean of at most this many seeds:
#: with that many labels one seed's variance is small against the fit's cost
#: (``docs/decisions.md#size-limits``)
LARGE_REFIT_SEEDS = 1
#: beyond ``FULL_STACK_MAX`` a ``final="refit"`` stack answers with the mean of the networks'
#: fold fits instead: the same accuracy as a one-seed refit at 100k, for less time, and the
#: answer is the fits that the nested estimate scores (``docs/decisions.md#size-limits``)
LARGE_FINAL = "bag"
#: a TRAIN fit's estimated peak bytes per node, per feature column of a node, and for the
#: prior's candidates per node: above the measured peaks (humanoid-run 1M with the next
#: state, 155 columns: 3.69 GiB, against 4.1 GiB estimated; 10M without it: 20.3 GiB, 28 GiB
#: estimated), so the pool's memory gate errs towards running fits one after another
TRAIN_NODE_BYTES = 1_600
TRAIN_COLUMN_BYTES = 16
TRAIN_PRIOR_BYTES = 320


def fit_memory(est: Any, t: Transitions) -> int:
    """A member fit's estimated peak bytes for the pool's memory gate: TRAIN's grow with the
    transitions and their columns; the other members' are small (0) up to the sizes where
    they run (the MLP holds the labelled pairs)."""
    if not is_train(est):
        return 0
    columns = t.obs_dim + t.act_dim
    if est.next_observations and t.next_observations is not None:
        columns += t.obs_dim
    per_node = TRAIN_NODE_BYTES + TRAIN_COLUMN_BYTES * columns
    if getattr(est, "prior_weight", 0) != 0:
        per_node += TRAIN_PRIOR_BYTES
    return len(t) * per_node


@dataclass(frozen=True)
class SizePlan:
    """The members that run for a dataset's size, their refit seeds, and those left out
    (member name to the reason)."""

    members: tuple[Settled, ...]
    refit_seeds: int
    final: str
    large: bool = False
    left_out: dict[str, str] = field(default_factory=dict)
    notes: dict[str, str] = field(default_factory=dict)

    def note(self) -> str:
        """One line on what the size changed ("" where nothing did)."""
        parts = [f"{name} left out: {why}" for name, why in self.left_out.items()]
        parts += list(self.notes.values())
        return "; ".join(parts)


def _left_out(est: Any, n: int) -> str:
    """Why a member does not run at ``n`` transitions beyond ``FULL_STACK_MAX`` ("" where it
    runs)."""
    whole = "its full-batch training passes every transition each epoch"
    if isinstance(est, WHOLE_DATA_NETWORKS):
        return f"{n:,} transitions > {FULL_STACK_MAX:,}: {whole}"
    if isinstance(est, PhiGCN) and est.graph is not None:  # TRAIN_GRAPH or a given one
        return (
            f"{n:,} transitions > {FULL_STACK_MAX:,}: its full-batch training passes every "
            "edge of the learned graph each epoch"
        )
    if isinstance(est, PhiGCN) and n > TRAJECTORY_GCN_MAX:
        return f"{n:,} transitions > {TRAJECTORY_GCN_MAX:,}: {whole}"
    return ""


def plan(members: Sequence[Settled], n: int, refit_seeds: int, final: str = "refit") -> SizePlan:
    """The stack's members, refit seeds and ``final`` for ``n`` transitions (module
    docstring)."""
    full_max = FULL_STACK_MAX
    if n <= full_max:
        return SizePlan(tuple(members), int(refit_seeds), final)
    kept: list[Settled] = []
    left: dict[str, str] = {}
    notes: dict[str, str] = {}
    for member in members:
        est = member.estimator
        why = _left_out(est, n)
        if why:
            left[member.name] = why
            continue
        unpriored = "prior_weight" not in member.params and getattr(est, "prior_weight", 0) != 0
        if is_train(est) and n > ALONE_PRIOR_MAX and unpriored:
            member = Settled(member.name, est, {**member.params, "prior_weight": 0.0})
            notes[f"{member.name} prior"] = (
                f"{member.name} without its prior beyond {ALONE_PRIOR_MAX:,} transitions"
            )
        kept.append(member)
    if not kept:  # no member scales: the first runs all the same, as it would alone
        kept.append(members[0])
        left.pop(members[0].name)
    seeds = min(int(refit_seeds), LARGE_REFIT_SEEDS)
    if final == "refit" and LARGE_FINAL != "refit":
        final = LARGE_FINAL
        notes["final"] = (
            f"the networks' answer the mean of their fold fits beyond {full_max:,} transitions"
        )
    elif seeds < int(refit_seeds):
        notes["refit_seeds"] = f"refits of {seeds} seed beyond {full_max:,} transitions"
    return SizePlan(tuple(kept), seeds, final, True, left, notes)
