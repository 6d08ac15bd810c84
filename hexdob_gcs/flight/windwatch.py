"""The wind in m/s on every flight: our estimate beside the autopilot's and the truth.

:class:`WindWatch` listens to the control loop (d̂ and the velocity of each period, fed to
:class:`hexdob_gcs.control.wind.WindEstimator`) and to the link (the autopilot's own
estimate: ArduPilot ``WIND``, PX4 ``WIND_COV``; the bundled SITL's true air velocity,
DEBUG_VECT ``WIND_VEL``). Once the vehicle is known it asks for what it needs: WIND or
WIND_COV at 5 Hz (SET_MESSAGE_INTERVAL), and on the bundled SITL ``SIM_WIND_VEL = 1``.
A truth known otherwise (ArduPilot's SITL: what it was told) is given as ``truth_fn``.

It writes ``WIND_SPD`` (m/s), ``WIND_DIR`` (deg FROM) and ``WIND_SIG`` (1σ m/s) to the
``.tlog`` as NAMED_VALUE_FLOAT at :data:`TLOG_HZ`, gives the console its one line
(:meth:`WindWatch.console_text`) and ``fly``'s summary its ``wind`` section
(:meth:`WindWatch.summary`: per step the means and the RMS errors against the truth).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from hexdob_gcs.control.wind import WindEstimate, WindEstimator, angle_diff_deg, from_direction_deg
from hexdob_gcs.flight.loopstats import LoopSample
from hexdob_gcs.types import Autopilot, AutopilotWind, WindVelocityTruth

log = logging.getLogger(__name__)

#: NAMED_VALUE_FLOAT rate of the wind in the ``.tlog`` (vehicle time, Hz).
TLOG_HZ = 8.0
#: Rate asked for the autopilot's own wind message (Hz).
AUTOPILOT_WIND_HZ = 5.0
WIND_MSG_ID = 168  # ArduPilot WIND
WIND_COV_MSG_ID = 231  # PX4 WIND_COV
#: How long an autopilot's or the truth's last value stands for "now" (s).
STALE_S = 2.0
#: Row: t_s, ours (n, e, σ), the autopilot's (n, e), the truth (n, e).
Row = tuple[float, float, float, float, float, float, float, float]

TruthFn = Callable[[float], Sequence[float]]


@dataclass
class _Latest:
    t_s: float = math.nan
    n: float = math.nan
    e: float = math.nan


class WindWatch:
    """Wind estimate, autopilot estimate and truth of one flight (see the module docstring).

    Parameters
    ----------
    vehicle
        The :class:`hexdob_gcs.flight.vehicle.Vehicle` (its ``loop`` and ``link``).
    truth_fn
        ``vehicle time (s) -> air velocity (n, e[, d]) m/s``, when the truth is known
        outside the link; None: the bundled SITL's WIND_VEL when it comes.
    estimator
        The estimator (default: one with the DOB's Q τ as d̂'s lag).
    """

    def __init__(self, vehicle: Any, *, truth_fn: TruthFn | None = None,
                 estimator: WindEstimator | None = None) -> None:
        self.vehicle = vehicle
        ctrl = vehicle.loop.controller
        tau = float(getattr(ctrl, "q_tau_s", 0.1) or 0.1)
        self.estimator = estimator if estimator is not None else WindEstimator(dhat_lag_tau_s=tau)
        if estimator is None:
            self.estimator.set_unmodelled_delay(unmodelled_delay_s(ctrl))
        self.truth_fn = truth_fn
        self.rows: list[Row] = []
        self._ap = _Latest()
        self._ap_mono = math.nan
        self._ap_source = ""
        self._truth = _Latest()
        self._last_t = math.nan
        self._next_log_t = -math.inf
        self._asked = False
        self._tasks: set[asyncio.Task[Any]] = set()
        self._remove = [vehicle.link.add_listener(self._on_event), vehicle.loop.add_sample_listener(self._on_sample)]

    # -- inputs ----------------------------------------------------------------------------
    def _on_event(self, event: Any) -> None:
        if isinstance(event, AutopilotWind):
            self._ap = _Latest(event.t_s, event.velocity_ned_m_s[0], event.velocity_ned_m_s[1])
            self._ap_mono = event.t_mono_s
            self._ap_source = event.source
        elif isinstance(event, WindVelocityTruth):
            self._truth = _Latest(event.t_s, event.velocity_ned_m_s[0], event.velocity_ned_m_s[1])

    def _on_sample(self, s: LoopSample) -> None:
        if not self._asked:
            self._asked = True
            self._ask_streams()
        if s.diag is None or s.state is None or not math.isfinite(s.t_s):
            return
        dt = s.t_s - self._last_t if math.isfinite(self._last_t) else 0.0
        self._last_t = s.t_s
        if not 0.0 < dt <= 1.0:
            return
        v = s.state.velocity_ned_m_s
        self.estimator.update(dt, s.diag.d_hat_m_s2, (v[0], v[1]), s.t_s, s.diag.u_m_s2)
        est = self.estimator.estimate()
        ap = self._autopilot_now(s.mono_s)
        tr = self._truth_now(s.t_s)
        self.rows.append((s.t_s, est.wind_ne_m_s[0], est.wind_ne_m_s[1], est.speed_sigma_m_s, *ap, *tr))
        if s.t_s >= self._next_log_t:  # on a grid of vehicle time, not a drifting interval
            nxt = self._next_log_t + 1.0 / TLOG_HZ
            self._next_log_t = nxt if nxt > s.t_s else s.t_s + 1.0 / TLOG_HZ
            self._log(s.t_s, est)

    def _autopilot_now(self, mono_s: float) -> tuple[float, float]:
        fresh = math.isfinite(self._ap_mono) and (not math.isfinite(mono_s) or mono_s - self._ap_mono <= STALE_S)
        return (self._ap.n, self._ap.e) if fresh else (math.nan, math.nan)

    def _truth_now(self, t_s: float) -> tuple[float, float]:
        if self.truth_fn is not None:
            try:
                w = self.truth_fn(t_s)
                return (float(w[0]), float(w[1]))
            except Exception:  # a truth that fails is no truth, never a broken loop
                return (math.nan, math.nan)
        if math.isfinite(self._truth.t_s) and abs(t_s - self._truth.t_s) <= STALE_S:
            return (self._truth.n, self._truth.e)
        return (math.nan, math.nan)

    def _log(self, t_s: float, est: WindEstimate) -> None:
        tlog = getattr(self.vehicle.loop, "tlog", None)
        if tlog is None or not math.isfinite(est.speed_m_s):
            return
        with contextlib.suppress(Exception):
            tlog.write_marker(t_s, "WIND_SPD", est.speed_m_s)
            tlog.write_marker(t_s, "WIND_DIR", est.from_deg if math.isfinite(est.from_deg) else 0.0)
            tlog.write_marker(t_s, "WIND_SIG", est.speed_sigma_m_s)

    def _ask_streams(self) -> None:
        """WIND / WIND_COV at 5 Hz; SIM_WIND_VEL = 1 on the bundled SITL (in tasks, once)."""
        link = self.vehicle.link
        info = link.vehicle_info
        bundled = bool(info is not None and info.bundled_sitl)
        if bundled and self.truth_fn is None:
            self._spawn(link.set_param("SIM_WIND_VEL", 1.0))
        ask = getattr(link, "request_message_interval", None)
        if ask is None or bundled:
            return
        mid = WIND_MSG_ID if link.autopilot is Autopilot.ARDUPILOT else WIND_COV_MSG_ID
        self._spawn(ask(mid, AUTOPILOT_WIND_HZ))

    def _spawn(self, coro: Any) -> None:
        async def quiet() -> None:
            try:
                await coro
            except Exception as exc:  # the wind is a report, never a reason to stop
                log.info("wind: a request failed: %r", exc)

        try:
            task = asyncio.get_running_loop().create_task(quiet())
        except RuntimeError:
            coro.close()
            return
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    # -- outputs ---------------------------------------------------------------------------
    def console_text(self) -> str:
        """``wind 5.1 m/s from 012° ±0.3 | AP 4.6 m/s from 005° | true air 5.0 from 000°``."""
        return console_line(self.rows[-1] if self.rows else None, self._ap_source)

    def summary(self, steps: Sequence[Any] = ()) -> dict[str, Any]:
        """The ``wind`` section of ``fly``'s summary: the last estimate, the drag, per step
        the means and the RMS errors (speed m/s, direction deg) against the truth."""
        est = self.estimator.estimate()
        out: dict[str, Any] = {"estimate": est.as_dict(), "autopilot_source": self._ap_source or None,
                               "samples": len(self.rows), "steps": []}
        for st in steps:
            rows = [r for r in self.rows if st.t_start_s <= r[0] <= st.t_end_s]
            out["steps"].append({"index": st.index, "name": st.name, **window_stats(rows)})
        out["flight"] = window_stats(self.rows)
        return out

    def close(self) -> None:
        for remove in self._remove:
            remove()
        self._remove = []


def unmodelled_delay_s(ctrl: Any) -> float:
    """The inner-loop delay the DOB's model leaves out (s): the controller's analysis delay
    when its model holds none (the thesis form, the bundled SITL's shipped model: its
    ``delay_s`` is then the delay of the vehicle), else 0 (the model holds the delay; the
    analysis delay is then an allowance for its variation, not a known delay)."""
    model_delay = float(getattr(ctrl, "model_delay_s", 0.0) or 0.0)
    analysis = float(getattr(ctrl, "analysis_delay_s", 0.0) or 0.0)
    return analysis if model_delay <= 0.0 and math.isfinite(analysis) else 0.0


def _speed_dir(n: float, e: float) -> tuple[float, float]:
    s = math.hypot(n, e)
    return s, (from_direction_deg(n, e) if s > 1e-3 else math.nan)


def _fmt_dir(d: float) -> str:
    return f"{d:03.0f}°" if math.isfinite(d) else "---°"


def console_line(row: Row | None, ap_source: str = "") -> str:
    """The console's wind line of one :data:`Row` (``-`` where a part is unknown)."""
    if row is None:
        return "wind -"
    _, on, oe, sig, an, ae, tn, te = row
    parts = []
    s, d = _speed_dir(on, oe)
    parts.append(f"wind {s:.1f} m/s from {_fmt_dir(d)} ±{sig:.1f}" if math.isfinite(s) else "wind -")
    if math.isfinite(an):
        s, d = _speed_dir(an, ae)
        parts.append(f"AP {s:.1f} m/s from {_fmt_dir(d)}")
    if math.isfinite(tn):
        s, d = _speed_dir(tn, te)
        # the SITL's air velocity: a wind given as a force (the thesis's sines) has none
        parts.append(f"true air {s:.1f} from {_fmt_dir(d)}")
    return " | ".join(parts)


