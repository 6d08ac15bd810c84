"""The model guard never fires on the public wind suite where the model fits: the
scenarios that make d̂ move most (tether pulls, the figure-8 in wind, moderate
turbulence, the gust), flown in the in-process engine with another seed than the
bench's, take-off included, replayed through the detector the live guard runs.

The whole suite, every DOB controller and several seeds: ``python -m
hexdob_gcs.bench.guardcheck --seeds 3`` (its figures are in the guard's closing note)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hexdob_gcs.bench.guardcheck import fly_suite, main, replay_file
from hexdob_gcs.bench.metrics import Trace

pytestmark = [pytest.mark.integration]


def test_the_hardest_scenarios_never_trip_the_guard() -> None:
    runs = fly_suite([4], ["tether-pull", "fig8-wind", "dryden-moderate", "gust-1cos"], ("dob",), duration_s=25.0)
    assert len(runs) == 4
    for r in runs:
        assert r.trips_t_s == [], r
        assert r.peak_score < 0.8, r  # the counting score; 1 trips
        assert r.ring_max_m_s2 < 1.8, r  # alone, a ring counts from 2 m/s2


def test_a_saved_trace_of_a_ringing_dob_trips_in_replay(tmp_path: Path) -> None:
    n = 1500
    t = np.arange(n) * 0.01
    ring = np.c_[3.0 * np.sin(2 * np.pi * 0.8 * t), np.zeros(n)]
    z3, z2 = np.zeros((n, 3)), np.zeros((n, 2))
    tr = Trace(t, z3, z3, ring, z2, z2, z2, np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n),
               np.abs(ring[:, 0]) > 1.5, np.ones(n, dtype=bool))
    tr.save(str(tmp_path / "steady-5_dob_0.npz"))
    r = replay_file(tmp_path / "steady-5_dob_0.npz")
    assert r is not None and r.trips_t_s and r.trips_t_s[0] < 4.0
    assert main(["--traces", str(tmp_path)]) == 1  # a trip is the command's failure
