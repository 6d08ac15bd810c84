"""Telemetry coalescing and the braille plotting, from fixed numbers."""

from __future__ import annotations

import math

from hexdob_gcs.tui.backend import TelemetryHistory
from hexdob_gcs.tui.plot import BrailleCanvas, Series, nice_ceil, symmetric_range


def _push(h: TelemetryHistory, t: float, x: float = 0.0) -> None:
    h.push(t, (x, -x), (x, 0.0, 0.0), (0.1, 0.2), (0.3, 0.4), (x, 2 * x, -2.0))


def test_tui_history_keeps_at_most_keep_hz_of_250hz_telemetry() -> None:
    h = TelemetryHistory(window_s=4.0, keep_hz=25.0)
    for i in range(250 * 2):  # 2 s at 250 Hz
        _push(h, i / 250.0, float(i))
    v = h.view()
    assert 49 <= len(v.t_s) <= 51
    dts = [b - a for a, b in zip(v.t_s, v.t_s[1:], strict=False)]
    assert min(dts) >= 0.04 - 1e-9
    assert v.north_m[-1] == v.d_hat_x[-1] and v.east_m[-1] == 2 * v.north_m[-1]
    assert all(len(c) == len(v.t_s) for c in (v.true_x, v.true_y, v.u_r_x, v.u_y))


def test_tui_history_window_and_clock_reset() -> None:
    h = TelemetryHistory(window_s=1.0, keep_hz=10.0)
    for i in range(100):
        _push(h, i * 0.1)
    assert len(h.view().t_s) == 11  # one window of 10 Hz, both ends
    _push(h, 0.5)  # vehicle clock went back (SITL restarted): history starts over
    assert h.view().t_s == (0.5,)
    h2 = TelemetryHistory()
    h2.push(0.0, (0.0, 0.0), None, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0, 0.0))
    assert math.isnan(h2.view().true_x[0])  # no truth (not a SITL): NaN, not 0


def test_tui_braille_dots_and_gaps() -> None:
    c = BrailleCanvas(2, 1, (0.0, 3.0), (0.0, 3.0))  # 4 × 4 dots
    c.plot(Series([0.0], [3.0], "x"))  # top-left dot
    c.plot(Series([3.0], [0.0], "x"))  # bottom-right dot
    line = c.lines()[0].plain
    assert line == chr(0x2800 + 0x01) + chr(0x2800 + 0x80)
    c2 = BrailleCanvas(2, 1, (0.0, 3.0), (0.0, 3.0))
    c2.plot(Series([0.0, math.nan, 3.0], [0.0, 1.0, 0.0], "x"))  # NaN breaks the line
    assert c2.lines()[0].plain == chr(0x2800 + 0x40) + chr(0x2800 + 0x80)
    c3 = BrailleCanvas(2, 1, (0.0, 3.0), (0.0, 3.0))
    c3.plot(Series([0.0, 3.0], [0.0, 0.0], "x"))  # a line along the bottom row
    assert c3.lines()[0].plain == chr(0x2800 + 0xC0) * 2


def test_tui_axis_ranges_do_not_breathe() -> None:
    assert nice_ceil(0.42) == 0.5 and nice_ceil(1.2) == 2.0 and nice_ceil(2.1) == 2.5
    assert symmetric_range([0.01, -0.02], 0.2) == (-0.2, 0.2)
    assert symmetric_range([3.1, math.nan], 0.2) == (-5.0, 5.0)
