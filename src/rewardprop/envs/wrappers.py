"""Uniform wrappers over the Meta-World and dm_control simulators.

Both expose flat float64 observations, a box action space and gymnasium-style
``(obs, reward, terminated, truncated, info)`` steps. The simulators are imported lazily.
"""

from __future__ import annotations

import abc
import warnings
from typing import Any

import numpy as np
import numpy.typing as npt

from rewardprop.envs.spec import TaskSpec
from rewardprop.errors import InputError
from rewardprop.seeding import make_rng

FloatArray = npt.NDArray[np.float64]
UInt8Array = npt.NDArray[np.uint8]
StepResult = tuple[FloatArray, float, bool, bool, dict[str, Any]]

#: Meta-World's own episode length (``SawyerXYZEnv.max_path_length``).
METAWORLD_MAX_PATH_LENGTH = 500
#: Camera used for Meta-World pixels (a fixed view of the whole table).
METAWORLD_CAMERA = "corner2"
#: Camera used for dm_control pixels (the suite's default tracking camera).
DMC_CAMERA_ID = 0

_SEED_HIGH = 2**31 - 1


def _missing_extra(package: str, exc: ImportError) -> InputError:
    return InputError(
        "task",
        f"the {package} simulator is not installed ({exc})",
        "install the simulation extra: pip install 'rewardprop[sim]'",
    )


