"""The companion daemon's configuration: TOML files, drop-ins, overrides.

Where it comes from, each layer overriding keys of the one before
(mavlink-router's ``main.conf`` + ``config.d/`` pattern):

1. the schema's defaults (``SCHEMA`` below: the one place a key is defined);
2. the base file, ``/etc/prc-companion/companion.toml``, or the file named by
   the ``path`` argument (the CLI's ``--config``), or else by the environment
   variable ``PRC_COMPANION_CONFIG``; a missing *default* base file is fine
   (defaults apply), a missing file that was asked for is an error;
3. the drop-ins ``<base>.d/*.toml`` beside whichever base file is used, in
   lexical order (``10-link.toml`` before ``20-refit.toml``);
4. ``overrides``: a dict of dotted keys to values that the CLI passes
   (``{"link.endpoint": "udpin:127.0.0.1:14540"}``); a string given for a
   non-string key is parsed as a TOML value (``"57600"``, ``"true"``).

Usage::

    from companion.config import load_config, ConfigError
    cfg = load_config()                      # or load_config("/path/x.toml", {"link.baud": 57600})
    cfg.link.endpoint, cfg.refit.period_s    # frozen dataclasses, one per section
    cfg.link.signing_key                     # bytes | None, from signing_key_hex
    cfg.get("link.baud"); cfg.origin("link.baud")  # value / where it was set
    cfg.to_dict()                            # {"link": {...}, ...}

Every problem (TOML syntax, unknown section or key, wrong type, out of range,
bad choice, malformed endpoint) raises ``ConfigError`` whose message names
the file, the key and what is valid, e.g.
``/etc/prc-companion/companion.toml.d/10-link.toml: [link] baud = 'fast': expected an integer``.

``render_sample()`` writes the commented sample (``companion.sample.toml``,
shipped as package data) from the schema: every key commented out at its
default, with its unit, valid values and a one-line doc.

From a Config to the objects that fly, by the schema: a key that sets a
runtime object names what it feeds (``Key.feeds``: a
:class:`~companion.flight.FlightConfig` field, a
:class:`~companion.refit.RefitManager` or :class:`~companion.link.VehicleLink`
keyword, an attribute of a predictor that learns online) and, unless the
daemon's policy differs, takes its default from there, so that each default
is written once. :func:`flight_config`, :func:`refit_kwargs`,
:func:`link_kwargs` and :func:`configure_predictor` build them::

    link = VehicleLink(**link_kwargs(cfg, tlog_path=...))
    fcfg = flight_config(cfg, connect_timeout_s=math.inf, keep_rows=False)
    refit = RefitManager(pred, **refit_kwargs(cfg, state_dir=...))
"""
from __future__ import annotations

import dataclasses
import inspect
import math
import os
import re
import ipaddress
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

if sys.version_info >= (3, 11):
    import tomllib
else:  # Python 3.10 (JetPack 6): the same parser, from PyPI
    import tomli as tomllib

from flightcore.vehicle import P600_MASS_KG
from reservoir.predictor import OnlineLearner
from reservoir.prc_predictor import PRCPredictor

from .flight import FlightConfig
from .link import VehicleLink
from .estimator import METHODS
from .predictors import PREDICTOR_NAMES
from .refit import RefitManager, max_abs_target_N

__all__ = [
    "ConfigError", "Config", "Key", "Conversion", "SCHEMA", "DEFAULT_PATH", "ENV_VAR", "RUNTIME_TARGETS",
    "load_config", "default_config", "render_sample", "config_files", "parse_override",
    "runtime_values", "flight_config", "refit_kwargs", "link_kwargs", "configure_predictor",
]

DEFAULT_PATH = Path("/etc/prc-companion/companion.toml")
ENV_VAR = "PRC_COMPANION_CONFIG"
OVERRIDE_SOURCE = "command line"
DEFAULT_SOURCE = "default"


class ConfigError(ValueError):
    """A configuration file or override is invalid; the message says where and why."""


# --------------------------------------------------------------------------- what a key feeds

def _keyword_defaults(fn) -> dict[str, Any]:
    return {n: p.default for n, p in inspect.signature(fn).parameters.items() if p.default is not p.empty}


#: target -> (what it is, {runtime name: its default}): what ``Key.feeds`` may name
RUNTIME_TARGETS: dict[str, tuple[str, dict[str, Any]]] = {
    "flight": ("a companion.flight.FlightConfig field",
               {f.name: f.default for f in dataclasses.fields(FlightConfig)}),
    "refit": ("a companion.refit.RefitManager keyword", _keyword_defaults(RefitManager.__init__)),
    "link": ("a companion.link.VehicleLink keyword", _keyword_defaults(VehicleLink.__init__)),
    "predictor": ("an attribute of a predictor that learns online (reservoir.predictor.OnlineLearner)",
                  _keyword_defaults(PRCPredictor.__init__)),
}


