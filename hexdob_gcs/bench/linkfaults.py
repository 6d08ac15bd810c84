"""``hexdob-gcs bench --link-faults``: flights through the fault-injecting proxy, and a soak.

Table (``--link-faults PROFILE[,PROFILE...]``)
    For every profile x controller (default ``dob,pid``) x seed, a fresh bundled SITL in
    the scenario's wind (default thesis-sines, a hover) is flown by the project's control
    loop over MAVLink through a :class:`~hexdob_gcs.proxy.FaultProxy` running the profile
    (``configs/link-faults/``). Reported per run and averaged over seeds: the RMS and the
    maximum horizontal error after the scenario's warm-up, the app's watchdog events, the
    lockstep re-sends and the wall time.

    The link is clean while the loop connects, arms and switches to OFFBOARD (a user
    retries those by hand); the profile is switched on the moment the controller takes
    over, so the take-off, the warm-up and the recorded hover all fly through it.
    Blackout windows on the vehicle's clock (``blackout2``: 30 s of ``time_boot_ms``) are
    counted from the first frame the proxy forwarded, as the profile says.

    Every SITL gets ``COM_OF_LOSS_T`` = :data:`OFFBOARD_LOSS_S` (3 s) and the loop's
    watchdog stop follows it (:func:`hexdob_gcs.api.watchdog_stop_for`), so a 2 s
    blackout is ridden out with the watchdog's level hold; a longer one ends the run
    (the vehicle's own failsafe flies it then), reported as an error of that run.

    Two clocks (``--link-clock``):

    ``lockstep`` (default)
        The SITL in lockstep with the echo protocol: the plant waits for the link, so
        loss, delay and jitter cost only wall time and should not change the flight (the
        same seed flies nearly the same trace as over a clean link; what differs comes
        from the watchdog's 0.3 s level hold, which a long enough gap of wall time
        triggers, and from any stale or repeated state that reached the controller). A
        blackout still shows: after ``--idle-s`` (0.5 s for blackout profiles) of wall
        time without a target the SITL flies on its own. Repeatable on a loaded machine.
    ``realtime``
        The SITL runs in real time; the loop runs on the telemetry clock at 100 Hz (the
        state streams are asked for at 100 Hz). Delay, jitter and loss act on the
        physics as on a real radio link: the controller sees late states and its
        commands land late, or not at all. Figures depend on the machine's load: a
        starved SITL or app makes their own delays.

Soak (``--link-faults PROFILE --soak --soak-s S``)
    One lockstep flight of ``S`` simulated seconds (hover at 10 m in thesis-sines, ``dob``)
    through the proxy running in its own process (``hexdob-gcs proxy``), so that the memory
    of the app, of the proxy and of the SITL are each their own. Every window of 60 s
    simulated it samples the RSS of the three processes, the speed and the largest wall
    gap between two consecutive states (stalls; the loop's watchdog stop is set to
    :data:`SOAK_WATCHDOG_STOP_S` so that a stall of a loaded machine is measured instead of
    ending the flight, its 0.3 s level hold still acts and is counted). Double stepping is checked twice: the
    vehicle time between consecutive states the loop answered is exactly one lockstep
    period (any other step is counted), and the SITL's steps (targets received minus the
    stale ones it refused to step for, from its exit counters) are compared with the
    distinct states the loop answered: more steps than answered states (+1, the priming
    target) would be a double step; a few less are the free-running start-up states
    answered after lockstep began (their echo is stale, as it must be).

JSON: ``{"schema": "hexdob-gcs/link-faults/1", "config", "runs", "summary", "created_utc",
"command"}`` for the table, ``{"schema": "hexdob-gcs/link-soak/1", ...}`` for the soak.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import shlex
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from hexdob_gcs.bench.compute import proc_mem_mb
from hexdob_gcs.bench.flight import LoopVehicle, fly_bench
from hexdob_gcs.bench.report import dumps, git_sha, write_out, write_reports
from hexdob_gcs.bench.runs import (
    ENGAGE_AT_S,
    LOCKSTEP_PERIOD_S,
    SITL_IDLE_S,
    RunSpec,
    check_controllers,
    make_bench_controller,
    recorded_flight,
)
from hexdob_gcs.bench.scenarios import load_scenario
from hexdob_gcs.config import load_controller_config, load_vehicle_config
from hexdob_gcs.flight.limits import read_vehicle_limits, watchdog_stop_for
from hexdob_gcs.link import open_link
from hexdob_gcs.link.flavours import SITL_LOCKSTEP_ECHO_PARAM
from hexdob_gcs.link.streams import request_plan, request_state_rates
from hexdob_gcs.named_controllers import make_controller
from hexdob_gcs.progress import Progress
from hexdob_gcs.proxy import FaultProxy, load_profile
from hexdob_gcs.schema import ConfigError
from hexdob_gcs.types import Setpoint
from sitl.launcher import SitlProcess, free_udp_port

REPO_ROOT = Path(__file__).resolve().parents[2]
SCHEMA = "hexdob-gcs/link-faults/1"
SOAK_SCHEMA = "hexdob-gcs/link-soak/1"
DEFAULT_PROFILES: tuple[str, ...] = ("clean", "loss10", "loss30", "loss30-jitter", "blackout2")
DEFAULT_CONTROLLERS: tuple[str, ...] = ("dob", "pid")
LINK_CLOCKS: tuple[str, ...] = ("lockstep", "realtime")
#: COM_OF_LOSS_T given to every SITL of these runs (s): a 2 s blackout must be ridden out.
OFFBOARD_LOSS_S = 3.0
#: Control rate of the real-time runs (Hz); the state streams are asked for at this rate.
REALTIME_RATE_HZ = 100.0
#: The SITL's ``--idle-s`` when the profile has blackouts (s): the vehicle must fly on
#: its own during them, as a real one does, instead of waiting for the link.
BLACKOUT_IDLE_S = 0.5
SOAK_WINDOW_S = 60.0
#: A wall gap between two consecutive states longer than this counts as a stall (s).
STALL_S = 1.0
#: The soak loop's watchdog stop (s): beyond any stall of a loaded machine (see :func:`soak`).
SOAK_WATCHDOG_STOP_S = 60.0


class LinkRunError(RuntimeError):
    """A link-fault run could not finish (the message says why)."""


@dataclass
class FlightTap:
    """What a caller of :func:`fly_link` may watch (tests tap it): all live objects."""

    sitl: Any
    proxy: Any
    link: Any
    loop: Any
    controller: Any


@dataclass
class LinkRunResult:
    """One flight through the proxy."""

    profile: str
    controller: str
    seed: int
    clock: str
    metrics: Any  # hexdob_gcs.bench.metrics.RunMetrics
    trace: Any  # hexdob_gcs.bench.metrics.Trace
    sim_s: float
    wall_s: float
    loop_stats: dict[str, Any] = field(default_factory=dict)
    proxy_stats: dict[str, Any] = field(default_factory=dict)
    sitl_counts: dict[str, Any] = field(default_factory=dict)
    watchdog_stop_s: float = math.nan
    faulted_sim_s: float = math.nan  # vehicle time flown with the profile on (s)
    faulted_wall_s: float = math.nan  # the wall time that took (s)
    link_model: list[dict[str, Any]] = field(default_factory=list)  # the keeper's re-targets

    def record(self) -> dict[str, Any]:
        m = self.metrics
        ls, ps = self.loop_stats, self.proxy_stats

        def drops(d: str) -> Any:
            return (ps.get(d) or {}).get("dropped_total")

        def lost(d: str) -> Any:
            dropped = (ps.get(d) or {}).get("dropped") or {}
            return int(dropped.get("loss", 0)) + int(dropped.get("burst", 0)) + int(dropped.get("blackout", 0))

        return {
            "profile": self.profile, "controller": self.controller, "seed": self.seed, "clock": self.clock,
            "ok": True, "error": None,
            "rms_xy_m": m.rms_xy_m, "max_xy_m": m.max_xy_m, "track_mean_3d_m": m.track_mean_3d_m,
            "dhat_rms_err_m_s2": m.dhat_rms_err_m_s2, "samples": m.samples,
            "sim_s": self.sim_s, "wall_s": self.wall_s,
            "speed_x": self.sim_s / self.wall_s if self.wall_s > 0 else None,
            "faulted_sim_s": self.faulted_sim_s, "faulted_wall_s": self.faulted_wall_s,
            "faulted_speed_x": (self.faulted_sim_s / self.faulted_wall_s
                                if self.faulted_wall_s > 0 else None),
            "watchdog_stop_s": self.watchdog_stop_s,
            "link_model": self.link_model,
            "loop": {k: ls.get(k) for k in ("periods", "sent", "lockstep_echo", "lockstep_resends", "deadline_fallbacks",
                                             "watchdog_hold_events", "watchdog_stop_events", "invalid_targets",
                                             "controller_errors", "bad_states", "telemetry_rate_hz",
                                             "controller_period_s", "rate_changes", "missed_deadlines")},
            "proxy": {"uplink_frames_in": (ps.get("uplink") or {}).get("frames_in"),
                      "uplink_dropped": drops("uplink"), "uplink_faults": lost("uplink"),
                      "downlink_frames_in": (ps.get("downlink") or {}).get("frames_in"),
                      "downlink_dropped": drops("downlink"), "downlink_faults": lost("downlink"),
                      "downlink_reordered": (ps.get("downlink") or {}).get("reordered")},
            "sitl": {k: self.sitl_counts.get(k) for k in ("setpoints", "lockstep_stale_targets",
                                                           "lockstep_idle_periods", "sim_time_s")},
        }


def _has_blackouts(profile: Any) -> bool:
    return bool(profile.uplink.blackouts or profile.downlink.blackouts)


async def fly_link(spec: RunSpec, profile: Any, *, clock: str = "lockstep", proxy_seed: int | None = None,
                   offboard_loss_s: float = OFFBOARD_LOSS_S, timeout_s: float | None = None,
                   vehicle_cfg: Any = None, ctrl_cfg: Any = None, sitl_args: list[str] | None = None,
                   on_ready: Callable[[FlightTap], None] | None = None,
                   faults_from_s: float | None = None) -> LinkRunResult:
    """Fly ``spec`` through a fault proxy running ``profile`` (see the module doc).

    Parameters
    ----------
    spec
        Scenario, controller and seed (the SITL's seed).
    profile
        Built-in profile name, TOML file, or :class:`~hexdob_gcs.proxy.FaultProfile`.
    clock
        ``lockstep`` (default) or ``realtime``.
    proxy_seed
        Seed of the proxy's draws (default: the run's seed).
    on_ready
        Called once with a :class:`FlightTap` before the controller takes over.
    faults_from_s
        Record time (s, after the take-off) from which the profile runs; default: from
        the moment the controller takes over.

    Raises
    ------
    LinkRunError
        The flight could not finish (the loop stopped its stream, the vehicle took over,
        the wall-time budget ran out).
    """
    if clock not in LINK_CLOCKS:
        raise ConfigError("--link-clock", f"{clock!r} is not one of {', '.join(LINK_CLOCKS)}")
    prof = load_profile(profile)
    lockstep = clock == "lockstep"
    scn = spec.scenario
    # lockstep through a delayed link steps once per round trip: allow for it
    budget = timeout_s if timeout_s is not None else 120.0 + (30.0 if lockstep else 3.0) * (scn.takeoff_s + scn.duration_s)
    idle_s = BLACKOUT_IDLE_S if _has_blackouts(prof) else SITL_IDLE_S
    t_wall0 = time.monotonic()
    rate_hz = 1.0 / LOCKSTEP_PERIOD_S if lockstep else REALTIME_RATE_HZ
    streams = None if lockstep else _stream_plan(prof, rate_hz)
    if streams is not None:
        rate_hz = min(rate_hz, streams.state_hz)
    sitl = SitlProcess(wind=scn.wind_arg(), seed=spec.seed, lockstep=lockstep, gcs=False,
                       extra_args=["--idle-s", str(idle_s), *(sitl_args or [])], stop_timeout_s=10.0)
    async with sitl, FaultProxy("udpin:127.0.0.1:0", sitl.client_url, "clean",
                                seed=spec.seed if proxy_seed is None else proxy_seed,
                                stats_interval_s=0) as proxy:
        async with open_link(proxy.app_url, "pymavlink") as link:
            stop_s = await _prepare_link(link, 15.0, offboard_loss_s, lockstep=lockstep, rate_hz=rate_hz,
                                         streams=streams)
            ctl = make_bench_controller(spec.controller, spec, lambda: link.snapshot.truth,
                                        dt_s=1.0 / rate_hz, vehicle_cfg=vehicle_cfg, ctrl_cfg=ctrl_cfg)
            faults = _FaultSwitch(proxy, prof, ctl, faults_from_s)
            vehicle = LoopVehicle(link, ctl, rate_hz=rate_hz, clock="lockstep" if lockstep else "telemetry",
                                  watchdog_stop_s=stop_s, setpoint=Setpoint(position_ned_m=scn.start_ned_m))
            tap = (lambda v: on_ready(FlightTap(sitl, proxy, link, v.loop, ctl))) if on_ready is not None else None
            steps = _LinkSteps(ctl, faults, ENGAGE_AT_S if lockstep else None, budget, stop_s, tap)
            flight = await fly_bench(vehicle, takeoff=steps.takeoff, record=steps.record, listeners=faults.listeners)
        proxy_stats = proxy.stats()
    wall = time.monotonic() - t_wall0
    trace, metrics, _has_dob, sim = recorded_flight(ctl, spec)
    return LinkRunResult(prof.name, spec.controller, spec.seed, clock, metrics, trace, sim, wall,
                         loop_stats=flight.stats, proxy_stats=proxy_stats, sitl_counts=sitl.exit_counts(),
                         watchdog_stop_s=stop_s, faulted_sim_s=faults.sim_s(), faulted_wall_s=faults.wall_s(),
                         link_model=list(vehicle.link_keeper.changes) if vehicle.link_keeper is not None else [])


@dataclass
class _LinkSteps:
    """:func:`fly_link`'s take-off and recorded part (:func:`fly_bench`'s steps)."""

    ctl: Any
    faults: _FaultSwitch
    engage_at_s: float | None
    budget_s: float
    stop_s: float
    tap: Callable[[LoopVehicle], None] | None = None

    async def takeoff(self, v: LoopVehicle) -> None:
        """Engage over the clean link (a user retries these by hand), then the faults on
        (unless they come on at a record time)."""
        if self.tap is not None:
            self.tap(v)
        engaged = asyncio.Event()
        remove = v.loop.add_sample_listener(lambda s: engaged.set() if s.engaged else None)
        await v.engage(self.engage_at_s, arm_tries=3)
        await asyncio.wait_for(engaged.wait(), 15.0)
        remove()
        if self.faults.from_s is None:
            self.faults.on_now(v.loop)  # the faults from the moment the controller flies

    async def record(self, v: LoopVehicle) -> None:
        """Until the controller has flown its plan (raises :class:`LinkRunError` else)."""
        ctl, budget = self.ctl, self.budget_s
        ended = await v.until(ctl.done, budget, watchdog_stop=True)
        st = v.loop.stats()
        if "loop ended" in ended:
            raise LinkRunError("the control loop ended before the flight was complete")
        if "stopped" in ended:
            raise LinkRunError(
                f"telemetry lost for {self.stop_s:g} s at record t = {ctl.last_t_s:.1f} s: the loop stopped "
                "its stream and the vehicle's own failsafe took over")
        if "done" not in ended:
            raise LinkRunError(
                f"did not finish in {budget:.0f} s wall (reached record t = {ctl.last_t_s:.1f} s; "
                f"{st.get('periods')} periods, {st.get('sent')} sent, watchdog {st.get('watchdog')})")


class _FaultSwitch:
    """Switches the proxy's profile on (at a record time, or now) and notes when, and the
    last period the loop flew after (vehicle time s, monotonic s)."""

    def __init__(self, proxy: Any, profile: Any, ctl: Any, from_s: float | None) -> None:
        self.proxy, self.profile, self.ctl, self.from_s = proxy, profile, ctl, from_s
        self.on: tuple[float, float] | None = None  # (vehicle time, monotonic time) it began
        self.last_seen = (math.nan, math.nan)
        self.listeners: list[Callable[[Any], None]] = [self._note]
        if from_s is not None:
            self.listeners.append(self._switch_at)

    def _note(self, s: Any) -> None:
        if math.isfinite(s.t_s):
            self.last_seen = (s.t_s, s.mono_s)

    def _switch_at(self, s: Any) -> None:
        t0 = self.ctl.t0_s
        if self.on is None and t0 is not None and math.isfinite(s.t_s) and s.t_s >= t0 + (self.from_s or 0.0):
            self.on = (s.t_s, s.mono_s)
            self.proxy.set_profile(self.profile)

    def on_now(self, loop: Any) -> None:
        self.proxy.set_profile(self.profile)
        last = loop.last_sample
        self.on = (last.t_s if last is not None else math.nan, time.monotonic())

    def sim_s(self) -> float:
        """Vehicle time flown with the profile on (s)."""
        return self.last_seen[0] - (self.on[0] if self.on is not None else math.nan)

    def wall_s(self) -> float:
        """The wall time that took (s)."""
        return self.last_seen[1] - (self.on[1] if self.on is not None else math.nan)


def _stream_plan(prof: Any, rate_hz: float) -> Any:
    """The state streams a user who states the radio's air rate (``fly --link-rate-bps``)
    gets for a profile with one (its slower direction's ``rate_bps``); None for a link with
    no rate limit."""
    from hexdob_gcs.flight.session import stream_plan_for

    rates = [d.rate_bps for d in (prof.uplink, prof.downlink) if d.rate_bps > 0]
    return stream_plan_for("", min(rates), rate_hz) if rates else None


async def _prepare_link(link: Any, wait_s: float, offboard_loss_s: float, *, lockstep: bool, rate_hz: float,
                        check_loss: bool = True, streams: Any = None) -> float:
    """The vehicle on ``link`` readied for a flight without the procedures; its watchdog stop (s).

    ``COM_OF_LOSS_T`` = ``offboard_loss_s`` (read back when ``check_loss``), the loop's
    watchdog stop following the vehicle's own timeout (:func:`hexdob_gcs.api.watchdog_stop_for`);
    lockstep: the echo protocol on; real time: the state streams at ``rate_hz``, or those
    of ``streams`` (a :class:`~hexdob_gcs.link.streamplan.StreamPlan` for a radio).
    """
    await link.wait_vehicle(timeout_s=wait_s)
    got = await link.set_param("COM_OF_LOSS_T", float(offboard_loss_s))
    if check_loss and (got is None or abs(got - offboard_loss_s) > 1e-3):
        raise LinkRunError(f"the SITL did not take COM_OF_LOSS_T = {offboard_loss_s} (it has {got})")
    limits = await read_vehicle_limits(link)
    if lockstep:
        await _echo_on(link)
    else:
        refused = await (request_plan(link, streams) if streams is not None else request_state_rates(link, rate_hz))
        if refused:
            raise LinkRunError(f"the SITL refused the state rates: {'; '.join(refused)}")
    return watchdog_stop_for(limits, 0.3)


async def _echo_on(link: Any, tries: int = 5) -> None:
    """``SIM_LS_ECHO`` = 1 on the SITL before the loop starts (the loop sets it too, with a
    single 2 s try: on a starved machine that can fail, and the loop would fall back to
    lockstep without the echo, one re-send per 2 s)."""
    for _ in range(tries):
        got = await link.set_param(SITL_LOCKSTEP_ECHO_PARAM, 1.0, timeout_s=2.0)
        if got is not None and got >= 0.5:
            return
    raise LinkRunError(f"the SITL did not take {SITL_LOCKSTEP_ECHO_PARAM} = 1 in {tries} tries")


# -- the table -----------------------------------------------------------------------------
def summarize(runs: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean over seeds per (profile, controller), in the order first seen."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in runs:
        groups.setdefault((r["profile"], r["controller"]), []).append(r)
    out = []
    clean = {c: rs for (p, c), rs in groups.items() if p == "clean"}
    for (p, c), rs in groups.items():
        ok = [r for r in rs if r["ok"]]

        def mean(key: str, rows: list[dict[str, Any]] = ok) -> float | None:
            vals = [float(r[key]) for r in rows if r.get(key) is not None and math.isfinite(float(r[key]))]
            return sum(vals) / len(vals) if vals else None

        row: dict[str, Any] = {
            "profile": p, "controller": c, "n": len(rs), "n_ok": len(ok),
            "rms_xy_m": mean("rms_xy_m"), "max_xy_m": max((r["max_xy_m"] for r in ok), default=None),
            "wall_s": mean("wall_s"), "speed_x": mean("speed_x"),
            "faulted_wall_per_sim": _ratio_mean(ok, "faulted_wall_s", "faulted_sim_s"),
            "watchdog_hold_events": sum(int(r["loop"]["watchdog_hold_events"] or 0) for r in ok),
            "lockstep_resends": sum(int(r["loop"]["lockstep_resends"] or 0) for r in ok),
            "errors": [r["error"] for r in rs if not r["ok"]],
        }
        base = clean.get(c)
        base_rms = mean("rms_xy_m", [r for r in base or [] if r["ok"]]) if base else None
        row["x_clean"] = (row["rms_xy_m"] / base_rms if row["rms_xy_m"] is not None and base_rms else None)
        out.append(row)
    return out


def _ratio_mean(rows: list[dict[str, Any]], num: str, den: str) -> float | None:
    """Mean over ``rows`` of ``row[num] / row[den]`` where both are finite and den > 0."""
    vals = []
    for r in rows:
        a, b = r.get(num), r.get(den)
        if a is not None and b is not None and math.isfinite(a) and math.isfinite(b) and b > 0:
            vals.append(a / b)
    return sum(vals) / len(vals) if vals else None


def _f(x: Any, nd: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{nd}f}" if math.isfinite(x) else "-"
    return str(x)


def table(summary: list[dict[str, Any]], *, markdown: bool = False) -> str:
    """The summary as a text table, or Markdown for the README (hover RMS and max per
    profile, one column pair per controller)."""
    controllers: list[str] = []
    profiles: list[str] = []
    for r in summary:
        if r["controller"] not in controllers:
            controllers.append(r["controller"])
        if r["profile"] not in profiles:
            profiles.append(r["profile"])
    by = {(r["profile"], r["controller"]): r for r in summary}
    head = ["profile"]
    for c in controllers:
        head += [f"{c} rms m", f"{c} max m", f"{c} ×clean"]
    head += ["wdog holds", "wall s", "wall s per s faulted"]
    rows: list[list[str]] = []
    for p in profiles:
        row = [p]
        holds = 0
        walls: list[float] = []
        per_s: list[float] = []
        for c in controllers:
            cell = by.get((p, c))
            if cell is None or not cell["n_ok"]:
                row += ["failed" if cell is not None else "-", "-", "-"]
                continue
            row += [_f(cell["rms_xy_m"]), _f(cell["max_xy_m"]), _f(cell["x_clean"], 2)]
            holds += cell["watchdog_hold_events"]
            if cell["wall_s"] is not None:
                walls.append(cell["wall_s"])
            if cell.get("faulted_wall_per_sim") is not None:
                per_s.append(cell["faulted_wall_per_sim"])
        row += [str(holds), _f(sum(walls) / len(walls), 0) if walls else "-",
                _f(sum(per_s) / len(per_s), 2) if per_s else "-"]
        rows.append(row)
    if markdown:
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines)
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(head, widths, strict=True))]
    lines += ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in rows]
    return "\n".join(lines)


def markdown(doc: dict[str, Any]) -> str:
    """README-ready Markdown: the command, the table, what the runs were."""
    cfg = doc["config"]
    failed = [f"- {r['profile']} {r['controller']} seed {r['seed']}: {r['error']}" for r in doc["runs"] if not r["ok"]]
    clock_text = ("real time: the SITL runs at wall speed, the loop on the telemetry clock at 100 Hz, so loss "
                  "and delay act on the physics" if cfg["clock"] == "realtime" else
                  "lockstep: the plant waits for the link, so loss and jitter cost wall time only")
    parts = [
        f"Reproduce with:\n\n```bash\n{doc['command']}\n```\n",
        f"Hover in {cfg['scenario']}, {cfg['duration_s']:g} s recorded after a {cfg['takeoff_s']:g} s take-off, "
        f"errors after the {cfg['warmup_s']:g} s warm-up; mean of {len(cfg['seeds'])} seed(s); {clock_text}. "
        f"The link is clean until the controller takes over; COM_OF_LOSS_T = {cfg['offboard_loss_s']:g} s. "
        "×clean is the RMS over the same controller's clean-link RMS; the last column is the wall time "
        "per simulated second while the profile ran (what the faults cost a lockstep flight).\n",
        table(doc["summary"], markdown=True),
    ]
    if failed:
        parts.append("\nFailed runs:\n\n" + "\n".join(failed))
    return "\n".join(parts) + "\n"


def _check_profile(name: str) -> None:
    """Load ``name`` now, so a bad profile fails before anything flies, naming the option."""
    try:
        load_profile(name)
    except ConfigError as exc:
        raise ConfigError("--link-faults", str(exc)) from None


def _split(values: list[str] | str | None) -> list[str]:
    if values is None:
        return []
    items = [values] if isinstance(values, str) else values
    out: list[str] = []
    for v in items:
        out += [x.strip() for x in v.split(",") if x.strip()]
    return out


async def run_table(args: argparse.Namespace) -> dict[str, Any]:
    """Fly every (profile, controller, seed) and build the JSON document."""
    profiles = _split(args.link_faults)
    for p in profiles:
        _check_profile(p)
    controllers = check_controllers(_split(args.controller) or list(DEFAULT_CONTROLLERS))
    scenarios = _split(args.scenario) or ["thesis-sines"]
    if len(scenarios) != 1:
        raise ConfigError("--scenario", "--link-faults flies one scenario; give one name or file")
    scn = load_scenario(scenarios[0]).with_duration(args.duration)
    if args.seeds < 1:
        raise ConfigError("--seeds", f"must be at least 1, got {args.seeds}")
    seeds = list(range(args.seed_base, args.seed_base + args.seeds))
    vcfg, ccfg = load_vehicle_config(args.vehicle_config), load_controller_config(args.controller_config)
    plan = [(p, c, s) for p in profiles for s in seeds for c in controllers]
    runs: list[dict[str, Any]] = []
    bar = Progress(len(plan))
    for p, c, s in plan:
        label = f"{p} {c} seed {s}"
        bar.start(label)
        t_run = time.monotonic()
        try:
            res = await fly_link(RunSpec(scn, c, s), p, clock=args.link_clock, timeout_s=args.run_timeout,
                                 vehicle_cfg=vcfg, ctrl_cfg=ccfg, sitl_args=list(args.sitl_arg))
        except Exception as exc:  # a failed run is a record, not the end of the bench
            err = f"{type(exc).__name__}: {exc}"
            runs.append({"profile": p, "controller": c, "seed": s, "clock": args.link_clock, "ok": False,
                         "error": err, "wall_s": time.monotonic() - t_run})
            bar.message(f"{label}: FAILED {err}")
            bar.advance("FAILED")
            continue
        rec = res.record()
        runs.append(rec)
        bar.advance(f"rms {rec['rms_xy_m']:.3f} m, max {rec['max_xy_m']:.3f} m, {rec['wall_s']:.0f} s wall")
    bar.done()
    config = {
        "profiles": profiles, "controllers": controllers, "seeds": seeds, "scenario": scn.name,
        "duration_s": scn.duration_s, "takeoff_s": scn.takeoff_s, "warmup_s": scn.warmup_s,
        "clock": args.link_clock, "offboard_loss_s": OFFBOARD_LOSS_S,
        "rate_hz": REALTIME_RATE_HZ if args.link_clock == "realtime" else 1.0 / LOCKSTEP_PERIOD_S,
        "sitl_args": list(args.sitl_arg), "git": git_sha(REPO_ROOT),
    }
    return {"schema": SCHEMA, "created_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "command": _command(), "config": config, "runs": runs, "summary": summarize(runs)}


def _command() -> str:
    return "hexdob-gcs " + " ".join(shlex.quote(a) for a in sys.argv[1:]) if len(sys.argv) > 1 else "hexdob-gcs bench"


# -- the soak ------------------------------------------------------------------------------
def _proc_rss_mb(pid: int | str) -> float:
    try:
        return float(proc_mem_mb(pid)["rss_mb"])
    except OSError:
        return math.nan


class ProxyProcess:
    """``hexdob-gcs proxy`` in a child process (its memory is its own); the app listens on
    ``app_url``, the proxy sends there; the SITL sends to the proxy's vehicle side."""

    def __init__(self, vehicle_url: str, profile: str, seed: int) -> None:
        self.app_port = free_udp_port()
        self.vehicle_url = vehicle_url
        self.profile = profile
        self.seed = seed
        self.proc: asyncio.subprocess.Process | None = None
        self.stats: dict[str, Any] = {}
        self.stderr = ""

    @property
    def app_url(self) -> str:
        return f"udpin:127.0.0.1:{self.app_port}"

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    async def __aenter__(self) -> ProxyProcess:
        self.proc = await asyncio.create_subprocess_exec(
            sys.executable, "-m", "hexdob_gcs", "proxy", "--listen", f"udpout:127.0.0.1:{self.app_port}",
            "--vehicle", self.vehicle_url, "--profile", self.profile, "--seed", str(self.seed),
            "--stats-interval-s", "0", "--json", "--log-level", "WARNING",
            stdin=asyncio.subprocess.DEVNULL, stdout=asyncio.subprocess.PIPE, stderr=asyncio.subprocess.PIPE)
        return self

    async def __aexit__(self, *exc: object) -> None:
        p = self.proc
        if p is None:
            return
        if p.returncode is None:
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signal.SIGINT)
        try:
            out, err = await asyncio.wait_for(p.communicate(), 10.0)
        except TimeoutError:
            with contextlib.suppress(ProcessLookupError):
                p.kill()
            out, err = await p.communicate()
        self.stderr = err.decode(errors="replace")
        lines = [ln for ln in out.decode(errors="replace").splitlines() if ln.startswith("{")]
        if lines:
            self.stats = dict(json.loads(lines[-1]))


