"""Task registry: namespaced task ids and the one environment factory.

Ids are ``metaworld/<name>-v3`` for the 50 Meta-World v3 tasks and ``dmc/<domain>-<task>`` for
the dm_control suite (``dmc/cheetah-run``, ``dmc/ball_in_cup-catch``). The simulators are
optional extras and are imported only when an environment is built.
"""

from __future__ import annotations

import difflib

from rewardprop.envs.spec import Suite, TaskSpec
from rewardprop.envs.wrappers import DMCEnv, MetaWorldEnv, SimEnv
from rewardprop.errors import InputError

__all__ = [
    "DMC_BENCHMARK_TASKS",
    "DMC_TASKS",
    "METAWORLD_BENCHMARK_TASKS",
    "METAWORLD_TASKS",
    "Suite",
    "TaskSpec",
    "list_tasks",
    "make_env",
    "parse_task_id",
    "preset_for",
]

#: The 50 Meta-World v3 task names, in ``metaworld.env_dict.ALL_V3_ENVIRONMENTS`` order
#: (a test checks this against the installed package).
METAWORLD_TASKS: tuple[str, ...] = (
    "assembly-v3",
    "basketball-v3",
    "bin-picking-v3",
    "box-close-v3",
    "button-press-topdown-v3",
    "button-press-topdown-wall-v3",
    "button-press-v3",
    "button-press-wall-v3",
    "coffee-button-v3",
    "coffee-pull-v3",
    "coffee-push-v3",
    "dial-turn-v3",
    "disassemble-v3",
    "door-close-v3",
    "door-lock-v3",
    "door-open-v3",
    "door-unlock-v3",
    "hand-insert-v3",
    "drawer-close-v3",
    "drawer-open-v3",
    "faucet-open-v3",
    "faucet-close-v3",
    "hammer-v3",
    "handle-press-side-v3",
    "handle-press-v3",
    "handle-pull-side-v3",
    "handle-pull-v3",
    "lever-pull-v3",
    "pick-place-wall-v3",
    "pick-out-of-hole-v3",
    "pick-place-v3",
    "plate-slide-v3",
    "plate-slide-side-v3",
    "plate-slide-back-v3",
    "plate-slide-back-side-v3",
    "peg-insert-side-v3",
    "peg-unplug-side-v3",
    "soccer-v3",
    "stick-push-v3",
    "stick-pull-v3",
    "push-v3",
    "push-wall-v3",
    "push-back-v3",
    "reach-v3",
    "reach-wall-v3",
    "shelf-place-v3",
    "sweep-into-v3",
    "sweep-v3",
    "window-open-v3",
    "window-close-v3",
)

#: ``dm_control.suite.ALL_TASKS`` (domain, task) pairs (a test checks this against the package).
DMC_TASKS: tuple[tuple[str, str], ...] = (
    ("acrobot", "swingup"),
    ("acrobot", "swingup_sparse"),
    ("ball_in_cup", "catch"),
    ("cartpole", "balance"),
    ("cartpole", "balance_sparse"),
    ("cartpole", "swingup"),
    ("cartpole", "swingup_sparse"),
    ("cartpole", "two_poles"),
    ("cartpole", "three_poles"),
    ("cheetah", "run"),
    ("dog", "stand"),
    ("dog", "walk"),
    ("dog", "trot"),
    ("dog", "run"),
    ("dog", "fetch"),
    ("finger", "spin"),
    ("finger", "turn_easy"),
    ("finger", "turn_hard"),
    ("fish", "upright"),
    ("fish", "swim"),
    ("hopper", "stand"),
    ("hopper", "hop"),
    ("humanoid", "stand"),
    ("humanoid", "walk"),
    ("humanoid", "run"),
    ("humanoid", "run_pure_state"),
    ("humanoid_CMU", "stand"),
    ("humanoid_CMU", "walk"),
    ("humanoid_CMU", "run"),
    ("lqr", "lqr_2_1"),
    ("lqr", "lqr_6_2"),
    ("manipulator", "bring_ball"),
    ("manipulator", "bring_peg"),
    ("manipulator", "insert_ball"),
    ("manipulator", "insert_peg"),
    ("pendulum", "swingup"),
    ("point_mass", "easy"),
    ("point_mass", "hard"),
    ("quadruped", "walk"),
    ("quadruped", "run"),
    ("quadruped", "escape"),
    ("quadruped", "fetch"),
    ("reacher", "easy"),
    ("reacher", "hard"),
    ("stacker", "stack_2"),
    ("stacker", "stack_4"),
    ("swimmer", "swimmer6"),
    ("swimmer", "swimmer15"),
    ("walker", "stand"),
    ("walker", "walk"),
    ("walker", "run"),
)