@dataclass(frozen=True)
class Conversion:
    """A key whose value means something else at runtime: ``to_runtime``
    maps the configured value onto the runtime's, ``from_runtime`` the
    runtime's default back onto the key's (its inverse)."""

    to_runtime: Callable[[Any], Any]
    from_runtime: Callable[[Any], Any]


#: 0 in the file, None at runtime ("none given": read it from PX4, fly the first autopilot heard)
ZERO_IS_NONE = Conversion(lambda v: v or None, lambda d: 0 if d is None else d)
#: 0 in the file, "gcv" at runtime (the penalty chosen by generalised cross-validation)
ZERO_IS_GCV = Conversion(lambda v: v or "gcv", lambda d: 0 if d == "gcv" else d)
#: the key as 64 hex digits, the runtime's as 32 bytes ("" / None: signing off)
HEX_IS_BYTES = Conversion(lambda v: bytes.fromhex(v) if v else None, lambda d: d.hex() if d else "")
#: the key says the opposite of the runtime's flag
NEGATED = Conversion(lambda v: not v, lambda d: not d)

#: a Key's default taken from what it feeds (the one place it is written)
FROM_RUNTIME: Any = type("FromRuntime", (), {"__repr__": lambda self: "FROM_RUNTIME"})()


# --------------------------------------------------------------------------- schema

@dataclass(frozen=True)
class Key:
    """One configuration key: its type, default, valid values, unit and doc,
    and what it feeds at runtime.

    ``feeds``: ``"TARGET.NAME"`` (a target of :data:`RUNTIME_TARGETS`), the
    runtime field or keyword the key's value (through ``convert``) sets;
    "" for a key the daemon reads itself. A key that feeds something and
    whose default is :data:`FROM_RUNTIME` takes the runtime's default; one
    with a default of its own is the daemon's policy where it differs from a
    flight's (a daemon waits for the pilot, rotates its logs)."""

    type: type  # int, float, bool or str
    default: Any
    doc: str
    unit: str = ""
    min: float | None = None  # inclusive unless min_open
    max: float | None = None  # inclusive unless max_open
    min_open: bool = False
    max_open: bool = False
    choices: tuple[str, ...] = ()
    check: Callable[[Any], str | None] | None = None  # returns a complaint or None
    valid: str = ""  # how to describe valid values when check is set
    feeds: str = ""  # "flight.mass_kg", "refit.forget_s", ...: see the class docstring
    convert: Conversion | None = None  # the value at runtime is convert.to_runtime(value)

    def __post_init__(self):
        if self.feeds:
            target, _, name = self.feeds.partition(".")
            if target not in RUNTIME_TARGETS or name not in RUNTIME_TARGETS[target][1]:
                raise ValueError(f"Key feeds {self.feeds!r}: not {RUNTIME_TARGETS.get(target, ('a known target',))[0]}")
        if self.default is FROM_RUNTIME:
            if not self.feeds:
                raise ValueError("a Key that feeds nothing needs a default of its own")
            d = self.runtime_default
            if self.convert is not None:
                d = self.convert.from_runtime(d)
            if self.type in (int, float) and not isinstance(d, bool):
                d = self.type(d)
            object.__setattr__(self, "default", d)

    @property
    def target(self) -> str:
        """"flight", "refit", "link", "predictor", or "" (fed to nothing)."""
        return self.feeds.partition(".")[0]

    @property
    def runtime_name(self) -> str:
        return self.feeds.partition(".")[2]

    @property
    def runtime_default(self) -> Any:
        """The default of what the key feeds (what a flight without this configuration uses)."""
        return RUNTIME_TARGETS[self.target][1][self.runtime_name]

    def to_runtime(self, value: Any) -> Any:
        """The configured ``value`` as what it feeds takes it."""
        return self.convert.to_runtime(value) if self.convert is not None else value

    def describe_valid(self) -> str:
        if self.valid:
            return self.valid
        if self.choices:
            return "one of " + ", ".join(f'"{c}"' for c in self.choices)
        if self.type is bool:
            return "true or false"
        lo = hi = ""
        if self.min is not None:
            lo = f"{'>' if self.min_open else '>='} {_fmt_num(self.min)}"
        if self.max is not None:
            hi = f"{'<' if self.max_open else '<='} {_fmt_num(self.max)}"
        if lo and hi:
            if not self.min_open and not self.max_open:
                return f"{_fmt_num(self.min)}..{_fmt_num(self.max)}"
            return f"{lo} and {hi}"
        return lo or hi or ("any string" if self.type is str else f"any {_TYPE_WORD[self.type]}")

    def validate(self, value: Any) -> tuple[Any, str | None]:
        """(normalised value, complaint or None)."""
        t = self.type
        if t is bool:
            if not isinstance(value, bool):
                return value, "expected true or false"
        elif t is int:
            if isinstance(value, bool) or not isinstance(value, int):
                return value, "expected an integer"
        elif t is float:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                return value, "expected a number"
            value = float(value)
            if not math.isfinite(value):
                return value, f"expected a finite number, {self.describe_valid()}"
        elif t is str:
            if not isinstance(value, str):
                return value, "expected a string"
        if self.choices and value not in self.choices:
            return value, f"expected {self.describe_valid()}"
        if t in (int, float):
            bad = (
                (self.min is not None and (value <= self.min if self.min_open else value < self.min))
                or (self.max is not None and (value >= self.max if self.max_open else value > self.max))
            )
            if bad:
                return value, f"out of range, expected {self.describe_valid()}"
        if self.check is not None:
            complaint = self.check(value)
            if complaint:
                return value, complaint
        return value, None


