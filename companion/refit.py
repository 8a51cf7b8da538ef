"""In-flight refit of the reservoir's readout, every ``period_s`` of vehicle time.

The tick (100 Hz) pairs the features of tick ``k`` with ``residual_N[k+1]``
(known two ticks later) and keeps the pair in the current *window*. Rows
older than the window's held-out tail are added to the window's own
sufficient statistics as they arrive (a rank-32 update every 32 ticks), so
that when the window closes nothing is left to accumulate: the refit is an
exponential forgetting of the history (time constant ``forget_s``), an O(n²)
merge of the window's statistics, one Cholesky solve at a fixed penalty,
the candidate and the flying readout scored on the window's held-out tail,
and the swap. For 200 features that is well under a millisecond (see
``tools/bench_refit.py``); it runs in a background thread (or, for lockstep
experiments, in the tick that closes the window).

**Cold start.** With no readout flying (no model file), the windows are
``adapt_period_s`` (3 s) long until a first readout is accepted, so the
first fit is tried as soon as a few seconds of flight are in rather than
at the first 10 s boundary; the rows add up across those windows.

**Two candidates.** Each refit solves the history (above) and, with
``recent_s > 0``, a second readout from the recent rows alone (their own
statistics, forgotten over ``recent_s``) held near the flying readout's
weights (:meth:`reservoir.Ridge.solved_toward`, penalty ``prior_alpha``):
what the new rows say moves the weights, what they do not excite keeps what
the flying readout knew. The one with the lower error on the held-out tail
is judged. After a change of flow the history candidate, outweighed by the
old flow's minute of data, barely moved; the recent one won (replayed on
validation flights, seed 21, ground to confined and to duct: the error
against the true residual 5-25 s after the change fell from 0.197-0.248 to
0.175-0.201 N and from 0.224-0.467 to 0.196-0.328 N).

**The per-tick tracker** (``track_s``, default 5 s; 0 = off). Between two
refits the readout's weights stood still while the vehicle flew on through
the flow. From the first accepted readout on (the seeded one when a model
is flown with its training rows), a :class:`reservoir.rls.RecursiveReadout`
takes every ``(features, target)`` pair as it becomes known and moves the
weights by one recursive-least-squares step (forgetting over ``track_s``;
forgetting paused while the trace of its inverse moment matrix would pass
``track_trace_max`` times its start, so a long hover cannot wind it up).
That step runs after the tick's setpoint is out (:meth:`loop_idle`, about
25 us for 200 features), and its weights are the ones flown
(:meth:`predict`), held to the guard readout like the readout itself. The
10 s refits go on: their readout is the guard's source, and an accepted
one restarts the tracker if it ever stopped (a non-finite step). Flown on
the validation protocol (seeds 21-23 and 10-13, 24 flights, 2026-12-25):
mean altitude RMSE reduction 64.6 -> 77.5 %, after a change from the
ground into the duct 32 -> 73 %. Memories of 10 and 20 s flew worse than
5 s (a mean of 79.6 and 76.0 against 80.6 % on six flights; 20 s lost 15
points on two of them), 3.3 s as 5 s; pulling the weights toward the
trained readout instead of bounding the trace lost as much as 20 s did.

**Acceptance.** The candidate is swapped in if it is not worse than the
readout flying on the held-out tail; the first readout (nothing flying: a
cold start) must also do better there than the training rows' mean, so a
readout with no skill never flies first. A readout later doing worse than
the mean on the flight is the flight's :class:`~companion.feedforward.SkillGate`'s
to stop: on a 2 s tail the flow barely changes, and the mean beat every
readout there right after a change of flow (refits at +5 s rejected as
having no skill, the first accepted one 25 s after the change). The swap
replaces the readout's weights as one tuple, so the tick never sees half a
readout. The held-out rows join the statistics after the swap. Accepted
readouts can be persisted (atomic ``.npz``).

**Change detection** (off by default, ``change_ratio = 0``: on held-out
test flights it fired where the flow had not changed, the errors of a test
multisine exceeding the level it learnt in the calm first 5 s after a
training random walk, and threw the history away; replayed on the
validation scene changes it never fired, and the recent candidate did the
adapting). With ``change_ratio > 1``, each tick also scores the flying readout on the pair
that just became known: a fast (1 s) and a slow (30 s) exponential average
of the squared error. When the fast one exceeds ``change_ratio``² times the
slow one, the environment has changed (the readout no longer fits): the
rows of the current window join the history, the history is discounted by
``change_forget`` once, and windows of ``adapt_period_s`` follow for one
``period_s``, so that the readout is refitted on the new flow within a few
seconds rather than at the next 10 s boundary with the old flow's data
outweighing it.

**Offset tracker.** Between refits, the flown prediction's error (known two
ticks later) is averaged exponentially over ``offset_tau_s`` (1 s) and added
to the next prediction (:attr:`RefitManager.offset_N`, bounded by
``offset_max_N``); an accepted refit restarts it from the new readout's mean
error on the held-out tail. When the flow changes, most of the new error is
an offset (entering the confined scene: the readout under-predicted by
0.6-0.9 N while the spread of its error stayed at the old 0.47 N), and a 10 s
refit cannot remove it while the discounted history still outweighs the new
rows. Replayed on that flight, the error after the change fell from 0.772 to
0.496 N with the tracker (0.472 N before the change), and it cost nothing
before it.

Lessons from flying it: a 10 s window fitted alone (1000 rows for 200
features) overfits (such a readout once drove a flight into the floor), so
the history is kept, discounted. The penalty (``REFIT_ALPHA``): the light
one tracks best where the flow holds still, and GCV's choice (~1e-7)
extrapolates wildly when the flow changes (170-240 N predicted on entering
the confined scene). Heavier ones were flown again on 2026-12-25
(CHANGELOG): on validation flights 3e-4 beat 1e-5 by 3.6 points of RMSE
reduction on average, but on the held-out scene changes its error took
23.5 and 10.3 s to recover in the confined scene (6.5 and 9.0 s at 1e-5;
goal 10 s), so 1e-5 stays until a larger validation set decides. After
each accepted refit the manager re-solves the same statistics at the
predictor's heavy ``guard_alpha`` into its guard readout, which takes over
whenever the two disagree by more than the predictor's ``guard_N`` (see
:class:`reservoir.PRCPredictor`).
"""
from __future__ import annotations

