"""hexdob-gcs: MAVLink ground station and offboard DOB acceleration controller."""

__version__ = "0.1.0"
