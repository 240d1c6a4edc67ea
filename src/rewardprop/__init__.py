"""rewardprop: fill missing rewards in offline RL datasets by propagation on a learned graph.

Importing the package does no work: threads are set by the CLI (or by calling
:func:`rewardprop.threads.set_threads`), simulators load only when a task is made, and the
names below are imported on first use (so the command line starts, and stops on Ctrl-C,
without loading numpy, scipy and FAISS first).
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rewardprop.data.transitions import Transitions
    from rewardprop.factors import FactorSpec
    from rewardprop.propagator import RewardPropagator

__version__ = "0.1.0"
#: the reward-inference method recommended by default (a name for ``make_method``): TRAIN,
#: the MLP and Phi_GCN combined per dataset by out-of-fold error (``rewardprop.ensemble``)
DEFAULT_METHOD = "stack"
__all__ = ["DEFAULT_METHOD", "FactorSpec", "RewardPropagator", "Transitions", "__version__"]

_LAZY = {
    "Transitions": "rewardprop.data.transitions",
    "FactorSpec": "rewardprop.factors",
    "RewardPropagator": "rewardprop.propagator",
}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'rewardprop' has no attribute {name!r}")
