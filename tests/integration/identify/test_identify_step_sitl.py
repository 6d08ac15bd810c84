"""The mission step ``type = "identify"`` against the bundled SITL (lockstep, loopback UDP,
pymavlink, the app's own connect()): the doublets reach the vehicle in the targets sent,
with the configured amplitude and timing, within the tilt limit; d̂ stays bounded; the
drift abort fires and the vehicle holds the point again; the log carries markers and
``identify`` finds the manoeuvres in it by itself.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from hexdob_gcs.api import FlightAborted, connect, run_mission
from hexdob_gcs.flight.excite import Schedule
from hexdob_gcs.flight.mission import parse_mission
from hexdob_gcs.frames import euler_from_quat, tilt_rad
from hexdob_gcs.identify.pipeline import identify_logs
from hexdob_gcs.tlog import markers
from sitl.launcher import SitlProcess

pytestmark = [pytest.mark.integration, pytest.mark.slow]


class Targets:
    """Sample listener: every period's state time, sent target, and what the controller said."""

    def __init__(self) -> None:
        self.rows: list[tuple[float, ...]] = []

    def __call__(self, s: Any) -> None:
        if s.target is None or s.diag is None or s.state is None:
            return
        r, p, _ = euler_from_quat(s.target.q_wxyz)
        d = s.diag
        # the excitation in the command sent: u_sent − (u_r − d̂) (m/s², NED)
        ex = (d.u_m_s2[0] - d.u_r_m_s2[0] + d.d_hat_m_s2[0], d.u_m_s2[1] - d.u_r_m_s2[1] + d.d_hat_m_s2[1])
        self.rows.append((s.t_s, math.degrees(r), math.degrees(p), math.degrees(tilt_rad(s.target.q_wxyz)),
                          math.hypot(*d.d_hat_m_s2), ex[0], ex[1], float(d.tilt_saturated)))

    def array(self) -> np.ndarray:
        return np.asarray(self.rows)


#: Lockstep without wall-time stalls deciding anything: the app's watchdog stop (below the
#: SITL's 2 s idle time) rides out a saturated CPU.
WATCHDOG_STOP_S = 1.8