import enum
import json
import logging
import math
import os
import queue
import sys
import threading
import time
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from flightcore.constants import G_M_S2
from flightcore.vehicle import P600_MASS_KG
from reservoir.predictor import OnlineLearner
from reservoir.rls import RecursiveReadout

log = logging.getLogger("companion.refit")

#: default ridge penalty of the in-flight refit (see the module docstring)
REFIT_ALPHA = 1e-5
#: default time constant of the offset tracker (see the module docstring)
OFFSET_TAU_S = 1.0
#: defaults of the recent candidate (see the module docstring), chosen on
#: validation flights (seed 21, ground to confined and to duct), not on the
#: demo's test seeds
RECENT_S = 5.0
PRIOR_ALPHA = 1000.0
#: the per-tick tracker's memory (s) and its windup bound (see the module
#: docstring), chosen on validation flights (seeds 21-23), not on test seeds
TRACK_S = 5.0
TRACK_TRACE_MAX = 10.0
#: change detection off by default (see the module docstring)
CHANGE_RATIO = 0.0
#: a residual target beyond this fraction of the weight is no aerodynamic
#: residual (floor contact, a telemetry glitch): the refit and the skill gate leave it out
MAX_TARGET_FRACTION_OF_WEIGHT = 0.5


def max_abs_target_N(mass_kg: float) -> float:
    """The largest residual target (N) the refit and the skill gate take in."""
    return MAX_TARGET_FRACTION_OF_WEIGHT * mass_kg * G_M_S2


class OffsetTracker:
    """The offset tracker (see the module docstring): an exponential average,
    over ``tau_s``, of a prediction's error, bounded by ``max_N``; add
    :attr:`value` to the next prediction. ``tau_s=0``: off (stays 0)."""

    def __init__(self, tau_s: float = OFFSET_TAU_S, max_N: float = 5.0, dt_s: float = 0.01):
        if not (tau_s >= 0 and max_N >= 0 and dt_s > 0):
            raise ValueError(f"offset tracker: tau_s and max_N must be >= 0 (0: off), dt_s > 0; "
                             f"got {tau_s}, {max_N}, {dt_s}")
        self.tau_s, self.max_N, self.dt_s = float(tau_s), float(max_N), float(dt_s)
        self.value = 0.0
        # (sequence number, value) of the latest restart, replaced as one tuple:
        # the refit worker writes it, the tick applies each new one once
        self._restart: tuple[int, float] = (0, 0.0)
        self._applied = 0

    def restart(self, value: float) -> None:
        """Start again from ``value`` at the next update (safe from another thread)."""
        if self.tau_s > 0:
            self._restart = (self._restart[0] + 1, min(max(float(value), -self.max_N), self.max_N))

    def update(self, err_N: float) -> float:
        """Fold in the error (target - prediction, N) that just became known."""
        seq, value = self._restart
        if seq != self._applied:
            self._applied, self.value = seq, value
        if self.tau_s > 0 and math.isfinite(err_N):
            v = self.value + (self.dt_s / self.tau_s) * (err_N - self.value)
            self.value = min(max(v, -self.max_N), self.max_N)
        return self.value


def track_offset(prediction_N: np.ndarray, target_N: np.ndarray, tau_s: float = OFFSET_TAU_S, max_N: float = 5.0,
                 dt_s: float = 0.01) -> np.ndarray:
    """Offline: ``prediction_N[k]`` (of ``target_N[k]``) plus the tracker's
    offset as a flight would have had it, from errors known two ticks later."""
    tr = OffsetTracker(tau_s, max_N, dt_s)
    out = np.array(prediction_N, dtype=float)
    for k in range(len(out)):
        if k >= 2:
            tr.update(float(target_N[k - 2] - prediction_N[k - 2]))
        out[k] += tr.value
    return out


def seed_rows(predictor, ds) -> tuple[np.ndarray, np.ndarray]:
    """(features, one-step targets) of a flight's dataset, to
    :meth:`RefitManager.seed` a refit with what the predictor was fitted on:
    the reservoir driven through every row with a finite input (the seed drops
    the rows whose target is unknown)."""
    from flightcore.dataset import training_pairs

    U, y, _ = training_pairs(ds, 1)
    ok = np.all(np.isfinite(U), axis=1)
    return predictor.collect_features(U[ok]), y[ok]


