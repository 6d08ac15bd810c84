"""The DOB's model kept on the link measured now (hexdob_gcs.flight.linkmodel): a real
controller (the thesis vehicle's), a link whose measured round trip the test sets."""

from __future__ import annotations

import asyncio
import math
from types import SimpleNamespace
from typing import Any

import pytest

from hexdob_gcs.control.axis_sim import thesis_controller
from hexdob_gcs.control.stability import tau_min_delay
from hexdob_gcs.flight.linkmodel import FALL_HOLD_S, LinkModelKeeper, link_now


class FakeLink:
    def __init__(self) -> None:
        self.quality: Any = None

    def set(self, rtt_s: float, p95_s: float | None = None) -> None:
        self.quality = SimpleNamespace(rtt_s=rtt_s, rtt_p95_s=rtt_s if p95_s is None else p95_s, jitter_s=math.nan)

    def link_quality(self) -> Any:
        return self.quality


class Clock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def _keeper() -> tuple[LinkModelKeeper, FakeLink, Clock, list[tuple[str, str, int]]]:
    ctrl = thesis_controller("dob", 0.096)
    link, clock, reports = FakeLink(), Clock(), []
    keeper = LinkModelKeeper(ctrl, link, report=lambda k, t, s: reports.append((k, t, s)), clock=clock)
    return keeper, link, clock, reports


def test_no_measurement_changes_nothing() -> None:
    keeper, link, _, reports = _keeper()
    assert link_now(link) is None and asyncio.run(keeper.step()) is None and not reports
    link.quality = SimpleNamespace(rtt_s=math.nan, rtt_p95_s=math.nan, jitter_s=math.nan)
    assert asyncio.run(keeper.step()) is None
    link.quality = SimpleNamespace(rtt_s=0.08, rtt_p95_s=0.1, jitter_s=0.05)
    assert link_now(link) == pytest.approx((0.08, 0.02))  # the round trip's own spread
    link.quality = SimpleNamespace(rtt_s=0.01, rtt_p95_s=0.01, source="rtt-only")
    assert link_now(link) is None  # a sped-up SITL's clock: no delay on the vehicle's


def test_a_radio_link_is_modelled_at_once_and_a_step_in_it_too() -> None:
    keeper, link, clock, reports = _keeper()
    ctrl = keeper.controller
    link.set(0.080, 0.100)
    m = asyncio.run(keeper.step())
    assert m is not None and ctrl.model_delay_s == pytest.approx(0.080)
    assert ctrl.q_tau_s == m.q_tau_s >= 0.096 and ctrl.q_tau_s >= tau_min_delay(ctrl.analysis_delay_s)
    assert reports[-1][0] == "link" and "0 -> 80 ms" in reports[-1][1]
    link.set(0.240, 0.260)  # 20 -> 120 ms each way, mid-flight: taken at the next look
    assert asyncio.run(keeper.step()) is not None and ctrl.model_delay_s == pytest.approx(0.240)
    assert ctrl.q_tau_s >= tau_min_delay(ctrl.analysis_delay_s)
    # the delay falls back: only once it has held
    link.set(0.080, 0.100)
    assert asyncio.run(keeper.step()) is None and ctrl.model_delay_s == pytest.approx(0.240)
    clock.t += FALL_HOLD_S + 0.1
    assert asyncio.run(keeper.step()) is not None and ctrl.model_delay_s == pytest.approx(0.080)
    assert len(keeper.changes) == 3


def test_a_model_fitted_in_flight_is_the_new_base() -> None:
    keeper, link, _, _ = _keeper()
    ctrl = keeper.controller
    link.set(0.080, 0.090)
    asyncio.run(keeper.step())
    # an identification over this link fits the whole chain: 130 ms, and sets its own tau
    ctrl.set_model(ctrl.nominal, 0.130, 0.2, analysis_delay_s=0.06)
    assert asyncio.run(keeper.step()) is None  # same link: nothing to change
    assert keeper.base.model_delay_s == pytest.approx(0.130) and keeper.base.round_trip_s == pytest.approx(0.080)
    link.set(0.180, 0.190)
    asyncio.run(keeper.step())
    assert ctrl.model_delay_s == pytest.approx(0.230)  # the fit's chain + the extra 100 ms


def test_a_link_no_tau_can_fly_turns_the_dob_off_and_a_better_one_lets_it_in() -> None:
    ctrl = thesis_controller("dob", 0.096)
    link, clock, reports, held = FakeLink(), Clock(), [], []
    keeper = LinkModelKeeper(ctrl, link, report=lambda k, t, s: reports.append((k, t, s)),
                             inhibit=held.append, allow=lambda why: held.append(""), clock=clock)
    before = (ctrl.model_delay_s, ctrl.q_tau_s)
    link.set(3.0, 6.0)  # seconds of delay and spread
    assert asyncio.run(keeper.step()) is None
    assert (ctrl.model_delay_s, ctrl.q_tau_s) == before and held == [reports[-1][1].split(": ")[0] + ": no τ keeps "
                                                                    "the DOB stable"]
    assert "turned off" in reports[-1][1] and reports[-1][2] == 4
    link.set(0.08, 0.09)
    clock.t += FALL_HOLD_S + 0.1
    asyncio.run(keeper.step())  # a lower delay, held: measured again, the DOB back
    clock.t += FALL_HOLD_S + 0.1
    assert asyncio.run(keeper.step()) is not None and held[-1] == "" and ctrl.model_delay_s == pytest.approx(0.08)