class _SoakMeter:
    """The soak's measurements: per-window memory, speed and gaps, and the step checks
    (see the module doc); its steps and listener are :func:`fly_bench`'s."""

    def __init__(self, sim_s: float, window_s: float, period_s: float, pids: dict[str, Any],
                 progress: Callable[[dict[str, Any]], None] | None, budget_s: float) -> None:
        self.sim_s, self.window_s, self.period_s = sim_s, window_s, period_s
        self.pids, self.progress, self.budget_s = pids, progress, budget_s
        self.windows: list[dict[str, Any]] = []
        self.done = asyncio.Event()
        self.st: dict[str, Any] = {
            "t0": None, "last_t": None, "last_wall": None, "answered": 0, "controller_runs": 0,
            "bad_steps": 0, "repeats": 0, "backwards": 0, "max_gap_wall_s": 0.0, "stalls": 0,
            "w_t": None, "w_wall": None, "w_gap": 0.0, "w_answered": 0, "err2": 0.0, "ne": 0,
            "answered_all": 0, "last_answer_t": -math.inf,
        }
        self.w0 = math.nan
        self.mem0: dict[str, float] = {}

    def counting(self, ctl: Any) -> Any:
        """``ctl`` with its updates counted (``controller_runs``)."""
        inner_update = ctl.update

        def counted_update(dt_s: float, state: Any, setpoint: Any) -> Any:
            self.st["controller_runs"] += 1
            return inner_update(dt_s, state, setpoint)

        ctl.update = counted_update
        return ctl

    def rss(self) -> dict[str, float]:
        return {k: (_proc_rss_mb(v) if v is not None else math.nan) for k, v in self.pids.items()}

    def _close_window(self, t: float, now: float) -> None:
        st = self.st
        mem = self.rss()
        dt_wall = now - st["w_wall"]
        w = {"t_end_s": round(t - st["t0"], 2),
             "speed_x": round((t - st["w_t"]) / dt_wall, 3) if dt_wall > 0 else None,
             "app_rss_mb": round(mem["app"], 2), "sitl_rss_mb": round(mem["sitl"], 2),
             "proxy_rss_mb": round(mem["proxy"], 2), "max_gap_wall_s": round(st["w_gap"], 3),
             "answered": st["w_answered"],
             "rms_xy_m": round(math.sqrt(st["err2"] / st["ne"]), 4) if st["ne"] else None}
        self.windows.append(w)
        st.update(w_t=t, w_wall=now, w_gap=0.0, w_answered=0, err2=0.0, ne=0)
        if self.progress is not None:
            self.progress(w)

    def on_sample(self, s: Any) -> None:
        st = self.st
        if s.state is not None and s.target is not None and s.t_s > st["last_answer_t"]:
            # a target for a state newer than any answered before: one plant step each
            st["last_answer_t"] = s.t_s
            st["answered_all"] += 1
        if s.state is None or not s.engaged or s.diag is None:
            return
        t, now = s.t_s, s.mono_s
        if st["t0"] is None:
            st.update(t0=t, last_t=t, last_wall=now, w_t=t, w_wall=now, answered=1)
            return
        self._step(t, now)
        if t - st["t0"] > 20.0:
            p = s.state.position_ned_m
            st["err2"] += p[0] ** 2 + p[1] ** 2
            st["ne"] += 1
        if t - st["w_t"] >= self.window_s - 1e-9:
            self._close_window(t, now)
        if t - st["t0"] >= self.sim_s:
            self.done.set()

    def _step(self, t: float, now: float) -> None:
        """One more answered state at vehicle time ``t`` (s), monotonic ``now`` (s)."""
        st = self.st
        step = t - st["last_t"]
        if step <= 0.0:
            st["repeats" if step == 0.0 else "backwards"] += 1
        elif abs(step - self.period_s) > 0.25 * self.period_s:
            st["bad_steps"] += 1  # a state skipped or a double step
        gap = now - st["last_wall"]
        st["max_gap_wall_s"] = max(st["max_gap_wall_s"], gap)
        st["w_gap"] = max(st["w_gap"], gap)
        if gap > STALL_S:
            st["stalls"] += 1
        st.update(last_t=t, last_wall=now)
        st["answered"] += 1
        st["w_answered"] += 1

    async def engage(self, v: LoopVehicle) -> None:
        """The take-off: the controller engages at the hover setpoint (no climb)."""
        self.w0 = time.monotonic()
        self.mem0 = self.rss()
        try:
            await v.engage(ENGAGE_AT_S)
        except (TimeoutError, RuntimeError) as exc:
            s = v.loop.stats()
            raise LinkRunError(
                f"arming and engaging through the link failed ({type(exc).__name__}: {exc}); loop: "
                f"{s.get('periods')} periods, {s.get('sent')} sent, {s.get('lockstep_resends')} re-sends, "
                f"echo {s.get('lockstep_echo')}, watchdog {s.get('watchdog')}, "
                f"last problem {s.get('last_problem')!r}") from exc

    async def hover(self, v: LoopVehicle) -> None:
        """The recorded part: until ``sim_s`` of vehicle time since the first engaged state."""
        if "done" not in await v.until(self.done, self.budget_s):
            st = self.st
            raise LinkRunError(f"soak ended early at t = {(st['last_t'] or 0) - (st['t0'] or 0):.1f} s "
                               f"(watchdog {v.loop.watchdog.name}, {v.loop.stats().get('last_problem')!r})")

    def doc(self, *, profile: str, seed: int, wind: str, wall_s: float, mem_end: dict[str, float],
            stats: dict[str, Any], link_counts: dict[str, Any], counts: dict[str, Any],
            proxy_stats: dict[str, Any]) -> dict[str, Any]:
        """The soak's JSON document (``hexdob-gcs/link-soak/1``)."""
        st, windows, sim_s = self.st, self.windows, self.sim_s
        steps = (int(counts["setpoints"]) - int(counts.get("lockstep_stale_targets", 0))) if counts else None
        out: dict[str, Any] = {
            "schema": SOAK_SCHEMA, "created_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "command": _command(), "profile": profile, "seed": seed, "wind": wind,
            "sim_s": sim_s, "wall_s": round(wall_s, 1), "speed_x": round(sim_s / wall_s, 3) if wall_s > 0 else None,
            "window_s": self.window_s, "windows": windows,
            "memory_start_mb": {k: round(v, 2) for k, v in self.mem0.items()},
            "memory_end_mb": {k: round(v, 2) for k, v in mem_end.items()},
            "stalls": st["stalls"], "max_gap_wall_s": round(st["max_gap_wall_s"], 3),
            "answered_states": st["answered"], "controller_runs": st["controller_runs"],
            "answered_states_all": st["answered_all"],
            "repeated_states": st["repeats"], "backward_states": st["backwards"],
            "irregular_steps": st["bad_steps"],
            "sitl_steps": steps, "sitl_setpoints": counts.get("setpoints"),
            "sitl_stale_targets": counts.get("lockstep_stale_targets"),
            "sitl_idle_periods": counts.get("lockstep_idle_periods", 0),
            "sitl_sim_time_s": counts.get("sim_time_s"),
            "loop": {k: stats.get(k) for k in ("periods", "sent", "lockstep_echo", "lockstep_resends",
                                                "watchdog_hold_events", "watchdog_stop_events", "loop_stalls",
                                                "invalid_targets", "controller_errors", "bad_states",
                                                "missed_deadlines")},
            "link": link_counts,
            "proxy": {d: {k: (proxy_stats.get(d) or {}).get(k) for k in ("frames_in", "frames_out", "dropped_total")}
                      for d in ("uplink", "downlink")},
        }
        if len(windows) >= 2:
            first, last = windows[0], windows[-1]
            for k in ("app", "sitl", "proxy"):
                out[f"{k}_growth_mb"] = round(last[f"{k}_rss_mb"] - first[f"{k}_rss_mb"], 2)
        return out


