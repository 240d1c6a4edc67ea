"""Train SAC on one dm_control task and keep actor checkpoints from several training stages.

    python bench/train_sac.py cheetah-run --steps 100000

writes ``bench/checkpoints/cheetah-run/stage{1..4}.pt`` (actor only, float32, < 1 MB),
``curve.csv`` (the training curve) and ``stages.json`` (each stage's step count and score).
Each task trains on its own; an interrupted run resumes from its training state (networks,
optimisers, replay buffer) in ``--state-dir`` unless ``--fresh`` is given. One torch thread.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def _default_state_dir(slug: str) -> Path:
    cache = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache"))
    return cache / "rewardprop" / "sac" / slug


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("task", help="dm_control task, e.g. cheetah-run or dmc/cheetah-run")
    parser.add_argument("--steps", type=int, default=100_000, help="environment steps")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--stages", type=int, default=4, help="checkpoints kept along training")
    parser.add_argument("--eval-every", type=int, default=10_000)
    parser.add_argument("--eval-episodes", type=int, default=3)
    parser.add_argument("--start-steps", type=int, default=5_000, help="random-action warm-up")
    parser.add_argument("--out", type=Path, default=HERE / "checkpoints")
    parser.add_argument("--state-dir", type=Path, default=None, help="resumable training state")
    parser.add_argument("--fresh", action="store_true", help="ignore a saved training state")
    args = parser.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    from rewardprop.envs.registry import parse_task_id
    from rewardprop.envs.sac import SACConfig, train

    task_id = args.task if args.task.startswith("dmc/") else f"dmc/{args.task}"
    spec = parse_task_id(task_id)
    state_dir = args.state_dir or _default_state_dir(spec.slug)
    result = train(
        task_id,
        args.steps,
        out_dir=args.out / spec.slug,
        state_dir=state_dir,
        seed=args.seed,
        n_stages=args.stages,
        eval_every=args.eval_every,
        eval_episodes=args.eval_episodes,
        config=SACConfig(start_steps=args.start_steps),
        resume=not args.fresh,
        log=lambda msg: print(msg, flush=True),
    )
    print(
        f"done {task_id}: {result.env_steps} steps in {result.seconds:.0f} s "
        f"({result.steps_per_second:.0f} steps/s)",
        flush=True,
    )
    for s in result.stages:
        print(f"  {s['file']}: {s['env_steps']} steps, eval return {s['eval_return']:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
