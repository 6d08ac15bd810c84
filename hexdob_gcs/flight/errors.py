"""Why a flight step stopped: the errors the flight procedures raise."""

from __future__ import annotations

from hexdob_gcs.flight import failsafe as fs
from hexdob_gcs.link.base import CommandDenied


class FlightAborted(RuntimeError):
    """A step could not finish: the vehicle left OFFBOARD, disarmed, or telemetry was lost."""


class TakenOver(FlightAborted):
    """Someone else flies the vehicle now (pilot, another ground station, its failsafe)."""


class UnsafeFailsafe(CommandDenied):
    """The pre-flight check found that the vehicle would drift or do nothing if the app
    were gone: take-off refused, with the parameters to set (``report``)."""

    def __init__(self, report: fs.FailsafeReport) -> None:
        self.report = report
        fix = f"; set {report.fix_text()} (or fly with --configure-failsafe)" if report.fixes else ""
        super().__init__("take-off", 2, "the vehicle's own failsafe would not take over if the app were gone: "
                         + "; ".join(report.problems) + fix + " (--accept-failsafe-risk flies anyway)")


class GeofenceStop(FlightAborted):
    """The geofence stopped a step: a setpoint or the vehicle reached it (see :meth:`Vehicle.fence_hold_and_land`)."""
