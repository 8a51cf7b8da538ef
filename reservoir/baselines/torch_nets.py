"""The paper's neural baselines, MLP and TCN, in PyTorch (optional extra).

Both (paper, Sec. "Baselines"): ReLU, batch normalisation and 10 % dropout in
every hidden layer; Adam, learning rate 1e-3, batch 64, 200 epochs
(``epochs`` lowers it for tests). Inputs ``u = [vz_up_m_s, thrust_up_N,
z_up_m]`` (world ENU, SI) and the target are standardised with the training
set's mean and std.

- :class:`MLPPredictor` — memoryless: hidden 64-32-32-32 on the current sample.
- :class:`TCNPredictor` — a history of T = 10 samples. The paper gives
  Δt = 0.009 s; our datasets are 100 Hz, so the history is the last 10
  samples at 0.01 s (0.1 s). Four causal 1-D convolution layers of 16
  channels (kernel 3, dilations 1, 2, 4, 8, left zero-padding), then an MLP
  head 64-32-32 on the flattened 16 x 10 feature map, then the output.

Torch is imported lazily: without it these classes raise ImportError naming
the extra (``pip install 'prc-companion[torch]'``, the CPU build
``torch==2.13.0``). No pickle: weights are not saved by this module.
"""
from __future__ import annotations

import time
from collections import deque

import numpy as np

from flightcore.extras import install_hint, require

from ..predictor import NotFittedError, Predictor, PredictorCost, check_sample, check_series

__all__ = ["MLPPredictor", "TCNPredictor", "require_torch"]

#: the one line a missing PyTorch is refused with (the ``torch`` extra)
TORCH_HINT = install_hint("torch")


def require_torch():
    """torch, or :class:`flightcore.extras.MissingExtraError` (an ImportError)
    naming the ``torch`` extra."""
    return require("torch")


def _block(torch, n_in, n_out, dropout):
    nn = torch.nn
    return [nn.Linear(n_in, n_out), nn.BatchNorm1d(n_out), nn.ReLU(), nn.Dropout(dropout)]


class _TorchPredictor(Predictor):
    history = 1

    def __init__(self, epochs: int = 200, batch_size: int = 64, lr: float = 1e-3, dropout: float = 0.1,
                 seed: int | None = 0, threads: int | None = 1, verbose: bool = False) -> None:
        self.torch = require_torch()
        self.epochs = int(epochs)
        self.batch_size = int(batch_size)
        self.lr = float(lr)
        self.dropout = float(dropout)
        self.seed = seed
        self.threads = threads
        self.verbose = verbose
        self.net = None
        self.train_time_s = None
        self._hist: deque = deque(maxlen=self.history)

    # subclasses: _build() -> nn.Module; _windows(Us) -> (T, ...) float32 model inputs
    def _windows(self, Us: np.ndarray) -> np.ndarray:
        return Us.astype(np.float32)

    def fit(self, U, y) -> "_TorchPredictor":
        torch = self.torch
        U = check_series(U)
        y = np.asarray(y, dtype=np.float64).reshape(-1)
        if len(y) != len(U):
            raise ValueError(f"U has {len(U)} rows, y {len(y)}")
        if self.threads:
            torch.set_num_threads(self.threads)
        if self.seed is not None:
            torch.manual_seed(self.seed)
        self.u_mean = U.mean(axis=0)
        self.u_std = np.where(U.std(axis=0) > 1e-12, U.std(axis=0), 1.0)
        keep = np.isfinite(y)
        if keep.sum() < 2:
            raise ValueError("fewer than 2 rows with a finite target")
        self.y_mean = float(y[keep].mean())
        self.y_std = float(y[keep].std()) or 1.0
        Xw = self._windows((U - self.u_mean) / self.u_std)[keep]
        yt = ((y[keep] - self.y_mean) / self.y_std).astype(np.float32)
        self.net = self._build()
        opt = torch.optim.Adam(self.net.parameters(), lr=self.lr)
        X_t = torch.from_numpy(np.ascontiguousarray(Xw))
        y_t = torch.from_numpy(yt)[:, None]
        n = len(X_t)
        gen = torch.Generator().manual_seed(self.seed if self.seed is not None else 0)
        t0 = time.perf_counter()
        self.net.train()
        for ep in range(self.epochs):
            perm = torch.randperm(n, generator=gen)
            total = 0.0
            for i in range(0, n, self.batch_size):
                idx = perm[i : i + self.batch_size]
                if len(idx) < 2:  # batch norm needs 2 samples
                    continue
                opt.zero_grad()
                loss = torch.nn.functional.mse_loss(self.net(X_t[idx]), y_t[idx])
                loss.backward()
                opt.step()
                total += float(loss.detach()) * len(idx)
            if self.verbose:
                print(f"{self.name} epoch {ep + 1}/{self.epochs} loss {total / n:.4g}")
        self.train_time_s = time.perf_counter() - t0
        self.net.eval()
        self.reset()
        return self

    def reset(self) -> None:
        self._hist.clear()

    def predict_one(self, u) -> float:
        if self.net is None:
            raise NotFittedError(f"{self.name} predictor has not been fitted")
        u = (check_sample(u) - self.u_mean) / self.u_std
        if not self._hist:
            for _ in range(self.history - 1):
                self._hist.append(u)  # pad the start with the first sample
        self._hist.append(u)
        x = self._windows_online(np.array(self._hist))
        with self.torch.no_grad():
            out = self.net(self.torch.from_numpy(x))
        return float(out[0, 0]) * self.y_std + self.y_mean

    def _windows_online(self, hist: np.ndarray) -> np.ndarray:
        return hist[-1:].astype(np.float32)

    def n_parameters(self) -> int:
        return int(sum(p.numel() for p in self.net.parameters())) if self.net is not None else 0


