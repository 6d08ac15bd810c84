"""identify on recorded flights (tests/data, made by tests/data/record_identify_fixtures.py;
no SITL here): two logs of one flight give the same model within their intervals.

- ``px4_identify.ulg`` (PX4's own ULog, PX4 SITL with SIH) and ``px4_identify.tlog`` (the
  app's tlog of the same flight): the command is PX4's ``vehicle_attitude_setpoint`` in
  one and the app's SET_ATTITUDE_TARGET mapped to the vehicle clock in the other.
- ``mavproxy_identify.tlog`` (written by MAVProxy between the app and the bundled SITL)
  and ``app_identify.tlog`` (the app's own tlog of that flight).

Agreement: for every fitted parameter (delay, gain, ωn, ζ or T) the two 95 % bootstrap
intervals overlap. Each interval is its own log's estimate with its own noise (different
command streams, time stamps and data spans), so neither point is the truth the other
must contain; overlapping intervals is the test that two estimates of one quantity are
consistent. The bootstrap is seeded, so the result is the same on every run.
"""

from __future__ import annotations

import math
from functools import cache
from pathlib import Path
from typing import Any

import pytest

from hexdob_gcs.identify.pipeline import identify_logs

DATA = Path(__file__).resolve().parents[2] / "data"
PAIRS = {
    "px4": ("px4_identify.ulg", "px4_identify.tlog"),
    "mavproxy": ("mavproxy_identify.tlog", "app_identify.tlog"),
}
FILES = [f for pair in PAIRS.values() for f in pair]
DRAWS = 100


@cache
def _identify(name: str) -> dict[str, Any]:
    return identify_logs([str(DATA / name)], n_draws=DRAWS, seed=0)


def test_fixtures_are_committed_and_small() -> None:
    for name in FILES:
        p = DATA / name
        assert p.is_file(), f"{p} missing: run tests/data/record_identify_fixtures.py"
        assert 10_000 < p.stat().st_size < 5_000_000, (name, p.stat().st_size)


@pytest.mark.parametrize("name", FILES)
def test_each_log_fits_both_axes_with_a_plausible_delay(name: str) -> None:
    res = _identify(name)
    fmt = res["logs"][0]["format"]
    assert fmt == ("ulog" if name.endswith(".ulg") else "tlog")
    for ax in ("roll", "pitch"):
        a = res["axes"][ax]
        assert a["status"] == "ok", a.get("reason")
        m = a["model"]
        # the identify step's four doublets on this axis were found
        assert a["excitation"]["manoeuvres"] >= 4, a["excitation"]["description"]
        assert 0.005 < m["delay_s"] < 0.2, m
        assert 0.8 < m["gain"] < 1.2, m
        iv = a["intervals"]
        assert iv["delay_s"]["low"] <= m["delay_s"] <= iv["delay_s"]["high"]
        assert a["selection"]["candidates"][m["kind"]]["validation"]["nrmse"] < 0.3
        assert math.isfinite(a["tau"]["thesis"]["tau_recommended_s"])


def _disagreements(a: dict[str, Any], b: dict[str, Any]) -> list[str]:
    """Parameters whose 95 % intervals do not overlap (both axes), as readable lines."""
    out = []
    for ax in ("roll", "pitch"):
        ma, mb = a["axes"][ax]["model"], b["axes"][ax]["model"]
        if ma["kind"] != mb["kind"]:
            out.append(f"{ax}: model {ma['kind']} vs {mb['kind']}")
            continue
        ia, ib = a["axes"][ax]["intervals"], b["axes"][ax]["intervals"]
        assert set(ia) == set(ib) and {"delay_s", "gain"} <= set(ia), (ia, ib)
        for k in ia:
            lo_a, hi_a, lo_b, hi_b = ia[k]["low"], ia[k]["high"], ib[k]["low"], ib[k]["high"]
            if hi_a < lo_b or hi_b < lo_a:
                out.append(f"{ax} {k}: [{lo_a:.4g}, {hi_a:.4g}] vs [{lo_b:.4g}, {hi_b:.4g}]")
    return out


def test_px4_ulog_and_the_apps_tlog_of_the_flight_agree_within_their_intervals() -> None:
    ulg, tlog = (_identify(n) for n in PAIRS["px4"])
    assert ulg["logs"][0]["command_source"].startswith("vehicle_attitude_setpoint")
    assert tlog["logs"][0]["command_source"].startswith("SET_ATTITUDE_TARGET")
    assert _disagreements(ulg, tlog) == []


def test_mavproxy_tlog_and_the_apps_tlog_of_the_flight_agree_within_their_intervals() -> None:
    mp, app = (_identify(n) for n in PAIRS["mavproxy"])
    # MAVProxy's log holds the app's targets as MAVProxy received them, and not the app's
    # controller records: the reader still takes the targets as the command
    assert mp["logs"][0]["command_source"].startswith("SET_ATTITUDE_TARGET")
    assert _disagreements(mp, app) == []


def test_a_fit_no_tau_can_keep_the_margin_for_is_refused_with_exit_2(
        monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]) -> None:
    # seen with MAVProxy's 4 Hz streams: the fit's region is so wide that no tau up to 100 s
    # keeps ||dQ||inf under the margin; that is a refusal naming the axis, not a traceback
    from hexdob_gcs.cli import main
    from hexdob_gcs.control import robust

    def no_tau(*a: object, **k: object) -> object:
        raise ValueError("no tau up to 100.0 s gives ||dQ||inf < 0.5")

    monkeypatch.setattr(robust, "tau_for_delta", no_tau)
    rc = main(["identify", str(DATA / "px4_identify.tlog"), "--draws", "20", "--json"])
    err = capsys.readouterr().err
    assert rc == 2, err  # every axis refused: no model at all
    assert "no Q-filter tau keeps ||dQ||inf <= 0.5" in err and "larger --margin" in err