_TYPE_WORD = {int: "integer", float: "number", bool: "boolean", str: "string"}


def _fmt_num(x: float) -> str:
    return str(int(x)) if float(x).is_integer() else repr(float(x))


# ----- checks for the keys a range cannot describe

_ENDPOINT_VALID = ("udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT "
                   "(PORT 1..65535) or a serial device path such as /dev/ttyTHS1")
_NET_SCHEMES = ("udpin", "udpout", "tcp", "tcpin")
_HOST_RE = re.compile(r"^[A-Za-z0-9]([A-Za-z0-9.\-]*[A-Za-z0-9])?$")


def check_endpoint(value: str) -> str | None:
    """None if ``value`` is a pymavlink endpoint the companion accepts, else why not."""
    if value.startswith("/dev/"):
        if len(value) > 5 and not re.search(r"\s", value):
            return None
        return f"malformed serial device path, expected {_ENDPOINT_VALID}"
    parts = value.split(":")
    scheme = parts[0]
    if scheme not in _NET_SCHEMES:
        hint = " (udp: is ambiguous here; use udpin: to listen or udpout: to send)" if scheme == "udp" else ""
        return f"unknown endpoint form{hint}, expected {_ENDPOINT_VALID}"
    if len(parts) != 3:
        return f"expected {scheme}:HOST:PORT, i.e. {_ENDPOINT_VALID}"
    host, port = parts[1], parts[2]
    if not _HOST_RE.match(host):
        return f"malformed host {host!r}, expected {_ENDPOINT_VALID}"
    if re.fullmatch(r"[0-9.]+", host):  # looks like an IPv4 address: must be one
        try:
            ipaddress.IPv4Address(host)
        except ValueError:
            return f"host {host!r} is not an IPv4 address (four numbers 0..255), expected {_ENDPOINT_VALID}"
    if not port.isdigit() or not 1 <= int(port) <= 65535:
        return f"port {port!r} out of range, expected {_ENDPOINT_VALID}"
    return None


def check_signing_key(value: str) -> str | None:
    if value == "" or re.fullmatch(r"[0-9A-Fa-f]{64}", value):
        return None
    return f"expected an empty string (signing off) or 64 hex digits (32 bytes), got {len(value)} characters"


def check_change_ratio(value: float) -> str | None:
    if 0 < value <= 1:
        return "must be 0 (off) or greater than 1"
    return None


def check_trace_bound(value: float) -> str | None:
    if 0 < value <= 1:
        return "must be 0 (unbounded) or greater than 1"
    return None


def check_nonempty(value: str) -> str | None:
    return None if value.strip() else "expected a non-empty path"


#: one tick of the control loop (FlightConfig.control_rate_hz): no period or time constant is shorter
CONTROL_TICK_S = 1.0 / RUNTIME_TARGETS["flight"][1]["control_rate_hz"]


def check_off_or_tick(value: float) -> str | None:
    """0 (off) or at least one control tick."""
    if 0 < value < CONTROL_TICK_S:
        return f"must be 0 (off) or at least one control tick ({CONTROL_TICK_S:g} s)"
    return None


def off_or_tick_key(doc: str, max_s: float, feeds: str, off: str = "off", unit: str = "s (vehicle time)") -> Key:
    """A time (s) that is 0 (``off``) or between one control tick and ``max_s``."""
    return Key(float, FROM_RUNTIME, doc, unit=unit, min=0, max=max_s, check=check_off_or_tick,
               valid=f"0 ({off}) or {CONTROL_TICK_S:g}..{max_s:g}", feeds=feeds)


