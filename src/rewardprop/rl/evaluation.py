"""The one evaluation loop: roll a policy out in a task's simulator and score it."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

from rewardprop.envs.registry import make_env, parse_task_id
from rewardprop.errors import InputError

PredictFn = Callable[[npt.NDArray[np.float32]], npt.ArrayLike]


@dataclass(frozen=True)
class Evaluation:
    """Scores of a policy over ``episodes`` evaluation episodes.

    Attributes
    ----------
    return_mean, return_std : mean and (population) std of the undiscounted episode returns
    success_rate : share of episodes in which Meta-World's ``success`` was ever true;
        None for dm_control, which has no success signal
    returns : every episode's return, in order
    """

    task: str
    episodes: int
    seed: int
    return_mean: float
    return_std: float
    success_rate: float | None
    returns: tuple[float, ...]

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def _predict_fn(policy: Any) -> PredictFn:
    """A function from one observation to one action, for a d3rlpy algorithm or a callable."""
    if hasattr(policy, "predict"):

        def predict(obs: npt.NDArray[np.float32]) -> npt.ArrayLike:
            # a batch of one observation in, its one action out
            return np.asarray(policy.predict(obs[None]), dtype=np.float64).reshape(-1)

        return predict
    if callable(policy):
        fn: PredictFn = policy
        return fn
    raise InputError("policy", f"{type(policy).__name__} cannot act", "pass a d3rlpy algorithm")


def evaluate_policy(
    policy: Any,
    task_id: str,
    episodes: int,
    seed: int,
    max_steps: int | None = None,
    progress: Callable[[int], None] | None = None,
) -> Evaluation:
    """Roll ``policy`` out for ``episodes`` episodes of ``task_id`` and score it.

    Parameters
    ----------
    policy : a d3rlpy algorithm (its ``predict``) or a function from one float32 observation
        of shape ``(obs_dim,)`` to one action; actions are clipped to the action box by the env
    task_id : a task id of :func:`rewardprop.envs.list_tasks`, built with ``make_env``
    episodes : number of episodes, each to the task's own length (or ``max_steps``)
    seed : seeds the environment (goals, initial states) and torch's generator for the policy's
        own sampling (CRR picks among sampled actions), inside a forked torch RNG so a call
        in the middle of training leaves the training draws untouched
    max_steps : cap on the episode length (tests, quick looks)
    progress : called with the number of finished episodes after each episode

    The same policy, task and seed give the same scores.
    """
    if isinstance(episodes, bool) or int(episodes) != episodes or episodes < 1:
        raise InputError("episodes", f"is {episodes!r}", "give a positive number of episodes")
    spec = parse_task_id(task_id)
    predict = _predict_fn(policy)
    import torch

    returns: list[float] = []
    successes: list[bool] = []
    env = make_env(spec.task_id, seed, max_steps)
    try:
        with torch.random.fork_rng():
            torch.manual_seed(seed)
            for _ in range(int(episodes)):
                obs = env.reset()
                total, success = 0.0, False
                while True:
                    action = predict(np.asarray(obs, dtype=np.float32))
                    obs, reward, terminated, truncated, info = env.step(action)
                    total += float(reward)
                    success = success or bool(info.get("success", False))
                    if terminated or truncated:
                        break
                returns.append(total)
                successes.append(success)
                if progress is not None:
                    progress(len(returns))
    finally:
        env.close()
    arr = np.asarray(returns, dtype=np.float64)
    return Evaluation(
        task=spec.task_id,
        episodes=int(episodes),
        seed=int(seed),
        return_mean=float(arr.mean()),
        return_std=float(arr.std()),
        success_rate=float(np.mean(successes)) if spec.suite == "metaworld" else None,
        returns=tuple(float(r) for r in returns),
    )