async def soak(sim_s: float, *, profile: str = "loss10", seed: int = 0, wind: str = "thesis-sines",
               window_s: float = SOAK_WINDOW_S, progress: Callable[[dict[str, Any]], None] | None = None,
               timeout_s: float | None = None) -> dict[str, Any]:
    """A lockstep hover of ``sim_s`` simulated seconds through the proxy (see the module doc)."""
    vcfg, ccfg = load_vehicle_config(None), load_controller_config(None)
    period = LOCKSTEP_PERIOD_S
    budget = timeout_s if timeout_s is not None else 300.0 + 10.0 * sim_s
    sitl = SitlProcess(wind=wind, seed=seed, lockstep=True, gcs=False,
                       extra_args=["--idle-s", str(SITL_IDLE_S)], stop_timeout_s=20.0)
    proxy = ProxyProcess(sitl.client_url, profile, seed)
    async with sitl, proxy, open_link(proxy.app_url, "pymavlink") as link:
        stop_s = await _prepare_link(link, 20.0, OFFBOARD_LOSS_S, lockstep=True, rate_hz=1.0 / period,
                                     check_loss=False)
        meter = _SoakMeter(sim_s, window_s, period, {"app": "self", "sitl": sitl.pid, "proxy": proxy.pid},
                           progress, budget)
        ctl = meter.counting(make_controller("dob", vcfg, ccfg, period))
        # A stall of the shared machine must be measured, not end the soak: the stop is
        # far beyond the vehicle's own timeout here (the hold at 0.3 s still acts, counted).
        vehicle = LoopVehicle(link, ctl, rate_hz=1.0 / period, clock="lockstep",
                              watchdog_stop_s=max(SOAK_WATCHDOG_STOP_S, stop_s),
                              setpoint=Setpoint(position_ned_m=(0.0, 0.0, -10.0)))
        flight = await fly_bench(vehicle, takeoff=meter.engage, record=meter.hover, listeners=[meter.on_sample])
        wall = time.monotonic() - meter.w0
        mem_end = meter.rss()
        codec = link.codec.stats if hasattr(link, "codec") else None
        link_counts = {"packets_lost": link.link_status.packets_lost, "bad_packets": link.link_status.bad_packets,
                       "received": codec.received if codec else None}
    return meter.doc(profile=profile, seed=seed, wind=wind, wall_s=wall, mem_end=mem_end, stats=flight.stats,
                     link_counts=link_counts, counts=sitl.exit_counts(), proxy_stats=proxy.stats)