# The schema: section -> key -> Key. The sample, the dataclasses and the
# validation are all generated from this one table.
SCHEMA: dict[str, dict[str, Key]] = {
    "link": {
        "endpoint": Key(str, FROM_RUNTIME, "MAVLink endpoint of the autopilot, in pymavlink syntax (loopback by default: the autopilot on this board; udpin:0.0.0.0:14540 listens on every interface, for an autopilot on another host).",
                        check=check_endpoint, valid=_ENDPOINT_VALID, feeds="link.endpoint"),
        "baud": Key(int, FROM_RUNTIME, "Serial baud rate (used only when endpoint is a serial device).",
                    unit="bit/s", min=50, max=20_000_000, feeds="link.baud"),
        "source_system": Key(int, FROM_RUNTIME, "MAVLink system id the companion sends as (same as the vehicle's).",
                             min=1, max=255, feeds="link.source_system"),
        "source_component": Key(int, FROM_RUNTIME, "MAVLink component id the companion sends as (191 = MAV_COMP_ID_ONBOARD_COMPUTER).",
                                min=1, max=255, feeds="link.source_component"),
        "target_system": Key(int, FROM_RUNTIME, "System id of the autopilot to fly; 0 = the first autopilot heard.",
                             min=0, max=255, feeds="link.target_system", convert=ZERO_IS_NONE),
        "stale_s": Key(float, FROM_RUNTIME, "Telemetry older than this is stale: the feedforward ramps from its clamp to zero over as long again.",
                       unit="s", min=CONTROL_TICK_S, max=5.0, feeds="flight.stale_s"),
        "signing_key_hex": Key(str, FROM_RUNTIME, "MAVLink 2 signing key as 64 hex digits (32 bytes); empty = signing off.",
                               check=check_signing_key,
                               valid='"" (off) or 64 hex digits', feeds="link.signing_key", convert=HEX_IS_BYTES),
        # the daemon's own default: unsigned input accepted (VehicleLink's: refused)
        "require_signing": Key(bool, False, "Refuse unsigned messages from the autopilot (needs signing_key_hex).",
                               feeds="link.allow_unsigned", convert=NEGATED),
    },
    "vehicle": {
        "mass_kg": Key(float, FROM_RUNTIME, f"Vehicle take-off mass ({P600_MASS_KG:g} kg: the Amovlab P600).",
                       unit="kg", min=0, min_open=True, max=1000.0, feeds="flight.mass_kg"),
        "hover_thrust": Key(float, FROM_RUNTIME, "Normalised hover thrust; 0 = read MPC_THR_HOVER from PX4.",
                            unit="fraction of full thrust", min=0, max=1, max_open=True,
                            valid="0 (read from PX4) or > 0 and < 1", feeds="flight.hover_thrust_norm",
                            convert=ZERO_IS_NONE),
        "motor_tau_s": off_or_tick_key("Motor time constant for the residual target: > 0 subtracts the thrust the motors deliver (first-order lag behind the command) instead of the command, which removes -tau dT/dt from the target; 0 = the paper's target, the commanded thrust (the default: the lag of a vehicle's motors is not known before it flies; `companion identify-lag LOG` finds it from a flight's thrust and accelerometer, best a random-trajectory flight without feedforward, as `prc-sitl demo` does).", 1.0, "flight.motor_tau_s", unit="s"),
    },
    "predictor": {
        "name": Key(str, "prc", "Residual predictor that feeds the feedforward.",
                    choices=PREDICTOR_NAMES),
        "model_path": Key(str, "", "Fitted model file (.npz) to start from; empty = start unfitted, refit in flight.",
                          valid='a file path, or "" (none)'),
        "guard_N": Key(float, FROM_RUNTIME, "PRC guard readout: where the flying readout's prediction departs from the heavily penalised guard's by more than this, the guard's is used (inputs outside the flow it was fitted on); 0 = off.",
                       unit="N", min=0, feeds="predictor.guard_N"),
        "residual_method": Key(str, FROM_RUNTIME, "Residual target: velocity = m((vz_t - vz_t-1)/Ts + g) - f_u, accel = m a_z - f_u.",
                               choices=METHODS, feeds="flight.residual_method"),
    },
    "feedforward": {
        "enabled": Key(bool, FROM_RUNTIME, "Send the predicted residual as acceleration feedforward (false: predict and log only).",
                       feeds="flight.feedforward"),
        "max_fraction_of_weight": Key(float, FROM_RUNTIME, "Clamp of the feedforward force as a fraction of the vehicle's weight.",
                                      unit="fraction of m g", min=0, max=1, feeds="flight.ff_max_fraction"),
        "rate_limit_m_s3": Key(float, FROM_RUNTIME, "Rate limit (jerk) of the feedforward acceleration.",
                               unit="m/s^3", min=0, min_open=True, feeds="flight.ff_rate_limit_m_s3"),
        "gain_tau_s": off_or_tick_key("Time constant of the skill gate's gain: the prediction flown is scaled by the least-squares gain of the last targets on their predictions, clipped to [0, 1], so a readout that has been over-predicting sends less; 0 = off (gain 1).", 600.0, "flight.ff_gain_tau_s"),
        "gate_warm_up_s": Key(float, FROM_RUNTIME, "Seconds of predictions the skill gate scores on this flight before it first lets the feedforward through (a readout earns it on the flight it is in).",
                              unit="s (vehicle time)", min=0, max=600.0, feeds="flight.ff_gate_warm_up_s"),
        "gate_fade_out_s": off_or_tick_key("When the skill gate shuts, the feedforward fades out with this time constant instead of stepping to zero (PX4's integrator, settled against it, follows it down); 0 = at the rate limit.", 60.0, "flight.ff_gate_fade_out_s", off="at once"),
        "gate_lowpass_tau_s": off_or_tick_key("The skill gate scores the prediction's error and the target's deviation after a first-order low-pass with this time constant: what moves the vehicle is the slow part, and broadband the readout's own jitter and the accelerometer's noise decide a near tie (a hover); 0 = unfiltered.", 10.0, "flight.ff_gate_lowpass_tau_s", off="unfiltered"),
        "highpass_tau_s": off_or_tick_key("Time constant of the prediction's slow mean, which is not flown: the feedforward carries what changes and leaves a steady force to PX4's integrators (the first minute flies the mean, before PX4 has absorbed it); 0 = fly the whole prediction.", 3600.0, "flight.ff_highpass_tau_s"),
    },
    "refit": {
        "enabled": Key(bool, True, "Refit the predictor's readout in flight in a background thread."),
        "period_s": Key(float, FROM_RUNTIME, "Time between refits, on the vehicle's clock (a refit needs at least a second of data).",
                        unit="s (vehicle time)", min=1.0, max=86400.0, feeds="refit.period_s"),
        "window_s": Key(float, FROM_RUNTIME, "Memory of the refit: each refit keeps the earlier data, discounted by exp(-period/window) per refit (a window alone overfits).",
                        unit="s (vehicle time)", min=1.0, max=86400.0, feeds="refit.forget_s"),
        "holdout_fraction": Key(float, FROM_RUNTIME, "Trailing fraction of the window held out to validate a refit before it is swapped in.",
                                min=0, max=0.5, feeds="refit.holdout_fraction"),
        "alpha": Key(float, FROM_RUNTIME, "Ridge penalty of the refit readout (light: tracks best; the guard readout bounds its extrapolation); 0 = chosen by generalised cross-validation each refit (about 6x the fixed penalty's solve: 1.1 ms for 200 features on an x86 core, tools.bench_reservoir).",
                     min=0, valid="0 (GCV) or > 0", feeds="refit.alpha", convert=ZERO_IS_GCV),
        "change_ratio": Key(float, FROM_RUNTIME, "Change detection (off by default: it fired on held-out flights whose flow had not changed): when the readout's 1 s RMS error exceeds this many times its 30 s level for 0.5 s, refit on the new flow at once; 0 = off.",
                            min=0, check=check_change_ratio, valid="0 (off) or > 1", feeds="refit.change_ratio"),
        "change_forget": Key(float, FROM_RUNTIME, "Weight left to the history when a change is detected (the new flow's rows count fully).",
                             min=0, max=1, min_open=True, feeds="refit.change_forget"),
        "adapt_period_s": Key(float, FROM_RUNTIME, "Refit period for one refit period after a detected change (at most period_s).",
                              unit="s (vehicle time)", min=0.5, max=86400.0, feeds="refit.adapt_period_s"),
        "offset_tau_s": off_or_tick_key("Time constant of the offset tracker: the prediction's recent mean error, added to the next prediction, so that a changed flow's offset is gone within seconds, not at the next refit; 0 = off.", 86400.0, "refit.offset_tau_s"),
        "recent_s": off_or_tick_key("Memory of the second candidate each refit weighs: the recent rows alone (forgotten over this time constant), fitted near the flying readout's weights; the candidate with the lower held-out error is the one judged, so that after a change of flow the new flow's readout wins within one window; 0 = off (the history alone).", 86400.0, "refit.recent_s"),
        "prior_alpha": Key(float, FROM_RUNTIME, "How strongly the recent candidate is held to the flying readout's weights (the penalty on their difference, in the reservoir's feature units).",
                           min=0, min_open=True, feeds="refit.prior_alpha"),
        "track_s": off_or_tick_key("Memory of the per-tick tracker: from the first accepted readout on, recursive least squares moves the weights with every pair that becomes known (forgetting over this time constant), and those weights fly, held to the guard readout; the 10 s refits still run (the guard, and a restart if the tracker stops); 0 = off (the refit's readout flies).", 3600.0, "refit.track_s"),
        "track_trace_max": Key(float, FROM_RUNTIME, "The tracker's windup bound: forgetting pauses while the trace of its inverse moment matrix would exceed this many times its start value (a long hover excites few directions); 0 = unbounded.",
                               min=0, check=check_trace_bound, valid="0 (unbounded) or > 1", feeds="refit.track_trace_max"),
    },
    "flight": {
        # the daemon's own default: it waits for the pilot (a flight's: it arms)
        "auto_arm": Key(bool, False, "Let the companion switch PX4 to OFFBOARD and arm it; false: stream setpoints that hold the vehicle where it is and wait for the pilot to arm and select OFFBOARD.",
                        feeds="flight.auto_arm"),
    },
    "trajectory": {
        "name": Key(str, "multisine", "Altitude trajectory: the paper's multisine or its random walk.",
                    choices=("multisine", "random")),
        "band_min_m": Key(float, 0.15, "Lowest altitude of the trajectory, above home (default: flowsim's confined scene).",
                          unit="m", min=0, max=1000.0),
        "band_max_m": Key(float, 2.0, "Highest altitude of the trajectory, above home; must exceed band_min_m.",
                          unit="m", min=0, min_open=True, max=1000.0),
        "duration_s": Key(float, 0.0, "Trajectory length; 0 = fly until stopped.", unit="s", min=0,
                          check=check_off_or_tick, valid="0 (until stopped) or >= 0.01"),
        "lead_s": off_or_tick_key("The setpoint carries the trajectory's reference this far ahead of the telemetry it answers (the autopilot flies it from its next cycle; the altitude error is logged against the reference at the telemetry's time); 0 = the reference at that time.", 1.0, "flight.reference_lead_s", unit="s"),
    },
    "logging": {
        "state_dir": Key(str, "/var/lib/prc-companion", "Where fitted models and state persist (systemd StateDirectory).",
                         check=check_nonempty, valid="a directory path"),
        "log_dir": Key(str, "/var/log/prc-companion", "Where flight datasets and tlogs go (systemd LogsDirectory).",
                       check=check_nonempty, valid="a directory path"),
        # the daemon's own defaults: it rotates its logs and keeps a floor (a flight: neither)
        "rotate_mb": Key(int, 100, "Start a new log file when the current one reaches this size.",
                         unit="MB", min=1, feeds="flight.dataset_rotate_mb"),
        "min_free_mb": Key(int, 200, "Stop writing logs when the log file system has less free space than this.",
                           unit="MB", min=0, feeds="flight.min_free_mb"),
        "tlog": Key(bool, True, "Also record the raw MAVLink stream as a .tlog."),
    },
    "shutdown": {
        "on_sigterm": Key(str, "land", "What SIGTERM (systemctl stop) does: land, hold position, or hand control back to PX4.",
                          choices=("land", "hold", "handback")),
    },
}


