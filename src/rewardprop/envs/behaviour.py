"""Behaviour policies that generate the offline data.

Meta-World: the package's scripted expert with per-episode Gaussian action noise whose std is
drawn from a mixture (near-expert, noisy, near-random), so a dataset holds successful and failed
episodes. dm_control: SAC actors saved at several stages of training (``bench/train_sac.py``),
one stage per episode, with per-episode action noise, as in RL Unplugged.
"""

from __future__ import annotations

import abc
import json
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from rewardprop.errors import InputError

if TYPE_CHECKING:
    from rewardprop.envs.spec import TaskSpec
    from rewardprop.envs.wrappers import SimEnv

FloatArray = npt.NDArray[np.float64]

#: Environment variable naming the folder of SAC checkpoints (``<domain>-<task>/stage<N>.pt``).
CHECKPOINT_ENV = "REWARDPROP_CHECKPOINTS"


@dataclass(frozen=True)
class NoiseComponent:
    """One mixture component of the per-episode behaviour noise.

    With probability ``weight`` an episode uses this component: its Gaussian action-noise std is
    drawn uniformly from ``[std_low, std_high]`` and its random-action rate from
    ``[random_low, random_high]`` (at each step, with that probability, the action is drawn
    uniformly from the action box instead).
    """

    name: str
    weight: float
    std_low: float
    std_high: float
    random_low: float = 0.0
    random_high: float = 0.0

    def as_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "weight": self.weight,
            "std_low": self.std_low,
            "std_high": self.std_high,
            "random_action_rate_low": self.random_low,
            "random_action_rate_high": self.random_high,
        }


#: Meta-World: noise on the scripted expert's actions (actions live in [-1, 1]). Gaussian noise
#: alone hardly makes the closed-loop experts fail (button-press succeeded in 6 of 6 episodes at
#: std 1.5, drawer-open in 5 of 6), so the near-random component also replaces 60-100 % of the
#: actions by uniform random ones (success then 0-25 % on the four benchmark tasks).
METAWORLD_NOISE: tuple[NoiseComponent, ...] = (
    NoiseComponent("near_expert", 0.4, 0.05, 0.1),
    NoiseComponent("noisy", 0.35, 0.3, 0.5),
    NoiseComponent("near_random", 0.25, 1.0, 1.5, 0.6, 1.0),
)

#: dm_control: noise on the SAC actor's mean action.
DMC_NOISE: tuple[NoiseComponent, ...] = (
    NoiseComponent("low", 0.5, 0.05, 0.2),
    NoiseComponent("medium", 0.35, 0.3, 0.5),
    NoiseComponent("high", 0.15, 0.8, 1.0),
)
_DMC_NOISE_TEXT = "per-episode Gaussian noise on the mean action, std ~ mixture below, clipped"

#: Meta-World ``replay``: like the replay buffer of an agent that learned the task, mostly
#: near-random and medium episodes and a few good ones. Gaussian noise alone leaves the
#: closed-loop experts succeeding (see :data:`METAWORLD_NOISE`), so the medium component
#: replaces 70-90 % of the expert's actions by uniform random ones: measured on 10 episodes
#: each (seed 1), a 50 % rate still succeeded in 10 of 10 on drawer-open and button-press,
#: 70 % in 8 and 10, 80 % in 4 and 2 (hammer: 1 of 10 at 50 %, 0 from 70 %). Near-random
#: episodes take 90-100 % random actions; the good episodes are what the reward has to single
#: out.
METAWORLD_REPLAY_NOISE: tuple[NoiseComponent, ...] = (
    NoiseComponent("near_random", 0.5, 1.0, 1.5, 0.9, 1.0),
    NoiseComponent("medium", 0.4, 0.3, 0.5, 0.7, 0.9),
    NoiseComponent("good", 0.1, 0.05, 0.1),
)

#: dm_control ``replay``: most episodes with heavy noise, few with little, and the early SAC
#: stages drawn more often than the late ones (:func:`replay_stage_weights`), as in an RL
#: Unplugged-style mixture of a learning agent's experience.
DMC_REPLAY_NOISE: tuple[NoiseComponent, ...] = (
    NoiseComponent("high", 0.5, 0.8, 1.0),
    NoiseComponent("medium", 0.35, 0.3, 0.5),
    NoiseComponent("low", 0.15, 0.05, 0.2),
)


