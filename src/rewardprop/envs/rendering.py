"""Choose a headless OpenGL backend for MuJoCo before anything imports it.

MuJoCo (``mujoco.gl_context``), dm_control and PyOpenGL fix their OpenGL backend when they are
first imported, from ``MUJOCO_GL`` (and ``PYOPENGL_PLATFORM``). :func:`ensure_headless_gl`
probes EGL, then OSMesa, each in a child process (a broken driver cannot take this process down
or leave it half-initialised), and sets the variables for this process and its children.
"""

from __future__ import annotations

import os
import subprocess
import sys

from rewardprop.errors import InputError

HEADLESS_BACKENDS: tuple[str, ...] = ("egl", "osmesa")

_PROBE = """
import mujoco
m = mujoco.MjModel.from_xml_string(
    "<mujoco><worldbody><light pos='0 0 2'/><geom size='0.5'/></worldbody></mujoco>")
d = mujoco.MjData(m)
r = mujoco.Renderer(m, 8, 8)
mujoco.mj_forward(m, d)
r.update_scene(d)
px = r.render()
assert px.shape == (8, 8, 3), px.shape
r.close()
print("ok")
"""

_chosen: str | None = None
_GL_MODULES = ("mujoco", "OpenGL", "dm_control", "metaworld", "gymnasium.envs.mujoco")


def probe_backend(backend: str, timeout: float = 120.0) -> tuple[bool, str]:
    """Try rendering one tiny frame with ``MUJOCO_GL=backend`` in a child process."""
    env = dict(os.environ, MUJOCO_GL=backend, PYOPENGL_PLATFORM=backend)
    try:
        proc = subprocess.run(
            [sys.executable, "-c", _PROBE],
            env=env,
            capture_output=True,
            text=True,
            timeout=timeout,
            check=False,
        )
    except (OSError, subprocess.TimeoutExpired) as exc:
        return False, str(exc)
    ok = proc.returncode == 0 and proc.stdout.strip().endswith("ok")
    tail = (proc.stderr or proc.stdout).strip().splitlines()
    return ok, tail[-1] if tail else f"exit status {proc.returncode}"


def _imported_backend() -> str | None:
    """The backend MuJoCo fixed at import, or None when no GL-related module is imported."""
    if not any(m in sys.modules for m in _GL_MODULES):
        return None
    gl_context = sys.modules.get("mujoco.gl_context")
    value = getattr(gl_context, "_MUJOCO_GL", None)
    if value is None:
        value = os.environ.get("MUJOCO_GL", "")
    return str(value).lower().strip()


def ensure_headless_gl() -> str:
    """Make MuJoCo render without a display; return the backend (``egl`` or ``osmesa``).

    Raises
    ------
    InputError
        when neither EGL nor OSMesa can render here, or when a simulator was imported before
        a headless backend was chosen (its backend is then fixed for this process).
    """
    global _chosen
    if _chosen is not None:
        return _chosen
    imported = _imported_backend()
    if imported is not None:
        if imported in HEADLESS_BACKENDS or (
            imported in ("", "glfw") and os.environ.get("DISPLAY")
        ):
            _chosen = imported or "glfw"
            return _chosen
        raise InputError(
            "pixels",
            f"a simulator was imported before a headless OpenGL backend was chosen "
            f"(MUJOCO_GL={imported or 'unset'}), and its backend is fixed for this process",
            "set MUJOCO_GL=egl (or osmesa) in the environment before starting Python, or ask "
            "for pixels before anything imports mujoco, dm_control or metaworld",
        )
    requested = os.environ.get("MUJOCO_GL", "").lower().strip()
    candidates = (requested,) if requested else HEADLESS_BACKENDS
    reasons: list[str] = []
    for backend in candidates:
        ok, why = probe_backend(backend)
        if ok:
            os.environ["MUJOCO_GL"] = backend
            if backend in HEADLESS_BACKENDS:
                os.environ["PYOPENGL_PLATFORM"] = backend
            _chosen = backend
            return backend
        reasons.append(f"{backend}: {why}")
    raise InputError(
        "pixels",
        "MuJoCo cannot render offscreen here (" + "; ".join(reasons) + ")",
        "install an EGL driver (libegl1, e.g. Mesa) or OSMesa (libosmesa6), or drop --pixels",
    )
