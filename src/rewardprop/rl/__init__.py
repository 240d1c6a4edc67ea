"""Offline RL on filled datasets: training, the one evaluation loop, the UDS batches.

d3rlpy is imported only inside this package (`adapter`, `sampling`, `training`), and only
when a function that needs it runs.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import sys


def _import_gym_quietly() -> None:
    """d3rlpy imports the old ``gym`` package, which prints a four-line "unmaintained" notice
    to stderr at import: import it once here with that notice dropped (anything else it
    writes still reaches stderr)."""
    if "gym" in sys.modules or importlib.util.find_spec("gym") is None:
        return
    buf = io.StringIO()
    with contextlib.redirect_stderr(buf):
        import gym  # noqa: F401
    text = "\n".join(
        line
        for line in buf.getvalue().splitlines()
        if not any(
            marker in line
            for marker in (
                "Gym has been unmaintained",
                "upgrade to Gymnasium",
                "'import gym'",
                "migration guide",
                "Additionally, Gym",
            )
        )
    )
    if text.strip():
        sys.stderr.write(text + "\n")


_import_gym_quietly()
