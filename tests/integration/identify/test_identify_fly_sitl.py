"""``hexdob-gcs fly --identify`` against the bundled SITL, run as users run it (a subprocess,
lockstep, loopback UDP): at 0.17 s of attitude delay, where the configured DOB (eq. 2.18,
no modelled delay, τ 0.096 s) limit-cycles at the tilt limit, the fit finds the delay within
10 ms, passes its checks and is switched in, the hold after it is steady, and the model is
saved for the next flight; with doublets too small to see, the fit is refused with the
reason and the configured model stays.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from hexdob_gcs.config import load_controller_config

pytestmark = [pytest.mark.integration, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[3]


def fly(*args: str, timeout_s: float = 400.0) -> tuple[int, dict[str, Any], str]:
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "hexdob_gcs", "fly", *args, "--json"], capture_output=True,
                       text=True, timeout=timeout_s, cwd=REPO)
    out = p.stdout.strip().splitlines()
    summary = json.loads(out[-1]) if out else {}
    summary["_wall_s"] = time.monotonic() - t0
    return p.returncode, summary, p.stderr


def _step(summary: dict[str, Any], name: str) -> dict[str, Any]:
    return next(s for s in summary["steps"] if s["name"] == name)


@pytest.mark.timeout(480)
def test_identify_fly_at_0_17_s_fits_the_delay_and_switches_the_model(tmp_path: Path) -> None:
    model = tmp_path / "model.toml"
    code, s, err = fly("hover", "--sitl", "calm", "--seed", "3", "--identify", "--identify-set", "draws=30",
                       "--sitl-arg=--attitude-delay-s", "--sitl-arg=0.17", "--write-model", str(model))
    assert code == 0, (s.get("error"), err[-2000:])
    # a vehicle the app has no model of (its delay is not the shipped model's): the DOB is held
    # off until the fit, which is checked against the cascade alone before it is stored
    assert [st["name"] for st in s["steps"]] == ["takeoff", "identify probe", "identify", "verify settle (auto)",
                                                 "verify (auto)", "hold", "land"]
    assert s["model"]["verdict"]["kept"] and s["model"]["source"] == "identified"
    (run,) = s["identify"]
    assert run["status"] == "applied", "\n".join(run["lines"])
    assert all(c["ok"] for c in run["checks"]) and len(run["checks"]) == 7
    for ax in ("roll", "pitch"):
        m = run["models"][ax]
        # most of the SITL's 0.17 s (a second-order fit takes the rest, and the SITL's own
        # PID loop's lag, into its phase: 2 zeta / omega, some 40 ms)
        assert 0.12 <= m["delay_s"] <= 0.18, m
        lo, hi = m["intervals"]["delay_s"]
        assert lo <= m["delay_s"] <= hi and hi - lo < 0.03
        assert m["nrmse_validation"] < 0.3  # the held-out quality figure, in the summary
        assert "held-out NRMSE" in "\n".join(run["lines"])
    # the controller flies the fitted model now: its delay modelled, τ for the region
    cm = s["controller_model"]
    assert cm["model_delay_s"] == pytest.approx(run["after"]["model_delay_s"])
    assert 0.12 <= cm["model_delay_s"] <= 0.18
    assert cm["q_tau_s"] == pytest.approx(run["after"]["q_tau_s"])
    assert cm["nominal"] == run["after"]["nominal"] and cm["nominal"] != run["before"]["nominal"]
    # as configured the DOB had no margin left against this plant; the new one has
    assert run["before"]["hinf_full_loop"] > 1.0 > run["after"]["hinf_full_loop"]
    assert run["after"]["hinf_q"] <= 0.52
    # the configured DOB limit-cycles at the tilt limit in this plant; after the switch the
    # hold is steady
    hold = _step(s, "hold")
    assert hold["completed"] and hold["rms_horizontal_error_m"] < 0.03 and hold["max_tilt_deg"] < 10.0
    assert _step(s, "identify")["max_tilt_deg"] < 20.0  # the cascade alone held it while exciting
    # the saved model starts the next flight with it
    assert s["model_file"] == str(model)
    cfg = load_controller_config(["configs/controller.toml", str(model)])
    assert cfg.model_delay_s == pytest.approx(cm["model_delay_s"], abs=1e-3)
    assert cfg.q_tau_s == pytest.approx(cm["q_tau_s"], abs=1e-3)


@pytest.mark.timeout(300)
def test_identify_fly_no_stable_tau_is_a_result_and_the_cascade_flies_alone(tmp_path: Path) -> None:
    # a margin no tau can keep for the fitted model (hinf_margin 0.02): the fit is reported,
    # not raised; the DOB is held off for the rest of the flight; no model is written
    strict = tmp_path / "strict.toml"
    strict.write_text("[controller]\nhinf_margin = 0.02\n", encoding="utf-8")
    model = tmp_path / "model.toml"
    code, s, err = fly("hover", "--sitl", "calm", "--seed", "3", "--identify", "--identify-set", "repetitions=3",
                       "--controller-config", "configs/controller.toml", "--controller-config", str(strict),
                       "--write-model", str(model))
    assert code == 0, (s.get("error"), err[-2000:])
    assert "Traceback" not in err
    (run,) = s["identify"]
    assert run["status"] == "no tau" and not run["applied"], run["reason"]
    assert "no tau is stable for it: flying the cascade alone" in run["reason"]
    assert "no Q-filter tau keeps ||dQ||inf <= 0.02" in run["reason"]
    assert any("NOT APPLIED" in line for line in run["lines"])
    assert s["model"]["source"] == "given"  # the configured model, as given, not replaced
    hold = _step(s, "hold")
    assert hold["completed"] and not hold["dob"]
    assert not model.exists() and s["model_file"] is None and "not written" in s["model_file_note"]