class RefitOutcome(enum.Enum):
    """What became of a window; values read as log lines."""

    ACCEPTED = "accepted: the new readout is not worse on the held-out slice"
    REJECTED = "rejected: the new readout is worse on the held-out slice than the one flying"
    NO_SKILL = "rejected: the first readout predicts the held-out slice no better than the training rows' mean"
    TOO_FEW = "skipped: too few valid samples in the window"
    FAILED = "failed: the solve raised"


@dataclass(frozen=True, slots=True)  # slots: a daemon keeps every event of the flight (360 an hour)
class RefitEvent:
    t_s: float  # vehicle time the window closed
    outcome: RefitOutcome
    n_train: int
    n_holdout: int
    rmse_new_N: float
    rmse_old_N: float
    solve_ms: float  # forgetting + merge + solve
    version: int  # readout version flying after this event
    wall_start: float = math.nan  # time.monotonic() when the worker began, and ended
    wall_end: float = math.nan
    refit_ms: float = math.nan  # solve + scoring + swap: the window's close to the new readout flying
    # "period", "cold" (a cold start's short windows until a first readout flies),
    # "change" (the first window after a detected change) or "adapt"
    trigger: str = "period"
    window_start_s: float = math.nan  # vehicle time the window opened
    rmse_mean_N: float = math.nan  # held-out RMSE of the training rows' mean (the skill floor)
    candidate: str = ""  # the candidate judged: "history" or "recent" ("" when nothing was solved)

    def as_dict(self) -> dict:
        """JSON-ready: the outcome by name, NaN and inf as None."""
        out = {}
        for f in fields(self):
            k, v = f.name, getattr(self, f.name)
            if isinstance(v, RefitOutcome):
                v = v.name
            elif isinstance(v, float) and not math.isfinite(v):
                v = None
            out[k] = v
        return out


@dataclass
class _Window:
    """Rows of one window: statistics of the rows already accumulated, and the
    held-out tail (the last ``lag`` rows) still in the buffer."""

    acc: object  # Ridge
    X: np.ndarray
    y: np.ndarray
    n: int = 0  # rows in the buffer
    n_acc: int = 0  # rows [0, n_acc) are in acc
    lag: int = 200  # rows held out
    t0: float = math.nan
    length_s: float = 10.0
    forget: float = 1.0  # discount of the history when this window closes
    trigger: str = "period"


#: the interpreter's thread switch interval (s) while a background refit can
#: run: how long its Python glue may keep the loop's thread waiting
SWITCH_INTERVAL_S = 0.0005

#: how much lower than the 100 Hz loop the refit thread is scheduled (Linux
#: nice levels, per thread): on a core shared with the loop, the solve
#: (which runs without the interpreter lock) gives way as soon as a tick's
#: telemetry wakes the loop. Measured on one core, a thread waking every
#: 0.2 ms beside back-to-back 200-feature reductions: at the same priority
#: woken up to 2.2 ms late, at +5 or +10 at most 0.35 ms.
REFIT_NICE_INCREMENT = 10

#: a background refit works in the gaps between ticks: each of its steps
#: starts within this long (s) after a tick has sent its setpoint (the
#: flight calls :meth:`RefitManager.loop_idle`), else waits for the next
#: tick to end, so the Python glue that holds the interpreter lock does not
#: run while a tick needs it. A tick takes about 0.4-0.8 ms of a 10 ms period.
IDLE_SLICE_S = 0.005
#: ... and waits no longer than this for a tick: a loop that stopped ticking
#: (on the ground, the flight over) does not hold a refit back
LOOP_WAIT_MAX_S = 0.05


def lower_this_threads_priority(increment: int = REFIT_NICE_INCREMENT) -> int | None:
    """Lower the calling thread's scheduling priority by ``increment`` nice
    levels (Linux only: there a thread has its own nice value); returns the
    new nice value, or None where that cannot be done. Lowering never needs
    a privilege."""
    if not sys.platform.startswith("linux") or increment <= 0:
        return None
    try:
        tid = threading.get_native_id()
        nice = min(os.getpriority(os.PRIO_PROCESS, tid) + int(increment), 19)
        os.setpriority(os.PRIO_PROCESS, tid, nice)
        return nice
    except (OSError, AttributeError) as exc:
        log.debug("refit thread keeps the loop's priority (%s)", exc)
        return None


