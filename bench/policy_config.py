"""The policy study's constants and run identity, shared by its runner (``policy.py``), its
report (``policy_report.py``) and its budget (``policy_budget.py``): they import these, and the
report never imports the runner, so imports go one way.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from common import DATA, STUDY_TRANSITIONS, study_dataset
from rewardprop import DEFAULT_METHOD

RESULTS = Path(__file__).parent / "results"
#: The study's data: ``make-dataset --behaviour replay`` (mostly near-random and medium
#: episodes, a few good ones), where CRR on the true rewards clearly beats BC.
BEHAVIOUR = "replay"
#: Hidden units of CRR's and BC's networks. bench/policy_budget.py (policy_budget.md): on
#: drawer-open CRR on the true rewards plateaus alike with 64x64 (3,494-3,776 from 12,500 to
#: 20,000 steps) and 128x128 (3,545-3,983 from 15,000 to 22,500), and 64x64 runs 1.5-2x as
#: many steps/s on one thread as 128x128 and 2-3x as many as d3rlpy's default 256x256.
HIDDEN_UNITS: tuple[int, ...] = (64, 64)

#: The tasks the oracle check probes, in the order the study takes them, with their label
#: ratios: drawer-open, cartpole-swingup, button-press and plate-slide at the paper's appendix
#: ratios; the others at 10 %, the ratio of most of those four. The oracle check (CRR on the
#: true rewards, the first seed, before any other method runs) keeps the first
#: :data:`STUDY_TASKS` of them whose oracle learned (:func:`oracle_learned`). At the study's
#: protocol the first 14 gave 7 (drawer-open, cartpole-swingup, button-press, plate-slide,
#: window-open, sweep-into, push); the last three, Meta-World tasks with scripted experts,
#: were appended after that check, in this order, before any of their runs, for the eighth.
#: The tasks the check left out stay in the list so its rows explain the choice.
CANDIDATES: dict[str, float] = {
    "metaworld/drawer-open-v3": 0.10,
    "dmc/cartpole-swingup": 0.10,
    "metaworld/button-press-v3": 0.15,
    "metaworld/plate-slide-v3": 0.10,
    "dmc/walker-walk": 0.10,
    "metaworld/door-open-v3": 0.15,
    "metaworld/hammer-v3": 0.10,
    "metaworld/window-open-v3": 0.10,
    "dmc/cheetah-run": 0.10,
    "metaworld/sweep-into-v3": 0.10,
    "dmc/fish-swim": 0.10,
    "metaworld/coffee-button-v3": 0.10,
    "metaworld/push-v3": 0.10,
    "metaworld/reach-v3": 0.10,
    "metaworld/drawer-close-v3": 0.10,
    "metaworld/faucet-open-v3": 0.10,
    "metaworld/handle-press-v3": 0.10,
}
#: Tasks the study ranks the rewards on (the first this many candidates the oracle learned).
STUDY_TASKS = 8
LABEL_RATIOS: dict[str, float] = CANDIDATES
#: The seeds of the study (the first is the oracle check's).
SEEDS: tuple[int, ...] = (0, 1, 2, 3, 4)
#: Pessimistic rewards (``rewardprop.uncertainty.pessimistic_rewards``): the default's
#: filled rewards minus this many of their calibrated standard deviations. Fixed before the
#: study by a rule, not tuned on its tasks: one standard deviation (see docs/decisions.md,
#: Policies).
PESSIMISM_BETA = 1.0
#: The reward methods; the oracle first (it is checked first: if it does not beat BC and
#: UDS, the study measures its own pipeline, not the rewards).
METHODS: tuple[str, ...] = tuple(
    dict.fromkeys(
        ("oracle", "bc", "zero", "train", DEFAULT_METHOD, "pessimistic", "tgr", "phi_gcn")
    )
)
#: Reward methods TRAIN and the default are compared against (the oracle is the reference).
RIVALS = ("zero", "tgr", "phi_gcn", "bc")
#: The methods whose standing the verdict states.
CONTENDERS: tuple[str, ...] = tuple(dict.fromkeys(("train", DEFAULT_METHOD, "pessimistic")))
LABELS = {
    "zero": "zero (UDS)",
    DEFAULT_METHOD: f"{DEFAULT_METHOD} (default)",
    "pessimistic": f"pessimistic ({DEFAULT_METHOD} - {PESSIMISM_BETA:g} std)",
}
COLUMNS = (
    "task",
    "reward_method",
    "algo",
    "seed",
    "steps",
    "eval_every",
    "eval_episodes",
    "score",
    "return_mean",
    "return_std",
    "success_rate",
    "wall_seconds",
)
#: Share of each UDS batch drawn from the labelled transitions.
UDS_LABELLED_FRACTION = 0.5
#: The budget, from the learning curves of bench/policy_budget.py (policy_budget.md): CRR on
#: the true rewards stops improving by 15,000-20,000 steps and declines slowly after 20,000
#: (drawer-open, both widths); 20,000 is also the issue's floor. An evaluation every 10 % of
#: the budget, 10 episodes each.
STEPS, EVAL_EVERY, EVAL_EPISODES = 20_000, 2_000, 10
#: A run's score (the ``score`` column, what the report ranks): the mean return over its last
#: this many evaluations (16,000, 18,000 and 20,000 steps at the budget: the plateau of the
#: learning curves), fixed before the study runs; ``return_mean`` keeps the final evaluation.
SCORE_LAST = 3


@dataclass(frozen=True)
class Job:
    task: str
    method: str
    seed: int
    steps: int
    eval_every: int
    eval_episodes: int
    #: the dataset's size (:func:`common.study_dataset`)
    transitions: int = STUDY_TRANSITIONS
    #: the folder of the cached datasets, rewards (policy_rewards/) and runs (policy_runs/)
    data: Path = DATA
    #: ``auto`` trains on CUDA when torch sees a GPU, else on the CPU
    device: str = "auto"

    @property
    def algo(self) -> str:
        return "bc" if self.method == "bc" else "crr"

    @property
    def key(self) -> tuple[str, str, str, int, int, int, int]:
        return (
            self.task,
            self.method,
            self.algo,
            self.seed,
            self.steps,
            self.eval_every,
            self.eval_episodes,
        )

    @property
    def run_dir(self) -> Path:
        name = (
            f"{BEHAVIOUR}_{self.method}_seed{self.seed}_steps{self.steps}"
            f"_eval{self.eval_every}x{self.eval_episodes}"
        )
        return self.data / "policy_runs" / slug(self.task) / name

    def dataset(self) -> Any:
        """The task's study dataset (generated and cached on first use)."""
        return study_dataset(self.task, self.transitions, folder=self.data, behaviour=BEHAVIOUR)