# --------------------------------------------------------------------------- the Config object

def _signing_key(self) -> bytes | None:
    return bytes.fromhex(self.signing_key_hex) if self.signing_key_hex else None


_SECTION_EXTRAS: dict[str, dict[str, Any]] = {
    "link": {"signing_key": property(_signing_key, doc="signing_key_hex as 32 bytes, or None when signing is off")},
}


def _section_class(name: str, keys: Mapping[str, Key]):
    cls_name = "".join(p.capitalize() for p in name.split("_")) + "Section"
    fields = [(k, key.type, dataclasses.field(default=key.default)) for k, key in keys.items()]
    ns = dict(_SECTION_EXTRAS.get(name, {}))
    ns["__doc__"] = f"The [{name}] section (generated from companion.config.SCHEMA)."
    return dataclasses.make_dataclass(cls_name, fields, frozen=True, namespace=ns)


SECTION_CLASSES = {name: _section_class(name, keys) for name, keys in SCHEMA.items()}


@dataclass(frozen=True)
class Config:
    """The whole configuration: one frozen dataclass per section (equality: the values only).

    ``cfg.link.endpoint``; ``cfg.get("link.endpoint")``; ``cfg.origin(...)``
    says which file (or "default", "command line") set a key; ``cfg.files``
    lists the files read, in order.
    """

    link: Any
    vehicle: Any
    predictor: Any
    feedforward: Any
    refit: Any
    flight: Any
    trajectory: Any
    logging: Any
    shutdown: Any
    files: tuple[Path, ...] = dataclasses.field(default=(), compare=False)
    origins: Mapping[str, str] = dataclasses.field(default_factory=dict, compare=False, repr=False)

    def get(self, dotted: str) -> Any:
        section, key = _split_dotted(dotted, OVERRIDE_SOURCE)
        return getattr(getattr(self, section), key)

    def origin(self, dotted: str) -> str:
        _split_dotted(dotted, OVERRIDE_SOURCE)
        return self.origins.get(dotted, DEFAULT_SOURCE)

    def to_dict(self) -> dict[str, dict[str, Any]]:
        return {s: dataclasses.asdict(getattr(self, s)) for s in SCHEMA}


