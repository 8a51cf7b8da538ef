"""flowsim: the simulator, a PX4 SITL of its own.

A PX4 autopilot emulated over MAVLink (:mod:`.px4`, :mod:`.autopilot`),
flying a model of the Amovlab P600 (:mod:`.vehicle`) through ground, ceiling
and duct flows (:mod:`.aero`; lattice-Boltzmann in :mod:`.lbm`) at a 100 Hz
control loop. It imports only ``flightcore``: neither the learners nor the
companion.
"""

__version__ = "0.1.0"