class RefitManager:
    def __init__(self, predictor, period_s: float = 10.0, holdout_fraction: float = 0.2,
                 alpha: float | str | None = REFIT_ALPHA, state_dir: str | Path | None = None,
                 control_dt_s: float = 0.01, min_samples: int = 200, forget_s: float = 60.0,
                 max_abs_target_N: float = max_abs_target_N(P600_MASS_KG), synchronous: bool = False,
                 change_ratio: float = CHANGE_RATIO, change_forget: float = 0.03, adapt_period_s: float = 3.0,
                 offset_tau_s: float = OFFSET_TAU_S, offset_max_N: float = 5.0,
                 events_path: str | Path | None = None, recent_s: float = RECENT_S, prior_alpha: float = PRIOR_ALPHA,
                 solve: bool = True, track_s: float = TRACK_S, track_trace_max: float = TRACK_TRACE_MAX):
        if period_s <= 0 or not 0 < holdout_fraction < 0.5:
            raise ValueError("refit period must be > 0 s and the holdout fraction in (0, 0.5)")
        if not isinstance(predictor, OnlineLearner):
            raise TypeError(f"in-flight refit needs a reservoir predictor (prc), one that learns online; "
                            f"{predictor.name!r} does not")
        if forget_s <= 0:
            raise ValueError("the forgetting time constant must be > 0 s")
        if change_ratio != 0 and change_ratio <= 1:
            raise ValueError(f"change_ratio must be > 1 (or 0: no change detection), got {change_ratio}")
        if not 0 < change_forget <= 1:
            raise ValueError(f"change_forget must be in (0, 1], got {change_forget}")
        if not 0 < adapt_period_s <= period_s:
            raise ValueError(f"adapt_period_s must be in (0, period_s], got {adapt_period_s}")
        self.pred = predictor
        # synchronous: solve in the tick that closes the window (for lockstep
        # experiments, where flowsim waits: the swap then lands on the same
        # tick every run); never on a vehicle, where it would stall the loop
        self.synchronous = synchronous
        # a target beyond this is no aerodynamic residual (floor contact, a
        # telemetry glitch): it would swamp the statistics, so it is left out
        self.max_abs_target_N = max_abs_target_N
        self.outliers = 0
        self.forget_s = float(forget_s)
        self._acc = predictor.new_readout(alpha)  # the history every refit solves from
        self._block = int(getattr(self._acc, "BATCH", 1))  # rows a window adds to its statistics at once
        # recent_s > 0: a second candidate each refit, fitted on the recent rows
        # alone (forgetting over recent_s) and held near the flying readout
        if not (recent_s >= 0 and prior_alpha > 0):
            raise ValueError(f"recent_s must be >= 0 (0: off) and prior_alpha > 0, got {recent_s}, {prior_alpha}")
        self.recent_s, self.prior_alpha = float(recent_s), float(prior_alpha)
        self.solve = bool(solve)  # False: no refit, the offset tracker alone (an ablation)
        # the per-tick tracker: built by the worker (or seed()) from an accepted
        # readout, handed to the tick thread in one assignment, used by it alone
        if not (track_s >= 0 and (track_trace_max == 0 or track_trace_max > 1)):
            raise ValueError(f"track_s must be >= 0 (0: off) and track_trace_max > 1 (0: unbounded), "
                             f"got {track_s}, {track_trace_max}")
        self.track_s = float(track_s) if self.solve else 0.0
        self.track_trace_max = float(track_trace_max)
        self.tracker: RecursiveReadout | None = None
        self._tracker_next: RecursiveReadout | None = None
        self._track_pair = None  # (features, target) to step the tracker with after the send
        self.tracker_starts = 0
        self.tracker_failures = 0
        self._recent = predictor.new_readout(alpha) if recent_s > 0 else None
        self.period_s = float(period_s)
        self.holdout_fraction = holdout_fraction
        self.alpha = alpha
        self.state_dir = Path(state_dir) if state_dir else None
        self.min_samples = min_samples
        self.dt = float(control_dt_s)
        self.change_ratio = float(change_ratio)
        self.change_forget = float(change_forget)
        self.adapt_period_s = float(adapt_period_s)
        self.changes: list[float] = []  # vehicle times of detected changes
        self._adapt_until = -math.inf
        self._cap = int(math.ceil(period_s / control_dt_s)) + 10
        self._n_feat: int | None = None
        self._win: _Window | None = None
        self._prev: np.ndarray | None = None  # features of tick k-1
        self._prev2: np.ndarray | None = None  # features of tick k-2
        # offset tracker on the flown prediction's error
        self.offset = OffsetTracker(offset_tau_s, offset_max_N, control_dt_s)
        self._p_prev = math.nan  # prediction flown at tick k-1 (without the offset)
        self._p_prev2 = math.nan  # ... and at k-2
        # change detector: exponential averages of the flying readout's squared error
        self._e_fast = math.nan
        self._e_slow = math.nan
        self._n_err = 0
        self._t_above = math.nan
        self.change_hold_s = 0.5
        self.version = 0 if predictor.readout is None else 1
        self.events: list[RefitEvent] = []
        # every event also as one JSON line (appended, flushed): the log of what the readout learnt
        self.events_path = Path(events_path) if events_path else None
        self._q: queue.Queue = queue.Queue()
        self._pending = 0  # jobs queued or running (tick thread increments, worker decrements)
        self._lock = threading.Lock()
        self.warm_up_s = self._warm_up()
        if not synchronous:
            # The solve runs beside the 100 Hz loop. Its LAPACK and numba calls
            # release the interpreter lock, its Python glue does not: by
            # default a thread keeps the lock up to 5 ms while the loop waits
            # for it (measured on one core: ticks during a refit up to 5.8 ms
            # late; with 0.5 ms, 1.3 ms at most).
            sys.setswitchinterval(min(sys.getswitchinterval(), SWITCH_INTERVAL_S))
        self.thread_nice: int | None = None  # the refit thread's nice value, once it has lowered it
        # the loop's idle gaps (loop_idle), which a background refit works in
        self._idle_cv = threading.Condition()
        self._idle_since = math.nan  # monotonic time the last tick ended; NaN during a tick
        self._loop_driven = False
        self._idle_waiting = 0  # workers in _between_ticks (written under _idle_cv)
        self._waited_s = 0.0  # time the current job spent waiting for gaps
        self._thread = threading.Thread(target=self._worker, name="refit", daemon=True)
        self._thread.start()

    def _warm_up(self) -> float:
        """Run every readout operation a refit uses once, on a throw-away
        problem, and return the seconds it took. The ridge's numba kernels
        compile (or load numba's cache) on first use: in a fresh install
        that is seconds, in the tick of the first refit, when PX4 drops
        OFFBOARD after 1 s without setpoints (it happened: the evidence's
        adaptation flight, on a checkout without numba's cache, failsafed at
        its first refit). Here it happens before the vehicle is flown."""
        t0 = time.perf_counter()
        acc = self.pred.new_readout(self.alpha)
        n_rows = getattr(acc, "BATCH", 16) + 3  # one full batch of ticks and a partial one (two kernels)
        rng = np.random.default_rng(0)
        X = rng.normal(size=(n_rows + 16, 8))
        y = X @ rng.normal(size=8) + 0.01 * rng.normal(size=len(X))
        win = acc.empty_like()
        for k in range(n_rows):  # one row per tick, as _accumulate feeds a window
            win.partial_fit(X[k], y[k])
        acc.decay(0.5)
        acc.merge(win)
        acc.solve()
        acc.predict(X[n_rows:])
        acc.predict_one(X[n_rows])
        if self._recent is not None:
            acc.solved_toward(acc, self.prior_alpha)
        acc.partial_fit(X[n_rows:], y[n_rows:])
        if self.pred.guard_N > 0:
            acc.solved_at(self.pred.guard_alpha)
        if self.track_s > 0:
            tr = self._new_tracker(acc, acc)  # (acc was solved above)
            tr.update(X[0], y[0])
            tr.predict(X[0])
        dt = time.perf_counter() - t0
        log.debug("refit kernels ready in %.3f s", dt)
        return dt

    def seed(self, features: np.ndarray, targets: np.ndarray) -> None:
        """Start the statistics from earlier data (e.g. the initial fit's)."""
        keep = np.isfinite(targets) & (np.abs(targets) <= self.max_abs_target_N) & np.all(np.isfinite(features), axis=1)
        if keep.any():
            self._acc.partial_fit(features[keep], targets[keep])
            if self.track_s > 0 and self.pred.readout is not None:
                # the readout flying was fitted on these rows: track it from them
                self._offer_tracker(self.pred.readout, self._acc)

    # ----- the per-tick tracker -----
    def _new_tracker(self, readout, stats) -> RecursiveReadout:
        """A tracker started from ``readout``'s weights and the moments of ``stats``."""
        G, n = stats.moments()
        tr = RecursiveReadout(G.shape[0] - 1, self.track_s / self.dt, self.track_trace_max)
        return tr.start(readout.coef_[:, 0], float(readout.intercept_[0]), G, n)

    def _offer_tracker(self, readout, stats) -> None:
        """(Any thread.) Start tracking from ``readout`` at the tick thread's next step."""
        try:
            self._tracker_next = self._new_tracker(readout, stats)
        except ValueError as exc:
            log.warning("the readout is not tracked per tick: %s", exc)

    def _tracker_catch_up(self) -> None:
        """(The tick thread.) What the last tick left for the tracker when no
        loop_idle followed it (a step), then a tracker the worker offered."""
        if self._track_pair is not None:
            self._step_tracker()
        nxt = self._tracker_next
        if nxt is not None:
            self._tracker_next = None
            self.tracker = nxt
            self._track_pair = None
            self.tracker_starts += 1
            log.info("tracking the readout per tick (version %d, memory %.1f s)", self.version, self.track_s)

    def _step_tracker(self) -> None:
        """(The tick thread.) The pair that became known this tick, into the tracker."""
        pair, self._track_pair = self._track_pair, None
        tr = self.tracker
        if pair is None or tr is None or not tr.active:
            return
        if not tr.update(*pair):
            self.tracker_failures += 1
            log.warning("the per-tick tracker stopped (a non-finite step); the refit's readout flies "
                        "until the next accepted refit starts it again")

    def readout_replaced(self) -> None:
        """(The tick thread.) The readout was swapped from outside the refit
        (the daemon's reload on SIGHUP): the tracker stops, so that readout
        flies, and the next accepted refit starts it again from its own."""
        self._tracker_next = None
        self._track_pair = None
        if self.tracker is not None and self.tracker.active:
            self.tracker.stop()
            log.info("readout replaced: the per-tick tracker stops until the next accepted refit")

    @property
    def tracking(self) -> bool:
        """True while the tracker's weights are the ones flown."""
        tr = self.tracker
        return tr is not None and tr.active

    def predict(self, features: np.ndarray) -> float:
        """The prediction to fly from this tick's features (N), before
        :attr:`offset_N`: the tracker's while it runs, else the readout's,
        either held to the guard readout; NaN with no readout yet."""
        self._tracker_catch_up()
        tr = self.tracker
        if tr is not None and tr.active:
            return self.pred.guarded(tr.predict(features), features)
        if self.pred.readout is None:
            return math.nan
        return float(self.pred.predict_features(features))

    # ----- the tick's side (must stay cheap) -----
    def _new_window(self, t0: float, length_s: float, forget: float, trigger: str, carry=None) -> _Window:
        n_feat = self._n_feat
        w = _Window(self._acc.empty_like(), np.empty((self._cap, n_feat)), np.empty(self._cap),
                    lag=max(int(round(self.holdout_fraction * length_s / self.dt)), 1),
                    t0=t0, length_s=length_s, forget=forget, trigger=trigger)
        if carry is not None:  # rows not yet accumulated move on into the new window
            X, y = carry
            m = min(len(y), self._cap)
            w.X[:m], w.y[:m] = X[-m:], y[-m:]
            w.n = m
            self._accumulate(w)
        return w

    def _accumulate(self, w: _Window, final: bool = False) -> None:
        """The window's rows older than its held-out tail into its statistics:
        a block of the readout's batch at once (one call every 32 ticks, not
        one per tick: the same sums, added in the same groups), and when the
        window closes (``final``) all of them."""
        while True:
            m = w.n - w.n_acc - w.lag
            if m <= 0 or (m < self._block and not final):
                return
            if not final:
                m = self._block
            w.acc.partial_fit(w.X[w.n_acc:w.n_acc + m], w.y[w.n_acc:w.n_acc + m])
            w.n_acc += m

    @property
    def offset_N(self) -> float:
        """Add this to the readout's prediction (N); 0 when the tracker is off."""
        return self.offset.value

    def on_tick(self, t_s: float, features: np.ndarray, target_for_two_ticks_ago: float,
                prediction_N: float = math.nan) -> None:
        """Record this tick's features (and ``prediction_N``, the prediction
        flown from them, before :attr:`offset_N`); pair the target that just
        became known (``residual_N[k-1]``) with the features of tick ``k-2``."""
        self._tracker_catch_up()
        if self._win is None:
            self._n_feat = features.shape[0]
            self._win = self._new_window(t_s, self.period_s, math.exp(-self.period_s / self.forget_s), "period")
        w = self._win
        y = target_for_two_ticks_ago
        if math.isfinite(y) and abs(y) > self.max_abs_target_N:
            self.outliers += 1
            y = math.nan
        r_old = self._prev2
        if r_old is not None and math.isfinite(y):
            if w.n < self._cap:
                w.X[w.n] = r_old
                w.y[w.n] = y
                w.n += 1
                self._accumulate(w)
            ro = self.pred.readout
            if self.change_ratio and ro is not None:
                self._watch(t_s, y - ro.predict_one(r_old))  # the readout itself, not its guard
            self.offset.update(y - self._p_prev2)
            if self.tracker is not None:
                self._track_pair = (r_old, y)  # stepped after this tick's send (loop_idle)
        self._prev2, self._prev = self._prev, features
        self._p_prev2, self._p_prev = self._p_prev, float(prediction_N)
        if self._win is w and t_s - w.t0 >= w.length_s:
            self._close_window(t_s)

    def _watch(self, t_s: float, err: float) -> None:
        """Change detector on the flying readout's error (see the module docstring)."""
        e2 = err * err
        if not math.isfinite(e2):
            return
        self._n_err += 1
        n_warm = int(round(5.0 / self.dt))
        if self._n_err <= n_warm:
            # the first 5 s set the level: a plain mean, the first second
            # (the reservoir's washout) left out
            if self._n_err == 1:
                self._e_fast, self._e_slow, self._n_lvl = e2, 0.0, 0
            self._e_fast += (self.dt / 1.0) * (e2 - self._e_fast)
            if self._n_err > n_warm // 5:
                self._n_lvl += 1
                self._e_slow += (e2 - self._e_slow) / self._n_lvl
            return
        self._e_fast += (self.dt / 1.0) * (e2 - self._e_fast)
        adapting = t_s < self._adapt_until
        if not adapting:
            # one outlier must not raise the level it is compared with
            lim = 4.0 * self.change_ratio**2 * self._e_slow
            self._e_slow += (self.dt / 30.0) * (min(e2, lim) - self._e_slow)
        if adapting or self._e_fast <= self.change_ratio**2 * self._e_slow:
            self._t_above = math.nan
        elif math.isnan(self._t_above):
            self._t_above = t_s
        elif t_s - self._t_above >= self.change_hold_s:  # above for long enough: not one gust
            self._t_above = math.nan
            self._on_change(t_s)

    def _on_change(self, t_s: float) -> None:
        log.info("[t=%.2f] change detected: the readout's error rose %.1fx over its 30 s level; "
                 "refitting on the new flow within %.1f s", t_s,
                 math.sqrt(self._e_fast / max(self._e_slow, 1e-300)), self.adapt_period_s)
        self.changes.append(t_s)
        self._adapt_until = t_s + self.period_s
        w = self._win
        self._accumulate(w, final=True)
        # the rows the detector just saw stay (they are the new flow); the rest
        # of the window joins the history as it is (no solve)
        keep = min(w.n - w.n_acc, int(round(1.0 / self.dt)))
        carry = (w.X[w.n - keep: w.n].copy(), w.y[w.n - keep: w.n].copy())
        n_done = w.n - keep
        self._submit(("absorb", t_s, w, w.X[w.n_acc:n_done].copy(), w.y[w.n_acc:n_done].copy()))
        self._win = self._new_window(t_s, self.adapt_period_s, self.change_forget, "change", carry=carry)

    def _close_window(self, t_s: float) -> None:
        w = self._win
        self._accumulate(w, final=True)  # all but the held-out tail
        if t_s < self._adapt_until - 1e-9:
            nxt = (min(self.adapt_period_s, self._adapt_until - t_s), "adapt")
        elif self.pred.readout is None:
            # a cold start: nothing flies yet, so try again every adapt_period_s
            # (the rows add up across windows) until a first readout is accepted
            nxt = (self.adapt_period_s, "cold")
        else:
            nxt = (self.period_s, "period")
            if w.trigger != "period":  # adaptation over: the detector re-learns the level on the new flow
                self._n_err = 0
        length = max(nxt[0], self.adapt_period_s)
        if nxt[1] == "adapt":  # the detector stays quiet until the adaptation's last window closes
            self._adapt_until = max(self._adapt_until, t_s + length)
        self._win = self._new_window(t_s, length, math.exp(-length / self.forget_s), nxt[1])
        if w.n == 0:
            return
        job = ("refit" if self.solve else "absorb", t_s, w, w.X[w.n_acc:w.n].copy(), w.y[w.n_acc:w.n].copy())
        if self.synchronous:
            self._run(job)
        elif self._pending and w.trigger == "period":
            # the worker is still busy: a routine window is not solved, its
            # rows join the history (a change window is always solved)
            log.info("[t=%.2f] refit still running; this window's rows join the history unsolved", t_s)
            self._submit(("absorb",) + job[1:])
        else:
            self._submit(job)

    def _submit(self, job) -> None:
        if self.synchronous:
            self._run(job)
            return
        with self._lock:
            self._pending += 1
        self._q.put(job)

    def loop_idle(self) -> None:
        """The control loop has sent this tick's setpoint: until the next
        telemetry a background refit may run (call it at the end of every
        tick; without it a refit runs whenever it can)."""
        self._loop_driven = True
        if self._track_pair is not None:  # off the tick's path to its setpoint, before the worker's turn
            self._step_tracker()
        self._idle_since = time.monotonic()
        # the lock and the notification only when the worker waits for this
        # (it counts itself in before it reads _idle_since: it cannot miss this write)
        if self._idle_waiting:
            with self._idle_cv:
                self._idle_cv.notify_all()

    # ----- the worker's side -----
    def _between_ticks(self) -> None:
        """In the worker: return when the loop is between ticks with time to
        spare (:data:`IDLE_SLICE_S`), or when it has not ticked for
        :data:`LOOP_WAIT_MAX_S`; at once in a synchronous manager or one no
        loop reports to."""
        if self.synchronous or not self._loop_driven or threading.current_thread() is not self._thread:
            return
        t0 = time.monotonic()
        deadline = t0 + LOOP_WAIT_MAX_S
        with self._idle_cv:
            self._idle_waiting += 1
            try:
                while True:
                    now = time.monotonic()
                    since = self._idle_since
                    if (since == since and now - since < IDLE_SLICE_S) or now >= deadline:
                        break
                    self._idle_cv.wait(deadline - now)
            finally:
                self._idle_waiting -= 1
        self._waited_s += time.monotonic() - t0

    def _worker(self) -> None:
        self.thread_nice = lower_this_threads_priority()
        while True:
            job = self._q.get()
            if job is None:
                return
            try:
                self._run(job)
            finally:
                with self._lock:
                    self._pending -= 1

    def _run(self, job) -> None:
        kind, t_s, w, Xh, yh = job
        if kind == "absorb":
            for stats, tau_s in self._memories():
                self._between_ticks()
                stats.decay(math.exp(-(t_s - w.t0) / tau_s))
                stats.merge(w.acc)
                if len(yh):
                    stats.partial_fit(Xh, yh)
            return
        self._refit(t_s, w, Xh, yh)

    def _memories(self):
        """(statistics, forgetting time constant) of the history and, if on, the recent rows."""
        yield self._acc, self.forget_s
        if self._recent is not None:
            yield self._recent, self.recent_s

    def _refit(self, t_s: float, w: _Window, Xh: np.ndarray, yh: np.ndarray) -> None:
        self._wall_start = time.monotonic()
        self._window_t0 = w.t0
        self._skill_floor = math.nan
        self._candidate = ""
        n_train, n_hold = w.n_acc, len(yh)
        old = self.pred.readout
        acc = self._acc
        if n_train < self.min_samples or n_hold < 2:
            # too little: the rows still count, but nothing is solved
            self._run(("absorb", t_s, w, Xh, yh))
            self._record(t_s, RefitOutcome.TOO_FEW, n_train, n_hold, math.nan, math.nan, 0.0, 0.0, w.trigger)
            return
        self._between_ticks()
        self._waited_s = 0.0
        t0 = time.perf_counter()
        try:
            acc.decay(w.forget)
            acc.merge(w.acc)
            self._between_ticks()
            acc.solve()
            cand = acc
            if self._recent is not None:
                rec = self._recent
                self._between_ticks()
                rec.decay(math.exp(-(t_s - w.t0) / self.recent_s))
                rec.merge(w.acc)
                if old is not None:  # (a cold start has no flying readout to stay near)
                    self._between_ticks()
                    cand = rec.solved_toward(old, self.prior_alpha)
        except Exception as exc:  # a singular window must not end the flight
            log.warning("refit failed: %s", exc)
            self._record(t_s, RefitOutcome.FAILED, n_train, n_hold, math.nan, math.nan, 0.0, 0.0, w.trigger)
            return
        solve_ms = (time.perf_counter() - t0 - self._waited_s) * 1e3  # the work, not the waits for gaps
        self._between_ticks()
        e_new = yh - acc.predict(Xh).reshape(-1)
        rmse_new = float(np.sqrt(np.mean(e_new**2)))
        self._candidate = "history"
        if cand is not acc:  # the better of the two on the held-out rows
            self._between_ticks()
            e_rec = yh - cand.predict(Xh).reshape(-1)
            rmse_rec = float(np.sqrt(np.mean(e_rec**2)))
            if rmse_rec < rmse_new:
                e_new, rmse_new, self._candidate = e_rec, rmse_rec, "recent"
            else:
                cand = acc
        rmse_old = float(np.sqrt(np.mean((old.predict(Xh).reshape(-1) - yh) ** 2))) if old is not None else math.inf
        # no skill: predicting the training rows' mean does as well (the
        # slice's own mean would be an oracle, unfair on a short slice).
        # Scored without the offset tracker: replayed on the scene-change
        # flight, scoring the spread of the error instead (what the tracker
        # cannot remove) accepted more refits and did slightly worse (0.506
        # vs 0.496 N after the change)
        skill_floor = self._skill_floor = float(np.sqrt(np.mean((yh - w.y[:n_train].mean()) ** 2)))
        self._between_ticks()
        if rmse_new <= rmse_old and (old is not None or rmse_new < skill_floor):
            self.pred.set_readout(cand)  # copies the weights: the statistics keep accumulating
            self.version += 1
            outcome = RefitOutcome.ACCEPTED
            self.offset.restart(float(np.mean(e_new)))  # the new readout's own bias, from the next tick
            if self.track_s > 0 and not self.tracking and self._tracker_next is None:
                # the first readout (a cold start), or the tracker stopped: track this one
                self._between_ticks()
                self._offer_tracker(cand, acc)
        elif rmse_new <= rmse_old:
            outcome = RefitOutcome.NO_SKILL
        else:
            outcome = RefitOutcome.REJECTED
        refit_ms = (time.perf_counter() - t0) * 1e3  # to flying, waits included
        guard = None
        if outcome is RefitOutcome.ACCEPTED and self.pred.guard_N > 0:
            self._between_ticks()
            # the guard from the same statistics, after the swap (off the path
            # to the new readout flying; until then the previous guard holds)
            guard = acc.solved_at(self.pred.guard_alpha)
            self.pred.set_guard(guard)
        if outcome is RefitOutcome.ACCEPTED and self.state_dir is not None:
            self._between_ticks()
            try:
                self.state_dir.mkdir(parents=True, exist_ok=True)
                self.pred.readout.save(self.state_dir / "readout.npz")
                if guard is not None:
                    self.pred.guard.save(self.state_dir / "guard.npz")
            except OSError as exc:
                log.warning("could not persist the readout: %s", exc)
        for stats, _ in self._memories():
            self._between_ticks()
            stats.partial_fit(Xh, yh)  # the held-out rows count from the next refit on
        self._record(t_s, outcome, n_train, n_hold, rmse_new, rmse_old, solve_ms, refit_ms, w.trigger)

    def _record(self, t_s, outcome, n_train, n_hold, new, old, ms, refit_ms, trigger) -> None:
        ev = RefitEvent(t_s, outcome, n_train, n_hold, new, old, ms, self.version,
                        getattr(self, "_wall_start", math.nan), time.monotonic(), refit_ms, trigger,
                        getattr(self, "_window_t0", math.nan), getattr(self, "_skill_floor", math.nan),
                        getattr(self, "_candidate", ""))
        self.events.append(ev)
        log.info("[t=%.2f] %s refit of the window from t=%.2f: %s (train %d, holdout %d, RMSE new %.3f N (%s) vs "
                 "flying %.3f N vs the mean %.3f N, solve %.2f ms, to flying %.2f ms, readout version %d)", t_s,
                 trigger, ev.window_start_s, outcome.value, n_train, n_hold, new, ev.candidate or "-", old,
                 ev.rmse_mean_N, ms, refit_ms, self.version)
        if self.events_path is not None:
            try:
                with open(self.events_path, "a") as f:
                    f.write(json.dumps(ev.as_dict()) + "\n")
            except OSError as exc:
                log.warning("could not append to the refit log %s: %s", self.events_path, exc)

    def close(self, timeout_s: float = 2.0) -> None:
        deadline = time.monotonic() + timeout_s
        while self._pending and time.monotonic() < deadline:
            time.sleep(0.005)
        self._q.put(None)
        self._thread.join(timeout_s)
