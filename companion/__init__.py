"""companion: what runs on the companion board, beside the autopilot.

It speaks standard MAVLink to PX4 (:mod:`.link`, the only place frames are
converted), estimates the state and the residual target (:mod:`.estimator`),
predicts the residual with a learner from ``reservoir`` (:mod:`.predictors`),
flies the trajectory with the feedforward (:mod:`.flight`,
:mod:`.feedforward`), refits the readout in flight (:mod:`.refit`), retrains
from logs (:mod:`.retrain`) and runs as a systemd service (:mod:`.daemon`,
:mod:`.config`). It never imports the simulator: on the board there is none.
"""
import os as _os

# One BLAS/OpenMP thread (set before numpy loads; the systemd unit sets the
# same): the 100 Hz loop must not compete with a thread pool for the board's
# few cores, and a threaded BLAS sums in a varying order, which made refits,
# and so lockstep flights, differ in the last bits from run to run.
for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    _os.environ.setdefault(_v, "1")

__version__ = "0.1.0"
