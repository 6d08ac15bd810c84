"""What a flight did: per-step statistics, the vehicle events a summary reports, and the
in-flight identifications run on it."""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

from hexdob_gcs.flight.loop import LoopSample, Watchdog
from hexdob_gcs.flight.mission import horizontal_error_m


@dataclass
class StepStats:
    """What one step did (vehicle time, m, m/s²)."""

    index: int
    name: str
    dob: bool
    t_start_s: float = math.nan
    t_end_s: float = math.nan
    completed: bool = False
    error: str = ""
    n: int = 0
    sum_sq_err_m2: float = 0.0
    max_err_m: float = 0.0
    dhat_n: int = 0
    dhat_sum: list[float] = field(default_factory=lambda: [0.0, 0.0])
    dhat_max_m_s2: float = 0.0
    dhat_err_sq: float = 0.0  # vs the SITL's truth, when known
    dhat_err_n: int = 0
    max_tilt_deg: float = 0.0
    watchdog_periods: int = 0
    touchdown_t_s: float = math.nan  # land: vehicle time of the touchdown (then the disarm)

    def add(self, sample: LoopSample) -> None:
        if sample.state is None:
            return
        if not math.isfinite(self.t_start_s):
            self.t_start_s = sample.t_s
        self.t_end_s = sample.t_s
        if sample.watchdog is not Watchdog.OK:
            self.watchdog_periods += 1
        if sample.diag is None:
            return
        err = horizontal_error_m(sample.state.position_ned_m, sample.setpoint)
        self.n += 1
        self.sum_sq_err_m2 += err * err
        self.max_err_m = max(self.max_err_m, err)
        d = sample.diag.d_hat_m_s2
        self.dhat_n += 1
        self.dhat_sum[0] += d[0]
        self.dhat_sum[1] += d[1]
        self.dhat_max_m_s2 = max(self.dhat_max_m_s2, math.hypot(*d))
        self.max_tilt_deg = max(self.max_tilt_deg, sample.diag.tilt_deg)
        if sample.truth is not None:
            w = sample.truth.accel_ned_m_s2
            self.dhat_err_sq += (d[0] - w[0]) ** 2 + (d[1] - w[1]) ** 2
            self.dhat_err_n += 1

    @property
    def duration_s(self) -> float:
        return self.t_end_s - self.t_start_s

    @property
    def rms_err_m(self) -> float:
        return math.sqrt(self.sum_sq_err_m2 / self.n) if self.n else math.nan

    @property
    def dhat_mean_m_s2(self) -> tuple[float, float]:
        if not self.dhat_n:
            return (math.nan, math.nan)
        return (self.dhat_sum[0] / self.dhat_n, self.dhat_sum[1] / self.dhat_n)

    @property
    def dhat_rms_err_m_s2(self) -> float:
        return math.sqrt(self.dhat_err_sq / self.dhat_err_n) if self.dhat_err_n else math.nan

    def as_dict(self) -> dict[str, Any]:
        return {
            "index": self.index,
            "name": self.name,
            "dob": self.dob,
            "completed": self.completed,
            "error": self.error,
            "t_start_s": self.t_start_s,
            "duration_s": self.duration_s,
            "periods": self.n,
            "rms_horizontal_error_m": self.rms_err_m,
            "max_horizontal_error_m": self.max_err_m,
            "dhat_mean_m_s2": list(self.dhat_mean_m_s2),
            "dhat_max_m_s2": self.dhat_max_m_s2,
            "dhat_rms_error_vs_truth_m_s2": self.dhat_rms_err_m_s2,
            "max_tilt_deg": self.max_tilt_deg,
            "watchdog_periods": self.watchdog_periods,
            "touchdown_t_s": self.touchdown_t_s,
        }


@dataclass(frozen=True)
class VehicleEvent:
    """Something the vehicle said or did that the summary reports (monotonic time)."""

    t_mono_s: float
    kind: str  # "statustext" | "mode" | "armed" | "watchdog"
    text: str
    severity: int = 6


class IdentifyRun(Protocol):
    """What one in-flight identification leaves on the vehicle
    (:class:`hexdob_gcs.flight.autoid.AutoIdResult` is the one kind there is)."""

    status: str
    reason: str

    def lines(self) -> list[str]: ...

    def as_dict(self) -> dict[str, Any]: ...


@dataclass
class IdentifyRecord:
    """The in-flight identifications of one vehicle (:attr:`Vehicle.identifications`):
    every run so far, oldest first, and where their progress lines go
    (``on_event(text, severity)``, e.g. ``fly``'s terminal), however a run was started
    (a mission step, ``fly --identify``, the console)."""

    runs: list[IdentifyRun] = field(default_factory=list)
    on_event: Callable[[str, int], None] | None = None
    #: called with each run as it is recorded (:mod:`hexdob_gcs.flight.ownmodel` stores an applied fit)
    on_result: Callable[[IdentifyRun], None] | None = None

    def add(self, run: IdentifyRun) -> None:
        """Record a finished run and tell :attr:`on_result` (whose failure is logged, never raised)."""
        self.runs.append(run)
        if self.on_result is not None:
            try:
                self.on_result(run)
            except Exception as exc:  # storing a model must never stop the flight
                logging.getLogger(__name__).warning("identify result hook failed: %r", exc)