def replay_stage_weights(n_stages: int) -> FloatArray:
    """Stage weights of the ``replay`` behaviour: ``n, n-1, ..., 1`` normalised (4 stages:
    40 %, 30 %, 20 %, 10 %), so the earliest, weakest actor is drawn most often."""
    w = np.arange(n_stages, 0, -1, dtype=np.float64)
    out: FloatArray = w / w.sum()
    return out


@dataclass(frozen=True)
class BehaviourKind:
    """A named behaviour mixture of ``make-dataset --behaviour``.

    Attributes
    ----------
    name : the CLI name
    metaworld_noise, dmc_noise : the per-episode noise mixture of each suite
    early_stages : dm_control stages weighted by :func:`replay_stage_weights` (else uniform)
    summary : one line for the dataset card
    """

    name: str
    metaworld_noise: tuple[NoiseComponent, ...]
    dmc_noise: tuple[NoiseComponent, ...]
    early_stages: bool
    summary: str

    def noise(self, suite: str) -> tuple[NoiseComponent, ...]:
        return self.metaworld_noise if suite == "metaworld" else self.dmc_noise

    def stage_weights(self, n_stages: int) -> FloatArray | None:
        """The dm_control stage weights (None: uniform)."""
        return replay_stage_weights(n_stages) if self.early_stages else None


#: The behaviour mixtures by name; ``mixture`` (the first) is the default.
BEHAVIOURS: dict[str, BehaviourKind] = {
    "mixture": BehaviourKind(
        "mixture",
        METAWORLD_NOISE,
        DMC_NOISE,
        early_stages=False,
        summary="near-expert heavy: 40 % near-expert, 35 % noisy, 25 % near-random episodes "
        "(Meta-World); SAC stages drawn uniformly, half with low noise (dm_control)",
    ),
    "replay": BehaviourKind(
        "replay",
        METAWORLD_REPLAY_NOISE,
        DMC_REPLAY_NOISE,
        early_stages=True,
        summary="replay-buffer-like: 50 % near-random, 40 % medium, 10 % good episodes "
        "(Meta-World); early SAC stages drawn most often, half with heavy noise (dm_control)",
    ),
}
DEFAULT_BEHAVIOUR = "mixture"


def behaviour_kind(name: str) -> BehaviourKind:
    """The behaviour mixture called ``name``; :class:`InputError` names the choices."""
    if name not in BEHAVIOURS:
        raise InputError(
            "behaviour", f"unknown behaviour {name!r}", f"use one of {', '.join(BEHAVIOURS)}"
        )
    return BEHAVIOURS[name]


def _check_mixture(components: Sequence[NoiseComponent]) -> tuple[NoiseComponent, ...]:
    comps = tuple(components)
    if not comps:
        raise InputError("mixture", "has no components", "give at least one noise component")
    for c in comps:
        if c.weight < 0 or not np.isfinite(c.weight):
            raise InputError("mixture", f"component {c.name!r} has weight {c.weight}", "use >= 0")
        if not (0 <= c.std_low <= c.std_high):
            raise InputError(
                "mixture",
                f"component {c.name!r} has std range [{c.std_low}, {c.std_high}]",
                "use 0 <= std_low <= std_high",
            )
        if not (0 <= c.random_low <= c.random_high <= 1):
            raise InputError(
                "mixture",
                f"component {c.name!r} has random-action range [{c.random_low}, {c.random_high}]",
                "use 0 <= random_low <= random_high <= 1",
            )
    if sum(c.weight for c in comps) <= 0:
        raise InputError("mixture", "weights sum to 0", "give a positive weight")
    return comps


@dataclass(frozen=True)
class EpisodePlan:
    """What one episode's behaviour was: mixture component, noise std, random-action rate and
    policy stage."""

    component: int
    noise_std: float
    random_rate: float = 0.0
    stage: int = 0


