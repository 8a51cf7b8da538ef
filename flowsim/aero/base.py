"""The residual-force interface shared by every aerodynamic model.

A residual model tells flowsim the force the flow adds on top of the nominal
free-air model (rotor thrust along body z, no drag): ground effect, ceiling
suction, wall interaction, wake recirculation. The analytic models, the
LBM-derived reduced model and the live LBM coupling all implement
:class:`ResidualModel`, so a scene can switch between them.

Frames: world ENU, z up; forces in N. The model is stepped once per control
tick (100 Hz) and its force is held over the tick (zero-order hold).
"""
from __future__ import annotations

import abc
from dataclasses import dataclass

import numpy as np

from flightcore.scenes import Scene


@dataclass(frozen=True)
class AeroInput:
    """What a residual model may read at the start of a control tick."""

    t_s: float  # vehicle time
    pos_enu_m: np.ndarray  # (3,) centre of mass
    vel_enu_m_s: np.ndarray  # (3,)
    R_body_to_enu: np.ndarray  # (3, 3) attitude, body FLU -> world ENU
    rotor_pos_enu_m: np.ndarray  # (4, 3) rotor hub centres in the world
    rotor_thrust_N: np.ndarray  # (4,) free-air thrust at the current rotor speeds


class ResidualModel(abc.ABC):
    """Residual force (and its name) from the flow around the vehicle."""

    name: str = "residual"

    @abc.abstractmethod
    def reset(self, seed: int | None = None) -> None:
        """Forget all history (wake state, noise state); reseed."""

    @abc.abstractmethod
    def step(self, inp: AeroInput, scene: Scene, dt_s: float) -> np.ndarray:
        """Residual force in world ENU (N), shape (3,), held for ``dt_s``."""


class NoResidual(ResidualModel):
    """Free air: no residual at all (for tests and as a null model)."""

    name = "none"

    def reset(self, seed: int | None = None) -> None:
        pass

    def step(self, inp: AeroInput, scene: Scene, dt_s: float) -> np.ndarray:
        return np.zeros(3)