@pytest.mark.timeout(300)
async def test_identify_step_doublets_in_the_sent_targets_within_the_tilt_limit(tmp_path: Path) -> None:
    # an 8 deg tilt limit and a steady 5 m/s wind from the north (about 5 deg of pitch to
    # hold): 3 deg pitch doublets on top of it reach the limit, and must be clipped there
    cfg = tmp_path / "ctl.toml"
    cfg.write_text("[controller]\ntilt_max_deg = 8.0\n", encoding="utf-8")
    tlog = tmp_path / "flight.tlog"
    amp = 3.0
    mission = parse_mission({"step": [
        {"type": "takeoff", "alt_m": 2.0, "settle_s": 3.0},
        {"type": "identify", "amplitude_deg": amp, "amplitude": "fixed", "repetitions": 4, "half_period_s": 0.5, "settle_s": 2.5,
         "fit": False},
        {"type": "hold", "duration_s": 3.0},
    ]})
    spec = mission.steps[1]
    rec = Targets()
    async with SitlProcess(wind="steady-5", seed=4, lockstep=True, gcs=False, extra_args=["--idle-s", "2"]) as sitl, \
            connect(sitl.client_url, controller_config=["configs/controller.toml", str(cfg)], tlog=tlog,
                    watchdog_stop_s=WATCHDOG_STOP_S) as vehicle:
        vehicle.loop.add_sample_listener(rec)
        tau_cfg = vehicle.loop.controller.q_tau_s
        steps = await run_mission(vehicle, mission)
        ctrl = vehicle.loop.controller
        assert ctrl.excitation_rad == (0.0, 0.0) and ctrl.q_tau_s == pytest.approx(tau_cfg)  # all restored
        tilt_max = ctrl.tilt_max_deg
    st = steps[1]
    assert st.name == "identify" and st.completed, st.error
    sch = Schedule.of(spec.excite_only())
    assert st.duration_s == pytest.approx(sch.duration_s, abs=0.02)
    assert tilt_max == pytest.approx(8.0)
    a = rec.array()
    t, tilt = a[:, 0], a[:, 3]
    t0 = st.t_start_s  # the step's first period: step time 0 of the schedule
    in_step = (t >= t0) & (t < t0 + sch.duration_s)
    # the excitation is in the command sent, period by period, with its amplitude, sign,
    # axis and timing: g·tan(A) of acceleration along the axis (roll: east, pitch: south
    # for +A at zero heading), wherever the limit did not clip the sum
    g = 9.80665
    want = np.array([sch.at(x - t0) for x in t])  # roll, pitch offsets (rad) of each period
    exc_e = g * np.tan(want[:, 0])
    exc_n = -g * np.tan(want[:, 1])
    free = in_step & (a[:, 7] < 0.5)  # no limit acted on the command (nor on its sum)
    for col, exc in ((6, exc_e), (5, exc_n)):
        # each period within 15 % (the height loop's vertical command scales it a little)
        np.testing.assert_allclose(a[free, col], exc[free], atol=0.02, rtol=0.15)
        on = free & (np.abs(exc) > 0.1)
        assert np.median(a[on, col] / exc[on]) == pytest.approx(1.0, abs=0.02)
    assert np.count_nonzero(free & (np.abs(want[:, 0]) > 0)) > 100  # roll doublets: mostly unclipped
    # and in the attitude targets themselves: at every edge the target jumps by the offset
    # (+A, -2A, +A), the period-to-period noise of the loop's own command aside
    ratios = []
    for m in sch.manoeuvres:
        col = 1 if m.axis == "roll" else 2
        half = 0.5 * (m.t1_s - m.t0_s)
        for dt_edge, factor in ((0.0, 1.0), (half, -2.0), (2 * half, 1.0)):
            # the change across the edge, one period either side of the nearest one (which
            # period a state's time rounds to is not the test's business)
            k = int(np.argmin(np.abs(t - (t0 + m.t0_s + dt_edge))))
            if np.all(a[k - 2:k + 2, 7] < 0.5):
                ratios.append((a[k + 1, col] - a[k - 2, col]) / (m.sign * factor * amp))
    assert len(ratios) >= 12
    assert np.median(ratios) == pytest.approx(1.0, abs=0.1)
    # the tilt limit always holds, and was reached (the pitch doublets against the wind)
    assert np.max(tilt[in_step]) <= tilt_max + 1e-6
    assert np.count_nonzero(in_step & (tilt > tilt_max - 0.05)) > 10 and np.count_nonzero(in_step & (a[:, 7] > 0.5))
    # d̂ stays bounded (the DOB is told the command sent) and settles back after the step
    before = (t > t0 - 2.0) & (t < t0)
    after = t > t0 + sch.duration_s + 1.0
    dh0 = np.median(a[before, 4])
    assert np.max(a[in_step, 4]) < dh0 + 0.6
    assert abs(np.median(a[after, 4]) - dh0) < 0.15
    assert st.max_err_m < spec.abort_drift_m
    # the log: markers at the step's start and end and at every manoeuvre, and the
    # identify command finds the manoeuvres by itself in the whole flight's log
    mk = markers(tlog)
    excite = [(m.value, m.t_s) for m in mk if m.name == "EXCITE"]
    assert [v for v, _ in excite] == [1.0, 0.0]
    assert excite[0][1] == pytest.approx(t0, abs=0.002)
    axis_marks = [m.value for m in mk if m.name == "EXC_AXIS"]
    assert axis_marks == [1.0, 0.0] * 4 + [2.0, 0.0] * 4
    res = identify_logs([str(tlog)], n_draws=30)
    for ax in ("roll", "pitch"):
        got = res["axes"][ax]
        assert got["status"] == "ok", got.get("reason")
        # the four manoeuvres of the step (a take-off transient in the wind may add one)
        inside = [w for w in got["excitation"]["windows"] if t0 - 1.0 <= w["t0_s"] <= t0 + sch.duration_s]
        assert len(inside) == 4, got["excitation"]["description"]
        assert got["selection"]["candidates"][got["model"]["kind"]]["validation"]["nrmse"] < 0.3


@pytest.mark.timeout(300)
async def test_identify_step_drift_abort_holds_the_point_again() -> None:
    abort = {"type": "identify", "amplitude_deg": 4.0, "amplitude": "fixed", "abort_drift_m": 0.05, "fit": False}
    async with SitlProcess(wind="calm", seed=5, lockstep=True, gcs=False, extra_args=["--idle-s", "2"]) as sitl, \
            connect(sitl.client_url, watchdog_stop_s=WATCHDOG_STOP_S) as vehicle:
        ctrl = vehicle.loop.controller
        tau_cfg = ctrl.q_tau_s
        await run_mission(vehicle, parse_mission({"step": [{"type": "takeoff", "alt_m": 2.0, "settle_s": 3.0}]}))
        point = vehicle.loop.setpoint.position_ned_m
        # on_abort = "fail": the step fails, the mission stops with the reason
        with pytest.raises(FlightAborted) as ei:
            await run_mission(vehicle, parse_mission({"step": [abort]}))
        msg = str(ei.value)
        assert "step 1 (identify)" in msg and "drifted" in msg and "abort_drift_m = 0.05 m" in msg
        st = vehicle.steps[-1]
        assert st.name == "identify" and not st.completed and "drifted" in st.error
        # aborted early: within the first roll doublet, not at the end of the schedule
        assert st.duration_s < 3.0 + 1.0 + 1.0
        assert ctrl.excitation_rad == (0.0, 0.0) and ctrl.q_tau_s == pytest.approx(tau_cfg)
        # ... and the vehicle holds the point again
        hold = await vehicle.hold(6.0)
        pos = vehicle.position_ned_m
        assert pos is not None and math.dist(pos[:2], point[:2]) < 0.03
        assert hold.completed
        # on_abort = "continue": reported failed, the mission goes on
        steps = await run_mission(vehicle, parse_mission({"step": [{**abort, "on_abort": "continue"},
                                                                   {"type": "hold", "duration_s": 1.0}]}))
        assert [s.name for s in steps] == ["identify", "hold"]
        assert not steps[0].completed and "drifted" in steps[0].error and steps[1].completed