#: The five dm_control tasks of the benchmark (SAC checkpoints exist for these).
DMC_BENCHMARK_TASKS: tuple[str, ...] = (
    "dmc/cheetah-run",
    "dmc/walker-walk",
    "dmc/fish-swim",
    "dmc/humanoid-run",
    "dmc/cartpole-swingup",
)

#: The Meta-World tasks of the benchmark.
METAWORLD_BENCHMARK_TASKS: tuple[str, ...] = (
    "metaworld/hammer-v3",
    "metaworld/button-press-v3",
    "metaworld/sweep-into-v3",
    "metaworld/drawer-open-v3",
)

_ALL_IDS: tuple[str, ...] = tuple(f"metaworld/{n}" for n in METAWORLD_TASKS) + tuple(
    f"dmc/{d}-{t}" for d, t in DMC_TASKS
)


def list_tasks(suite: Suite | None = None) -> list[str]:
    """Every known task id, optionally of one suite only (``metaworld`` or ``dmc``)."""
    if suite is None:
        return list(_ALL_IDS)
    if suite not in ("metaworld", "dmc"):
        raise InputError("suite", f"unknown suite {suite!r}", "use 'metaworld' or 'dmc'")
    return [t for t in _ALL_IDS if t.startswith(f"{suite}/")]


def parse_task_id(task_id: str) -> TaskSpec:
    """Parse and check a namespaced task id; an unknown id raises :class:`InputError`.

    The error lists the closest known ids (``difflib``).
    """
    text = str(task_id).strip()
    if text in _ALL_IDS:
        suite, rest = text.split("/", 1)
        if suite == "metaworld":
            return TaskSpec(text, "metaworld", rest)
        domain, task = rest.split("-", 1)
        return TaskSpec(text, "dmc", domain, task)
    candidates = list(_ALL_IDS)
    close = difflib.get_close_matches(text, candidates, n=5, cutoff=0.5)
    if not close and "/" not in text:
        # a bare name such as "drawer-open-v3" or "cheetah-run"
        close = [c for c in candidates if c.split("/", 1)[1] == text]
        close += difflib.get_close_matches(
            text, [c.split("/", 1)[1] for c in candidates], n=5, cutoff=0.5
        )
        close = [c if "/" in c else _with_namespace(c) for c in close]
        close = list(dict.fromkeys(close))[:5]
    hint = f"did you mean {', '.join(close)}?" if close else "see list_tasks()"
    raise InputError(
        "task",
        f"unknown task id {text!r}",
        f"use metaworld/<name>-v3 or dmc/<domain>-<task>; {hint}",
    )


def _with_namespace(bare: str) -> str:
    for c in _ALL_IDS:
        if c.split("/", 1)[1] == bare:
            return c
    return bare


def preset_for(task_id: str) -> str:
    """The factor preset of a task: ``metaworld`` or ``dmc/<domain>``.

    See :func:`rewardprop.factors.preset_blocks`; dm_control presets exist for the five benchmark
    domains (cheetah, walker, fish, humanoid, cartpole). Other domains still name their preset,
    and datasets made here carry ``observation_fields`` for a per-key split.
    """
    spec = parse_task_id(task_id)
    return "metaworld" if spec.suite == "metaworld" else f"dmc/{spec.domain}"


def make_env(
    task_id: str,
    seed: int,
    max_steps: int | None = None,
    render_size: int | None = None,
) -> SimEnv:
    """Build the environment of a task behind one small uniform interface.

    Parameters
    ----------
    task_id : a namespaced id from :func:`list_tasks`
    seed : seeds everything random in the environment (goal draws, initial states), through
        :func:`rewardprop.seeding.make_rng`
    max_steps : cap on the episode length (defaults to the task's own: 500 for Meta-World,
        1000 for the dm_control suite); an episode truncates when it is reached
    render_size : when given, :meth:`SimEnv.render` returns square RGB frames of this size

    Returns
    -------
    SimEnv
        ``reset() -> obs``, ``step(action) -> (obs, reward, terminated, truncated, info)``,
        with flat float64 observations.
    """
    spec = parse_task_id(task_id)
    if max_steps is not None and int(max_steps) < 1:
        raise InputError("max_steps", f"is {max_steps}", "give a positive episode length")
    if render_size is not None and int(render_size) < 8:
        raise InputError("pixels", f"size {render_size} is too small", "use at least 8 pixels")
    if spec.suite == "metaworld":
        return MetaWorldEnv(spec, seed, max_steps, render_size)
    return DMCEnv(spec, seed, max_steps, render_size)
