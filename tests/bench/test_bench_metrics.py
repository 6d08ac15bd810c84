"""Bench metrics and report on synthetic arrays (closed forms, no SITL)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hexdob_gcs.bench.metrics import Trace, compute_metrics, find_steps, settling_time
from hexdob_gcs.bench.report import build_report, dumps, run_record, summarize, table
from hexdob_gcs.bench.scenarios import SUITE, load_scenario, load_suite
from hexdob_gcs.schema import ConfigError


def _trace(t: np.ndarray, pos_xy: np.ndarray, d_true: np.ndarray, d_hat: np.ndarray,
           dob_on: np.ndarray | None = None) -> Trace:
    n = len(t)
    pos = np.zeros((n, 3))
    pos[:, :2] = pos_xy
    pos[:, 2] = -10.0
    sp = np.zeros((n, 3))
    sp[:, 2] = -10.0
    return Trace(
        t_s=t, position_ned_m=pos, setpoint_ned_m=sp, d_hat_m_s2=d_hat, d_true_m_s2=d_true,
        u_r_m_s2=np.zeros((n, 2)), u_m_s2=np.zeros((n, 2)), tilt_cmd_deg=np.full(n, 5.0),
        tilt_actual_deg=np.full(n, 4.0), roll_deg=np.zeros(n), pitch_deg=np.zeros(n),
        thrust_norm=np.full(n, 0.4), saturated=np.zeros(n, bool),
        dob_on=np.ones(n, bool) if dob_on is None else dob_on,
    )


def test_rms_and_max_of_a_sine_after_warmup() -> None:
    t = np.arange(-2.0, 30.0, 0.01)
    x = 0.5 * np.sin(2 * np.pi * 0.5 * t)
    x[t < 5.0] = 10.0  # the warm-up must not count
    pos = np.stack([x, np.zeros_like(x)], axis=1)
    z = np.zeros((len(t), 2))
    m = compute_metrics(_trace(t, pos, z, z), warmup_s=5.0, has_dob=False)
    assert m.rms_xy_m == pytest.approx(0.5 / math.sqrt(2), rel=1e-3)
    assert m.max_xy_m == pytest.approx(0.5, rel=1e-3)
    assert m.track_mean_3d_m == pytest.approx(2 * 0.5 / math.pi, rel=1e-2)
    assert m.dhat_rms_err_m_s2 is None and m.settle_s is None
    assert m.tilt_max_deg == 5.0 and not m.saturated


def test_settling_of_a_first_order_estimate() -> None:
    # The shadow observer d̂0 = d (1 - exp(-t/tau)) reaches 10 % error at t = tau ln 10.
    tau = 0.25
    t = np.arange(0.0, 20.0, 0.001)
    d = np.tile([3.0, -4.0], (len(t), 1))
    dh0 = d * (1 - np.exp(-t / tau))[:, None]
    tr = _trace(t, np.zeros((len(t), 2)), d, d.copy())
    tr.d_hat0_m_s2 = dh0
    m = compute_metrics(tr, warmup_s=5.0, has_dob=True)
    assert m.settle_s == pytest.approx(tau * math.log(10), abs=0.15)
    assert m.settle_transient_s == pytest.approx(m.settle_s)  # running d̂ = d here
    assert m.n_steps == 1
    # raw norm (no smoothing): the closed form
    assert settling_time(t, dh0 - d, 0.0, 20.0, 5.0, smooth_s=0.0) == pytest.approx(tau * math.log(10), abs=2e-3)
    assert m.dhat_rms_err_m_s2 == pytest.approx(0.0, abs=1e-6)


def test_settling_when_the_dob_is_switched_on_mid_flight() -> None:
    t = np.arange(0.0, 20.0, 0.001)
    d = np.tile([0.0, 2.0], (len(t), 1))
    on = t >= 10.0
    tau = 0.1
    dh = np.where(on[:, None], d * (1 - np.exp(-np.clip(t - 10.0, 0, None) / tau))[:, None], 0.0)
    m = compute_metrics(_trace(t, np.zeros((len(t), 2)), d, dh, dob_on=on), warmup_s=5.0, has_dob=True)
    assert m.settle_s == pytest.approx(tau * math.log(10), abs=0.2)  # window bias < smooth_s/2


def test_noise_on_a_settled_estimate_is_not_unsettled() -> None:
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 30.0, 0.01)
    err = rng.normal(0.0, 0.04, (len(t), 2))
    err[t < 1.0] = 1.0
    assert settling_time(t, err, 0.0, 30.0, 0.87) < 1.5
    assert settling_time(t, err, 0.0, 30.0, 0.87, smooth_s=0.0) > 10.0


def test_steps_found_and_each_settles() -> None:
    t = np.arange(0.0, 30.0, 0.01)
    d = np.zeros((len(t), 2))
    d[t >= 10.0, 0] = 2.0
    d[t >= 20.0, 0] = -1.0
    steps = find_steps(t, d)
    assert [round(s[0], 1) for s in steps] == [9.9, 19.9]
    assert [round(s[1], 2) for s in steps] == [2.0, 3.0]
    # an estimate lagging 0.5 s settles 0.5 s (+ a window) after each step
    lag = 50
    dh = np.vstack([np.zeros((lag, 2)), d[:-lag]])
    assert settling_time(t, dh - d, 9.9, 19.9, 2.0, smooth_s=0.0) == pytest.approx(0.6, abs=0.02)
    # an estimate that never gets there: inf
    assert settling_time(t, d * 0.5, 9.9, 19.9, 2.0) == math.inf


def test_short_pulse_is_not_a_step() -> None:
    t = np.arange(0.0, 30.0, 0.01)
    d = np.zeros((len(t), 2))
    d[(t >= 10.0) & (t < 10.5), 0] = 2.0
    assert find_steps(t, d) == []


def test_slow_change_is_not_a_step() -> None:
    t = np.arange(0.0, 30.0, 0.01)
    d = np.stack([3.75 * np.sin(t) - 1.25, 2 * np.cos(0.7 * t)], axis=1)
    assert find_steps(t, d) == []


def test_report_json_is_strict_and_ratios_finite() -> None:
    runs = []
    for ctl, err in (("dob", 0.1), ("pid", 0.5), ("oracle", 0.08), ("pid-noi", 1.0)):
        for seed in (0, 1):
            metrics = {"rms_xy_m": err + 0.01 * seed, "max_xy_m": 2 * err, "track_mean_3d_m": err,
                       "dhat_rms_err_m_s2": 0.3 if ctl == "dob" else None, "settle_s": math.inf if ctl == "dob" else None,
                       "tilt_max_deg": 10.0, "saturated": False, "saturated_frac": 0.0}
            runs.append(run_record("thesis-sines", ctl, seed, metrics, tracking=False, sim_s=10.0, wall_s=2.0))
    runs.append(run_record("thesis-sines", "dob-thesis", 0, None, tracking=False, sim_s=0.0, wall_s=1.0, error="boom"))
    doc = build_report(runs, {"seeds": [0, 1]}, "test")
    text = dumps(doc)
    back = json.loads(text)
    s = {r["controller"]: r for r in back["summary"]}
    assert s["dob"]["ratio_to_pid"] == pytest.approx(0.105 / 0.505, rel=1e-4)
    assert s["pid"]["ratio_to_pid"] == pytest.approx(1.0)
    assert s["dob"]["settle_ok"] is False and s["dob"]["settle_s"] is None
    assert s["dob-thesis"]["n"] == 0 and s["dob-thesis"]["ratio_to_pid"] is None
    assert all(math.isfinite(r["ratio_to_oracle"]) for r in back["summary"] if r["n"])
    assert any(g["goal"] == "dob/pid thesis-sines" and g["met"] for g in back["goals"])
    assert "thesis-sines" in table(summarize(runs))


def test_suite_files_load_and_bad_names_are_clear() -> None:
    suite = load_suite()
    assert [s.name for s in suite] == list(SUITE)
    for s in suite:
        assert s.wind == s.name and s.warmup_s == 5.0
        assert s.start_ned_m == (0.0, 0.0, -10.0)
    f8 = load_scenario("fig8-wind")
    assert f8.tracking
    sp = f8.setpoint_at(math.pi / 2)
    assert sp.position_ned_m[0] == pytest.approx(1.25) and sp.position_ned_m[2] == pytest.approx(-10.0, abs=1e-9)
    with pytest.raises(ConfigError, match="known: calm"):
        load_scenario("no-such-wind")


def test_bad_scenario_file_names_the_key(tmp_path) -> None:
    p = tmp_path / "bad.toml"
    p.write_text('name = "x"\nwind = "calm"\nduration_s = -3\n')
    with pytest.raises(ConfigError, match="duration_s"):
        load_scenario(str(p))
