"""The model guard's wiring (hexdob_gcs.flight.guard): raise τ, then switch the DOB off,
report, and never break the loop. A real controller, a vehicle and loop reduced to what
the guard touches."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

from hexdob_gcs.config import ControllerConfig, VehicleConfig
from hexdob_gcs.flight import guard as model_guard
from hexdob_gcs.flight.excite import safe_tau_s
from hexdob_gcs.flight.loop import LoopSample, Watchdog
from hexdob_gcs.named_controllers import make_controller
from hexdob_gcs.types import ControlDiagnostics, Setpoint

DT = 0.01


class _Loop:
    def __init__(self, controller: Any) -> None:
        self.controller = controller
        self.listeners: list[Callable[[LoopSample], None]] = []

    def add_sample_listener(self, cb: Callable[[LoopSample], None]) -> Callable[[], None]:
        self.listeners.append(cb)
        return lambda: self.listeners.remove(cb)


class _Vehicle:
    """What the guard uses of :class:`hexdob_gcs.flight.vehicle.Vehicle`."""

    def __init__(self, controller: Any) -> None:
        self.loop = _Loop(controller)
        self.dob_inhibited = ""
        self.reports: list[tuple[str, str, int]] = []

    def report(self, kind: str, text: str, severity: int = 6) -> None:
        self.reports.append((kind, text, severity))

    def inhibit_dob(self, reason: str, severity: int = 5) -> None:
        self.dob_inhibited = reason
        self.loop.controller.set_dob_enabled(False)
        self.report("model", reason, severity)


def _controller(name: str = "dob") -> Any:
    return make_controller(name, VehicleConfig(), ControllerConfig(), DT)


def _sample(t_s: float, d_hat: tuple[float, float], sat: bool, dob: bool = True) -> LoopSample:
    diag = ControlDiagnostics((0.0, 0.0), (0.0, 0.0), d_hat, 30.0 if sat else 5.0, 0.5, sat, False, dob)
    return LoopSample(t_s=t_s, state=None, setpoint=Setpoint((0.0, 0.0, -10.0)), target=None, diag=diag,
                      truth=None, period_s=DT, latency_s=math.nan, watchdog=Watchdog.OK)


def _ringing(vehicle: _Vehicle, seconds: float, t0: float = 0.0, amp: float = 4.0) -> None:
    for i in range(int(seconds / DT)):
        t = t0 + i * DT
        d = amp * math.sin(2 * math.pi * 0.8 * t)
        sample = _sample(t, (d, -0.5 * d), abs(d) > 0.5 * amp, vehicle.loop.controller.dob_enabled)
        for cb in list(vehicle.loop.listeners):
            cb(sample)


def test_a_ringing_dob_gets_a_slower_tau_then_is_switched_off_and_reported() -> None:
    ctrl = _controller()
    v = _Vehicle(ctrl)
    tau0 = ctrl.q_tau_s
    actions: list[tuple[str, str]] = []
    remove = model_guard.install(v, on_action=lambda what, text: actions.append((what, text)))
    _ringing(v, 4.0)
    # first the τ the identification step flies an unknown model with
    want = safe_tau_s(_controller(), model_guard.SAFE_DELAY_S)
    assert want is not None and want > tau0
    assert [a for a, _ in actions] == ["tau"] and ctrl.q_tau_s == pytest.approx(want)
    assert ctrl.dob_enabled and not v.dob_inhibited
    kind, text, sev = v.reports[0]
    assert kind == "guard" and text.startswith("model guard: tau ") and "re-identify" in text and sev == 4
    # still ringing: the DOB goes off (inhibited: later steps cannot bring it back)
    _ringing(v, 5.0, t0=4.0)
    assert [a for a, _ in actions] == ["tau", "off"]
    assert v.dob_inhibited.startswith("model guard: DOB off") and not ctrl.dob_enabled
    assert "press i" in v.dob_inhibited and "fly --identify" in v.dob_inhibited
    assert sum(1 for k, _, _ in v.reports if k == "model") == 1
    # nothing more while it is off
    _ringing(v, 3.0, t0=9.0)
    assert len(actions) == 2
    remove()
    assert v.loop.listeners == []


def test_allowed_again_the_dob_is_watched_afresh() -> None:
    ctrl = _controller()
    v = _Vehicle(ctrl)
    model_guard.install(v)
    _ringing(v, 10.0)
    assert v.dob_inhibited
    v.dob_inhibited = ""  # Vehicle.allow_dob after a new model
    ctrl.set_dob_enabled(True)
    _ringing(v, 3.0, t0=10.0, amp=0.3)  # the new model holds: quiet
    assert [k for k, _, _ in v.reports] == ["guard", "model"]
    _ringing(v, 5.0, t0=13.0)  # it rings again: τ is already slow, so the DOB goes off at once
    assert [k for k, _, _ in v.reports] == ["guard", "model", "model"]


def test_quiet_wind_is_left_alone() -> None:
    ctrl = _controller()
    v = _Vehicle(ctrl)
    model_guard.install(v)
    rng = np.random.default_rng(3)
    for i in range(6000):
        t = i * DT
        d = 3.0 + 2.0 * math.sin(2 * math.pi * 0.1 * t) + 0.2 * float(rng.standard_normal())
        for cb in v.loop.listeners:
            cb(_sample(t, (d, 0.5), False))
    assert v.reports == [] and ctrl.q_tau_s == _controller().q_tau_s


def test_no_dob_no_guard_and_a_failure_switches_the_guard_off_not_the_loop(caplog: pytest.LogCaptureFixture) -> None:
    assert model_guard.install(_Vehicle(_controller("pid")))() is None
    assert _Vehicle(_controller("pid")).loop.listeners == []
    ctrl = _controller()
    v = _Vehicle(ctrl)
    model_guard.install(v)

    def broken(*a: Any, **k: Any) -> None:
        raise RuntimeError("boom")

    v.report = broken  # type: ignore[method-assign]
    _ringing(v, 4.0)  # trips, the report fails: no exception reaches the loop
    assert "model guard failed" in caplog.text
    n = caplog.text.count("model guard failed")
    _ringing(v, 5.0, t0=4.0)
    assert caplog.text.count("model guard failed") == n  # logged once, then off


def test_fly_summary_shows_the_guard_line() -> None:
    from hexdob_gcs.cli.fly import format_summary

    st = {"index": 0, "name": "hold", "dob": True, "duration_s": 10.0, "rms_horizontal_error_m": 0.01,
          "max_horizontal_error_m": 0.02, "dhat_mean_m_s2": [0.1, 0.0], "dhat_max_m_s2": 1.0,
          "dhat_rms_error_vs_truth_m_s2": None, "max_tilt_deg": 10.0, "completed": True, "error": ""}
    text = "model guard: DOB off, the cascade holds alone: ...; re-identify: press i in the console, or fly --identify"
    out = format_summary({"mission": "m", "steps": [st], "events": [{"kind": "model", "text": text},
                                                                     {"kind": "mode", "text": "A -> B"}]})
    assert text in out.splitlines() and "A -> B" not in out