assert tuple(f.name for f in dataclasses.fields(Config))[: len(SCHEMA)] == tuple(SCHEMA), "Config fields follow SCHEMA"


# --------------------------------------------------------------------------- loading

def config_files(path: str | os.PathLike | None = None, env: Mapping[str, str] = os.environ) -> tuple[Path, bool, list[Path]]:
    """(base file, whether it was asked for explicitly, drop-ins in lexical order)."""
    if path is not None:
        base, explicit = Path(path), True
    elif env.get(ENV_VAR):
        base, explicit = Path(env[ENV_VAR]), True
    else:
        base, explicit = DEFAULT_PATH, False
    dropin_dir = base.with_name(base.name + ".d")
    dropins = sorted(dropin_dir.glob("*.toml"), key=lambda p: p.name) if dropin_dir.is_dir() else []
    return base, explicit, dropins


def _split_dotted(dotted: str, source: str) -> tuple[str, str]:
    section, _, key = dotted.partition(".")
    if section not in SCHEMA:
        raise ConfigError(f"{source}: unknown section [{section}]; known sections: {', '.join(SCHEMA)}")
    if key not in SCHEMA[section]:
        raise ConfigError(f"{source}: [{section}] unknown key {key!r}; known keys: {', '.join(SCHEMA[section])}")
    return section, key


