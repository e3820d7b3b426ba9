"""gcs-assign: the base-station companion that assigns search regions to a UAV team over MAVLink."""

__version__ = "0.1.0"
