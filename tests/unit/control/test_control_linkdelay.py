"""The DOB's model re-targeted to the link measured now (hexdob_gcs.control.linkdelay)."""

from __future__ import annotations

import math

import pytest

from hexdob_gcs.control.linkdelay import (
    LINK_ESTIMATE_SHARE,
    LINK_MARGIN,
    LinkModel,
    retarget,
    worth_retargeting,
)
from hexdob_gcs.control.stability import hinf_delay, tau_min_delay, tau_recommended_delay

#: The shipped thesis model on the bundled SITL: thesis form, Td 0.1 s, τ 0.096 s, loopback.
THESIS = LinkModel(model_delay_s=0.0, analysis_delay_s=0.1, q_tau_s=0.096, round_trip_s=0.0, jitter_s=0.0)


def test_the_same_link_changes_nothing() -> None:
    assert retarget(THESIS, 0.0, 0.0) == THESIS


def test_a_radio_is_modelled_and_its_spread_budgeted_in_tau() -> None:
    m = retarget(THESIS, 0.080, 0.020)  # 40 ms each way, ±10 ms
    assert m.model_delay_s == pytest.approx(0.080)
    assert m.analysis_delay_s == pytest.approx(0.1 + 0.020 + LINK_ESTIMATE_SHARE * 0.080)
    # the spread uses the model's margin (0.5 -> 0.62), within LINK_MARGIN: τ kept
    assert hinf_delay(m.analysis_delay_s, THESIS.q_tau_s) < LINK_MARGIN and m.q_tau_s == THESIS.q_tau_s
    assert m.q_tau_s > tau_min_delay(m.analysis_delay_s) == m.tau_min_s
    # a cellular link's spread takes it beyond: τ raised to keep LINK_MARGIN, far from the bound
    c = retarget(THESIS, 0.200, 0.060)
    assert c.q_tau_s == tau_recommended_delay(c.analysis_delay_s, margin=LINK_MARGIN) > THESIS.q_tau_s
    assert hinf_delay(c.analysis_delay_s, c.q_tau_s) <= LINK_MARGIN + 0.01 and c.q_tau_s > 1.5 * c.tau_min_s


def test_from_a_model_fitted_over_a_slow_link_a_faster_one_models_less() -> None:
    fitted = LinkModel(0.150, 0.09, 0.15, round_trip_s=0.120, jitter_s=0.010)
    m = retarget(fitted, 0.020, 0.005)
    assert m.model_delay_s == pytest.approx(0.050)
    assert m.q_tau_s >= fitted.q_tau_s  # τ never falls below the one fitted
    assert retarget(fitted, 0.0, 0.0).model_delay_s == pytest.approx(0.030)
    assert retarget(LinkModel(0.01, 0.1, 0.1, 0.05, 0.0), 0.0, 0.0).model_delay_s == 0.0  # never negative


def test_bad_measurements_are_refused() -> None:
    for rt, jit in ((math.nan, 0.0), (-0.01, 0.0), (0.05, math.inf)):
        with pytest.raises(ValueError, match="_s = "):
            retarget(THESIS, rt, jit)


def test_only_a_real_change_is_worth_it() -> None:
    flown = retarget(THESIS, 0.080, 0.020)
    assert not worth_retargeting(flown, 0.085, 0.020)  # 5 ms: noise
    assert not worth_retargeting(flown, 0.090, 0.025)  # 10 ms < 15 % of 80 ms
    assert worth_retargeting(flown, 0.120, 0.020)
    assert worth_retargeting(flown, 0.040, 0.020)
    assert worth_retargeting(flown, 0.080, 0.040)  # the spread grew
    assert not worth_retargeting(flown, math.nan, 0.0)
    assert worth_retargeting(THESIS, 0.012, 0.0) and not worth_retargeting(THESIS, 0.008, 0.0)
    # a time-division radio: its round trip swings by a window from one answer to the next
    tdm = retarget(THESIS, 0.110, 0.150)
    assert not worth_retargeting(tdm, 0.170, 0.150) and not worth_retargeting(tdm, 0.085, 0.140)
    assert worth_retargeting(tdm, 0.250, 0.150)  # a real change of the delay
    assert not worth_retargeting(tdm, 0.110, 0.170) and worth_retargeting(tdm, 0.110, 0.200)
