"""The refit manager: windows of (features, target) pairs, a background
solve, a swap only when the held-out error is not worse."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from companion.refit import RefitManager, RefitOutcome
from reservoir import PRCPredictor, Ridge


def _series(n, seed, gain):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 0.01
    z = 1.0 + 0.4 * np.sin(2 * np.pi * 0.1 * t) + 0.3 * np.sin(2 * np.pi * 0.37 * t)
    vz = np.gradient(z, 0.01)
    f = 32.4 + rng.normal(0, 0.3, n)
    U = np.column_stack([vz, f, z])
    y = gain * np.exp(-z / 0.4) + 0.05 * rng.normal(size=n)  # a ground-effect-like residual
    return U, y


def _feed(mgr, pred, U, y, t0=0.0):
    pred.reset()
    for k in range(len(U)):
        r = pred.features_one(U[k])
        target = y[k - 1] if k >= 2 else np.nan  # residual_N[k-1] is known at tick k
        mgr.on_tick(t0 + k * 0.01, r, target)


def _wait(mgr, n_events, timeout_s=10):
    deadline = time.monotonic() + timeout_s
    while len(mgr.events) < n_events and time.monotonic() < deadline:
        time.sleep(0.01)
    assert len(mgr.events) >= n_events, "the refit did not happen"


def test_refit_replaces_a_wrong_readout_and_keeps_a_good_one(tmp_path):
    U, y = _series(3000, 0, gain=3.0)
    pred = PRCPredictor(seed=0)
    pred.fit(U, np.roll(y, -1))  # a good readout for this environment
    U2, y2 = _series(3000, 1, gain=-3.0)  # the environment changed: residual flips sign
    mgr = RefitManager(pred, period_s=10.0, state_dir=tmp_path, change_ratio=0)  # the 10 s refit alone
    _feed(mgr, pred, U2[:1005], y2[:1005])
    _wait(mgr, 1)
    ev = mgr.events[0]
    assert ev.outcome is RefitOutcome.ACCEPTED and ev.rmse_new_N < 0.5 * ev.rmse_old_N
    assert mgr.version == 2 and (tmp_path / "readout.npz").exists()
    # a deliberately worse candidate: the window's training part comes from
    # the old environment, its held-out part from the current one, which the
    # flying readout already fits: the candidate must be rejected
    good = pred.readout
    mgr2 = RefitManager(pred, period_s=10.0, change_ratio=0)
    Ua, ya = _series(805, 7, gain=3.0)
    Ub, yb = _series(200, 8, gain=-3.0)
    _feed(mgr2, pred, np.vstack([Ua, Ub]), np.concatenate([ya, yb]), t0=100.0)
    _wait(mgr2, 1)
    ev2 = mgr2.events[0]
    assert ev2.outcome is RefitOutcome.REJECTED, ev2
    assert ev2.rmse_new_N > ev2.rmse_old_N
    assert pred.readout is good and mgr2.version == 1  # unchanged
    mgr.close()
    mgr2.close()


def test_a_refit_solves_the_discounted_history_plus_the_window():
    # rows are accumulated tick by tick, the held-out tail kept apart: the
    # readout flying after a refit is exactly the ridge of (history x forget
    # + the window's training rows), at the fixed penalty
    from reservoir import Ridge

    U, y = _series(3000, 0, gain=3.0)
    pred = PRCPredictor(seed=0).fit(U, np.roll(y, -1))
    seed_F = pred.collect_features(U)
    seed_y = np.roll(y, -1)
    mgr = RefitManager(pred, period_s=10.0, synchronous=True, change_ratio=0, alpha=1e-2, forget_s=60.0)
    mgr.seed(seed_F, seed_y)
    U2, y2 = _series(1010, 3, gain=2.0)
    pred.reset()
    F2 = np.array([pred.features_one(u) for u in U2])
    for k in range(len(U2)):
        mgr.on_tick(k * 0.01, F2[k], y2[k - 1] if k >= 2 else np.nan)
    ev = mgr.events[0]
    assert ev.trigger == "period" and ev.t_s == pytest.approx(10.0)
    assert (ev.n_train, ev.n_holdout) == (799, 200)  # pairs (F[k-2], y[k-1]) for k = 2..1000
    Xw, yw = F2[0:799], y2[1:800]
    ref = Ridge(alpha=1e-2)
    ref.partial_fit(seed_F, seed_y).decay(np.exp(-10.0 / 60.0)).partial_fit(Xw, yw).solve()
    cand = mgr._acc  # the candidate this refit solved (swapped in or not)
    np.testing.assert_allclose(cand.coef_, ref.coef_, rtol=1e-7, atol=1e-9)
    assert cand.intercept_[0] == pytest.approx(ref.intercept_[0], rel=1e-7, abs=1e-9)
    mgr.close()


def test_a_change_of_flow_is_detected_and_refitted_within_seconds():
    U, y = _series(3000, 0, gain=3.0)
    pred = PRCPredictor(seed=0).fit(U, np.roll(y, -1))
    mgr = RefitManager(pred, period_s=10.0, synchronous=True, change_ratio=2.5, recent_s=0)  # (off by default)
    mgr.seed(pred.collect_features(U), np.roll(y, -1))
    Ua, ya = _series(2000, 5, gain=3.0)  # 20 s of the known flow: no alarm
    Ub, _ = _series(1500, 6, gain=-3.0)  # then the flow changes: its shape and its mean
    yb = 1.0 - 2.0 * (Ub[:, 2] - 1.0) + 0.05 * np.random.default_rng(6).normal(size=len(Ub))
    Uab, yab = np.vstack([Ua, Ub]), np.concatenate([ya, yb])
    pred.reset()
    old = pred.readout
    err = np.full((len(Uab), 2), np.nan)  # error of the readout flying, of the old one
    for k in range(len(Uab) - 1):
        r = pred.features_one(Uab[k])
        err[k] = yab[k + 1] - pred.predict_features(r), yab[k + 1] - old.predict_one(r)
        mgr.on_tick(k * 0.01, r, yab[k - 1] if k >= 2 else np.nan)
    assert len(mgr.changes) == 1, mgr.changes
    assert 20.0 < mgr.changes[0] < 22.0  # detected within 2 s
    first = next(e for e in mgr.events if e.t_s > 20.0)
    assert first.trigger == "change" and first.outcome is RefitOutcome.ACCEPTED
    assert first.t_s < mgr.changes[0] + 3.5  # refitted on the new flow within seconds, not at 30 s
    rms = np.sqrt(np.nanmean(err[2900:3400] ** 2, axis=0))
    assert rms[0] < 0.5 * rms[1], rms  # 9-14 s after the change the readout flying fits the new flow
    mgr.close()


def _fly_offset(pred, mgr, U, y):
    """Drive the manager as the Flight does; the error of what flew."""
    pred.reset()
    err = np.full(len(U), np.nan)
    for k in range(len(U) - 1):
        r = pred.features_one(U[k])
        base = pred.predict_features(r)
        mgr.on_tick(k * 0.01, r, y[k - 1] if k >= 2 else np.nan, base)
        err[k] = y[k + 1] - (base + mgr.offset_N)
    return err


@pytest.mark.parametrize("tau_s", [0.0, 1.0])
def test_the_offset_tracker_removes_a_new_flows_offset_within_seconds(tau_s):
    """The flow gains a constant +1.5 N (a ceiling comes near) and no refit is
    due: with the tracker the error is back to its noise 3 s later; with it off
    the offset stays."""
    U, y = _series(3000, 0, gain=3.0)
    pred = PRCPredictor(seed=0).fit(U, np.roll(y, -1))
    mgr = RefitManager(pred, period_s=100.0, synchronous=True, change_ratio=0, offset_tau_s=tau_s)
    Ua, ya = _series(2000, 5, gain=3.0)
    yb = ya.copy()
    yb[1000:] += 1.5
    err = _fly_offset(pred, mgr, Ua, yb)
    before = np.sqrt(np.nanmean(err[500:1000] ** 2))
    after = np.sqrt(np.nanmean(err[1300:1990] ** 2))
    assert before < 0.2, before
    if tau_s:
        assert after < 1.5 * before + 0.02, (before, after)
        assert mgr.offset_N == pytest.approx(1.5, abs=0.1)
    else:
        assert after > 1.4 and mgr.offset_N == 0.0
    assert not mgr.events  # nothing was refitted: the tracker alone did it
    mgr.close()


def test_an_accepted_refit_restarts_the_offset_from_its_own_bias():
    U, y = _series(3000, 0, gain=3.0)
    pred = PRCPredictor(seed=0).fit(U, np.roll(y, -1))
    mgr = RefitManager(pred, period_s=10.0, synchronous=True, change_ratio=0, offset_tau_s=1.0)
    Ua, ya = _series(1500, 5, gain=3.0)
    ya = ya + 0.8  # an offset the refit learns (unseeded: the window alone)
    _fly_offset(pred, mgr, Ua, ya)
    ev = [e for e in mgr.events if e.outcome is RefitOutcome.ACCEPTED]
    assert ev, mgr.events
    # the tracker carries only what the new readout still misses, not the 0.8 N it learnt
    pred.reset()
    F = pred.collect_features(Ua)
    resid = np.mean(ya[1101:1499] - pred.readout.predict(F[1100:1498]).reshape(-1))
    assert abs(mgr.offset_N - resid) < 0.1, (mgr.offset_N, resid)
    mgr.close()


def test_refit_needs_a_reservoir_predictor():
    from companion.predictors import ZeroPredictor

    with pytest.raises(TypeError, match="reservoir predictor"):
        RefitManager(ZeroPredictor())


def test_restart_reloads_the_last_accepted_readout_and_refuses_bad_files(tmp_path):
    from companion.daemon import reload_readout

    U, y = _series(3000, 0, gain=3.0)
    pred = PRCPredictor(seed=0).fit(U, np.roll(y, -1))
    U2, y2 = _series(1100, 1, gain=-3.0)
    mgr = RefitManager(pred, period_s=10.0, state_dir=tmp_path)
    _feed(mgr, pred, U2, y2)
    _wait(mgr, 1)
    mgr.close()
    accepted = pred.readout
    path = tmp_path / "readout.npz"
    assert (tmp_path / "guard.npz").exists()  # the guard solved from the same statistics
    # a restarted daemon: the model file's readout, then the state directory's
    fresh = PRCPredictor(seed=0).fit(U, np.roll(y, -1))
    assert reload_readout(fresh, path, "start")
    np.testing.assert_allclose(fresh.guard.coef_, pred.guard.coef_)
    assert pred.guard.alpha_ == pred.guard_alpha
    r = fresh.features_one(U2[0])
    assert fresh.predict_features(r) == pytest.approx(accepted.predict_one(r))
    # corrupt: refused, the readout flying stays
    flying = fresh.readout
    path.write_bytes(b"not an npz at all")
    assert not reload_readout(fresh, path, "SIGHUP") and fresh.readout is flying
    # another reservoir's readout (other seed, other masks): refused
    other = PRCPredictor(seed=1).fit(U, np.roll(y, -1))
    other.readout.save(path)
    assert not reload_readout(fresh, path, "SIGHUP") and fresh.readout is flying


def test_offset_tracker_restart_and_offline_replay_agree():
    from companion.refit import OffsetTracker, track_offset

    tr = OffsetTracker(tau_s=1.0, max_N=5.0)
    tr.restart(9.0)  # clamped to the bound, applied once at the next update
    assert tr.update(float("nan")) == 5.0 and tr.update(float("nan")) == 5.0
    assert OffsetTracker(tau_s=0.0).update(3.0) == 0.0  # off
    off = OffsetTracker(tau_s=0.0)
    off.restart(2.0)
    assert off.update(1.0) == 0.0  # off stays off, whatever a refit says
    y = np.full(1000, 2.0)  # the flow has +2 N that the predictor misses
    p = np.zeros(1000)
    q = track_offset(p, y, tau_s=1.0)
    assert q[1] == 0.0 and q[500] == pytest.approx(2.0 * (1 - 0.99**499), rel=1e-9)
    assert abs(q[-1] - 2.0) < 1e-3
    with pytest.raises(ValueError):
        OffsetTracker(tau_s=-1.0)


def test_the_readout_kernels_are_ready_before_the_first_refit():
    """numba compiles on first use; in flight that would be the tick of the
    first refit (seconds in a fresh install, past PX4's offboard timeout).
    The manager runs them at construction: in a fresh process, where nothing
    was compiled yet, a real refit adds no compilation."""
    import subprocess
    import sys

    script = """
import numpy as np
from reservoir import PRCPredictor, _kernels as K
from companion.refit import RefitManager, RefitOutcome
rng = np.random.default_rng(3)
t = np.arange(1800) * 0.01
z = 1.0 + 0.4 * np.sin(2 * np.pi * 0.1 * t)
U = np.column_stack([np.gradient(z, 0.01), 32.4 + rng.normal(0, 0.3, len(t)), z])
y = 3.0 * np.exp(-z / 0.4) + 0.05 * rng.normal(size=len(t))
pred = PRCPredictor(seed=0)
pred.fit(U[:1200], np.roll(y, -1)[:1200])
kernels = [K.syr_update, K.centred_upper]
before = [len(k.signatures) for k in kernels]
mgr = RefitManager(pred, period_s=5.0, synchronous=True, change_ratio=0)
ready = [len(k.signatures) for k in kernels]
pred.reset()
for k in range(1200, 1800):
    mgr.on_tick(k * 0.01, pred.features_one(U[k]), y[k - 1])
assert mgr.events and mgr.events[0].outcome is not RefitOutcome.TOO_FEW, mgr.events
after = [len(k.signatures) for k in kernels]
print(before, ready, after)
assert min(ready) >= 1 and after == ready, (before, ready, after)
"""
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]


def test_after_a_change_of_flow_the_recent_candidate_is_flown_within_one_window():
    """Features whose relation to the target changes at t = 60 s: the refit
    that closes next is accepted and flies a readout of the new relation;
    with the history alone (recent_s = 0) it still predicts the old one."""
    from reservoir import PRCPredictor

    rng = np.random.default_rng(11)
    n_feat, dt = 40, 0.01
    w_old, w_new = rng.normal(size=n_feat), rng.normal(size=n_feat)

    def fly(recent_s):
        pred = PRCPredictor(n_layers=1, n_nodes=n_feat)
        pred.reservoir.set_scaling([-1, -1, -1], [1, 1, 1])
        X0 = rng.normal(size=(3000, n_feat))
        pred.set_readout(Ridge(alpha=1e-6).fit(X0, X0 @ w_old))
        # (these features have unit variance, the reservoir's far less: a prior
        # penalty of the data's order, 800 rows a window here)
        m = RefitManager(pred, synchronous=True, offset_tau_s=0.0, change_ratio=0, recent_s=recent_s,
                         prior_alpha=50.0)
        m.seed(X0, X0 @ w_old)
        gen = np.random.default_rng(5)
        ys = []
        for k in range(int(75 / dt)):
            t = k * dt
            x = gen.normal(size=n_feat)
            ys.append(x @ (w_old if t < 60.0 else w_new) + 0.1 * gen.normal())
            # the target of tick k-2's features becomes known at tick k
            m.on_tick(t, x, ys[k - 2] if k >= 2 else math.nan)
        return m, pred

    m, pred = fly(5.0)
    after = [e for e in m.events if e.t_s > 60.0]
    assert after and after[0].outcome is RefitOutcome.ACCEPTED and after[0].t_s - 60.0 <= 12.0, after
    Xt = rng.normal(size=(500, n_feat))
    err_recent = np.sqrt(np.mean((pred.readout.predict(Xt).ravel() - Xt @ w_new) ** 2))
    m0, pred0 = fly(0.0)
    err_history = np.sqrt(np.mean((pred0.readout.predict(Xt).ravel() - Xt @ w_new) ** 2))
    assert err_recent < 0.5 * err_history, (err_recent, err_history)


def test_a_background_refit_works_only_between_ticks(monkeypatch):
    # the loop reports the end of each tick; a refit whose window closed
    # during a tick does nothing until the loop is idle again, then finishes
    # while the loop keeps ticking
    import companion.refit as refit_mod

    monkeypatch.setattr(refit_mod, "LOOP_WAIT_MAX_S", 5.0)
    U, y = _series(1100, 0, gain=3.0)
    pred = PRCPredictor(seed=0).fit(U, np.roll(y, -1))
    mgr = RefitManager(pred, period_s=10.0, change_ratio=0)
    mgr.loop_idle()
    _feed(mgr, pred, U[:1005], y[:1005])  # the last tick closes the window and is still running
    time.sleep(0.3)
    assert not mgr.events, "the refit ran while a tick was running"
    deadline = time.monotonic() + 20
    while not mgr.events and time.monotonic() < deadline:
        mgr.loop_idle()  # a 100 Hz loop's tick ends
        time.sleep(0.01)
    assert mgr.events and mgr.events[0].outcome is not RefitOutcome.FAILED
    mgr.close()


def test_a_loop_that_stops_ticking_does_not_hold_a_refit_back():
    U, y = _series(1100, 0, gain=3.0)
    pred = PRCPredictor(seed=0).fit(U, np.roll(y, -1))
    mgr = RefitManager(pred, period_s=10.0, change_ratio=0)
    mgr.loop_idle()
    _feed(mgr, pred, U[:1005], y[:1005])  # then no tick ends again (landed, the flight over)
    _wait(mgr, 1)
    mgr.close()


@pytest.mark.skipif(not __import__("sys").platform.startswith("linux"), reason="per-thread nice levels are Linux's")
def test_the_refit_thread_gives_way_to_the_loop():
    import os

    from companion.refit import REFIT_NICE_INCREMENT

    pred = PRCPredictor(seed=0)
    mgr = RefitManager(pred, period_s=10.0)
    deadline = time.monotonic() + 5
    while mgr.thread_nice is None and time.monotonic() < deadline:
        time.sleep(0.01)
    loop_nice = os.getpriority(os.PRIO_PROCESS, 0)  # this thread's (Linux: per thread)
    assert mgr.thread_nice == min(loop_nice + REFIT_NICE_INCREMENT, 19)
    assert loop_nice < mgr.thread_nice or loop_nice == 19  # lowered, and the loop's own left as it was
    mgr.close()


def _fly(mgr, pred, U, y, t0=0.0, idle=True):
    """As the flight loop: predict from the tick's features, hand the pair to
    the manager, and (``idle``) tell it the setpoint is out. The flown predictions."""
    pred.reset()
    out = np.empty(len(U))
    for k in range(len(U)):
        r = pred.features_one(U[k])
        out[k] = mgr.predict(r)
        mgr.on_tick(t0 + k * 0.01, r, y[k - 1] if k >= 2 else np.nan, out[k])
        if idle:
            mgr.loop_idle()
    return out


def test_the_per_tick_tracker_flies_from_the_seeded_readout_and_follows_a_changed_flow():
    U, y = _series(3000, 0, gain=3.0)
    U2, y2 = _series(600, 1, gain=1.5)  # the flow changed: half the residual
    flown = {}
    for track_s in (5.0, 0.0):
        pred = PRCPredictor(seed=0).fit(U, np.roll(y, -1))
        mgr = RefitManager(pred, period_s=10.0, synchronous=True, change_ratio=0, offset_tau_s=0, track_s=track_s)
        mgr.seed(pred.collect_features(U), np.roll(y, -1))
        flown[track_s] = _fly(mgr, pred, U2, y2)  # 6 s: no 10 s refit yet
        assert not mgr.events
        assert mgr.tracking == (track_s > 0)
        if track_s > 0:
            assert mgr.tracker_starts == 1 and mgr.tracker.updates > 550
        mgr.close()
    truth = np.roll(y2, -1)
    late = slice(400, 599)  # the last 2 s
    err = {k: float(np.sqrt(np.mean((v[late] - truth[late]) ** 2))) for k, v in flown.items()}
    # the readout flying alone still predicts the old flow; the tracker has
    # moved to the new one within seconds
    assert err[5.0] < 0.6 * err[0.0], err
    # off, what flies is the readout (through its guard) to the bit
    pred = PRCPredictor(seed=0).fit(U, np.roll(y, -1))
    pred.reset()
    np.testing.assert_array_equal(flown[0.0][:50], [pred.predict_features(pred.features_one(u)) for u in U2[:50]])


def test_the_tracker_steps_after_the_send_or_at_the_next_tick():
    # the pair that becomes known at tick k moves the weights once, after the
    # tick's setpoint is out (loop_idle) or, if the loop never says so, at
    # the next tick: the same weights either way
    U, y = _series(1500, 0, gain=3.0)
    runs = []
    for idle in (True, False):
        pred = PRCPredictor(seed=0).fit(U[:1000], np.roll(y, -1)[:1000])
        mgr = RefitManager(pred, period_s=10.0, synchronous=True, change_ratio=0, offset_tau_s=0)
        mgr.seed(pred.collect_features(U[:1000]), np.roll(y, -1)[:1000])
        runs.append(_fly(mgr, pred, U[1000:1300], y[1000:1300], idle=idle))
        assert mgr.tracker.updates == 300 - 2 - (0 if idle else 1)  # (the last pair waits for the next tick)
        mgr.close()
    np.testing.assert_array_equal(runs[0], runs[1])


def test_a_cold_start_tracks_from_its_first_accepted_readout():
    U, y = _series(2000, 3, gain=3.0)
    pred = PRCPredictor(seed=0)
    pred.reservoir.set_scaling(U.min(axis=0), U.max(axis=0))  # what a cold start knows beforehand
    mgr = RefitManager(pred, period_s=10.0, synchronous=True, change_ratio=0)
    flown = _fly(mgr, pred, U, y)
    acc = [e for e in mgr.events if e.outcome is RefitOutcome.ACCEPTED]
    assert acc, [e.outcome for e in mgr.events]
    first = int(round(acc[0].t_s / 0.01))
    assert np.all(np.isnan(flown[:first + 1]))  # nothing flies before the first readout
    assert mgr.tracker_starts == 1 and mgr.tracking and np.all(np.isfinite(flown[first + 2:]))
    mgr.close()


def test_a_readout_reloaded_from_outside_flies_instead_of_the_trackers_weights(tmp_path):
    # the daemon's SIGHUP: the operator's readout must be the one that flies,
    # until an accepted refit starts the tracker again from its own
    from companion.daemon import reload_readout

    U, y = _series(3000, 0, gain=3.0)
    pred = PRCPredictor(seed=0).fit(U, np.roll(y, -1))
    mgr = RefitManager(pred, period_s=10.0, synchronous=True, change_ratio=0, offset_tau_s=0)
    mgr.seed(pred.collect_features(U), np.roll(y, -1))
    U2, y2 = _series(300, 1, gain=1.5)
    _fly(mgr, pred, U2, y2)
    assert mgr.tracking
    other = pred.new_readout(1e-4).fit(pred.collect_features(U), np.roll(y, -1))  # this reservoir's
    path = tmp_path / "readout.npz"
    other.save(path)
    assert reload_readout(pred, path, "SIGHUP", refit=mgr)
    assert not mgr.tracking
    r = pred.features_one(U2[0])
    assert mgr.predict(r) == pred.predict_features(r)
    mgr.close()


def test_ten_minutes_of_ticks_keep_the_tracker_bounded_and_flying():
    # a daemon flies for hours: over 60 000 ticks (with a minute of hover in
    # the middle, where the features barely move) the tracker never stops,
    # its inverse moment matrix stays within the bound, and it still predicts
    U, y = _series(6000, 4, gain=3.0)
    pred = PRCPredictor(seed=0).fit(U, np.roll(y, -1))
    mgr = RefitManager(pred, period_s=10.0, synchronous=True, change_ratio=0, offset_tau_s=0)
    mgr.seed(pred.collect_features(U), np.roll(y, -1))
    hover = np.tile(U[:1], (6000, 1))
    Uf = np.vstack([U, U, U, U, hover, U, U, U, U, U])
    yf = np.concatenate([y, y, y, y, np.full(6000, y[0]), y, y, y, y, y])
    flown = _fly(mgr, pred, Uf, yf)
    assert mgr.tracking and mgr.tracker_failures == 0 and mgr.tracker_starts == 1
    assert mgr.tracker.trace <= mgr.tracker._trace_max * (1 + 1e-9)  # 10x its start
    late = slice(len(Uf) - 6000, len(Uf) - 1)
    err = flown[late] - np.roll(yf, -1)[late]
    assert np.sqrt(np.mean(err**2)) < 0.07  # the law, to its noise (0.05 N rms; the residual's spread 0.32 N)
    mgr.close()