def window_stats(rows: Sequence[Row]) -> dict[str, Any]:
    """Means of ours, the autopilot's and the truth over ``rows``, and the RMS error of
    speed (m/s) and direction (deg) of ours and the autopilot's against the truth, over
    the rows where both are known (the direction only where the true speed ≥ 0.5 m/s)."""
    def series(i: int) -> list[tuple[float, float, float, float]]:
        return [(r[0], r[i], r[i + 1], 0.0) for r in rows if math.isfinite(r[i]) and math.isfinite(r[i + 1])]

    out: dict[str, Any] = {"n": len(rows)}
    for name, i in (("ours", 1), ("autopilot", 4), ("truth", 6)):
        pts = series(i)
        if pts:
            n = sum(p[1] for p in pts) / len(pts)
            e = sum(p[2] for p in pts) / len(pts)
            spd = sum(math.hypot(p[1], p[2]) for p in pts) / len(pts)
            out[name] = {"mean_speed_m_s": spd, "mean_from_deg": _speed_dir(n, e)[1], "n": len(pts)}
        else:
            out[name] = None
    for name, i in (("ours", 1), ("autopilot", 4)):
        out[f"{name}_vs_truth"] = error_stats([(r[i], r[i + 1], r[6], r[7]) for r in rows])
    return out


def error_stats(pairs: Sequence[tuple[float, float, float, float]]) -> dict[str, Any] | None:
    """RMS and mean error of speed (m/s) and direction (deg) of ``(n, e, true n, true e)``."""
    ok = [p for p in pairs if all(math.isfinite(x) for x in p)]
    if not ok:
        return None
    ds = [math.hypot(p[0], p[1]) - math.hypot(p[2], p[3]) for p in ok]
    dd = [angle_diff_deg(from_direction_deg(p[0], p[1]), from_direction_deg(p[2], p[3]))
          for p in ok if math.hypot(p[2], p[3]) >= 0.5 and math.hypot(p[0], p[1]) > 1e-3]
    return {"n": len(ok), "speed_rms_error_m_s": math.sqrt(sum(x * x for x in ds) / len(ds)),
            "speed_mean_error_m_s": sum(ds) / len(ds),
            "dir_rms_error_deg": math.sqrt(sum(x * x for x in dd) / len(dd)) if dd else math.nan,
            "dir_mean_error_deg": sum(dd) / len(dd) if dd else math.nan}


__all__ = ["TLOG_HZ", "WindWatch", "console_line", "error_stats", "window_stats"]
