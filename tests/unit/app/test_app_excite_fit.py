"""autoid's fit and checks on synthetic flights with a known inner loop (no SITL: the
worker function itself, as the worker process runs it)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import signal

from hexdob_gcs.config import load_controller_config, load_vehicle_config
from hexdob_gcs.flight import autoid
from hexdob_gcs.flight.excite import Schedule
from hexdob_gcs.flight.mission import ExciteSpec
from hexdob_gcs.named_controllers import make_controller

DT = 0.01


def _recording(spec: ExciteSpec, *, t_s: float = 0.16, delay_s: float = 0.12, noise_deg: float = 0.05,
               sway_deg: float = 0.0, seed: int = 0) -> dict[str, list[float]]:
    """Doublets through K/(T s + 1)·e^(−s·Td) (ZOH at the loop period), with noise and, if
    asked, a slow sway of both command and response (what a wind compensation adds)."""
    rng = np.random.default_rng(seed)
    sch = Schedule.of(spec)
    t = np.arange(0.0, sch.duration_s, DT)
    exc = np.array([sch.at(x) for x in t])
    # near the top of thesis-sines' band (0.31 Hz): what the trend filter lets through
    sway = np.radians(sway_deg) * np.sin(2 * math.pi * 0.28 * t[:, None] + np.array([[0.0, 1.0]]))
    cmd = exc + sway
    a, b, c, d, _ = signal.cont2discrete(signal.tf2ss([1.0], [t_s, 1.0]), DT, method="zoh")
    n = int(round(delay_s / DT))
    out: dict = {"t_s": (100.0 + t).tolist()}
    # the step's markers, as excite() gives them (EXCITE, EXC_AXIS at each manoeuvre)
    marks = [[100.0, "EXCITE", 1.0]]
    for m in sch.manoeuvres:
        marks += [[100.0 + m.t0_s, "EXC_AXIS", 1.0 if m.axis == "roll" else 2.0], [100.0 + m.t1_s, "EXC_AXIS", 0.0]]
    out["markers"] = marks + [[100.0 + t[-1], "EXCITE", 0.0]]
    for i, ax in enumerate(("roll", "pitch")):
        u = np.concatenate([np.zeros(n), cmd[:-n, i]]) if n else cmd[:, i]
        y = signal.dlsim((a, b, c, d, DT), u)[1][:, 0]
        out[f"{ax}_cmd"] = cmd[:, i].tolist()
        out[ax] = (y + np.radians(noise_deg) * rng.standard_normal(t.size)).tolist()
    return out


def _payload(rec, *, spec: ExciteSpec, n_draws: int = 20) -> dict:
    ctrl = make_controller("dob", load_vehicle_config(None), load_controller_config(None), DT)
    snap = autoid.controller_snapshot(ctrl, 0.5)
    return {"recording": rec, "axes": ["roll", "pitch"], "controller": snap,
            "options": {"seed": 0, "n_draws": n_draws, "level": 0.95}}


def test_the_controller_configs_hinf_margin_reaches_the_controller() -> None:
    # identify_in_flight proposes tau for ctrl.margin (the config's hinf_margin)
    import dataclasses

    cfg = dataclasses.replace(load_controller_config(None), hinf_margin=0.7)
    assert make_controller("dob", load_vehicle_config(None), cfg, DT).margin == 0.7
    assert make_controller("dob", load_vehicle_config(None), load_controller_config(None), DT).margin == 0.5


SPEC = ExciteSpec(repetitions=4, settle_s=2.5)


@pytest.fixture(scope="module")
def clean_fit() -> dict:
    return autoid.fit_and_assess(_payload(_recording(SPEC), spec=SPEC))


def test_app_excite_fit_finds_the_loop_passes_the_checks_and_proposes_a_safe_tau(clean_fit) -> None:
    out = clean_fit
    json.dumps(out, allow_nan=False)  # what the worker prints: strict JSON
    assert "error" not in out
    checks = {c["name"]: c for c in out["checks"]}
    assert set(checks) == {"fit", "held-out NRMSE", "delay interval", "coherence", "tau bound",
                           "robust margin", "full loop"}
    assert all(c["ok"] for c in checks.values()), checks
    for ax in ("roll", "pitch"):
        m = out["models"][ax]
        assert m["kind"] in ("lag", "second-order")
        assert m["delay_s"] == pytest.approx(0.12, abs=0.01)
        lo, hi = m["intervals"]["delay_s"]
        assert lo - 0.002 <= 0.12 <= hi + 0.002
        assert m["manoeuvres"] == 4
    c = out["proposal"]["controller"]
    assert c["model_delay_s"] == pytest.approx(0.12, abs=0.01)
    after, before = out["after"], out["before"]
    # the fitted region is within the margin at the new tau; the configured DOB (eq. 2.18
    # with the thesis gains, no modelled delay) is compared with the same fitted plant
    assert after["hinf_q"] <= 0.5 + 0.02 and after["hinf_full_loop"] < 1.0
    assert before["q_tau_s"] == pytest.approx(0.096, abs=1e-3) and before["hinf_q"] > after["hinf_q"]
    assert after["q_tau_s"] >= after["tau_min_s"] and after["q_tau_s"] >= after["tau_min_full_loop_s"]
    assert out["identify"]["recommendation"]["controller"] == c


def test_app_excite_fit_sees_through_a_slow_sway_of_the_closed_loop() -> None:
    # ±3 deg of sway at 0.28 Hz in the command, and so in the response (a sine wind's
    # compensation), hides 4 deg doublets from the excitation finder; the step's markers
    # say when they were flown, and the fit (no filtering: the sway is in the command it
    # simulates) finds the loop
    rec = _recording(SPEC, sway_deg=3.0, seed=1)
    payload = _payload(rec, spec=SPEC)
    unmarked = autoid.fit_and_assess({**payload, "recording": {**rec, "markers": []}})
    marked = autoid.fit_and_assess(payload)
    assert "error" not in marked
    for ax in ("roll", "pitch"):
        assert marked["models"][ax]["delay_s"] == pytest.approx(0.12, abs=0.01)
        assert marked["models"][ax]["manoeuvres"] == 4
    assert "error" in unmarked and "no usable excitation" in unmarked["error"]["reason"]  # the same data


def test_app_excite_fit_never_raises_a_fit_with_no_tau_is_a_result() -> None:
    # a payload the fit cannot use at all, and one whose worker blows up: results, not tracebacks
    out = autoid.fit_and_assess({"controller": {}, "options": {}, "axes": ["roll"], "recording": {}})
    assert out["error"]["problem"] == "fit" and "fit failed" in out["error"]["reason"]
    json.dumps(out, allow_nan=False)
    res = {"axes": {"roll": {"status": "refused", "problem": "margin", "reason": "no tau up to 100 s"}},
           "recommendation": None}
    assert "no tau up to 100 s" in autoid.no_tau_reason(res)
    r = autoid.AutoIdResult("no tau", f"{autoid.NO_TAU} (roll: no tau up to 100 s)")
    assert "flying the cascade alone" in "\n".join(r.lines()) and r.snippet() is None


def test_app_excite_fit_refuses_a_too_small_excitation_and_says_why() -> None:
    spec = ExciteSpec(amplitude_deg=0.3, repetitions=4, settle_s=2.5)
    out = autoid.fit_and_assess(_payload(_recording(spec, noise_deg=0.1), spec=spec))
    assert "error" in out and out["error"]["problem"] == "excitation"
    assert "no usable excitation" in out["error"]["reason"]


def test_app_excite_fit_refuses_a_noisy_fit_on_its_checks() -> None:
    spec = ExciteSpec(amplitude_deg=1.2, repetitions=3, settle_s=2.5)
    out = autoid.fit_and_assess(_payload(_recording(spec, noise_deg=0.8, seed=3), spec=spec))
    assert "error" not in out
    failed = {c["name"] for c in out["checks"] if not c["ok"]}
    assert failed & {"held-out NRMSE", "delay interval", "coherence"}, out["checks"]
    r = autoid.AutoIdResult("refused", "failed check(s): " + ", ".join(sorted(failed)), checks=out["checks"],
                            models=out["models"], before=out["before"], after=out["after"],
                            identify=out["identify"])
    text = "\n".join(r.lines())
    assert "NOT APPLIED" in text and "FAILED" in text
    assert r.snippet() is None  # nothing to save from a refused fit


def test_app_excite_passed_fit_gives_a_snippet_the_next_flight_loads(clean_fit, tmp_path) -> None:
    out = clean_fit
    r = autoid.AutoIdResult("passed", "all checks passed", checks=out["checks"], models=out["models"],
                            before=out["before"], after=out["after"], identify=out["identify"])
    p = tmp_path / "model.toml"
    p.write_text(r.snippet() or "", encoding="utf-8")
    cfg = load_controller_config(["configs/controller.toml", str(p)])
    c = out["proposal"]["controller"]
    assert cfg.nominal_model == c["nominal_model"]
    assert cfg.model_delay_s == pytest.approx(c["model_delay_s"])
    assert cfg.q_tau_s == pytest.approx(c["q_tau_s"])
    lines = "\n".join(r.lines())
    assert "identify roll:" in lines and "Td 12" in lines and "PASSED" in lines
    d = r.as_dict()
    assert d["status"] == "passed" and not d["applied"] and d["lines"] == r.lines()


async def test_app_excite_fit_worker_process_gives_the_same_result_as_in_process(clean_fit) -> None:
    # what runs against a real-time vehicle: the same payload through the worker process
    # (python -c … runpy hexdob_gcs.flight.autoid, niced), JSON both ways
    out = await autoid._run_worker(_payload(_recording(SPEC), spec=SPEC), "process", 120.0, autoid.WORKER_NICE)
    assert out["checks"] == clean_fit["checks"]
    assert out["proposal"] == clean_fit["proposal"]
    assert out["models"]["roll"]["delay_s"] == pytest.approx(clean_fit["models"]["roll"]["delay_s"], rel=1e-12)
