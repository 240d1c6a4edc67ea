"""The parsed task id, shared by the registry and the environment wrappers.

A leaf module: the registry (which parses ids and builds environments) and the wrappers (which
are built from a parsed id) both import it, and it imports neither, so the two never import
each other.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

Suite = Literal["metaworld", "dmc"]


@dataclass(frozen=True)
class TaskSpec:
    """A parsed task id.

    Attributes
    ----------
    task_id : the full namespaced id, e.g. ``dmc/cheetah-run``
    suite : ``metaworld`` or ``dmc``
    name : the Meta-World name (``drawer-open-v3``) or the dm_control domain (``cheetah``)
    task : the dm_control task (``run``); empty for Meta-World
    """

    task_id: str
    suite: Suite
    name: str
    task: str = ""

    @property
    def domain(self) -> str:
        """The dm_control domain (or the Meta-World name)."""
        return self.name

    @property
    def slug(self) -> str:
        """The id without its namespace, e.g. ``cheetah-run`` (used for checkpoint folders)."""
        return self.task_id.split("/", 1)[1]
