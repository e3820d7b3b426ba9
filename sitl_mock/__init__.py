"""A mock ArduPilot SITL fleet speaking MAVLink 2; independent of gcs_assign and policies."""

__version__ = "0.1.0"
