"""In-flight refit of the reservoir's readout, every ``period_s`` of vehicle time.

The 100 Hz tick only appends one (features, target) row to a window buffer
(the features of tick ``k`` pair with ``residual_N[k+1]``, known two ticks
later). When a window closes, a background thread adds its first part to
the readout's sufficient statistics (XᵀX, Xᵀy, sums), after an exponential
forgetting of what came before (time constant ``forget_s``), solves (alpha
by generalised cross-validation unless fixed), scores the candidate and the
readout flying on the window's held-out last part, and swaps the candidate
in only if it is not worse and does better than the slice's mean (a
readout with no skill is never swapped in, even over a worse one); the swap replaces the readout's weights as one
tuple, so the tick never sees half a readout. The held-out rows join the
statistics afterwards. Accepted readouts can be persisted (atomic ``.npz``).

Fitting each 10 s window alone (1000 rows for 200 features) overfits: in
closed loop such a readout once drove a flight into the floor. Keeping the
older data, discounted, is what makes the refit safe.
"""
from __future__ import annotations

import collections
import enum
import logging
import math
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

log = logging.getLogger("companion.refit")


class RefitOutcome(enum.Enum):
    """What became of a window; values read as log lines."""

    ACCEPTED = "accepted: the new readout is not worse on the held-out slice"
    REJECTED = "rejected: the new readout is worse on the held-out slice than the one flying"
    NO_SKILL = "rejected: the new readout predicts the held-out slice no better than its mean"
    TOO_FEW = "skipped: too few valid samples in the window"
    FAILED = "failed: the solve raised"


@dataclass(frozen=True)
class RefitEvent:
    t_s: float  # vehicle time the window closed
    outcome: RefitOutcome
    n_train: int
    n_holdout: int
    rmse_new_N: float
    rmse_old_N: float
    solve_ms: float
    version: int  # readout version flying after this event
    wall_start: float = math.nan  # time.monotonic() when the worker began, and ended
    wall_end: float = math.nan


