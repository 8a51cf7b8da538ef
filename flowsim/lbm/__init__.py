"""Lattice-Boltzmann flow for flowsim (issue 4).

- :mod:`.kernels`  generated D2Q9/D3Q19 stream-collide kernels (lbmpy/pystencils):
  BGK + Smagorinsky LES + Guo forcing, float32, zero-centred, pull scheme
- :mod:`.solver`   :class:`LBMSolver`: kernel + halfway bounce-back walls (moving
  lids, voxelised solids), pressure outlets, periodic faces, momentum exchange
- :mod:`.units`    lattice <-> SI for air
- :mod:`.geometry` voxelising scenes, obstacles and actuator disks
- :mod:`.rotor`    blade-element actuator disks at fixed rotor speed
- :mod:`.hover`    a hovering P600 (four disks + airframe) on the lattice
- :mod:`.cases2d`, :mod:`.cases3d`, :mod:`.validate`  ``flowsim validate CASE``
- :mod:`.references` Cheeseman-Bennett, Sanchez-Cuevas, momentum theory

Everything runs on the CPU; lbmpy and pystencils are required
(``pip install 'lbmpy==2.0' 'pystencils==2.0'``).
"""
from .solver import LBMSolver
from .units import LatticeUnits

__all__ = ["LBMSolver", "LatticeUnits"]
