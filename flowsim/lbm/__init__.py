"""Lattice-Boltzmann flow for flowsim (issue 4).

- :mod:`.kernels`  generated D2Q9/D3Q19 stream-collide kernels (lbmpy/pystencils):
  BGK + Smagorinsky LES + Guo forcing, float32, zero-centred, in-place AA
  streaming (or the two-array pull scheme), vectorised for AVX2 or AVX-512
- :mod:`.solver`   :class:`LBMSolver`: kernel + walls (halfway bounce-back with
  moving lids and voxelised solids; free-slip; a log-law wall function),
  pressure outlets, periodic faces, momentum exchange
- :mod:`.units`    lattice <-> SI for air
- :mod:`.geometry` voxelising scenes, obstacles and actuator disks
- :mod:`.rotor`    blade-element actuator disks at fixed rotor speed
- :mod:`.hover`    a hovering P600 (four disks + airframe) on the lattice
- :mod:`.cases2d`, :mod:`.cases3d`, :mod:`.validate`  ``flowsim validate CASE``
- :mod:`.references` Cheeseman-Bennett, Sanchez-Cuevas, momentum theory

Everything runs on the CPU; lbmpy and pystencils are required
(``pip install 'lbmpy==2.0' 'pystencils==2.0'``).

The generated kernels (OpenMP) and the numba boundary loops share one libgomp
thread team. On this shared two-core machine its default wait policy (spin
after every parallel region) stalled a step for a whole scheduler time slice
(~8 ms per region, a 64^2 cavity step took 7.8 ms instead of 0.02 ms) whenever
another process held a core, so ``OMP_WAIT_POLICY`` defaults to ``PASSIVE``
here, as in the tests; set it in the environment to override. It only takes
effect if no OpenMP runtime was loaded before this package.
"""
import os as _os

_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from .solver import LBMSolver  # noqa: E402
from .units import LatticeUnits  # noqa: E402


def set_threads(n: int) -> None:
    """Run the lattice on ``n`` threads: the generated OpenMP kernels and
    numba's loops. ``OMP_NUM_THREADS`` is read once, when the OpenMP runtime
    loads; importing this package loads none, but numba's first parallel
    call does, so call this before any lattice runs."""
    _os.environ["OMP_NUM_THREADS"] = str(int(n))
    import numba

    numba.set_num_threads(min(int(n), numba.config.NUMBA_NUM_THREADS))


__all__ = ["LBMSolver", "LatticeUnits", "set_threads"]