def format_soak(doc: dict[str, Any]) -> str:
    """The soak's figures as a small table."""
    rows = [
        ("simulated / wall", f"{doc['sim_s']:.0f} s in {doc['wall_s']:.0f} s ({_f(doc['speed_x'], 2)}x)"),
        ("profile", f"{doc['profile']} (seed {doc['seed']})"),
    ]
    for k in ("app", "sitl", "proxy"):
        a, b = doc["memory_start_mb"].get(k), doc["memory_end_mb"].get(k)
        growth = doc.get(f"{k}_growth_mb")
        rows.append((f"{k} RSS", f"{_f(a, 1)} -> {_f(b, 1)} MB; growth after the first window "
                                  f"{_f(growth, 2)} MB (goal <= 10)"))
    rows += [
        ("stalls (> 1 s wall)", f"{doc['stalls']} (largest gap {doc['max_gap_wall_s']:.3f} s)"),
        ("states answered", f"{doc['answered_states_all']} since the first target, {doc['answered_states']} "
                            f"by the controller (it ran {doc['controller_runs']} times)"),
        ("repeated / older / irregular", f"{doc['repeated_states']} / {doc['backward_states']} / {doc['irregular_steps']}"),
        ("SITL steps", f"{doc['sitl_steps']} = {doc['sitl_setpoints']} targets - {doc['sitl_stale_targets']} stale "
                       f"(steps - answered = {_diff(doc['sitl_steps'], doc['answered_states_all'])}; > 1 would be a "
                       "double step, a few below 0 are start-up states answered after lockstep began)"),
        ("lockstep re-sends", str(doc["loop"]["lockstep_resends"])),
        ("watchdog holds / stops", f"{doc['loop']['watchdog_hold_events']} / {doc['loop']['watchdog_stop_events']}"),
        ("proxy dropped up / down", f"{doc['proxy']['uplink']['dropped_total']} / {doc['proxy']['downlink']['dropped_total']}"),
    ]
    w = max(len(r[0]) for r in rows)
    return "\n".join(f"{a.ljust(w)}  {b}" for a, b in rows)


