"""The companion's predictor slot.

Any :class:`reservoir.Predictor` fits (the deep PRC, the ESN, the MLP, the
TCN, the ground-effect model), plus two of the companion's own:

- ``none``: predicts zero (no feedforward; the baseline flight);
- ``oracle``: **evaluation only.** Reads the residual flowsim really applies
  from flowsim's truth channel (DEBUG_VECT ``RES_ENU`` on a separate UDP
  port that is not a PX4 link) and predicts it. A real PX4 has no such
  channel; the oracle exists to prove the feedforward path, its sign and its
  timing, and is never a flight mode.
"""
from __future__ import annotations

import logging
import math
import socket

from pymavlink.dialects.v20 import common as mavlink

from reservoir.predictor import Predictor, PredictorCost, check_sample

log = logging.getLogger("companion.predictors")


class ZeroPredictor(Predictor):
    name = "none"

    def fit(self, U, y):
        return self

    def predict_one(self, u) -> float:
        return 0.0

    def reset(self) -> None:
        pass

    def cost(self) -> PredictorCost:
        return PredictorCost(0, 0, 0)


class OraclePredictor(Predictor):
    """EVALUATION ONLY: flowsim's true residual, read from its truth port."""

    name = "oracle"

    def __init__(self, port: int = 14650, bind: str = "127.0.0.1"):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.sock.bind((bind, port))
        self.sock.setblocking(False)
        self.mav = mavlink.MAVLink(None)
        self.mav.robust_parsing = True
        self.latest_N = math.nan
        self.latest_t_s = math.nan
        log.warning("oracle predictor: reading flowsim's true residual on UDP %s:%d (evaluation only)", bind, port)

    def _drain(self) -> None:
        while True:
            try:
                data = self.sock.recv(65535)
            except BlockingIOError:
                return
            except OSError:
                return
            try:
                msgs = self.mav.parse_buffer(data) or []
            except Exception:
                continue
            for m in msgs:
                if m.get_type() == "DEBUG_VECT" and m.name.rstrip("\x00") == "RES_ENU" and math.isfinite(m.z):
                    self.latest_N = float(m.z)
                    self.latest_t_s = m.time_usec * 1e-6

    def fit(self, U, y):
        return self

    def predict_one(self, u) -> float:
        check_sample(u)
        self._drain()
        return self.latest_N if math.isfinite(self.latest_N) else 0.0

    def reset(self) -> None:
        self.latest_N = math.nan

    def cost(self) -> PredictorCost:
        return PredictorCost(0, 0, 0)

    def close(self) -> None:
        self.sock.close()


def make_predictor(name: str, model_path: str | None = None, truth_port: int = 14650,
                   mass_kg: float = 3.3) -> Predictor:
    """A predictor for the slot by name; reservoir models load from ``model_path``,
    checked fit to fly (:func:`companion.modelcheck.load_model`: a ModelError,
    a ValueError, names the file and why)."""
    if model_path is not None and name not in ("none", "oracle"):
        from .modelcheck import load_model

        return load_model(name, model_path, mass_kg, truth_port)
    return _make(name, model_path, truth_port)


def _make(name: str, model_path: str | None = None, truth_port: int = 14650) -> Predictor:
    if name == "none":
        return ZeroPredictor()
    if name == "oracle":
        return OraclePredictor(truth_port)
    from reservoir import registry

    if model_path is not None:
        return registry.load_predictor(model_path) if hasattr(registry, "load_predictor") else _load(name, model_path)
    return registry.make_predictor(name)


def _load(name: str, path: str) -> Predictor:
    from reservoir import PRCPredictor

    if name not in ("prc", "prc-laser"):
        raise ValueError(f"loading a saved model is supported for prc only, not {name!r}")
    return PRCPredictor.load(path)


def cold_start_scaling(predictor, mass_kg: float, band_m: tuple[float, float], v_max_m_s: float = 3.4) -> bool:
    """Give a reservoir predictor that has never been fitted the input
    ranges a user knows before any flight: climb rate within +-``v_max_m_s``
    (the trajectories' limit), thrust from 0 to twice the weight
    (``mass_kg``), altitude across the trajectory's ``band_m`` above home with
    0.3 m either side. Returns False (and changes nothing) for a predictor
    without a reservoir or one whose scaling is already set (a model file,
    or a readout reloaded from the state directory)."""
    res = getattr(predictor, "reservoir", None)
    if res is None or res.scaling_fitted or getattr(predictor, "readout", None) is not None:
        return False
    from reservoir.dataset import G_M_S2

    lo, hi = band_m
    res.set_scaling([-v_max_m_s, 0.0, lo - 0.3], [v_max_m_s, 2.0 * mass_kg * G_M_S2, hi + 0.3])
    log.info("cold start: no readout; the reservoir's input ranges from the vehicle and the trajectory "
             "(climb rate +-%.1f m/s, thrust 0-%.0f N, altitude %.2f-%.2f m); the first refit fits it in flight",
             v_max_m_s, 2.0 * mass_kg * G_M_S2, lo - 0.3, hi + 0.3)
    return True
