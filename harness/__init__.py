"""harness: where the simulator and the companion meet, on the SITL host.

Starting flowsim for a companion (:mod:`.sitl`), lockstep flights
(:mod:`.lockstep`), the demo and its command line (:mod:`.demo`,
:mod:`.cli`, the ``prc-sitl`` program), flight metrics against flowsim's
ground truth (:mod:`.metrics`), plots (:mod:`.plots`) and the oracle
predictor that reads flowsim's truth channel (:mod:`.oracle`).

Nothing in ``companion``, ``reservoir``, ``flowsim`` or ``flightcore``
imports it; it is not needed on the board.
"""
