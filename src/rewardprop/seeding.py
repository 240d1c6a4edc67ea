"""The one seeding function: every random draw in rewardprop starts here."""

from __future__ import annotations

import random
import threading

import numpy as np

#: torch's global generator is shared by every thread: a seeded network construction
#: (``torch.manual_seed`` then the layers) holds this lock, and so does any construction that
#: draws from it, so fits in parallel threads get the same weights as one after another
TORCH_RNG_LOCK = threading.RLock()
#: the same for numpy's global state, which third-party setup code draws from (pyamg)
NUMPY_RNG_LOCK = threading.RLock()


def make_rng(seed: int | np.random.Generator | None) -> np.random.Generator:
    """A numpy Generator from an int seed (or pass a Generator through)."""
    if isinstance(seed, np.random.Generator):
        return seed
    return np.random.default_rng(seed)


def seed_everything(seed: int) -> np.random.Generator:
    """Seed Python, numpy's global state and torch (when imported); return a Generator."""
    random.seed(seed)
    np.random.seed(seed % (2**32))  # noqa: NPY002 - third-party code draws from the global state
    try:
        import torch
    except ImportError:  # pragma: no cover - torch is a core dependency
        pass
    else:
        torch.manual_seed(seed)
    return np.random.default_rng(seed)
