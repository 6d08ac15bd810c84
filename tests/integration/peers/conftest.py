"""Fixtures of the peer tests: the real ArduPilot and PX4 SITLs (skipped, saying why, when absent).

The fixtures live in :mod:`sitl.peers.pytest_plugin` so other test folders can import
them into their own conftest the same way (``tests/integration/fly/`` flies the app
against these peers).
"""

from sitl.peers.pytest_plugin import (  # noqa: F401  (fixtures are found by name)
    ardupilot_binary,
    ardupilot_factory,
    ardupilot_sitl,
    px4_factory,
    px4_folder,
    px4_sitl,
)