def _read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not a UTF-8 text file (byte {exc.start}: {exc.reason}); "
                          f"TOML is UTF-8") from None
    except (OSError, ValueError) as exc:  # a directory, a FIFO, an unreadable file
        raise ConfigError(f"{path}: cannot read: {getattr(exc, 'strerror', None) or exc}") from None
    except RecursionError:
        raise ConfigError(f"{path}: not valid TOML: nested too deeply") from None


def _apply(values: dict[str, Any], origins: dict[str, str], data: Mapping[str, Any], source: str) -> None:
    for section, table in data.items():
        if section not in SCHEMA:
            raise ConfigError(f"{source}: unknown section [{section}]; known sections: {', '.join(SCHEMA)}")
        if not isinstance(table, dict):
            raise ConfigError(f"{source}: {section} = {table!r}: expected a table [{section}]")
        for key, value in table.items():
            if key not in SCHEMA[section]:
                raise ConfigError(f"{source}: [{section}] unknown key {key!r}; known keys: {', '.join(SCHEMA[section])}")
            _set(values, origins, section, key, value, source)


def _set(values, origins, section: str, key: str, value: Any, source: str) -> None:
    spec = SCHEMA[section][key]
    norm, complaint = spec.validate(value)
    if complaint:
        raise ConfigError(f"{source}: [{section}] {key} = {value!r}: {complaint}")
    values[section][key] = norm
    origins[f"{section}.{key}"] = source


def parse_override(text: str) -> tuple[str, Any]:
    """``"link.baud=57600"`` -> ``("link.baud", 57600)``: for a CLI ``--set KEY=VALUE``.

    The value is parsed by the key's type (a TOML value for numbers and
    booleans, taken verbatim for strings); the key is checked against the schema.
    """
    dotted, eq, raw = text.partition("=")
    dotted = dotted.strip()
    if not eq:
        raise ConfigError(f"{OVERRIDE_SOURCE}: {text!r}: expected SECTION.KEY=VALUE, e.g. link.baud=57600")
    section, key = _split_dotted(dotted, OVERRIDE_SOURCE)
    return dotted, _coerce(SCHEMA[section][key], raw.strip())


def _coerce(spec: Key, value: Any) -> Any:
    if not isinstance(value, str) or spec.type is str:
        return value
    try:
        return tomllib.loads(f"v = {value}")["v"]
    except tomllib.TOMLDecodeError:
        return value  # left as a string: validation names the expected type


def load_config(
    path: str | os.PathLike | None = None,
    overrides: Mapping[str, Any] | None = None,
    env: Mapping[str, str] = os.environ,
) -> Config:
    """Defaults, then the base file, its drop-ins in lexical order, then ``overrides``.

    ``path`` (the CLI's ``--config``) wins over ``env[PRC_COMPANION_CONFIG]``,
    which wins over ``/etc/prc-companion/companion.toml``. Raises ConfigError.
    """
    base, explicit, dropins = config_files(path, env)
    values: dict[str, dict[str, Any]] = {s: {k: key.default for k, key in keys.items()} for s, keys in SCHEMA.items()}
    origins: dict[str, str] = {}
    files: list[Path] = []
    if base.is_file() or explicit:
        if not base.is_file():
            how = "--config" if path is not None else f"${ENV_VAR}"
            raise ConfigError(f"{base}: no such file (named by {how})")
        _apply(values, origins, _read_toml(base), str(base))
        files.append(base)
    for f in dropins:
        _apply(values, origins, _read_toml(f), str(f))
        files.append(f)
    for dotted, value in (overrides or {}).items():
        section, key = _split_dotted(dotted, OVERRIDE_SOURCE)
        _set(values, origins, section, key, _coerce(SCHEMA[section][key], value), OVERRIDE_SOURCE)
    _check_together(values, origins)
    sections = {s: SECTION_CLASSES[s](**values[s]) for s in SCHEMA}
    return Config(**sections, files=tuple(files), origins=dict(origins))


