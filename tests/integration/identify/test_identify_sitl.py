"""identify on real flights of the bundled SITL (lockstep, loopback UDP, pymavlink).

The heavier airframe (sitl_flight.HEAVY_TOML: 5.5 kg, J = 0.05, a PX4-like cascade that
responds like a lag) at attitude delays 0.05, 0.10, 0.17 s: the lag model's delay and
time constant against the plant's own step response (truth from sitl.plant in-process),
the project's TlogWriter log against the MAVProxy-style log of the same flight, the
recommended tau against the one from the true plant, and the --write snippet. The thesis
airframe (eq. 2.17 PID): the eq. 2.18 model wins and finds the SITL's delay.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from sitl_flight import fly_sitl, plant_step_truth_model

from hexdob_gcs.cli import main
from hexdob_gcs.config import load_controller_config
from hexdob_gcs.control.identify import Model
from hexdob_gcs.control.robust import analysis_grid, model_delta, nominal_of, tau_for_delta
from hexdob_gcs.identify.result import model_from_dict

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def _identify(capsys, *argv: str) -> dict:
    assert main(["identify", *argv, "--json", "--draws", "100"]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.mark.timeout(300)
@pytest.mark.parametrize("delay_s", [0.05, 0.17])
async def test_heavy_airframe_lag_model_matches_the_plant(delay_s, tmp_path, capsys) -> None:
    # doublets of 0.5 s a half: this loop (lag 0.16 s + 0.12 s) is slower than the thesis's,
    # so its excitation is too (IDENTIFY.md: the half period near the loop's time scale)
    flight, truth, _ = await fly_sitl(delay_s, tmp_path, heavy=True, seed=1, half_s=0.5, every_s=4.0)
    assert flight.max_tilt_deg < 15.0
    # a lockstep flight: its chain's delay cannot vary (the allowance for the model above the
    # excitation's band only, as the in-flight fit has it: autoid.LOCKSTEP_DELAY_VARIATION)
    lockstep = ("--delay-variation", "0.25")
    own = _identify(capsys, str(flight.tlog), "--model", "lag", *lockstep)
    mp = _identify(capsys, str(flight.mavproxy_tlog), "--model", "lag", *lockstep)
    w = analysis_grid(0.01)
    for ax in ("roll", "pitch"):
        a = own["axes"][ax]
        assert a["status"] == "ok", a
        m = a["model"]
        # the lag's time constant: within 15 % of the plant's step response
        assert abs(m["params"]["T_s"] / truth["T_s"] - 1) < 0.15, (m, truth)
        # the delay: the SITL's path delay plus its loop's apparent delay, as the plant's
        # step response shows it, within the 10 ms. The flight is lockstep and its
        # targets carry the vehicle time of the state they answer (as the app's do), so
        # the reader takes that time and the host's timing does not enter the fit
        assert abs(m["delay_s"] - truth["delay_s"]) < 0.010, (m, truth)
        # the same model from the MAVProxy-style log, within the intervals
        b = mp["axes"][ax]
        for k, v in (("delay_s", b["model"]["delay_s"]), ("T_s", b["model"]["params"]["T_s"])):
            iv = a["intervals"][k]
            half = max(iv["high"] - iv["low"], 1e-4)
            assert iv["low"] - half <= v <= iv["high"] + half, (ax, k, v, iv)
        # tau from the fit's region vs from the true plant (its step-response lag + delay),
        # thesis form: within 15 %
        true = Model("lag", {"T_s": truth["T_s"]}, truth["delay_s"], truth["gain"])
        nom = nominal_of(Model("lag", dict(m["params"]), m["delay_s"], m["gain"]))
        t_true = tau_for_delta(w, np.abs(model_delta(w, true, nom, 0.0)), form="thesis",
                               model_delay_s=0.0, min_tau_s=0.02).tau_recommended_s
        t_fit = a["tau"]["thesis"]["tau_recommended_s"]
        assert abs(t_fit / t_true - 1) < 0.15, (t_fit, t_true)
    # the snippet layers over the default controller config
    snip = tmp_path / "model.toml"
    assert main(["identify", str(flight.tlog), "--model", "lag", "--write", str(snip), "--draws", "60",
                 *lockstep]) == 0
    capsys.readouterr()
    cfg = load_controller_config(["configs/controller.toml", str(snip)])
    assert cfg.nominal_model == "lag"
    assert abs(cfg.lag_time_constant_s / truth["T_s"] - 1) < 0.15
    assert cfg.q_tau_s is not None and cfg.q_tau_s >= cfg.tau_min_s()


@pytest.mark.timeout(300)
async def test_thesis_airframe_eq_2_18_model_finds_the_delay(tmp_path, capsys) -> None:
    flight, _, cfg = await fly_sitl(0.10, tmp_path, heavy=False, seed=2)
    res = _identify(capsys, str(flight.tlog), "--vehicle-config", "configs/vehicle.toml")
    w = analysis_grid(0.01)
    for ax in ("roll", "pitch"):
        a = res["axes"][ax]
        assert a["selection"]["chosen"] == "pid", a["selection"]["reason"]
        fit = model_from_dict(a["model"])
        # the truth in eq. 2.18's form: the plant's own step response (its motors and
        # discrete loop add a few ms to the 0.10 s path delay)
        true = plant_step_truth_model(cfg, fit)
        assert abs(true.delay_s - 0.10) < 0.015, true
        assert abs(fit.delay_s - true.delay_s) < 0.010, (fit, true)
        # tau from the fit's confidence region vs from the true plant, thesis form: 15 %
        t_true = tau_for_delta(w, np.abs(model_delta(w, true, nominal_of(fit), 0.0)), form="thesis",
                               model_delay_s=0.0, min_tau_s=0.02).tau_recommended_s
        t_fit = a["tau"]["thesis"]["tau_recommended_s"]
        assert abs(t_fit / t_true - 1) < 0.15, (t_fit, t_true, fit, true)