class SimEnv(abc.ABC):
    """The interface every task environment offers.

    Attributes
    ----------
    task_id : the namespaced task id
    observation_dim, action_dim : flat widths
    action_low, action_high : float64 bounds of the action box
    max_episode_steps : episodes truncate after this many steps
    observation_fields : ``((key, width), ...)`` for Dict observations (dm_control), else None
    """

    task_id: str
    observation_dim: int
    action_dim: int
    action_low: FloatArray
    action_high: FloatArray
    max_episode_steps: int
    observation_fields: tuple[tuple[str, int], ...] | None = None
    #: the camera is mounted rolled by 180 degrees (Meta-World's corner cameras)
    _upside_down = False

    def __init__(self, render_size: int | None) -> None:
        self.render_size = render_size
        self._renderer: Any = None
        self._t = 0

    @property
    def elapsed_steps(self) -> int:
        """Steps taken since the last reset."""
        return self._t

    @abc.abstractmethod
    def reset(self) -> FloatArray:
        """Start a new episode; return its first observation."""

    @abc.abstractmethod
    def step(self, action: npt.ArrayLike) -> StepResult:
        """Apply one action (clipped to the action box)."""

    def render(self) -> UInt8Array:
        """The current frame, ``(size, size, 3)`` uint8 (needs ``render_size``)."""
        if self.render_size is None:
            raise InputError("pixels", "this environment was built without a render size", "")
        if self._renderer is None:
            import mujoco

            model, _ = self._mj_model_data()
            self._renderer = mujoco.Renderer(model, self.render_size, self.render_size)
            # shadows and reflections cost 3-4x the render time on a software (llvmpipe) GL
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
            self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
        _, data = self._mj_model_data()
        self._renderer.update_scene(data, camera=self._camera())
        frame: UInt8Array = self._renderer.render()
        if self._upside_down:
            return np.ascontiguousarray(frame[::-1, ::-1])
        return frame.copy()

    @abc.abstractmethod
    def _mj_model_data(self) -> tuple[Any, Any]:
        """The raw ``mujoco.MjModel`` and ``mujoco.MjData``."""

    @abc.abstractmethod
    def _camera(self) -> str | int:
        """The camera name or id used for pixels."""

    def close(self) -> None:
        """Free the renderer (the simulators hold nothing else worth freeing)."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    def _clip(self, action: npt.ArrayLike) -> FloatArray:
        a = np.asarray(action, dtype=np.float64).reshape(-1)
        if a.shape[0] != self.action_dim:
            raise InputError(
                "action", f"has {a.shape[0]} entries", f"give {self.action_dim} action entries"
            )
        return np.clip(a, self.action_low, self.action_high)


class MetaWorldEnv(SimEnv):
    """One Meta-World v3 task; each episode draws one of the 50 MT1 train goals.

    The goal index of the current episode is :attr:`task_index`.
    """

    _upside_down = True

    def __init__(
        self,
        spec: TaskSpec,
        seed: int,
        max_steps: int | None = None,
        render_size: int | None = None,
    ) -> None:
        super().__init__(render_size)
        try:
            import metaworld
        except ImportError as exc:  # pragma: no cover - depends on the install
            raise _missing_extra("metaworld", exc) from exc
        self.task_id = spec.task_id
        self.name = spec.name
        self._rng = make_rng(seed)
        mt1: Any = metaworld.MT1
        benchmark: Any = mt1(spec.name, seed=int(self._rng.integers(_SEED_HIGH)))
        self._tasks: list[Any] = list(benchmark.train_tasks)
        self._env: Any = benchmark.train_classes[spec.name]()
        self.task_index = 0
        self._env.set_task(self._tasks[0])
        self.max_episode_steps = METAWORLD_MAX_PATH_LENGTH if max_steps is None else int(max_steps)
        self._env.max_path_length = self.max_episode_steps
        space = self._env.action_space
        self.action_low = np.asarray(space.low, dtype=np.float64)
        self.action_high = np.asarray(space.high, dtype=np.float64)
        self.action_dim = int(self.action_low.shape[0])
        self.observation_dim = int(self._env.observation_space.shape[0])
        self.observation_fields = None

    @property
    def n_goals(self) -> int:
        return len(self._tasks)

    @property
    def raw(self) -> Any:
        """The underlying ``SawyerXYZEnv``."""
        return self._env

    def reset(self) -> FloatArray:
        self.task_index = int(self._rng.integers(len(self._tasks)))
        self._env.set_task(self._tasks[self.task_index])
        obs, _ = self._env.reset()
        self._t = 0
        return np.array(obs, dtype=np.float64)

    def step(self, action: npt.ArrayLike) -> StepResult:
        obs, reward, terminated, truncated, info = self._env.step(self._clip(action))
        self._t += 1
        info = dict(info)
        info["success"] = bool(info.get("success", 0.0))
        return (
            np.array(obs, dtype=np.float64),
            float(reward),
            bool(terminated),
            bool(truncated) or self._t >= self.max_episode_steps,
            info,
        )

    def _mj_model_data(self) -> tuple[Any, Any]:
        return self._env.model, self._env.data

    def _camera(self) -> str | int:
        return METAWORLD_CAMERA


class DMCEnv(SimEnv):
    """One dm_control suite task; observations flattened in the native key order."""

    def __init__(
        self,
        spec: TaskSpec,
        seed: int,
        max_steps: int | None = None,
        render_size: int | None = None,
    ) -> None:
        super().__init__(render_size)
        try:
            with warnings.catch_warnings():
                # glfw complains about a missing DISPLAY when no GL backend is chosen
                warnings.filterwarnings("ignore", message=".*DISPLAY.*")
                from dm_control import suite
        except ImportError as exc:  # pragma: no cover - depends on the install
            raise _missing_extra("dm_control", exc) from exc
        if not hasattr(np, "in1d"):
            # dm_control 1.0.28's quadruped still calls np.in1d, which numpy 2.4 removed;
            # np.isin is its documented replacement (the same values for its 1-D use)
            setattr(np, "in1d", np.isin)  # noqa: B010
        self.task_id = spec.task_id
        self.domain = spec.domain
        self.task = spec.task
        rng = make_rng(seed)
        self._env = suite.load(
            spec.domain, spec.task, task_kwargs={"random": int(rng.integers(_SEED_HIGH))}
        )
        obs_spec = self._env.observation_spec()
        self._keys = tuple(obs_spec.keys())
        self.observation_fields = tuple(
            (str(k), int(np.prod(v.shape, dtype=np.int64))) for k, v in obs_spec.items()
        )
        self.observation_dim = sum(w for _, w in self.observation_fields)
        act = self._env.action_spec()
        self.action_low = np.broadcast_to(
            np.asarray(act.minimum, dtype=np.float64), act.shape
        ).copy()
        self.action_high = np.broadcast_to(
            np.asarray(act.maximum, dtype=np.float64), act.shape
        ).copy()
        self.action_dim = int(np.prod(act.shape))
        limit = float(getattr(self._env, "_step_limit", float("inf")))
        native = int(limit) if np.isfinite(limit) else 1000
        self.max_episode_steps = native if max_steps is None else min(native, int(max_steps))

    @property
    def raw(self) -> Any:
        """The underlying ``dm_control.rl.control.Environment``."""
        return self._env

    def _flatten(self, observation: Any) -> FloatArray:
        parts = [np.asarray(observation[k], dtype=np.float64).reshape(-1) for k in self._keys]
        return np.concatenate(parts) if len(parts) > 1 else parts[0].copy()

    def reset(self) -> FloatArray:
        ts = self._env.reset()
        self._t = 0
        return self._flatten(ts.observation)

    def step(self, action: npt.ArrayLike) -> StepResult:
        ts = self._env.step(self._clip(action))
        self._t += 1
        last = bool(ts.last())
        terminated = last and ts.discount is not None and float(ts.discount) == 0.0
        truncated = not terminated and (last or self._t >= self.max_episode_steps)
        reward = 0.0 if ts.reward is None else float(ts.reward)
        return self._flatten(ts.observation), reward, terminated, truncated, {}

    def _mj_model_data(self) -> tuple[Any, Any]:
        physics = self._env.physics
        return physics.model.ptr, physics.data.ptr

    def _camera(self) -> str | int:
        return DMC_CAMERA_ID
