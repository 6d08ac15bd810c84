"""Compute-figure helpers: /proc readings, percentiles, the headless plant speed."""

from __future__ import annotations

import math
import os

import numpy as np
import pytest

from hexdob_gcs.bench.compute import format_compute, pct, plant_speed, proc_cpu_s, proc_mem_mb


def test_proc_readings_of_this_process() -> None:
    t0 = proc_cpu_s(os.getpid())
    x = 0.0
    for i in range(200_000):
        x += math.sqrt(i)
    assert proc_cpu_s("self") >= t0
    m = proc_mem_mb("self")
    assert 5.0 < m["rss_mb"] <= m["peak_mb"] < 4000.0


def test_percentiles_in_ms_drop_nan() -> None:
    p = pct(np.array([0.001] * 99 + [0.010, math.nan]))
    assert p["n"] == 100
    assert p["p50"] == pytest.approx(1.0)
    assert p["max"] == pytest.approx(10.0)
    assert pct([])["n"] == 0


def test_plant_speed_is_positive_and_formatted() -> None:
    sp = plant_speed(sim_s=0.5)
    assert sp["physics_hz"] == 1000 and sp["speed_x"] > 0.5
    text = format_compute({"cases": [{"backend": "pymavlink", "rate_hz": 250.0, "clock": "vehicle",
                                      "error": "boom"}], "plant_speed": sp, "soak": None})
    assert "FAILED: boom" in text and "plant headless" in text