class Behaviour(abc.ABC):
    """A stochastic behaviour policy; all randomness comes from the caller's Generator."""

    def __init__(self, env: SimEnv, noise: Sequence[NoiseComponent]) -> None:
        self.noise = _check_mixture(noise)
        w = np.asarray([c.weight for c in self.noise], dtype=np.float64)
        self._weights = w / w.sum()
        self._low = env.action_low
        self._high = env.action_high
        self._act_dim = env.action_dim
        self._horizon = env.max_episode_steps
        self._eps = np.zeros((self._horizon, self._act_dim))
        self._uniform = np.zeros((self._horizon, self._act_dim))
        self._replace = np.zeros(self._horizon, dtype=bool)

    def begin_episode(self, rng: np.random.Generator) -> EpisodePlan:
        """Draw this episode's component, noise std, random-action rate (and stage), and its
        noise sequence."""
        k = int(rng.choice(len(self.noise), p=self._weights))
        comp = self.noise[k]
        std = float(rng.uniform(comp.std_low, comp.std_high))
        rate = float(rng.uniform(comp.random_low, comp.random_high))
        stage = self._draw_stage(rng)
        shape = (self._horizon, self._act_dim)
        self._eps = rng.normal(0.0, std, size=shape)
        self._uniform = rng.uniform(self._low, self._high, size=shape)
        self._replace = rng.random(self._horizon) < rate
        return EpisodePlan(k, std, rate, stage)

    @property
    def random_steps(self) -> npt.NDArray[np.bool_]:
        """Which steps of the current episode take a uniform random action."""
        return self._replace

    def _draw_stage(self, rng: np.random.Generator) -> int:
        return 0

    def act(self, obs: FloatArray, t: int) -> FloatArray:
        """The noisy action at step ``t`` of the episode, clipped to the action box."""
        if self._replace[t]:
            out: FloatArray = self._uniform[t].copy()
            return out
        a: FloatArray = self._mean_action(obs) + self._eps[t]
        np.clip(a, self._low, self._high, out=a)
        return a

    @abc.abstractmethod
    def _mean_action(self, obs: FloatArray) -> FloatArray:
        """The noise-free action."""

    @abc.abstractmethod
    def describe(self) -> dict[str, Any]:
        """A JSON-able description of the behaviour mixture (for the dataset card)."""


class MetaWorldExpert(Behaviour):
    """``metaworld.policies.ENV_POLICY_MAP[name]`` with per-episode Gaussian noise."""

    def __init__(
        self, env: SimEnv, name: str, noise: Sequence[NoiseComponent] = METAWORLD_NOISE
    ) -> None:
        super().__init__(env, noise)
        from metaworld.policies import ENV_POLICY_MAP

        self.name = name
        policy_cls: Any = ENV_POLICY_MAP[name]
        self._policy: Any = policy_cls()

    def _mean_action(self, obs: FloatArray) -> FloatArray:
        out: FloatArray = np.asarray(self._policy.get_action(obs), dtype=np.float64)
        return out

    def describe(self) -> dict[str, Any]:
        return metaworld_mixture(self.name, self.noise)


def metaworld_mixture(
    name: str, noise: Sequence[NoiseComponent] = METAWORLD_NOISE
) -> dict[str, Any]:
    """Description of the Meta-World behaviour mixture."""
    return {
        "policy": f"metaworld.policies.ENV_POLICY_MAP[{name!r}] (scripted expert)",
        "noise": (
            "per-episode Gaussian action noise, std ~ mixture below, actions clipped; "
            "a per-episode share of the steps takes uniform random actions instead"
        ),
        "components": [c.as_dict() for c in noise],
    }


# dm_control: SAC actor checkpoints --------------------------------------------------------


def default_checkpoint_dir() -> Path:
    """The folder of SAC checkpoints used when no ``checkpoint_dir`` is given.

    ``$REWARDPROP_CHECKPOINTS`` when it is set (it must name a folder), else the committed
    checkpoints of the source checkout this package is imported from
    (:func:`committed_checkpoint_dir`). An installed package carries no checkpoints: then this
    raises :class:`InputError` naming the variable.
    """
    env = os.environ.get(CHECKPOINT_ENV)
    if env:
        folder = Path(env).expanduser()
        if not folder.is_dir():
            raise InputError(
                "checkpoint_dir",
                f"${CHECKPOINT_ENV} is {env!r}, which is not a folder",
                f"point ${CHECKPOINT_ENV} at a folder holding <domain>-<task>/stage<N>.pt",
            )
        return folder
    committed = committed_checkpoint_dir()
    if committed is None:
        raise InputError(
            "checkpoint_dir",
            "no checkpoint folder was given and this installed rewardprop carries none (the "
            "committed ones are in bench/checkpoints of a source checkout)",
            f"set ${CHECKPOINT_ENV} to a folder holding <domain>-<task>/stage<N>.pt (e.g. a "
            "checkout's bench/checkpoints), or pass checkpoint_dir to make_dataset",
        )
    return committed


def checkpoint_folder(checkpoint_dir: str | Path | None) -> Path:
    """The folder given, or :func:`default_checkpoint_dir` when none is."""
    return Path(checkpoint_dir) if checkpoint_dir is not None else default_checkpoint_dir()


