"""The deep PRC as a residual predictor: :class:`DeepPRC` + :class:`Ridge` readout.

The companion's use, one 100 Hz tick at a time (inputs world ENU, SI)::

    pred = PRCPredictor.load("readout.npz")          # or PRCPredictor().fit(U, y)
    r_t = pred.features_one([vz_up_m_s, thrust_up_N, z_up_m])
    dF_hat = pred.predict_features(r_t)              # residual_N[k+1] estimate (N)
    # later, when residual_N for that tick is known:
    stats.partial_fit(r_t, residual_N)               # a Ridge of its own
    stats.solve()                                    # in the refit thread
    pred.set_readout(stats)                          # validated copy, atomic swap

``features_one`` returns a fresh array each tick, so keeping r_t until its
target arrives is safe. ``set_readout`` checks the feature count, the
reservoir hash and the input scaling recorded in the readout's ``meta``
(:meth:`new_readout` makes a Ridge with that metadata filled in) and swaps
the reference in one assignment: a prediction running in another thread uses
either the old or the new readout, never a mix.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from .predictor import NotFittedError, OnlineLearner, PredictorCost, check_series
from .prc import DeepPRC
from .ridge import (
    ReadoutFileError,
    ReadoutMismatchError,
    Ridge,
    _atomic_savez,
    _open_npz,
    fit_after_washout,
)

__all__ = ["PRCPredictor"]

FORMAT = "prc-companion/prc-predictor"
FORMAT_VERSION = 1


class PRCPredictor(OnlineLearner):
    """Deep PRC reservoir plus ridge readout; ``name`` "prc" (map) or "prc-laser".

    Parameters
    ----------
    reservoir:
        A :class:`DeepPRC`; default ``DeepPRC(**reservoir_kw)``.
    alpha:
        Ridge penalty (float or ``"gcv"``), default 1e-4.
    washout:
        Rows at the start of a fit that drive the reservoir but are not
        fitted (its initial transient), default 20.
    guard_alpha, guard_N:
        The *guard readout*: every fit also solves the same statistics at
        the heavy penalty ``guard_alpha`` (default 0.1); a prediction that
        departs from the guard's by more than ``guard_N`` newtons (default
        2.0) is replaced by the guard's (counted in ``guard_hits``). A
        lightly penalised readout predicts the flow it was fitted on best,
        but on inputs outside that flow its large weights extrapolate
        wildly (170-240 N predicted on entering the confined scene); the
        heavily penalised one extrapolates gently, and the two agree to
        well within ``guard_N`` on the flow they were fitted on (the guard
        never acted in the 10 s before the change in that flight).
        ``guard_N=0`` turns the guard off.
    **reservoir_kw:
        Passed to :class:`DeepPRC` (``mode``, ``n_layers``, ``n_nodes``,
        ``seed``, ``injection_db``, ``feedback_db``, ...).
    """

    def __init__(self, reservoir: DeepPRC | None = None, alpha: float | str = 1e-4,
                 washout: int = 20, guard_alpha: float = 0.1, guard_N: float = 2.0, **reservoir_kw) -> None:
        if reservoir is None:
            reservoir = DeepPRC(**reservoir_kw)
        elif reservoir_kw:
            raise TypeError("give either a reservoir or reservoir keywords, not both")
        self.reservoir = reservoir
        self.alpha = alpha
        self.washout = int(washout)
        if not (guard_alpha > 0 and guard_N >= 0):
            raise ValueError(f"guard_alpha must be > 0 and guard_N >= 0, got {guard_alpha}, {guard_N}")
        self.guard_alpha = float(guard_alpha)
        self.guard_N = float(guard_N)
        self.guard_hits = 0
        self.name = "prc" if reservoir.mode == "map" else "prc-laser"
        self._readout: Ridge | None = None
        self._guard: Ridge | None = None

    # ------------------------------------------------------------ readout
    @property
    def readout(self) -> Ridge | None:
        """The current readout (a fitted :class:`Ridge`), or None before a fit."""
        return self._readout

    def identity(self) -> dict:
        """What a readout must match: features, reservoir hash, input scaling."""
        return {
            "n_features": self.reservoir.n_features,
            "reservoir_hash": self.reservoir.config_hash(),
            "input_scaling": self.reservoir.input_scaling,
        }

    def new_readout(self, alpha: float | str | None = None) -> Ridge:
        """An empty Ridge whose metadata names this reservoir (for partial_fit)."""
        r = Ridge(alpha=self.alpha if alpha is None else alpha)
        r.meta.update(self.identity())
        r.meta["reservoir_config"] = self.reservoir.config()
        return r

    def set_readout(self, ridge: Ridge) -> None:
        """Swap in a fitted readout after checking it fits this reservoir.

        Raises :class:`ReadoutMismatchError` (a ValueError) when the feature
        count, the reservoir hash or the input scaling recorded in
        ``ridge.meta`` differ, or when it predicts more than one target.
        The predictor keeps a weights-only copy (:meth:`Ridge.frozen`), so
        the caller may go on accumulating statistics in ``ridge`` and solve
        it again without touching the live readout. A readout without a
        recorded identity is stamped with this one.
        """
        if not isinstance(ridge, Ridge):
            raise TypeError(f"readout must be a reservoir.Ridge, got {type(ridge).__name__}")
        ident = self.identity()
        ridge.check_compatible(ident["n_features"], ident["reservoir_hash"], ident["input_scaling"])
        if ridge.coef_.shape[1] != 1:
            raise ReadoutMismatchError(f"readout predicts {ridge.coef_.shape[1]} targets, expected 1")
        live = ridge.frozen()
        if "reservoir_hash" not in live.meta:
            live.meta.update(ident)
            live.meta["reservoir_config"] = self.reservoir.config()
        self._readout = live  # one reference assignment: atomic for readers

    def clear_readout(self) -> None:
        """Back to unfitted (no readout, no guard): it predicts nothing until
        a readout is set again."""
        self._readout = None
        self._guard = None

    # ------------------------------------------------------------ online
    def features_one(self, u) -> np.ndarray:
        """Advance the reservoir by one tick with ``u`` = [vz_up_m_s, thrust_up_N, z_up_m].

        Returns r_t, a new (n_features,) array. ValueError on NaN or a wrong shape.
        """
        return self.reservoir.step(u)

    @property
    def guard(self) -> Ridge | None:
        """The guard readout (see the class docstring), or None."""
        return self._guard

    def set_guard(self, ridge: Ridge | None) -> None:
        """Swap in a guard readout (checked like :meth:`set_readout`), or None."""
        if ridge is not None:
            ident = self.identity()
            ridge.check_compatible(ident["n_features"], ident["reservoir_hash"], ident["input_scaling"])
            ridge = ridge.frozen()
        self._guard = ridge

    def predict_features(self, r: np.ndarray) -> float:
        """The readout applied to features ``r``: predicted residual_N[k+1] (N)."""
        ro = self._readout
        if ro is None:
            raise NotFittedError("PRC predictor has no readout yet (fit it or load one)")
        return self.guarded(ro.predict_one(r), r)

    def predict_one(self, u) -> float:
        """Advance one tick and predict residual_N[k+1] (N, world ENU z)."""
        ro = self._readout
        if ro is None:
            raise NotFittedError("PRC predictor has no readout yet (fit it or load one)")
        if self._guard is not None and self.guard_N > 0:
            return self.predict_features(self.reservoir.step(u))
        w, b = ro._wb
        return self.reservoir.step_readout(u, w, b)

    def reset(self) -> None:
        self.reservoir.reset()

    # ------------------------------------------------------------ training
    def fit(self, U, y, fit_scaling: bool | None = None) -> "PRCPredictor":
        """Drive the reservoir from rest through ``U`` (T, 3) and fit the readout.

        Rows with NaN ``y`` and the first ``washout`` rows are driven but not
        fitted. The input scaling is fitted to ``U`` when not set yet (or when
        ``fit_scaling=True``). The reservoir is left in its state after the
        last row.
        """
        U = check_series(U, self.reservoir.n_inputs)
        y = np.asarray(y, dtype=np.float64).reshape(-1)
        if len(y) != len(U):
            raise ValueError(f"U has {len(U)} rows, y {len(y)}")
        if fit_scaling or (fit_scaling is None and not self.reservoir.scaling_fitted):
            self.reservoir.fit_scaling(U)
        R = self.collect_features(U)
        ridge = fit_after_washout(self.new_readout(), R, y, self.washout)
        self.set_readout(ridge)
        self.set_guard(ridge.solved_at(self.guard_alpha) if self.guard_N > 0 else None)
        return self

    def collect_features(self, U) -> np.ndarray:
        """Reset, then run the reservoir through ``U``; features (T, n_features)."""
        self.reservoir.reset()
        return self.reservoir.run(U)

    def cost(self) -> PredictorCost:
        """Readout MACs plus the input masking (what runs digitally with a
        photonic reservoir); the emulation's own cost is
        ``reservoir.emulation_flops_per_step()``."""
        res = self.reservoir
        return PredictorCost(
            macs_per_step=res.n_features + res.n_inputs * res.n_nodes,
            n_trainable=res.n_features + 1,
            history_len=1,
        )

    # ------------------------------------------------------------ files
    def save(self, path: str | os.PathLike) -> Path:
        """Reservoir configuration, masks, input scaling and readout in one .npz."""
        if self._readout is None:
            raise NotFittedError("nothing to save: the predictor has no readout")
        head = {
            "format": FORMAT,
            "version": FORMAT_VERSION,
            "name": self.name,
            "alpha": self.alpha,
            "washout": self.washout,
            "guard_alpha": self.guard_alpha,
            "guard_N": self.guard_N,
            "reservoir_config": self.reservoir.config(),
            "reservoir_hash": self.reservoir.config_hash(),
        }
        arrays = {"header": np.array(json.dumps(head, sort_keys=True)), "masks": self.reservoir.masks}
        arrays.update(self._readout.to_arrays(prefix="readout/"))
        if self._guard is not None:
            arrays.update(self._guard.to_arrays(prefix="guard/"))
        return _atomic_savez(path, arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "PRCPredictor":
        """Rebuild a predictor saved by :meth:`save`.

        Raises :class:`ReadoutFileError` for a missing, corrupt or foreign
        file and :class:`ReadoutMismatchError` if the rebuilt reservoir does
        not hash to what was saved (e.g. a changed calibration or code).
        """
        with _open_npz(path) as z:
            try:
                head = json.loads(str(z["header"][()]))
                masks = np.asarray(z["masks"], dtype=np.float64)
            except (KeyError, ValueError, TypeError, json.JSONDecodeError) as exc:
                raise ReadoutFileError(f"{path}: not a PRC predictor file ({exc})") from None
            if head.get("format") != FORMAT or head.get("version") != FORMAT_VERSION:
                raise ReadoutFileError(
                    f"{path}: format {head.get('format')!r} v{head.get('version')!r}, "
                    f"expected {FORMAT!r} v{FORMAT_VERSION}"
                )
            readout = Ridge.from_arrays(z, prefix="readout/", source=str(path))
            guard = Ridge.from_arrays(z, prefix="guard/", source=str(path)) if "guard/coef" in z else None
        try:
            res = DeepPRC.from_config(head["reservoir_config"], masks)
        except (KeyError, TypeError, ValueError) as exc:
            raise ReadoutFileError(f"{path}: reservoir configuration unusable ({exc})") from None
        if res.config_hash() != head.get("reservoir_hash"):
            raise ReadoutMismatchError(
                f"{path}: the rebuilt reservoir hashes to {res.config_hash()[:12]}…, "
                f"the file says {str(head.get('reservoir_hash'))[:12]}…"
            )
        pred = cls(reservoir=res, alpha=head.get("alpha", 1e-4), washout=head.get("washout", 20),
                   guard_alpha=head.get("guard_alpha", 0.1), guard_N=head.get("guard_N", 2.0))
        pred.set_readout(readout)
        pred.set_guard(guard)
        return pred
