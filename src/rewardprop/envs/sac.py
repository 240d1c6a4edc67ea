"""A lean soft actor-critic (SAC) for the dm_control behaviour policies, on one CPU thread.

Haarnoja et al. 2018 with automatic temperature tuning, twin critics evaluated as one batched
ensemble (one ``baddbmm`` per layer instead of two networks), soft target updates, and
bootstrapping through time-limit truncation. :func:`train` saves small actor-only checkpoints
at evenly spaced stages of training, a CSV training curve, and a resumable training state.
"""

from __future__ import annotations

import csv
import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt
import torch
from torch import nn
from torch.nn import functional

from rewardprop.envs.registry import make_env, parse_task_id
from rewardprop.envs.wrappers import SimEnv
from rewardprop.errors import InputError
from rewardprop.seeding import make_rng, seed_everything

CHECKPOINT_FORMAT = "rewardprop-sac-actor-v1"
LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0
CURVE_FIELDS = (
    "env_steps",
    "episodes",
    "train_return",
    "eval_return",
    "alpha",
    "critic_loss",
    "actor_loss",
    "seconds",
    "steps_per_second",
)


class Actor(nn.Module):
    """Gaussian policy squashed by tanh: ``obs -> hidden -> hidden -> (mean, log_std)``."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: tuple[int, ...] = (256, 256)) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = obs_dim
        for h in hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers.append(nn.Linear(width, 2 * act_dim))
        self.net = nn.Sequential(*layers)
        self.obs_dim = obs_dim
        self.act_dim = act_dim
        self.hidden = tuple(hidden)

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = self.net(obs).chunk(2, dim=-1)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def sample(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """A reparameterised tanh-squashed action in [-1, 1] and its log-probability."""
        mean, log_std = self(obs)
        std = log_std.exp()
        u = mean + std * torch.randn_like(mean)
        a = torch.tanh(u)
        log_prob = (-0.5 * ((u - mean) / std) ** 2 - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        # log |d tanh(u) / du| = 2 (log 2 - u - softplus(-2u)), numerically stable
        log_prob = log_prob - (2.0 * (math.log(2.0) - u - functional.softplus(-2.0 * u))).sum(-1)
        return a, log_prob


class EnsembleLinear(nn.Module):
    """``n`` independent linear layers applied as one batched matrix product."""

    def __init__(self, n: int, in_features: int, out_features: int) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(in_features)
        w = torch.empty(n, in_features, out_features).uniform_(-bound, bound)
        self.weight = nn.Parameter(w)
        self.bias = nn.Parameter(torch.empty(n, 1, out_features).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class TwinCritic(nn.Module):
    """Two Q networks ``(obs, act) -> hidden -> hidden -> 1`` evaluated together."""

    def __init__(self, obs_dim: int, act_dim: int, hidden: int = 256, n: int = 2) -> None:
        super().__init__()
        self.n = n
        self.l1 = EnsembleLinear(n, obs_dim + act_dim, hidden)
        self.l2 = EnsembleLinear(n, hidden, hidden)
        self.l3 = EnsembleLinear(n, hidden, 1)

    def forward(self, obs: torch.Tensor, act: torch.Tensor) -> torch.Tensor:
        """Q values of shape ``(n, batch)``."""
        x = torch.cat([obs, act], dim=-1).unsqueeze(0).expand(self.n, -1, -1)
        x = functional.relu(self.l1(x))
        x = functional.relu(self.l2(x))
        out: torch.Tensor = self.l3(x).squeeze(-1)
        return out


@dataclass
class SACConfig:
    """Hyper-parameters (defaults follow common DMC-from-states settings, scaled for a CPU)."""

    hidden: int = 256
    batch_size: int = 256
    lr: float = 3e-4
    alpha_lr: float = 3e-4
    gamma: float = 0.99
    tau: float = 0.005
    init_alpha: float = 0.1
    start_steps: int = 5000
    updates_per_step: int = 1
    buffer_size: int = 1_000_000


class ReplayBuffer:
    """A fixed-size ring buffer of float32 transitions."""

    def __init__(self, obs_dim: int, act_dim: int, size: int) -> None:
        self.obs = np.zeros((size, obs_dim), dtype=np.float32)
        self.act = np.zeros((size, act_dim), dtype=np.float32)
        self.rew = np.zeros(size, dtype=np.float32)
        self.nxt = np.zeros((size, obs_dim), dtype=np.float32)
        self.done = np.zeros(size, dtype=np.float32)
        self.size = size
        self.n = 0
        self.ptr = 0

    def add(
        self,
        obs: npt.NDArray[np.float64],
        act: npt.NDArray[np.float64],
        rew: float,
        nxt: npt.NDArray[np.float64],
        done: bool,
    ) -> None:
        i = self.ptr
        self.obs[i], self.act[i], self.rew[i], self.nxt[i], self.done[i] = obs, act, rew, nxt, done
        self.ptr = (i + 1) % self.size
        self.n = min(self.n + 1, self.size)

    def sample(self, rng: np.random.Generator, batch: int) -> tuple[torch.Tensor, ...]:
        idx = rng.integers(0, self.n, size=batch)
        return tuple(
            torch.from_numpy(a[idx]) for a in (self.obs, self.act, self.rew, self.nxt, self.done)
        )

    def state(self) -> dict[str, Any]:
        n = self.n
        return {
            "obs": torch.from_numpy(self.obs[:n].copy()),
            "act": torch.from_numpy(self.act[:n].copy()),
            "rew": torch.from_numpy(self.rew[:n].copy()),
            "nxt": torch.from_numpy(self.nxt[:n].copy()),
            "done": torch.from_numpy(self.done[:n].copy()),
            "ptr": self.ptr,
        }

    def load(self, state: dict[str, Any]) -> None:
        n = int(state["obs"].shape[0])
        for name in ("obs", "act", "rew", "nxt", "done"):
            getattr(self, name)[:n] = state[name].numpy()
        self.n = n
        self.ptr = int(state["ptr"])


class SAC:
    """The agent: actor, twin critic, target critic and temperature."""

    def __init__(self, obs_dim: int, act_dim: int, config: SACConfig | None = None) -> None:
        self.config = config or SACConfig()
        c = self.config
        self.actor = Actor(obs_dim, act_dim, (c.hidden, c.hidden))
        self.critic = TwinCritic(obs_dim, act_dim, c.hidden)
        self.target = TwinCritic(obs_dim, act_dim, c.hidden)
        self.target.load_state_dict(self.critic.state_dict())
        for p in self.target.parameters():
            p.requires_grad_(False)
        self.log_alpha = torch.tensor(math.log(c.init_alpha), requires_grad=True)
        self.target_entropy = -float(act_dim)
        self.actor_opt = torch.optim.Adam(self.actor.parameters(), lr=c.lr)
        self.critic_opt = torch.optim.Adam(self.critic.parameters(), lr=c.lr)
        self.alpha_opt = torch.optim.Adam([self.log_alpha], lr=c.alpha_lr)

    @property
    def alpha(self) -> float:
        return float(self.log_alpha.detach().exp())

    @torch.no_grad()
    def act(self, obs: npt.NDArray[np.float64], deterministic: bool) -> npt.NDArray[np.float64]:
        o = torch.as_tensor(obs, dtype=torch.float32).unsqueeze(0)
        if deterministic:
            mean, _ = self.actor(o)
            a = torch.tanh(mean)
        else:
            a, _ = self.actor.sample(o)
        out: npt.NDArray[np.float64] = a.squeeze(0).double().numpy()
        return out

    def update(self, batch: tuple[torch.Tensor, ...]) -> tuple[float, float]:
        """One gradient step on critic, actor and temperature; returns (critic, actor) loss."""
        obs, act, rew, nxt, done = batch
        c = self.config
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            a2, logp2 = self.actor.sample(nxt)
            q_next = self.target(nxt, a2).min(0).values - alpha * logp2
            y = rew + c.gamma * (1.0 - done) * q_next
        q = self.critic(obs, act)
        critic_loss = 0.5 * ((q - y.unsqueeze(0)) ** 2).mean(1).sum()
        self.critic_opt.zero_grad(set_to_none=True)
        torch.autograd.backward(critic_loss)
        self.critic_opt.step()

        for p in self.critic.parameters():
            p.requires_grad_(False)
        a, logp = self.actor.sample(obs)
        actor_loss = (alpha * logp - self.critic(obs, a).min(0).values).mean()
        self.actor_opt.zero_grad(set_to_none=True)
        torch.autograd.backward(actor_loss)
        self.actor_opt.step()
        for p in self.critic.parameters():
            p.requires_grad_(True)

        alpha_loss = (self.log_alpha * (logp.detach() + self.target_entropy)).mean() * -1.0
        self.alpha_opt.zero_grad(set_to_none=True)
        torch.autograd.backward(alpha_loss)
        self.alpha_opt.step()

        with torch.no_grad():
            for p, tp in zip(self.critic.parameters(), self.target.parameters(), strict=True):
                tp.mul_(1.0 - c.tau).add_(p, alpha=c.tau)
        return float(critic_loss.detach()), float(actor_loss.detach())

    def state(self) -> dict[str, Any]:
        return {
            "actor": self.actor.state_dict(),
            "critic": self.critic.state_dict(),
            "target": self.target.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
            "actor_opt": self.actor_opt.state_dict(),
            "critic_opt": self.critic_opt.state_dict(),
            "alpha_opt": self.alpha_opt.state_dict(),
        }

    def load(self, state: dict[str, Any]) -> None:
        self.actor.load_state_dict(state["actor"])
        self.critic.load_state_dict(state["critic"])
        self.target.load_state_dict(state["target"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.actor_opt.load_state_dict(state["actor_opt"])
        self.critic_opt.load_state_dict(state["critic_opt"])
        self.alpha_opt.load_state_dict(state["alpha_opt"])


def save_actor(
    path: str | Path,
    actor: Actor,
    action_low: npt.ArrayLike,
    action_high: npt.ArrayLike,
    **meta: int | float | str,
) -> Path:
    """Save an actor-only float32 checkpoint (what :class:`NumpyActor` loads)."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().to(torch.float32).clone() for k, v in actor.state_dict().items()}
    ckpt: dict[str, Any] = {
        "format": CHECKPOINT_FORMAT,
        "actor": state,
        "obs_dim": actor.obs_dim,
        "act_dim": actor.act_dim,
        "hidden": list(actor.hidden),
        "action_low": [float(x) for x in np.asarray(action_low, dtype=np.float64).reshape(-1)],
        "action_high": [float(x) for x in np.asarray(action_high, dtype=np.float64).reshape(-1)],
        **meta,
    }
    torch.save(ckpt, out)
    return out


