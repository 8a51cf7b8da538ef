"""From the configuration to the objects that fly, by the schema: every key
that feeds a runtime object reaches it, and each default is written once."""
from __future__ import annotations

import dataclasses
import inspect
import math
from pathlib import Path
from unittest import mock

import pytest

from companion import config as C
from companion import daemon
from companion.flight import FlightConfig
from companion.link import VehicleLink
from companion.refit import RefitManager, max_abs_target_N
from reservoir import PRCPredictor

FED = [(s, n, k) for s, keys in C.SCHEMA.items() for n, k in keys.items() if k.feeds]
KEY_HEX = "00112233445566778899aabbccddeeff" * 2


def _other_value(section: str, name: str, key: C.Key):
    """A valid value of ``key`` other than its default."""
    if key.type is bool:
        return not key.default
    if key.choices:
        return next(c for c in key.choices if c != key.default)
    if name == "endpoint":
        return "udpin:127.0.0.1:14599"
    if name == "signing_key_hex":
        return KEY_HEX
    d = key.default
    for v in (d * 1.5, d * 0.5, d + 1, d + 0.5, 1.0, 2.0, 3.0):
        v = key.type(v) if key.type is int else float(v)
        if v != d and key.validate(v)[1] is None:
            return v
    raise AssertionError(f"no other valid value for [{section}] {name}")


class _Captured(Exception):
    pass


def _run_daemon(cfg):
    """What run_daemon builds from ``cfg``: the link's keywords, the predictor,
    the refit's keywords and the FlightConfig (no flight flown)."""
    got = {}

    def link(**kw):
        got["link"] = kw
        return mock.MagicMock()

    def refit(pred, **kw):
        got["refit"] = kw
        return mock.MagicMock()

    def flight(link, traj, pred, fcfg, **kw):
        got["flight"], got["predictor"] = fcfg, pred
        raise _Captured

    def trajectory(*a, **kw):  # (a day of trajectory takes seconds to build; not under test here)
        got["trajectory"] = a
        return mock.MagicMock()

    with mock.patch.object(daemon, "VehicleLink", link), mock.patch.object(daemon, "RefitManager", refit), \
            mock.patch.object(daemon, "Flight", flight), mock.patch.object(daemon, "make_trajectory", trajectory), \
            mock.patch.object(daemon.signal, "signal"):
        with pytest.raises(_Captured):
            daemon.run_daemon(cfg)
    return got


@pytest.fixture
def dirs(tmp_path):
    return {"logging.log_dir": str(tmp_path / "log"), "logging.state_dir": str(tmp_path / "state")}


@pytest.mark.parametrize("section, name, key", FED, ids=[f"{s}.{n}" for s, n, _ in FED])
def test_every_key_that_feeds_a_runtime_object_reaches_it(section, name, key, dirs):
    value = _other_value(section, name, key)
    overrides = {**dirs, f"{section}.{name}": value}
    if (section, name) == ("link", "require_signing"):
        overrides["link.signing_key_hex"] = KEY_HEX
    cfg = C.load_config(_empty(dirs), overrides, env={})
    got = _run_daemon(cfg)
    want = key.to_runtime(value)
    assert want != key.to_runtime(key.default)
    field = key.runtime_name
    if key.target == "flight":
        assert getattr(got["flight"], field) == want
    elif key.target == "refit":
        assert got["refit"][field] == want
    elif key.target == "link":
        assert got["link"][field] == want
    else:
        assert key.target == "predictor"
        assert getattr(got["predictor"], field) == want


def _empty(dirs):
    p = Path(dirs["logging.log_dir"]).parent / "empty.toml"
    p.write_text("")
    return p


def test_the_default_configuration_builds_what_a_flight_has_by_default_but_the_daemons_policy(dirs):
    got = _run_daemon(C.load_config(_empty(dirs), dirs, env={}))
    fcfg, defaults = got["flight"], FlightConfig()
    # where the daemon's policy differs from a flight's: it waits for the pilot and for
    # the vehicle, keeps no rows in memory, rotates its logs and keeps a disk floor
    policy = {"auto_arm": False, "connect_timeout_s": math.inf, "keep_rows": False,
              "dataset_rotate_mb": 100, "min_free_mb": 200}
    for f in dataclasses.fields(FlightConfig):
        assert getattr(fcfg, f.name) == policy.get(f.name, getattr(defaults, f.name)), f.name
    sig = inspect.signature(RefitManager.__init__).parameters
    for name, value in got["refit"].items():
        if name == "max_abs_target_N":
            assert value == max_abs_target_N(fcfg.mass_kg)
        elif name not in ("state_dir", "events_path"):
            assert value == sig[name].default, name
    link_sig = inspect.signature(VehicleLink.__init__).parameters
    for name, value in got["link"].items():
        # the daemon accepts unsigned input unless asked to refuse it (VehicleLink refuses)
        want = True if name == "allow_unsigned" else link_sig[name].default
        assert value == want or name == "tlog_path", name
    assert got["predictor"].guard_N == inspect.signature(PRCPredictor.__init__).parameters["guard_N"].default


def test_keys_that_feed_nothing_are_the_daemons_own():
    unfed = {f"{s}.{n}" for s, keys in C.SCHEMA.items() for n, k in keys.items() if not k.feeds}
    assert unfed == {"predictor.name", "predictor.model_path", "refit.enabled", "trajectory.name",
                     "trajectory.band_min_m", "trajectory.band_max_m", "trajectory.duration_s",
                     "logging.state_dir", "logging.log_dir", "logging.tlog", "shutdown.on_sigterm"}
    with pytest.raises(ValueError, match="not a companion.flight.FlightConfig field"):
        C.Key(float, C.FROM_RUNTIME, "x", feeds="flight.no_such_field")
    with pytest.raises(ValueError, match="needs a default of its own"):
        C.Key(float, C.FROM_RUNTIME, "x")


def test_the_refit_keywords_build_a_real_refit_manager(dirs, tmp_path):
    over = {f"refit.{n}": _other_value("refit", n, k) for n, k in C.SCHEMA["refit"].items() if k.feeds}
    cfg = C.load_config(_empty(dirs), {**dirs, **over, "vehicle.mass_kg": 2.0}, env={})
    kw = C.refit_kwargs(cfg, state_dir=tmp_path)
    pred = PRCPredictor(seed=0, n_nodes=10)
    mgr = RefitManager(pred, **kw)
    try:
        assert mgr.period_s == cfg.refit.period_s and mgr.forget_s == cfg.refit.window_s
        assert mgr.holdout_fraction == cfg.refit.holdout_fraction
        assert mgr.alpha == (cfg.refit.alpha or "gcv")
        assert mgr.change_ratio == cfg.refit.change_ratio and mgr.change_forget == cfg.refit.change_forget
        assert mgr.adapt_period_s == min(cfg.refit.adapt_period_s, cfg.refit.period_s)
        assert mgr.offset.tau_s == cfg.refit.offset_tau_s
        assert mgr.recent_s == cfg.refit.recent_s and mgr.prior_alpha == cfg.refit.prior_alpha
        assert mgr.max_abs_target_N == max_abs_target_N(2.0)
    finally:
        mgr.close()
    # the one rule across two keys: an adaptation period longer than the routine one is cut to it
    long = C.load_config(_empty(dirs), {**dirs, "refit.period_s": 5.0, "refit.adapt_period_s": 8.0}, env={})
    assert C.refit_kwargs(long)["adapt_period_s"] == 5.0