class MLPPredictor(_TorchPredictor):
    """Memoryless MLP, hidden 64-32-32-32 (name "mlp")."""

    name = "mlp"
    hidden = (64, 32, 32, 32)

    def _build(self):
        nn = self.torch.nn
        layers, n = [], 3
        for h in self.hidden:
            layers += _block(self.torch, n, h, self.dropout)
            n = h
        layers.append(nn.Linear(n, 1))
        return nn.Sequential(*layers)

    def cost(self) -> PredictorCost:
        dims = (3,) + self.hidden + (1,)
        macs = sum(a * b for a, b in zip(dims[:-1], dims[1:]))
        return PredictorCost(macs_per_step=macs, n_trainable=self.n_parameters(), history_len=1)


class TCNPredictor(_TorchPredictor):
    """TCN on the last 10 samples (name "tcn"): 4 causal conv layers x 16, head 64-32-32."""

    name = "tcn"
    history = 10
    channels = 16
    kernel = 3
    dilations = (1, 2, 4, 8)
    head = (64, 32, 32)

    def _build(self):
        torch = self.torch
        nn = torch.nn
        drop = self.dropout
        T, C, k = self.history, self.channels, self.kernel
        dil = self.dilations
        head = self.head

        class Net(nn.Module):
            def __init__(self):
                super().__init__()
                convs, n = [], 3
                for d in dil:
                    convs.append(nn.ModuleDict({
                        "conv": nn.Conv1d(n, C, k, dilation=d),
                        "bn": nn.BatchNorm1d(C),
                    }))
                    n = C
                self.convs = nn.ModuleList(convs)
                self.pads = [(k - 1) * d for d in dil]
                self.drop = nn.Dropout(drop)
                layers, m = [], C * T
                for h in head:
                    layers += _block(torch, m, h, drop)
                    m = h
                layers.append(nn.Linear(m, 1))
                self.mlp = nn.Sequential(*layers)

            def forward(self, x):  # x (B, T, 3)
                h = x.transpose(1, 2)
                for blk, p in zip(self.convs, self.pads):
                    h = nn.functional.pad(h, (p, 0))  # causal: pad on the left
                    h = self.drop(torch.relu(blk["bn"](blk["conv"](h))))
                return self.mlp(h.flatten(1))

        return Net()

    def _windows(self, Us: np.ndarray) -> np.ndarray:
        T = self.history
        pad = np.repeat(Us[:1], T - 1, axis=0)
        full = np.concatenate([pad, Us]).astype(np.float32)
        idx = np.arange(len(Us))[:, None] + np.arange(T)[None, :]
        return full[idx]  # (N, T, 3), row k ends with sample k

    def _windows_online(self, hist: np.ndarray) -> np.ndarray:
        return hist[None, -self.history :].astype(np.float32)

    def cost(self) -> PredictorCost:
        T, C, k = self.history, self.channels, self.kernel
        macs = T * (3 * C * k + 3 * C * C * k)
        dims = (C * T,) + self.head + (1,)
        macs += sum(a * b for a, b in zip(dims[:-1], dims[1:]))
        return PredictorCost(macs_per_step=int(macs), n_trainable=self.n_parameters(), history_len=T)