def evaluate(agent: SAC, env: SimEnv, episodes: int) -> float:
    """Mean return of the deterministic policy (actions rescaled to the action box)."""
    centre = (env.action_high + env.action_low) / 2.0
    scale = (env.action_high - env.action_low) / 2.0
    total = 0.0
    for _ in range(episodes):
        obs = env.reset()
        done = False
        while not done:
            obs, r, term, trunc, _ = env.step(centre + scale * agent.act(obs, True))
            total += r
            done = term or trunc
    return total / max(1, episodes)


@dataclass
class TrainResult:
    """What a training run produced."""

    task_id: str
    env_steps: int
    seconds: float
    steps_per_second: float
    stages: list[dict[str, Any]] = field(default_factory=list)


def train(
    task_id: str,
    steps: int,
    out_dir: str | Path,
    state_dir: str | Path,
    seed: int = 0,
    n_stages: int = 4,
    eval_every: int = 10_000,
    eval_episodes: int = 3,
    stage_eval_episodes: int = 5,
    checkpoint_every: int = 10_000,
    config: SACConfig | None = None,
    resume: bool = True,
    log: Callable[[str], None] = print,
) -> TrainResult:
    """Train SAC on a dm_control task; save ``stage<k>.pt`` at ``k/n_stages`` of ``steps``.

    Writes ``out_dir/stage<k>.pt`` (actor only), ``out_dir/curve.csv`` and
    ``out_dir/stages.json``; ``state_dir/state.pt`` holds the whole training state (networks,
    optimisers, replay buffer, random states) every ``checkpoint_every`` steps so an interrupted
    run continues where it stopped.
    """
    spec = parse_task_id(task_id)
    if spec.suite != "dmc":
        raise InputError("task", f"{task_id} is not a dm_control task", "use dmc/<domain>-<task>")
    if steps < 1 or n_stages < 1:
        raise InputError("steps", f"steps={steps}, stages={n_stages}", "use positive values")
    torch.set_num_threads(1)
    cfg = config or SACConfig()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sdir = Path(state_dir)
    sdir.mkdir(parents=True, exist_ok=True)
    state_path = sdir / "state.pt"

    seed_everything(seed)
    rng = make_rng(seed)
    env = make_env(task_id, int(rng.integers(2**31 - 1)))
    eval_env = make_env(task_id, int(rng.integers(2**31 - 1)))
    agent = SAC(env.observation_dim, env.action_dim, cfg)
    buffer = ReplayBuffer(env.observation_dim, env.action_dim, min(cfg.buffer_size, steps))
    centre = (env.action_high + env.action_low) / 2.0
    scale = (env.action_high - env.action_low) / 2.0
    stage_steps = sorted({max(1, round(steps * k / n_stages)) for k in range(1, n_stages + 1)})

    t_done, episodes, seconds_before = 0, 0, 0.0
    stages: list[dict[str, Any]] = []
    curve_path = out / "curve.csv"
    if resume and state_path.is_file():
        st = torch.load(state_path, map_location="cpu", weights_only=False)
        if st["task"] != task_id or st["steps"] != steps:
            raise InputError(
                "resume",
                f"{state_path} belongs to {st['task']} with --steps {st['steps']}",
                "use the same --steps, or --fresh to start over",
            )
        agent.load(st["agent"])
        buffer.load(st["buffer"])
        t_done, episodes, seconds_before = st["t"], st["episodes"], st["seconds"]
        stages = st["stages"]
        rng.bit_generator.state = st["rng"]
        torch.set_rng_state(st["torch_rng"])
        env = make_env(task_id, int(st["env_seed"]))
        log(f"resumed {task_id} at step {t_done}")
    else:
        with curve_path.open("w", newline="") as fh:
            csv.writer(fh).writerow(CURVE_FIELDS)

    # an interrupted episode restarts (the simulator state is not saved)
    obs = env.reset()
    ep_return, last_return = 0.0, float("nan")
    closs = aloss = float("nan")
    t0 = time.perf_counter()
    t_window, steps_window = t0, 0
    while t_done < steps:
        if t_done < cfg.start_steps:
            a = rng.uniform(-1.0, 1.0, size=env.action_dim)
        else:
            a = agent.act(obs, False)
        nxt, r, term, trunc, _ = env.step(centre + scale * a)
        buffer.add(obs, a, r, nxt, term)
        obs = nxt
        ep_return += r
        t_done += 1
        steps_window += 1
        if term or trunc:
            episodes += 1
            last_return = ep_return
            ep_return = 0.0
            obs = env.reset()
        if t_done >= cfg.start_steps and buffer.n >= cfg.batch_size:
            for _ in range(cfg.updates_per_step):
                closs, aloss = agent.update(buffer.sample(rng, cfg.batch_size))
        is_stage = t_done in stage_steps
        if t_done % eval_every == 0 or is_stage or t_done == steps:
            now = time.perf_counter()
            sps = steps_window / max(now - t_window, 1e-9)
            score = evaluate(agent, eval_env, stage_eval_episodes if is_stage else eval_episodes)
            elapsed = seconds_before + (time.perf_counter() - t0)
            row = [t_done, episodes, last_return, score, agent.alpha, closs, aloss, elapsed, sps]
            with curve_path.open("a", newline="") as fh:
                csv.writer(fh).writerow([f"{v:.6g}" if isinstance(v, float) else v for v in row])
            log(
                f"{task_id} step {t_done}/{steps} eval {score:.1f} train {last_return:.1f} "
                f"alpha {agent.alpha:.3f} {sps:.0f} steps/s"
            )
            if is_stage:
                k = stage_steps.index(t_done) + 1
                name = f"stage{k}.pt"
                save_actor(
                    out / name,
                    agent.actor,
                    env.action_low,
                    env.action_high,
                    task=task_id,
                    stage=k,
                    env_steps=t_done,
                    eval_return=float(score),
                    eval_episodes=stage_eval_episodes,
                    seed=seed,
                )
                stages = [s for s in stages if s["file"] != name]
                stages.append(
                    {
                        "file": name,
                        "stage": k,
                        "env_steps": t_done,
                        "eval_return": float(score),
                        "eval_episodes": stage_eval_episodes,
                    }
                )
                _write_stages(out, task_id, steps, seed, cfg, stages, elapsed)
            t_window, steps_window = time.perf_counter(), 0
        if t_done % checkpoint_every == 0 or t_done == steps:
            env_seed = int(rng.integers(2**31 - 1))
            env = make_env(task_id, env_seed)
            obs, ep_return = env.reset(), 0.0
            torch.save(
                {
                    "task": task_id,
                    "steps": steps,
                    "t": t_done,
                    "episodes": episodes,
                    "seconds": seconds_before + (time.perf_counter() - t0),
                    "agent": agent.state(),
                    "buffer": buffer.state(),
                    "stages": stages,
                    "rng": rng.bit_generator.state,
                    "torch_rng": torch.get_rng_state(),
                    "env_seed": env_seed,
                },
                state_path,
            )
    total = seconds_before + (time.perf_counter() - t0)
    return TrainResult(task_id, t_done, total, t_done / max(total, 1e-9), stages)


def _write_stages(
    out: Path,
    task_id: str,
    steps: int,
    seed: int,
    cfg: SACConfig,
    stages: list[dict[str, Any]],
    seconds: float,
) -> None:
    doc = {
        "task": task_id,
        "total_steps": steps,
        "seed": seed,
        "seconds_so_far": round(seconds, 1),
        "config": asdict(cfg),
        "stages": sorted(stages, key=lambda s: int(s["stage"])),
    }
    (out / "stages.json").write_text(json.dumps(doc, indent=2) + "\n")
