"""The `rewardprop` script: a SIGINT at any moment, start-up imports included, ends in one
line and exit code 130, not a traceback."""

from __future__ import annotations

import sys


def main() -> None:
    try:
        from rewardprop.cli import main as run

        run()
    except KeyboardInterrupt:
        err = sys.__stderr__ or sys.stderr
        err.write("interrupted\n")
        err.flush()
        sys.exit(130)