def row_key(r: Mapping[str, Any]) -> tuple[str, str, str, int, int, int, int]:
    """A policy.csv row's identity, as :attr:`Job.key`."""
    return (
        r["task"],
        r["reward_method"],
        r["algo"],
        r["seed"],
        r["steps"],
        r["eval_every"],
        r["eval_episodes"],
    )


def oracle_learned(row: Mapping[str, Any], data_return_mean: float) -> bool:
    """The oracle check of one task: CRR on the true rewards (its first-seed row) learned when
    its score beats the dataset's mean episode return and, on Meta-World, it succeeded at least
    once in its final evaluation."""
    score = row["score"] if row["score"] == row["score"] else row["return_mean"]
    succeeded = not row["task"].startswith("metaworld/") or row["success_rate"] > 0
    return bool(score > data_return_mean and succeeded)


def select_tasks(
    checks: Mapping[str, Mapping[str, Any]], references: Mapping[str, Mapping[str, Any]]
) -> list[str]:
    """The study's tasks: the first :data:`STUDY_TASKS` candidates, in :data:`CANDIDATES`
    order, whose oracle check (``checks``: task to its first-seed oracle row) passed."""
    kept = [
        t
        for t in CANDIDATES
        if t in checks and t in references
        and oracle_learned(checks[t], references[t]["return_mean"])
    ]  # fmt: skip
    return kept[:STUDY_TASKS]


def slug(task: str) -> str:
    return task.replace("/", "_")
