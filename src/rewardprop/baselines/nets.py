"""The one MLP regressor training loop shared by the `mlp` and `tgr` baselines."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from rewardprop.seeding import TORCH_RNG_LOCK

F64 = npt.NDArray[np.float64]


@dataclass(frozen=True)
class MLPConfig:
    """Knobs of the reward regressor.

    hidden: width of each of the hidden layers; depth: how many hidden layers.
    epochs: upper bound; training stops after ``patience`` epochs without a better held-out MSE.
    """

    hidden: int = 256
    depth: int = 2
    lr: float = 1e-3
    weight_decay: float = 0.0
    batch_size: int = 256
    epochs: int = 200
    patience: int = 20
    validation_fraction: float = 0.15


class TrainedMLP:
    """A trained torch MLP with input and target standardisation."""

    def __init__(self, net: object, y_mean: float, y_std: float) -> None:
        self.net = net
        self.y_mean = y_mean
        self.y_std = y_std

    def predict(self, X: np.ndarray, batch: int = 65536) -> F64:
        import torch

        net = self.net
        assert isinstance(net, torch.nn.Module)
        net.eval()
        out = np.empty(X.shape[0])
        with torch.no_grad():
            for a in range(0, X.shape[0], batch):
                xb = torch.as_tensor(np.asarray(X[a : a + batch], dtype=np.float32))
                out[a : a + batch] = net(xb).squeeze(-1).numpy()
        result: F64 = out * self.y_std + self.y_mean
        return result


def train_mlp(
    X: np.ndarray,
    y: F64,
    sample_weight: F64 | None = None,
    config: MLPConfig | None = None,
    seed: int = 0,
    validation: tuple[np.ndarray, F64] | None = None,
) -> TrainedMLP:
    """Fit an MLP regressor with Adam on (weighted) MSE, early stopping on held-out rows.

    Without ``validation``, ``config.validation_fraction`` of the rows are held out.
    """
    import torch

    cfg = config or MLPConfig()
    rng = np.random.default_rng(seed)
    n = X.shape[0]
    w = np.ones(n) if sample_weight is None else np.asarray(sample_weight, dtype=np.float64)
    if validation is None:
        perm = rng.permutation(n)
        n_val = max(1, round(cfg.validation_fraction * n)) if n >= 10 else 0
        val_idx, tr_idx = perm[:n_val], perm[n_val:]
        X_val, y_val = X[val_idx], y[val_idx]
        X, y, w = X[tr_idx], y[tr_idx], w[tr_idx]
    else:
        X_val, y_val = validation
    mu, sd = (
        float(np.average(y, weights=w)),
        float(np.sqrt(np.cov(y, aweights=w))) if y.size > 1 else 1.0,
    )
    sd = sd if sd > 0 else 1.0
    layers: list[torch.nn.Module] = []
    width = X.shape[1]
    with TORCH_RNG_LOCK:
        torch.manual_seed(seed)
        for _ in range(cfg.depth):
            layers += [torch.nn.Linear(width, cfg.hidden), torch.nn.ReLU()]
            width = cfg.hidden
        layers.append(torch.nn.Linear(width, 1))
    net = torch.nn.Sequential(*layers)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    Xt = torch.as_tensor(np.asarray(X, dtype=np.float32))
    yt = torch.as_tensor(((y - mu) / sd).astype(np.float32))
    wt = torch.as_tensor(w.astype(np.float32))
    Xv = torch.as_tensor(np.asarray(X_val, dtype=np.float32))
    yv = torch.as_tensor(((np.asarray(y_val) - mu) / sd).astype(np.float32))
    best = float("inf")
    best_state = {k: v.clone() for k, v in net.state_dict().items()}
    stale = 0
    for _ in range(cfg.epochs):
        net.train()
        order = torch.as_tensor(rng.permutation(Xt.shape[0]))
        for a in range(0, Xt.shape[0], cfg.batch_size):
            idx = order[a : a + cfg.batch_size]
            opt.zero_grad()
            err = net(Xt[idx]).squeeze(-1) - yt[idx]
            loss = (wt[idx] * err * err).sum() / wt[idx].sum().clamp_min(1e-12)
            loss.backward()
            opt.step()
        if Xv.shape[0] == 0:
            continue
        net.eval()
        with torch.no_grad():
            val = float(((net(Xv).squeeze(-1) - yv) ** 2).mean())
        if val < best - 1e-6:
            best, stale = val, 0
            best_state = {k: v.clone() for k, v in net.state_dict().items()}
        else:
            stale += 1
            if stale >= cfg.patience:
                break
    if Xv.shape[0]:
        net.load_state_dict(best_state)
    return TrainedMLP(net, mu, sd)
