"""Simulated tasks (Meta-World v3, dm_control) and the offline datasets generated from them.

The simulators are an optional extra (``pip install 'rewardprop[sim]'``) imported lazily.
"""

from __future__ import annotations

from rewardprop.envs.generate import behaviour_mixture, card_path, make_dataset, write_card
from rewardprop.envs.registry import (
    DMC_BENCHMARK_TASKS,
    METAWORLD_BENCHMARK_TASKS,
    TaskSpec,
    list_tasks,
    make_env,
    parse_task_id,
    preset_for,
)

__all__ = [
    "DMC_BENCHMARK_TASKS",
    "METAWORLD_BENCHMARK_TASKS",
    "TaskSpec",
    "behaviour_mixture",
    "card_path",
    "list_tasks",
    "make_dataset",
    "make_env",
    "parse_task_id",
    "preset_for",
    "write_card",
]
