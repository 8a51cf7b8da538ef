"""The deep-PRC feedforward companion for PX4 (MAVLink)."""
import os as _os

# One BLAS/OpenMP thread (set before numpy loads; the systemd unit sets the
# same): the 100 Hz loop must not compete with a thread pool for the board's
# few cores, and a threaded BLAS sums in a varying order, which made refits,
# and so lockstep flights, differ in the last bits from run to run.
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_v, "1")

__version__ = "0.1.0"
