"""rewardprop: fill missing rewards in offline RL datasets by propagation on a learned graph.

Importing the package does no work: threads are set by the CLI (or by calling
:func:`rewardprop.threads.set_threads`), and simulators load only when a task is made.
"""

from rewardprop.data.transitions import Transitions
from rewardprop.factors import FactorSpec
from rewardprop.propagator import RewardPropagator

__version__ = "0.1.0"
__all__ = ["FactorSpec", "RewardPropagator", "Transitions", "__version__"]