def _diff(a: Any, b: Any) -> str:
    return str(int(a) - int(b)) if a is not None and b is not None else "-"


# -- the command ---------------------------------------------------------------------------
def run(args: argparse.Namespace) -> int:
    """``bench --link-faults ...`` (dispatched from :mod:`hexdob_gcs.cli.bench`)."""
    out = sys.stderr if args.json == "-" else sys.stdout
    if args.soak:
        profiles = _split(args.link_faults)
        if len(profiles) != 1:
            raise ConfigError("--link-faults", "--soak flies one profile; give one name or file")
        if not args.soak_s > 0:
            raise ConfigError("--soak-s", f"must be > 0 with --soak, got {args.soak_s}")
        _check_profile(profiles[0])

        bar = Progress(1, total_work=float(args.soak_s))
        bar.start(f"soak {profiles[0]}", work=float(args.soak_s))

        def prog(w: dict[str, Any]) -> None:
            bar.update(float(w["t_end_s"]), note=f"{w['t_end_s']:.0f}/{args.soak_s:.0f} s sim  {w['speed_x']}x  "
                       f"app {w['app_rss_mb']} MB  sitl {w['sitl_rss_mb']} MB  proxy {w['proxy_rss_mb']} MB  "
                       f"gap {w['max_gap_wall_s']} s")

        doc = asyncio.run(soak(float(args.soak_s), profile=profiles[0], seed=args.seed_base, progress=prog))
        bar.advance()
        bar.done()
        print(format_soak(doc), file=out)
        if args.json:
            write_out(args.json, dumps(doc))
        return 0
    doc = asyncio.run(run_table(args))
    print(table(doc["summary"]), file=out)
    return write_reports(doc, args.json, args.md, markdown, "hexdob-gcs bench: link-fault")