#: Where the committed checkpoints sit, relative to the root of a source checkout.
COMMITTED_CHECKPOINTS = Path("bench") / "checkpoints"


def committed_checkpoint_dir() -> Path | None:
    """The committed ``bench/checkpoints`` when the package is imported from a source checkout.

    A checkout has the src layout: the ``rewardprop`` package sits in ``<root>/src`` beside
    ``<root>/pyproject.toml``. An installed (non-editable) package sits in site-packages
    instead, has no such root, and gets None: no guess at a folder of the file system.
    """
    package = Path(__file__).resolve().parent.parent
    src = package.parent
    root = src.parent
    if package.name != "rewardprop" or src.name != "src":
        return None
    folder = root / COMMITTED_CHECKPOINTS
    if not (root / "pyproject.toml").is_file() or not folder.is_dir():
        return None
    return folder


def _stage_number(path: Path) -> int:
    m = re.fullmatch(r"stage(\d+)\.pt", path.name)
    return int(m.group(1)) if m else -1


def stage_paths(slug: str, checkpoint_dir: str | Path | None = None) -> list[Path]:
    """The ``stage<N>.pt`` checkpoints of a dm_control task, in stage order."""
    folder = checkpoint_folder(checkpoint_dir)
    paths = [p for p in (folder / slug).glob("stage*.pt") if _stage_number(p) >= 0]
    return sorted(paths, key=_stage_number)


def _missing_checkpoints(slug: str, folder: Path) -> InputError:
    return InputError(
        "task",
        f"no SAC checkpoints for dmc/{slug} in {folder / slug}",
        f"train them first: python bench/train_sac.py {slug} --steps 100000 "
        f"(or point ${CHECKPOINT_ENV} at a folder holding {slug}/stage<N>.pt)",
    )


class NumpyActor:
    """The deterministic (mean) action of a saved SAC actor, evaluated in numpy float32.

    The checkpoint holds an MLP ``obs -> hidden -> ... -> 2 * act_dim`` (mean, log std);
    the mean action is ``tanh(mean)`` rescaled to the action box.
    """

    def __init__(
        self,
        layers: Sequence[tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]],
        act_dim: int,
        low: FloatArray,
        high: FloatArray,
        meta: Mapping[str, Any] | None = None,
    ) -> None:
        self.layers = [(np.ascontiguousarray(w.T), b) for w, b in layers]
        self.act_dim = act_dim
        self.obs_dim = int(self.layers[0][0].shape[0])
        self._centre = (high + low) / 2.0
        self._scale = (high - low) / 2.0
        self.meta = dict(meta or {})

    @classmethod
    def load(cls, path: str | Path) -> NumpyActor:
        import torch

        try:
            ckpt = torch.load(Path(path), map_location="cpu", weights_only=True)
        except (OSError, RuntimeError, ValueError) as exc:
            raise InputError(
                "checkpoint", f"cannot read {path}: {exc}", "re-run bench/train_sac.py"
            ) from exc
        state = ckpt["actor"]
        idx = sorted(
            {int(k.split(".")[-2]) for k in state if k.endswith(".weight")},
        )
        layers = []
        for i in idx:
            w = state[f"net.{i}.weight"].detach().cpu().numpy().astype(np.float32)
            b = state[f"net.{i}.bias"].detach().cpu().numpy().astype(np.float32)
            layers.append((w, b))
        low = np.asarray(ckpt["action_low"], dtype=np.float64)
        high = np.asarray(ckpt["action_high"], dtype=np.float64)
        meta = {k: v for k, v in ckpt.items() if k not in {"actor", "action_low", "action_high"}}
        return cls(layers, int(ckpt["act_dim"]), low, high, meta)

    def __call__(self, obs: FloatArray) -> FloatArray:
        h = np.asarray(obs, dtype=np.float32)
        last = len(self.layers) - 1
        for i, (w, b) in enumerate(self.layers):
            h = h @ w + b
            if i < last:
                np.maximum(h, 0.0, out=h)
        mean = np.tanh(h[: self.act_dim].astype(np.float64))
        out: FloatArray = self._centre + self._scale * mean
        return out


