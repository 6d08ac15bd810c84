"""Bad input to the identification core: refused with the reason, never a model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from synth import fly, lag

from hexdob_gcs.control import identify as idf


def test_no_excitation_is_refused_saying_what_was_found() -> None:
    rng = np.random.default_rng(1)
    f = fly(*lag(0.2), 0.1, rng=rng, exc_count=0, wind_m_s2=0.05)
    data = idf.resample_many([(f.t_cmd_s, f.cmd_rad, f.t_att_s, f.att_rad)])
    with pytest.raises(idf.IdentifyError) as ei:
        idf.find_excitation(data)
    msg = str(ei.value)
    assert ei.value.problem == "excitation"
    assert "0 manoeuvre(s)" in msg and "need at least 2 manoeuvres" in msg and "deg" in msg


def test_gaps_split_the_data_instead_of_bridging() -> None:
    rng = np.random.default_rng(2)
    f = fly(*lag(0.2), 0.1, rng=rng, duration_s=40.0, exc_count=8)
    keep = (f.t_att_s < 15.0) | (f.t_att_s > 15.5)  # a 0.5 s hole in the attitude stream
    data = idf.resample(f.t_cmd_s, f.cmd_rad, f.t_att_s[keep], f.att_rad[keep])
    assert len(data.segments) == 2 and len(data.gaps) == 1
    assert data.gaps[0].stream == "response" and data.gaps[0].length_s == pytest.approx(0.51, abs=0.02)
    a, b = data.segments
    assert a.t_s[-1] <= 15.0 + 1e-9 and b.t0_s >= 15.5
    # a hole of 3 samples is interpolated over (not a gap)
    keep2 = np.ones(f.t_att_s.size, bool)
    keep2[1500:1503] = False
    assert len(idf.resample(f.t_cmd_s, f.cmd_rad, f.t_att_s[keep2], f.att_rad[keep2]).segments) == 1


def test_data_too_short_after_gaps_is_refused() -> None:
    rng = np.random.default_rng(3)
    f = fly(*lag(0.2), 0.1, rng=rng, duration_s=12.0)
    keep = (np.arange(f.t_att_s.size) % 300) < 150  # 1.5 s on, 1.5 s off
    with pytest.raises(idf.IdentifyError) as ei:
        idf.resample(f.t_cmd_s, f.cmd_rad, f.t_att_s[keep], f.att_rad[keep])
    assert ei.value.problem == "short" and "gap(s)" in str(ei.value)


def test_non_monotonic_time_names_the_sample() -> None:
    t = np.arange(0, 20, 0.01)
    u = np.zeros_like(t)
    tb = t.copy()
    tb[700:] -= 3.0  # a second boot
    with pytest.raises(idf.IdentifyError) as ei:
        idf.resample(t, u, tb, u)
    assert ei.value.problem == "time"
    assert "sample 700" in str(ei.value) and "response" in str(ei.value)
    with pytest.raises(idf.IdentifyError, match="not finite"):
        idf.resample(np.array([0.0, np.nan, 1.0]), np.zeros(3), t, u)


def test_mismatched_arrays_are_refused() -> None:
    with pytest.raises(idf.IdentifyError) as ei:
        idf.resample(np.arange(10.0), np.zeros(9), np.arange(10.0), np.zeros(10))
    assert ei.value.problem == "data"


def test_small_doublets_below_the_threshold_are_not_excitation() -> None:
    rng = np.random.default_rng(4)
    f = fly(*lag(0.2), 0.1, rng=rng, exc_amp_rad=math.radians(0.2), wind_m_s2=0.02)
    data = idf.resample_many([(f.t_cmd_s, f.cmd_rad, f.t_att_s, f.att_rad)])
    with pytest.raises(idf.IdentifyError, match="no usable excitation"):
        idf.find_excitation(data)
