"""The deep-PRC feedforward companion for PX4 (MAVLink)."""

__version__ = "0.1.0"
