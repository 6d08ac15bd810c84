"""Bundled SITL: a 6-DOF hexarotor in wind with a PX4-like (and ArduPilot-like) MAVLink face."""
