"""The paper's non-learning baseline: the classical ground-effect model as a predictor.

:class:`GroundEffectPredictor` forms the paper's residual ``ΔF_z = (η_GE - 1)
F_des`` with F_des the thrust input (``u[1]``, thrust_up_N) and z the rotor
plane height, ``u[2]`` (z_up_m, world ENU, of the vehicle's reference point)
plus ``rotor_height_offset_m``. The thrust ratios are in
:mod:`flightcore.ground_effect`.
"""
from __future__ import annotations

import numpy as np

from flightcore.ground_effect import P600_GEOMETRY, cheeseman_bennett_ratio, sanchez_cuevas_ratio

from ..predictor import Predictor, PredictorCost, check_sample, check_series

__all__ = ["cheeseman_bennett_ratio", "sanchez_cuevas_ratio", "GroundEffectPredictor", "P600_GEOMETRY"]


class GroundEffectPredictor(Predictor):
    """Residual ``(η_GE(z) - 1) * F_des``; nothing is trained (name "ground-effect").

    ``u = [vz_up_m_s, thrust_up_N, z_up_m]``; z of the rotor plane =
    ``z_up_m + rotor_height_offset_m``. ``model`` is "sanchez-cuevas"
    (default, K_b = 0.5 as used for a P600) or "cheeseman-bennett".
    Only meaningful near the ground (the paper leaves it out at altitude).
    """

    name = "ground-effect"

    def __init__(self, R: float = 0.19, d: float = 0.424, b: float = 0.6, K_b: float = 0.5,
                 rotor_height_offset_m: float = 0.06, z_min_over_R: float = 0.5,
                 model: str = "sanchez-cuevas") -> None:
        if model not in ("sanchez-cuevas", "cheeseman-bennett"):
            raise ValueError(f"model must be 'sanchez-cuevas' or 'cheeseman-bennett', got {model!r}")
        self.R, self.d, self.b, self.K_b = R, d, b, K_b
        self.rotor_height_offset_m = rotor_height_offset_m
        self.z_min_over_R = z_min_over_R
        self.model = model

    def ratio(self, z_up_m):
        z = np.asarray(z_up_m, dtype=np.float64) + self.rotor_height_offset_m
        if self.model == "cheeseman-bennett":
            return cheeseman_bennett_ratio(z, self.R, self.z_min_over_R)
        return sanchez_cuevas_ratio(z, self.R, self.d, self.b, self.K_b, self.z_min_over_R)

    def fit(self, U, y) -> "GroundEffectPredictor":
        check_series(U)
        return self

    def predict_one(self, u) -> float:
        u = check_sample(u)
        return float((self.ratio(u[2]) - 1.0) * u[1])

    def predict_series(self, U) -> np.ndarray:
        U = check_series(U)
        return (np.asarray(self.ratio(U[:, 2])) - 1.0) * U[:, 1]

    def reset(self) -> None:
        pass

    def cost(self) -> PredictorCost:
        return PredictorCost(macs_per_step=20, n_trainable=0, history_len=1)