class DMCStages(Behaviour):
    """SAC actors from several training stages; each episode uses one stage plus noise."""

    def __init__(
        self,
        env: SimEnv,
        spec: TaskSpec,
        checkpoint_dir: str | Path | None = None,
        noise: Sequence[NoiseComponent] = DMC_NOISE,
        stage_weights: Sequence[float] | FloatArray | None = None,
    ) -> None:
        super().__init__(env, noise)
        folder = checkpoint_folder(checkpoint_dir)
        paths = stage_paths(spec.slug, folder)
        if not paths:
            raise _missing_checkpoints(spec.slug, folder)
        self.slug = spec.slug
        self.paths = paths
        self.actors = [NumpyActor.load(p) for p in paths]
        for p, actor in zip(paths, self.actors, strict=True):
            if actor.obs_dim != env.observation_dim or actor.act_dim != env.action_dim:
                raise InputError(
                    "checkpoint",
                    f"{p} maps {actor.obs_dim} -> {actor.act_dim} but dmc/{spec.slug} has "
                    f"{env.observation_dim} -> {env.action_dim}",
                    f"re-train: python bench/train_sac.py {spec.slug}",
                )
        if stage_weights is None:
            w = np.ones(len(self.actors))
        else:
            w = np.asarray(stage_weights, dtype=np.float64)
            if w.shape != (len(self.actors),) or np.any(w < 0) or w.sum() <= 0:
                raise InputError(
                    "stage_weights",
                    f"has shape {w.shape} for {len(self.actors)} stages",
                    "give one non-negative weight per stage",
                )
        self._stage_p = w / w.sum()
        self._stage = 0

    def _draw_stage(self, rng: np.random.Generator) -> int:
        self._stage = int(rng.choice(len(self.actors), p=self._stage_p))
        return _stage_number(self.paths[self._stage])

    def _mean_action(self, obs: FloatArray) -> FloatArray:
        return self.actors[self._stage](obs)

    def describe(self) -> dict[str, Any]:
        stages = []
        for p, actor, w in zip(self.paths, self.actors, self._stage_p, strict=True):
            info = {k: v for k, v in actor.meta.items() if isinstance(v, int | float | str)}
            stages.append({"file": p.name, "weight": float(w), **info})
        return {
            "policy": f"SAC actors at several training stages (bench/train_sac.py {self.slug})",
            "noise": _DMC_NOISE_TEXT,
            "stages": stages,
            "components": [c.as_dict() for c in self.noise],
        }


def dmc_mixture(
    slug: str, checkpoint_dir: str | Path | None = None, behaviour: str = DEFAULT_BEHAVIOUR
) -> dict[str, Any]:
    """Description of the dm_control behaviour mixture, read from ``stages.json`` if present."""
    kind = behaviour_kind(behaviour)
    folder = checkpoint_folder(checkpoint_dir)
    paths = stage_paths(slug, folder)
    meta: dict[str, Any] = {}
    sidecar = folder / slug / "stages.json"
    if sidecar.is_file():
        try:
            meta = json.loads(sidecar.read_text())
        except (OSError, json.JSONDecodeError):
            meta = {}
    by_file = {s.get("file"): s for s in meta.get("stages", []) if isinstance(s, dict)}
    weights = kind.stage_weights(len(paths))
    w = np.full(len(paths), 1.0 / max(1, len(paths))) if weights is None else weights
    return {
        "policy": f"SAC actors at several training stages (bench/train_sac.py {slug})",
        "noise": _DMC_NOISE_TEXT,
        "stages": [
            {"file": p.name, "weight": float(wi), **by_file.get(p.name, {})}
            for p, wi in zip(paths, w, strict=True)
        ],
        "components": [c.as_dict() for c in kind.dmc_noise],
    }


def make_behaviour(
    spec: TaskSpec,
    env: SimEnv,
    checkpoint_dir: str | Path | None = None,
    noise: Sequence[NoiseComponent] | None = None,
    behaviour: str = DEFAULT_BEHAVIOUR,
) -> Behaviour:
    """The behaviour policy of a task: the named mixture of :data:`BEHAVIOURS` (its noise
    replaced by ``noise`` when that is given)."""
    kind = behaviour_kind(behaviour)
    comps = kind.noise(spec.suite) if noise is None else noise
    if spec.suite == "metaworld":
        return MetaWorldExpert(env, spec.name, comps)
    stage_weights = None
    if kind.early_stages:
        stage_weights = replay_stage_weights(len(stage_paths(spec.slug, checkpoint_dir)))
    return DMCStages(env, spec, checkpoint_dir, comps, stage_weights)


def classify_noise(std: float, components: Sequence[NoiseComponent]) -> int:
    """Index of the component whose std range holds ``std`` (-1 if none)."""
    for i, c in enumerate(components):
        if c.std_low - 1e-6 <= std <= c.std_high + 1e-6:  # stds are stored as float32
            return i
    return -1
