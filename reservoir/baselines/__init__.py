"""Baselines the deep PRC is measured against (paper, Sec. "Baselines").

- :mod:`.ground_effect` — the classical Sanchez-Cuevas / Cheeseman-Bennett
  models (pure functions, imported by flowsim too) and their predictor.
- :mod:`.torch_nets` — MLP and TCN (optional extra ``torch``).
- :mod:`.reservoirpy_esn` — reservoirpy's ESN (optional extra ``reservoirpy``).
- The project's own echo-state network is :mod:`reservoir.esn`.
"""
from .ground_effect import (
    P600_GEOMETRY,
    GroundEffectPredictor,
    cheeseman_bennett_ratio,
    sanchez_cuevas_ratio,
)

__all__ = ["P600_GEOMETRY", "GroundEffectPredictor", "cheeseman_bennett_ratio", "sanchez_cuevas_ratio"]
