"""Pixel observations, each run in a fresh interpreter (the GL backend is fixed at import)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from rewardprop.envs.rendering import HEADLESS_BACKENDS, probe_backend

pytestmark = pytest.mark.sim

_SCRIPT = """
import json, sys
import numpy as np
from rewardprop.envs import make_dataset
from rewardprop.envs.registry import make_env
from rewardprop.envs.sac import Actor, save_actor

out = {}
t = make_dataset("metaworld/reach-v3", 2, seed=0, pixels=16, max_steps=5)
px = t.extras["pixels"]
ids = t.episode_ids()
same = ids[1:] == ids[:-1]
out["mw_shape"] = list(px.shape)
out["mw_dtype"] = str(px.dtype)
out["mw_stack_shifts"] = bool(np.array_equal(px[1:][same][:, 0:6], px[:-1][same][:, 3:9]))
starts = np.flatnonzero(np.r_[True, ~same])
first = px[starts]
out["mw_first_repeats"] = bool(
    np.array_equal(first[:, 0:3], first[:, 3:6]) and np.array_equal(first[:, 3:6], first[:, 6:9])
)
out["mw_frames_vary"] = bool(px[:, 6:9].std() > 1.0)
again = make_dataset("metaworld/reach-v3", 2, seed=0, pixels=16, max_steps=5)
out["mw_same"] = bool(np.array_equal(px, again.extras["pixels"]))

folder = sys.argv[1]
env = make_env("dmc/cartpole-swingup", 0)
save_actor(folder + "/cartpole-swingup/stage1.pt", Actor(5, 1, (8, 8)), env.action_low,
           env.action_high, stage=1)
d = make_dataset("dmc/cartpole-swingup", 1, seed=0, pixels=16, max_steps=4, checkpoint_dir=folder)
out["dmc_shape"] = list(d.extras["pixels"].shape)
out["dmc_mean"] = float(d.extras["pixels"].mean())
print("RESULT" + json.dumps(out))
"""

_LATE = """
import mujoco  # fixes the GL backend before rewardprop can choose one
from rewardprop.envs import make_dataset
from rewardprop.errors import InputError
try:
    make_dataset("metaworld/reach-v3", 1, seed=0, pixels=16, max_steps=2)
except InputError as exc:
    print("RESULT" + str(exc))
"""


def _clean_env() -> dict[str, str]:
    drop = {"MUJOCO_GL", "PYOPENGL_PLATFORM", "DISPLAY"}
    env = {k: v for k, v in os.environ.items() if k not in drop}
    env["PYTHONWARNINGS"] = "ignore"
    return env


def _run(code: str, *args: str) -> str:
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code), *args],
        env=_clean_env(),
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT")]
    assert proc.returncode == 0 and lines, proc.stderr[-3000:]
    return lines[-1].removeprefix("RESULT")


@pytest.fixture(scope="module")
def headless() -> str:
    reasons = []
    for backend in HEADLESS_BACKENDS:
        ok, why = probe_backend(backend)
        if ok:
            return backend
        reasons.append(f"{backend}: {why}")
    pytest.skip("no headless OpenGL here: " + "; ".join(reasons))


def test_pixels_are_stacked_frames(headless: str, tmp_path: Path) -> None:
    out = json.loads(_run(_SCRIPT, str(tmp_path)))
    assert out["mw_shape"] == [10, 9, 16, 16]
    assert out["mw_dtype"] == "uint8"
    assert out["mw_stack_shifts"]
    assert out["mw_first_repeats"]
    assert out["mw_frames_vary"]
    assert out["mw_same"]
    assert out["dmc_shape"] == [4, 9, 16, 16]
    assert out["dmc_mean"] > 1.0


def test_pixels_after_mujoco_import_fail_clearly(headless: str) -> None:
    message = _run(_LATE)
    assert "pixels" in message
    assert "MUJOCO_GL=egl" in message
