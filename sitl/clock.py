"""How simulated time relates to wall time in the SITL: real time, ×K, or lockstep.

Pure bookkeeping (the server passes ``wall_s`` in; nothing here reads a clock).

Real time (default) and ``--speed K``
    Simulated time follows ``sim = sim0 + K · (wall − wall0)``. The server steps the plant
    until it reaches that target, then waits. If the host cannot keep up (K too high, a
    stall), the anchor is moved forward instead of trying to catch up more than
    ``max_lag_s`` of wall time at once, and the lag is counted.

Lockstep (``--lockstep``): how a client drives it
    1. Every SET_ATTITUDE_TARGET (or SET_POSITION_TARGET_LOCAL_NED) received on any link
       advances the plant by exactly one control period (``--lockstep-period-s``, default
       0.01 s; parameter ``SIM_LOCKSTEP_T``) *after* the target has been applied.
    2. Right after that step the SITL sends, on the link the setpoint came from,
       LOCAL_POSITION_NED, ATTITUDE_QUATERNION, ATTITUDE, HIGHRES_IMU and DEBUG_VECT
       "WIND_TRUE" stamped with the new simulated time. A client therefore sends one
       setpoint, waits for that telemetry, computes the next setpoint from it, and so on;
       it never needs to sleep. The other periodic messages (SYS_STATUS, EXTENDED_SYS_STATE,
       HOME_POSITION, GLOBAL_POSITION_INT) follow their rates in simulated time;
       HEARTBEAT stays at 1 Hz of wall time so clients' link timeouts do not fire.
       A client knows the SITL is in lockstep by reading its parameter ``SIM_LOCKSTEP``
       (1), not by timing its answers. A client that stamps each target's
       ``time_boot_ms`` with the vehicle time of the state it answers sets
       ``SIM_LS_ECHO = 1``: then only a target echoing the latest state steps the plant;
       a target for an older state (re-sent after a lost datagram, duplicated, late) is
       applied but does not step, and the latest state is sent again. So exactly one
       target circulates, whatever was re-sent or lost, and a lost state is recovered by
       re-sending the last target. (MAVSDK stamps targets with its own clock: it leaves
       the echo off, and every target steps.)
    3. Idle: when no setpoint has arrived for ``idle_s`` of wall time (0.5 s by default;
       parameter ``SIM_IDLE_T``), the plant free-runs at real time × ``--speed`` with the
       normal telemetry rates, so a client that is connecting, arming or has died still
       sees a live vehicle, and the offboard-loss failsafe and auto-disarm still fire. The
       next setpoint returns to lockstep at once.
    4. Determinism: when a setpoint starts lockstep (first setpoint, or first after an
       idle period) while the vehicle rests on the ground, the physics is re-initialised
       from the configuration and ``--seed`` (vehicle at its boot pose, wind at t = 0,
       random generator re-seeded); telemetry time stays monotonic (an offset is added).
       So a flight driven from the ground in lockstep is identical for a given seed and
       client message sequence, however long the client took to connect or arm, provided
       the client never pauses longer than ``idle_s`` mid-flight (a pause free-runs for a
       wall-clock-dependent time). Commands (arm, mode, parameters) are applied at the
       current simulated time, between steps. Links that do not drive the clock get every
       stream at its normal rate in simulated time.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class SimClock:
    """Pacing of simulated time against wall time.

    Parameters
    ----------
    speed : float
        Real-time factor K of free running (> 0).
    lockstep : bool
        Setpoints drive the plant (see the module docstring).
    lockstep_period_s : float
        Simulated time advanced per setpoint in lockstep (s).
    idle_s : float
        Wall time without a setpoint after which lockstep free-runs (s).
    max_lag_s : float
        Largest wall-time lag caught up at once when running behind (s).
    """

    speed: float = 1.0
    lockstep: bool = False
    lockstep_period_s: float = 0.01
    idle_s: float = 0.5
    max_lag_s: float = 0.25
    _sim0_s: float = 0.0
    _wall0_s: float = 0.0
    _last_setpoint_wall_s: float = float("-inf")
    free_running: bool = True
    lag_events: int = 0

    def __post_init__(self) -> None:
        if not self.speed > 0:
            raise ValueError(f"speed must be > 0, got {self.speed!r}")
        if not self.lockstep_period_s > 0:
            raise ValueError(f"lockstep_period_s must be > 0, got {self.lockstep_period_s!r}")

    def anchor(self, sim_s: float, wall_s: float) -> None:
        """Start free running from ``sim_s`` at ``wall_s``."""
        self._sim0_s, self._wall0_s = sim_s, wall_s

    def set_speed(self, speed: float, sim_s: float, wall_s: float) -> None:
        if speed > 0:
            self.speed = speed
            self.anchor(sim_s, wall_s)

    def target_sim_s(self, sim_s: float, wall_s: float) -> float:
        """Simulated time the plant should reach now when free running.

        Moves the anchor (and counts a lag event) when more than ``max_lag_s`` behind.
        """
        target = self._sim0_s + self.speed * (wall_s - self._wall0_s)
        if target - sim_s > self.max_lag_s * self.speed:
            self.lag_events += 1
            self.anchor(sim_s, wall_s - self.max_lag_s)
            target = sim_s + self.max_lag_s * self.speed
        return target

    def wall_until(self, sim_target_s: float) -> float:
        """Wall time at which free running reaches ``sim_target_s``."""
        return self._wall0_s + (sim_target_s - self._sim0_s) / self.speed

    # lockstep
    def on_setpoint(self, sim_s: float, wall_s: float) -> bool:
        """A setpoint arrived; return True when it starts lockstep (was free running)."""
        started = self.free_running
        self._last_setpoint_wall_s = wall_s
        self.free_running = False
        return started

    def check_idle(self, sim_s: float, wall_s: float) -> bool:
        """In lockstep, switch to free running after ``idle_s`` without setpoints; True if switched."""
        if not self.lockstep:
            return False
        if not self.free_running and wall_s - self._last_setpoint_wall_s >= self.idle_s:
            self.free_running = True
            self.anchor(sim_s, wall_s)
            return True
        return False

    @property
    def driven(self) -> bool:
        """True while setpoints drive the plant (lockstep, not idle)."""
        return self.lockstep and not self.free_running
