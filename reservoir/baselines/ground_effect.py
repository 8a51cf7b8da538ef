"""Classical ground-effect models, as the paper's non-learning baseline.

Pure functions (flowsim imports them for its analytic residual model; keep
their names and signatures):

- :func:`cheeseman_bennett_ratio` — Cheeseman & Bennett 1955, single rotor,
  ``T_IGE / T_OGE = 1 / (1 - (R / 4z)^2)``.
- :func:`sanchez_cuevas_ratio` — Sanchez-Cuevas, Heredia & Ollero 2017
  (Int. J. Aerospace Eng., doi 10.1155/2017/1823056), multirotor::

      1 / [1 - (R/4z)^2 - R^2 z/(d^2+4z^2)^1.5 - (R^2/2) z/(2d^2+4z^2)^1.5
           - 2 R^2 K_b z/(b^2+4z^2)^1.5]

  with d the adjacent-rotor spacing, b the opposite-rotor spacing and K_b a
  body coefficient. P600: R = 0.19 m, d = 0.424 m, b = 0.6 m; at z/R = 1 it
  gives 1.228 (K_b = 2), 1.147 (K_b = 0.5), 1.123 (K_b = 0).

``z_m`` is the height of the rotor plane above the ground (m); it is clamped
to at least ``z_min_over_R * R`` (0.5 R by default) so the ratio stays finite.

:class:`GroundEffectPredictor` forms the paper's residual ``ΔF_z = (η_GE - 1)
F_des`` with F_des the thrust input (``u[1]``, thrust_up_N) and z the rotor
plane height, ``u[2]`` (z_up_m, world ENU, of the vehicle's reference point)
plus ``rotor_height_offset_m``.
"""
from __future__ import annotations

import numpy as np

from ..predictor import Predictor, PredictorCost, check_sample, check_series

__all__ = ["cheeseman_bennett_ratio", "sanchez_cuevas_ratio", "GroundEffectPredictor", "P600_GEOMETRY"]

#: Amovlab P600 rotor geometry (m): radius, adjacent and opposite rotor spacing.
P600_GEOMETRY = {"R": 0.19, "d": 0.424, "b": 0.6}


def _clamp_z(z_m, R, z_min_over_R):
    z = np.asarray(z_m, dtype=np.float64)
    return np.maximum(z, z_min_over_R * R)


def cheeseman_bennett_ratio(z_m, R: float = 0.19, z_min_over_R: float = 0.5):
    """Thrust ratio T_IGE / T_OGE of a single rotor at rotor-plane height z_m (m)."""
    z = _clamp_z(z_m, R, z_min_over_R)
    out = 1.0 / (1.0 - (R / (4.0 * z)) ** 2)
    return float(out) if out.ndim == 0 else out


def sanchez_cuevas_ratio(z_m, R: float = 0.19, d: float = 0.424, b: float = 0.6, K_b: float = 0.5,
                         z_min_over_R: float = 0.5):
    """Multirotor thrust ratio T_IGE / T_OGE (Sanchez-Cuevas et al. 2017) at height z_m (m)."""
    z = _clamp_z(z_m, R, z_min_over_R)
    R2 = R * R
    den = (
        1.0
        - (R / (4.0 * z)) ** 2
        - R2 * z / (d * d + 4.0 * z * z) ** 1.5
        - 0.5 * R2 * z / (2.0 * d * d + 4.0 * z * z) ** 1.5
        - 2.0 * R2 * K_b * z / (b * b + 4.0 * z * z) ** 1.5
    )
    out = 1.0 / den
    return float(out) if out.ndim == 0 else out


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
