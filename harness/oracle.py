"""The oracle predictor: flowsim's true residual. EVALUATION ONLY.

It reads the residual flowsim really applies from flowsim's truth channel
(DEBUG_VECT ``RES_ENU`` on a separate UDP port that is not a PX4 link) and
predicts it. A real PX4 has no such channel; the oracle exists to prove the
feedforward path, its sign and its timing, and is never a flight mode.
"""
from __future__ import annotations

import logging
import math
import socket

from pymavlink.dialects.v20 import common as mavlink

from reservoir.predictor import Predictor, PredictorCost, check_sample

log = logging.getLogger("harness.oracle")


class OraclePredictor(Predictor):
    """EVALUATION ONLY: flowsim's true residual, read from its truth port."""

    name = "oracle"
    gate_feedforward = False  # the truth itself: no skill gate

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
