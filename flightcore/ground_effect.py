"""Classical ground-effect models: thrust ratios T_IGE / T_OGE as pure functions.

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
flowsim's analytic residual model and the ground-effect baseline predictor
both use these.
"""
from __future__ import annotations

import numpy as np

from .vehicle import P600_ROTOR_RADIUS_M, P600_ROTOR_SPACING_ADJACENT_M, P600_ROTOR_SPACING_OPPOSITE_M

__all__ = ["cheeseman_bennett_ratio", "sanchez_cuevas_ratio", "P600_GEOMETRY"]

#: Amovlab P600 rotor geometry (m): radius, adjacent and opposite rotor spacing.
P600_GEOMETRY = {"R": P600_ROTOR_RADIUS_M, "d": P600_ROTOR_SPACING_ADJACENT_M, "b": P600_ROTOR_SPACING_OPPOSITE_M}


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
