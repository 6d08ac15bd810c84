"""The app against the real autopilots' own SITLs (skipped, saying why, when absent)."""

from sitl.peers.pytest_plugin import (  # noqa: F401  (fixtures are found by name)
    ardupilot_binary,
    ardupilot_factory,
    px4_factory,
    px4_folder,
)
