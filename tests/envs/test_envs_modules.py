"""The envs package's module structure: no import circle, and where checkpoints are found."""

from __future__ import annotations

import ast
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import rewardprop
from rewardprop.envs import behaviour
from rewardprop.envs.behaviour import (
    CHECKPOINT_ENV,
    committed_checkpoint_dir,
    default_checkpoint_dir,
    stage_paths,
)
from rewardprop.errors import InputError

PACKAGE = Path(rewardprop.__file__).parent
ENVS = PACKAGE / "envs"


def _envs_imports(path: Path) -> set[str]:
    """Every ``rewardprop.envs.*`` module a file imports, anywhere in it (function bodies and
    ``TYPE_CHECKING`` blocks included: a circle there is still a circle)."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            names = [node.module]
            if node.module == "rewardprop.envs":
                names = [f"rewardprop.envs.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        found |= {n for n in names if n.startswith("rewardprop.envs.")}
    return found


def test_no_import_circle_between_envs_modules() -> None:
    graph = {
        f"rewardprop.envs.{p.stem}": _envs_imports(p)
        for p in ENVS.glob("*.py")
        if p.stem != "__init__"
    }
    graph = {m: {d for d in deps if d in graph} for m, deps in graph.items()}
    assert "rewardprop.envs.registry" not in graph["rewardprop.envs.wrappers"]
    assert graph["rewardprop.envs.spec"] == set()
    # depth-first search for a back edge
    state: dict[str, int] = {}

    def visit(module: str, path: list[str]) -> None:
        state[module] = 1
        for dep in sorted(graph[module]):
            assert state.get(dep) != 1, "import circle: " + " -> ".join([*path, module, dep])
            if dep not in state:
                visit(dep, [*path, module])
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module, [])


@pytest.mark.parametrize(
    "first", ["wrappers", "registry", "spec", "behaviour", "generate", "sac", "rendering"]
)
def test_every_envs_module_imports_first_in_a_fresh_interpreter(first: str) -> None:
    code = (
        f"import rewardprop.envs.{first}\n"
        "import rewardprop.envs.registry as r, rewardprop.envs.wrappers as w\n"
        "assert r.TaskSpec is w.TaskSpec\n"
        "assert isinstance(r.parse_task_id('dmc/cheetah-run'), w.TaskSpec)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


def test_env_variable_overrides_the_committed_checkpoints(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    (tmp_path / "cheetah-run").mkdir()
    for name in ("stage2.pt", "stage1.pt", "notes.pt"):
        (tmp_path / "cheetah-run" / name).write_bytes(b"")
    monkeypatch.setenv(CHECKPOINT_ENV, str(tmp_path))
    assert default_checkpoint_dir() == tmp_path
    assert stage_paths("cheetah-run") == [
        tmp_path / "cheetah-run" / "stage1.pt",
        tmp_path / "cheetah-run" / "stage2.pt",
    ]
    # an explicit folder wins over the variable
    assert stage_paths("cheetah-run", tmp_path / "elsewhere") == []
    monkeypatch.setenv(CHECKPOINT_ENV, str(tmp_path / "missing"))
    with pytest.raises(InputError, match=CHECKPOINT_ENV) as info:
        default_checkpoint_dir()
    assert info.value.field == "checkpoint_dir"


def test_source_checkout_defaults_to_the_committed_checkpoints(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.delenv(CHECKPOINT_ENV, raising=False)
    if PACKAGE.parent.name != "src":
        pytest.skip("rewardprop is not imported from a source checkout")
    committed = PACKAGE.parent.parent / "bench" / "checkpoints"
    assert committed_checkpoint_dir() == committed
    assert default_checkpoint_dir() == committed
    assert stage_paths("cheetah-run")  # the committed SAC stages


def test_installed_package_names_the_variable(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv(CHECKPOINT_ENV, raising=False)
    fake = tmp_path / "lib" / "site-packages" / "rewardprop" / "envs" / "behaviour.py"
    monkeypatch.setattr(behaviour, "__file__", str(fake))
    assert committed_checkpoint_dir() is None
    with pytest.raises(InputError, match=CHECKPOINT_ENV) as info:
        default_checkpoint_dir()
    assert info.value.field == "checkpoint_dir"
    assert CHECKPOINT_ENV in info.value.fix


def test_a_copied_non_editable_package_finds_no_checkpoints(tmp_path: Path) -> None:
    """The package as a non-editable install leaves it: copied into a site folder, no checkout
    around it; only the environment variable finds checkpoints then."""
    site = tmp_path / "site-packages"
    shutil.copytree(PACKAGE, site / "rewardprop", ignore=shutil.ignore_patterns("__pycache__"))
    code = (
        "import sys, rewardprop\n"
        "from rewardprop.envs.behaviour import default_checkpoint_dir\n"
        "from rewardprop.errors import InputError\n"
        f"assert rewardprop.__file__.startswith({str(site)!r}), rewardprop.__file__\n"
        "try:\n"
        "    print(default_checkpoint_dir())\n"
        "except InputError as exc:\n"
        "    print('ERROR', exc)\n"
    )
    env = {k: v for k, v in os.environ.items() if k != CHECKPOINT_ENV}
    env["PYTHONPATH"] = str(site)

    def run() -> str:
        cmd = [sys.executable, "-c", code]
        done = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True)
        assert done.returncode == 0, done.stderr[-3000:]
        return done.stdout

    out = run()
    assert out.startswith("ERROR"), out
    assert CHECKPOINT_ENV in out
    env[CHECKPOINT_ENV] = str(tmp_path)
    assert run().strip() == str(tmp_path)