class RefitManager:
    def __init__(self, predictor, period_s: float = 10.0, holdout_fraction: float = 0.2,
                 alpha: float | str | None = "gcv", state_dir: str | Path | None = None,
                 control_dt_s: float = 0.01, min_samples: int = 200, forget_s: float = 60.0,
                 max_abs_target_N: float = 0.5 * 3.3 * 9.80665, synchronous: bool = False):
        if period_s <= 0 or not 0 < holdout_fraction < 0.5:
            raise ValueError("refit period must be > 0 s and the holdout fraction in (0, 0.5)")
        for attr in ("features_one", "predict_features", "new_readout", "set_readout"):
            if not hasattr(predictor, attr):
                raise TypeError(f"in-flight refit needs a reservoir predictor (prc); {predictor.name!r} has no {attr}()")
        if forget_s <= 0:
            raise ValueError("the forgetting time constant must be > 0 s")
        self.pred = predictor
        # synchronous: solve in the tick that closes the window (for lockstep
        # experiments, where flowsim waits: the swap then lands on the same
        # tick every run); never on a vehicle, where it would stall the loop
        self.synchronous = synchronous
        # a target beyond this is no aerodynamic residual (floor contact, a
        # telemetry glitch): it would swamp the statistics, so it is left out
        self.max_abs_target_N = max_abs_target_N
        self.outliers = 0
        self.forget = math.exp(-period_s / forget_s)
        self._acc = predictor.new_readout(alpha)  # the statistics every refit solves from
        self.period_s = period_s
        self.holdout_fraction = holdout_fraction
        self.alpha = alpha
        self.state_dir = Path(state_dir) if state_dir else None
        self.min_samples = min_samples
        n = int(math.ceil(period_s / control_dt_s)) + 10
        self._X: np.ndarray | None = None
        self._y = np.empty(n)
        self._cap = n
        self._n = 0
        self._t0 = math.nan
        self._recent = collections.deque(maxlen=2)  # features of ticks k-1, k
        self.version = 0 if predictor.readout is None else 1
        self.events: list[RefitEvent] = []
        self._q: queue.Queue = queue.Queue(maxsize=1)
        self._busy = threading.Event()
        self._thread = threading.Thread(target=self._worker, name="refit", daemon=True)
        self._thread.start()

    def seed(self, features: np.ndarray, targets: np.ndarray) -> None:
        """Start the statistics from earlier data (e.g. the initial fit's)."""
        keep = np.isfinite(targets) & (np.abs(targets) <= self.max_abs_target_N) & np.all(np.isfinite(features), axis=1)
        if keep.any():
            self._acc.partial_fit(features[keep], targets[keep])

    # ----- the tick's side (must stay cheap) -----
    def on_tick(self, t_s: float, features: np.ndarray, target_for_two_ticks_ago: float) -> None:
        """Record this tick's features; pair the target that just became known
        (``residual_N[k-1]``) with the features of tick ``k-2``."""
        if math.isnan(self._t0):
            self._t0 = t_s
        if math.isfinite(target_for_two_ticks_ago) and abs(target_for_two_ticks_ago) > self.max_abs_target_N:
            self.outliers += 1
            target_for_two_ticks_ago = math.nan
        if len(self._recent) == 2 and math.isfinite(target_for_two_ticks_ago) and self._n < self._cap:
            r_old = self._recent[0]
            if self._X is None:
                self._X = np.empty((self._cap, r_old.shape[0]))
            self._X[self._n] = r_old
            self._y[self._n] = target_for_two_ticks_ago
            self._n += 1
        self._recent.append(features)
        if t_s - self._t0 >= self.period_s:
            self._close_window(t_s)

    def _close_window(self, t_s: float) -> None:
        if self._n and self.synchronous:
            self._refit(t_s, self._X[: self._n].copy(), self._y[: self._n].copy())
        elif self._n and not self._busy.is_set():
            self._busy.set()
            self._q.put((t_s, self._X[: self._n].copy(), self._y[: self._n].copy()))
        self._n = 0
        self._t0 = t_s

    # ----- the worker's side -----
    def _worker(self) -> None:
        while True:
            item = self._q.get()
            if item is None:
                return
            try:
                self._refit(*item)
            finally:
                self._busy.clear()

    def _refit(self, t_s: float, X: np.ndarray, y: np.ndarray) -> None:
        self._wall_start = time.monotonic()
        n = len(y)
        n_hold = max(int(round(n * self.holdout_fraction)), 1)
        n_train = n - n_hold
        old = self.pred.readout
        acc = self._acc
        if n_train < self.min_samples:
            self._record(t_s, RefitOutcome.TOO_FEW, n_train, n_hold, math.nan, math.nan, 0.0)
            return
        t0 = time.perf_counter()
        try:
            acc.decay(self.forget)
            acc.partial_fit(X[:n_train], y[:n_train])
            acc.solve()
        except Exception as exc:  # a singular window must not end the flight
            log.warning("refit failed: %s", exc)
            self._record(t_s, RefitOutcome.FAILED, n_train, n_hold, math.nan, math.nan, 0.0)
            return
        solve_ms = (time.perf_counter() - t0) * 1e3
        Xh, yh = X[n_train:], y[n_train:]
        rmse_new = float(np.sqrt(np.mean((acc.predict(Xh).reshape(-1) - yh) ** 2)))
        rmse_old = float(np.sqrt(np.mean((old.predict(Xh).reshape(-1) - yh) ** 2))) if old is not None else math.inf
        skill_floor = float(np.std(yh))  # predicting the slice's mean does this well
        if rmse_new <= rmse_old and rmse_new < skill_floor:
            self.pred.set_readout(acc)  # copies the weights: acc keeps accumulating
            self.version += 1
            if self.state_dir is not None:
                try:
                    self.state_dir.mkdir(parents=True, exist_ok=True)
                    self.pred.readout.save(self.state_dir / "readout.npz")
                except OSError as exc:
                    log.warning("could not persist the readout: %s", exc)
            outcome = RefitOutcome.ACCEPTED
        elif rmse_new <= rmse_old:
            outcome = RefitOutcome.NO_SKILL
        else:
            outcome = RefitOutcome.REJECTED
        acc.partial_fit(Xh, yh)  # the held-out rows count from the next refit on
        self._record(t_s, outcome, n_train, n_hold, rmse_new, rmse_old, solve_ms)

    def _record(self, t_s, outcome, n_train, n_hold, new, old, ms) -> None:
        ev = RefitEvent(t_s, outcome, n_train, n_hold, new, old, ms, self.version,
                        getattr(self, "_wall_start", math.nan), time.monotonic())
        self.events.append(ev)
        log.info("[t=%.2f] refit %s (train %d, holdout %d, RMSE new %.3f N vs flying %.3f N, fit %.2f ms, version %d)",
                 t_s, outcome.value, n_train, n_hold, new, old, ms, self.version)

    def close(self, timeout_s: float = 2.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self._busy.is_set() and time.monotonic() < deadline:
            time.sleep(0.005)
        try:
            self._q.put_nowait(None)
        except queue.Full:
            pass
        self._thread.join(timeout_s)
