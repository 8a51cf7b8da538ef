"""flowsim: a PX4 autopilot emulated over MAVLink, flying an Amovlab P600
through ground, ceiling and duct flows at a 100 Hz control loop."""

__version__ = "0.1.0"
