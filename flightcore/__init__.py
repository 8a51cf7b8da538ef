"""flightcore: what every part of the project agrees on, and nothing else.

Physical constants (:mod:`.constants`), frames and their conversions
(:mod:`.frames`, :mod:`.rotations`), the vehicle's published geometry and
mass with their sources (:mod:`.vehicle`), the classical ground-effect
formulas (:mod:`.ground_effect`), the scenes' geometry as data
(:mod:`.scenes`), the one dataset format (:mod:`.dataset`) and the residual
target (:mod:`.residual`), MAVLink 2 signature checks (:mod:`.mavsign`) and
the optional-dependency guard (:mod:`.extras`).

It imports none of the project's other packages: the simulator
(``flowsim``), the learners (``reservoir``) and the board's daemon
(``companion``) all build on it, and the harness brings them together.
"""