def _check_together(values, origins) -> None:
    """Rules that involve two keys; the message names where each was set."""
    def where(dotted):
        return origins.get(dotted, DEFAULT_SOURCE)

    t = values["trajectory"]
    if not t["band_min_m"] < t["band_max_m"]:
        raise ConfigError(
            f"{where('trajectory.band_max_m')}: [trajectory] band_max_m = {t['band_max_m']!r}: "
            f"must be greater than band_min_m = {t['band_min_m']!r} (set in {where('trajectory.band_min_m')})"
        )
    link = values["link"]
    if link["require_signing"] and not link["signing_key_hex"]:
        raise ConfigError(
            f"{where('link.require_signing')}: [link] require_signing = true: "
            f"needs signing_key_hex (64 hex digits), which is empty ({where('link.signing_key_hex')})"
        )


def default_config() -> Config:
    """The schema's defaults, no file read."""
    return Config(**{s: SECTION_CLASSES[s]() for s in SCHEMA})


# --------------------------------------------------------------------------- runtime objects

def fed_keys(target: str) -> list[tuple[str, str, Key]]:
    """(section, key name, Key) of every key that feeds ``target`` ("flight", "refit", ...)."""
    if target not in RUNTIME_TARGETS:
        raise ValueError(f"unknown runtime target {target!r}; known: {', '.join(RUNTIME_TARGETS)}")
    return [(s, n, k) for s, keys in SCHEMA.items() for n, k in keys.items() if k.target == target]


def runtime_values(cfg: Config, target: str) -> dict[str, Any]:
    """{runtime name: value} of every key of ``cfg`` that feeds ``target``, converted."""
    return {k.runtime_name: k.to_runtime(getattr(getattr(cfg, s), n)) for s, n, k in fed_keys(target)}


def flight_config(cfg: Config, **fixed: Any) -> FlightConfig:
    """The :class:`FlightConfig` the configuration says, ``fixed`` fields set
    beside it (what the daemon fixes: ``connect_timeout_s``, ``keep_rows``)."""
    return FlightConfig(**{**runtime_values(cfg, "flight"), **fixed})


def refit_kwargs(cfg: Config, **extra: Any) -> dict[str, Any]:
    """Keywords of :class:`RefitManager` (after the predictor) the
    configuration says, ``extra`` beside them (``state_dir``, ``events_path``).
    Two are derived: the adaptation period is at most the routine one, and the
    largest residual target taken in is the configured mass's
    (:func:`~companion.refit.max_abs_target_N`)."""
    kw = runtime_values(cfg, "refit")
    kw["adapt_period_s"] = min(kw["adapt_period_s"], kw["period_s"])
    kw["max_abs_target_N"] = max_abs_target_N(cfg.vehicle.mass_kg)
    kw.update(extra)
    return kw


def link_kwargs(cfg: Config, **extra: Any) -> dict[str, Any]:
    """Keywords of :class:`VehicleLink` the configuration says (``extra``
    beside them: ``tlog_path``)."""
    return {**runtime_values(cfg, "link"), **extra}


def configure_predictor(pred, cfg: Config) -> bool:
    """Set the configured attributes (``[predictor] guard_N``) on a predictor
    that learns online; False (and nothing changed) for any other."""
    if not isinstance(pred, OnlineLearner):
        return False
    for name, value in runtime_values(cfg, "predictor").items():
        setattr(pred, name, value)
    return True


# --------------------------------------------------------------------------- the sample

_SAMPLE_HEAD = """\
# prc-companion configuration: the commented sample.
#
# Generated from the schema in companion/config.py (render_sample()); do not
# edit by hand, regenerate with:
#   python -c "from companion.config import render_sample; print(render_sample(), end='')" > companion/companion.sample.toml
#
# The daemon reads /etc/prc-companion/companion.toml (or the file named by
# --config, or by the environment variable PRC_COMPANION_CONFIG), then every
# *.toml in companion.toml.d/ beside it, in lexical order, each overriding
# keys of the one before, then the command line's overrides.
# Every key below stands commented out at its default: uncomment and change
# what you need. Unknown sections or keys and invalid values are errors.
"""


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, int):
        return str(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    raise TypeError(f"no TOML form for {value!r}")


def render_sample() -> str:
    """The commented sample configuration, generated from SCHEMA."""
    out = [_SAMPLE_HEAD]
    for section, keys in SCHEMA.items():
        out.append(f"\n[{section}]\n")
        for i, (name, key) in enumerate(keys.items()):
            if i:
                out.append("\n")
            out.append(f"# {key.doc}\n")
            unit = f", unit: {key.unit}" if key.unit else ""
            out.append(f"# type: {_TYPE_WORD[key.type]}{unit}; valid: {key.describe_valid()}\n")
            out.append(f"# {name} = {_toml_value(key.default)}\n")
    return "".join(out)
