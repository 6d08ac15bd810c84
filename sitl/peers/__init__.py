"""The real autopilots' own SITLs as peers of the project: launchers beside ``sitl.launcher``.

- :class:`ArduPilotSitl`: ArduCopter's SITL (hexa), its wind driven from the project's
  wind files on simulated time, simulator truth from ``SIM_STATE``;
- :class:`Px4Sitl`: PX4's SITL with its SIH physics (a steady wind on the v1.18 build);
- :func:`find_ardupilot` / :func:`find_px4`: the binaries, or None (tests skip then,
  saying why); :class:`PeerNotFound` names every place looked at.

``python -m sitl.peers ardupilot|px4 ...`` runs one from the command line.
"""

from sitl.peers.ardupilot import (
    ARDUPILOT_ENV,
    ArduPilotSitl,
    TruthSample,
    find_ardupilot,
    require_ardupilot,
)
from sitl.peers.common import PeerNotFound, PeerStartError
from sitl.peers.px4 import PX4_ENV, Px4Sitl, find_px4, require_px4
from sitl.peers.windsched import ArduPilotWindSchedule, SimWind, WindNotExpressible

__all__ = [
    "ARDUPILOT_ENV",
    "PX4_ENV",
    "ArduPilotSitl",
    "ArduPilotWindSchedule",
    "PeerNotFound",
    "PeerStartError",
    "Px4Sitl",
    "SimWind",
    "TruthSample",
    "WindNotExpressible",
    "find_ardupilot",
    "find_px4",
    "require_ardupilot",
    "require_px4",
]
