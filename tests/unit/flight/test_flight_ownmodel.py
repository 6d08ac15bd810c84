"""Which model the DOB flies on the vehicle connected (hexdob_gcs.flight.ownmodel.choose) and
what a fit in flight does with it (stored, the DOB allowed again), against a vehicle that
is a plain object answering AUTOPILOT_VERSION and parameters: given, stored, shipped,
identify, the cascade alone, and every store file that cannot be flown."""

from __future__ import annotations

import asyncio
import math
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest

from hexdob_gcs.config import CONFIG_DIR, load_controller_config
from hexdob_gcs.flight import ownmodel
from hexdob_gcs.flight.models import param_fingerprint
from hexdob_gcs.flight.stats import IdentifyRecord
from hexdob_gcs.identify.store import LinkInfo, ModelStore, VehicleIdentity
from hexdob_gcs.types import Autopilot, VehicleInfo

SNIPPET = (CONFIG_DIR / "bench" / "models" / "ardupilot-identified.toml").read_text(encoding="utf-8")
PARAMS = {"ATC_RAT_RLL_P": 0.135, "ATC_RAT_PIT_P": 0.135, "INS_GYRO_FILTER": 20.0, "MOT_SPIN_MIN": 0.15,
          "FRAME_CLASS": 2.0, "FRAME_TYPE": 1.0}
UID = 0x0123_4567_89AB_CDEF


@dataclass
class FakeLink:
    """A connected ArduPilot that answers AUTOPILOT_VERSION (uid) and ``params``."""

    uid: int = UID
    params: dict[str, float] = field(default_factory=lambda: dict(PARAMS))
    autopilot: Autopilot = Autopilot.ARDUPILOT
    target_system: int = 1

    @property
    def vehicle_info(self) -> VehicleInfo | None:
        return VehicleInfo(1, uid=self.uid) if self.uid else None

    async def wait_vehicle_info(self, timeout_s: float) -> VehicleInfo | None:
        return self.vehicle_info

    async def get_param(self, name: str, timeout_s: float = 2.0) -> float | None:
        return self.params.get(name)


def choose(link: FakeLink, store: ModelStore, policy: str = "auto", given: Any = None,
           shipped: ModelStore | None = None) -> ownmodel.ModelChoice:
    return asyncio.run(ownmodel.choose(link, policy, given=given, store=store,
                                       shipped=shipped or ModelStore(store.root.parent / "shipped"),
                                       url="tcp:127.0.0.1:5760", backend="pymavlink"))


def stored_for(link: FakeLink, store: ModelStore) -> Path:
    ident = VehicleIdentity.from_vehicle("ardupilot", 1, uid=link.uid)
    fp = asyncio.run(param_fingerprint(link))
    return store.save(ident, SNIPPET, fp, LinkInfo("tcp", "pymavlink", 100.0))


@pytest.fixture
def store(tmp_path: Path) -> ModelStore:
    return ModelStore(tmp_path / "models")


def test_a_new_vehicle_is_identified_and_the_dob_held_off_meanwhile(store: ModelStore) -> None:
    c = choose(FakeLink(), store)
    assert c.source == "identify" and c.identify_pending and c.holds_dob_off and c.path is None
    assert c.identity is not None and c.identity.key == f"ardupilot-uid-{UID:016x}"
    assert "cascade alone" in c.text and "identifying" in c.text
    assert c.fingerprint.known and c.link.scheme == "tcp"


def test_no_identify_flies_the_cascade_alone(store: ModelStore) -> None:
    c = choose(FakeLink(), store, policy="no-identify")
    assert c.source == "cascade" and c.holds_dob_off and not c.identify_pending
    assert "--no-identify" in c.text


def test_a_stored_model_with_the_same_parameters_is_flown(store: ModelStore) -> None:
    path = stored_for(FakeLink(), store)
    c = choose(FakeLink(), store)
    assert c.source == "stored" and c.path == path and not c.holds_dob_off and c.saved_utc
    # what is flown: the user's (or default) config, then the stored file on top
    paths = ownmodel.controller_paths(c, None)
    assert paths is not None and paths[-1] == path
    cfg = load_controller_config(paths)
    want = tomllib.loads(SNIPPET)["controller"]
    assert cfg.nominal_model == want["nominal_model"] and cfg.q_tau_s == pytest.approx(want["q_tau_s"])


def test_changed_parameters_are_named_and_the_vehicle_identified_again(store: ModelStore) -> None:
    stored_for(FakeLink(), store)
    tuned = FakeLink(params={**PARAMS, "ATC_RAT_RLL_P": 0.2})
    c = choose(tuned, store)
    assert c.source == "identify"
    assert any("ATC_RAT_RLL_P 0.135 -> 0.2" in n and "re-identify" in n for n in c.notes), c.notes


def test_a_vehicle_that_answers_no_parameters_never_flies_a_model_it_cannot_check(store: ModelStore) -> None:
    stored_for(FakeLink(), store)
    mute = FakeLink(params={})
    c = choose(mute, store)
    assert c.source == "identify"
    assert any("could not be read" in n and "cannot be checked" in n for n in c.notes), c.notes


@pytest.mark.parametrize("text, field_", [
    ("this is [not toml", "not valid TOML"),
    (None, "q_tau_s"),  # a model out of the controller config's range
])
def test_a_store_file_that_cannot_be_used_is_reported_and_the_flight_goes_on(
        store: ModelStore, text: str | None, field_: str) -> None:
    path = stored_for(FakeLink(), store)
    if text is None:
        text = re.sub(r"(?m)^q_tau_s = .*$", "q_tau_s = 99.0", path.read_text(encoding="utf-8"))
    path.write_text(text, encoding="utf-8")
    c = choose(FakeLink(), store)
    assert c.source == "identify"
    note = next(n for n in c.notes if "cannot be used" in n)
    assert str(path) in note and field_ in note and "models forget" in note


def test_two_vehicles_are_kept_apart(store: ModelStore) -> None:
    stored_for(FakeLink(), store)
    c = choose(FakeLink(uid=0x0FED_CBA9_8765_4321), store)
    assert c.source == "identify" and not c.notes


def test_a_vehicle_without_a_uid_is_a_weak_identity_and_says_so(store: ModelStore) -> None:
    c = choose(FakeLink(uid=0), store)
    assert c.identity is not None and c.identity.weak
    assert c.identity.key == "ardupilot-sys1-frame_class-2-frame_type-1"
    assert any("no uid" in n and c.identity.key in n for n in c.notes), c.notes


def test_a_model_given_in_a_controller_config_is_flown_as_given(store: ModelStore, tmp_path: Path) -> None:
    stored_for(FakeLink(), store)
    gains = tmp_path / "gains.toml"
    gains.write_text("[controller]\nmpc_xy_p = 1.0\n", encoding="utf-8")
    model = tmp_path / "model.toml"
    model.write_text("[controller]\nnominal_model = \"lag\"\nlag_time_constant_s = 0.2\n", encoding="utf-8")
    assert choose(FakeLink(), store, given=[str(gains)]).source == "stored"  # gains only: not a model
    c = choose(FakeLink(), store, given=[str(gains), str(model)])
    assert c.source == "given" and c.path == model and "lag_time_constant_s" in c.text
    assert ownmodel.controller_paths(c, [str(gains), str(model)]) is None  # the given files, as they are


def test_the_shipped_models_are_found_for_the_bundled_sitl_default_airframe() -> None:
    from sitl.shipped_model import main, shipped_model

    assert main(["--check"]) == 0, "configs/models is stale: run python -m sitl.shipped_model"
    shipped = ModelStore(ownmodel.SHIPPED_MODELS_DIR)
    for face in ("px4", "ardupilot"):
        key, _ = shipped_model(face)
        m = shipped.get(key)
        assert m.ok and m.fingerprint.values["SIM_ATT_DELAY"] == pytest.approx(0.1), m


def test_policy_config_looks_nothing_up_and_a_bad_policy_is_refused(store: ModelStore) -> None:
    assert choose(FakeLink(), store, policy="config").source == "config"
    with pytest.raises(ValueError, match="model = 'guess'"):
        choose(FakeLink(), store, policy="guess")


class FakeLoop:
    """The control loop's sample listeners, fed by :meth:`FakeVehicle.hold`."""

    def __init__(self, controller: Any) -> None:
        self.controller = controller
        self.listeners: list[Any] = []
        self.t_s = 0.0

    def add_sample_listener(self, cb: Any) -> Any:
        self.listeners.append(cb)
        return lambda: self.listeners.remove(cb)


class FakeVehicle:
    """What ownmodel.attach and its hook use of a Vehicle: the loop's controller is a real
    one (the thesis vehicle's), the holds' errors and d̂ are given."""

    def __init__(self, has_dob: bool = True) -> None:
        from hexdob_gcs.control.axis_sim import thesis_controller

        self.loop = FakeLoop(thesis_controller("dob" if has_dob else "pid", 0.3))
        self.identifications = IdentifyRecord()
        self.reports: list[tuple[str, str, int]] = []
        self.dob_inhibited = ""
        self.model_choice: Any = None
        self.steps: list[Any] = []
        self.holds_rms: list[float] = []
        self.wind: Any = lambda t: (0.0, 0.0)  # d̂ (north, east) m/s² at vehicle time t

    def report(self, kind: str, text: str, severity: int = 6) -> None:
        self.reports.append((kind, text, severity))

    def inhibit_dob(self, reason: str, severity: int = 5) -> None:
        self.dob_inhibited = reason

    def allow_dob(self, reason: str = "") -> None:
        self.dob_inhibited = ""
        self.report("model", reason)

    async def hold(self, duration_s: float) -> Any:
        """A hold whose RMS error is the next of ``holds_rms``, with ``wind`` as d̂ at 100 Hz."""
        for k in range(int(round(duration_s / 0.01))):
            t = self.loop.t_s + k * 0.01
            sample = SimpleNamespace(t_s=t, diag=SimpleNamespace(d_hat_m_s2=self.wind(t)))
            for cb in list(self.loop.listeners):
                cb(sample)
        self.loop.t_s += duration_s
        return SimpleNamespace(name="hold", rms_err_m=self.holds_rms.pop(0) if duration_s > 5 else 0.0)


def _first_fit(store: ModelStore) -> tuple[FakeVehicle, ownmodel.ModelChoice]:
    """A new vehicle, a refused fit (the cascade flies on), then one applied: held for the check."""
    from hexdob_gcs.identify.snippet import result_from_snippet_text

    v = FakeVehicle()
    c = choose(FakeLink(), store)
    ownmodel.attach(v, c, store)
    assert v.dob_inhibited and ownmodel.pending(v) and c.verifying
    refused = SimpleNamespace(applied=False, reason="failed check(s): coherence", identify=None, snippet=lambda: None)
    v.identifications.add(refused)
    assert v.dob_inhibited and not ownmodel.pending(v)  # one run: no second automatic one
    assert "cascade alone flies on" in v.reports[-1][1] and "coherence" in v.reports[-1][1]
    applied = SimpleNamespace(applied=True, reason="ok", identify=result_from_snippet_text(SNIPPET, "x.toml"),
                              snippet=lambda: SNIPPET)
    v.identifications.add(applied)
    # flown at once, stored only once it has held at least about as well as the cascade alone
    assert not v.dob_inhibited and c.source == "identified" and c.fit is not None
    assert not store.path_of(c.identity.key).exists()  # type: ignore[union-attr]
    v.steps.append(SimpleNamespace(name="identify probe", rms_err_m=0.10))
    return v, c


def test_a_first_fit_that_holds_like_the_cascade_is_stored_and_flown(store: ModelStore) -> None:
    v, c = _first_fit(store)
    v.holds_rms = [0.11]  # within 1.3 x 0.10 + 0.03
    assert asyncio.run(ownmodel.check_fit(v)) is True
    assert c.verdict == {"dob_rms_m": 0.11, "cascade_rms_m": 0.10, "predicted_cascade_rms_m": pytest.approx(0.0),
                         "limit_m": pytest.approx(0.16), "kept": True}
    assert c.stored_path == store.path_of(c.identity.key) and c.stored_path.is_file()  # type: ignore[union-attr]
    assert not v.dob_inhibited and not c.verifying
    assert choose(FakeLink(), store).source == "stored"
    assert asyncio.run(ownmodel.check_fit(v)) is None  # nothing left to check


def test_a_first_fit_that_holds_worse_than_the_cascade_is_dropped(store: ModelStore) -> None:
    v, c = _first_fit(store)
    v.holds_rms = [0.35]  # what PX4's SITL did with its fit: worse than the cascade alone
    assert asyncio.run(ownmodel.check_fit(v)) is False
    assert c.source == "cascade" and c.verdict is not None and not c.verdict["kept"]
    assert v.dob_inhibited.startswith("model check: the fitted model held 0.350 m RMS, the cascade alone 0.100 m")
    assert not store.path_of(c.identity.key).exists()  # type: ignore[union-attr]
    assert choose(FakeLink(), store).source == "identify"  # the next flight identifies again


def _gust(t: float) -> tuple[float, float]:
    """A 1-cos gust of 4 m/s² over 4 s, 5 s into the verify hold (which starts at 3 s)."""
    x = (t - 8.0) / 4.0
    return (2.0 * (1.0 - math.cos(2.0 * math.pi * x)) if 0.0 <= x <= 1.0 else 0.0, 0.0)


def test_a_first_fit_that_met_a_gust_is_judged_against_the_cascade_in_that_gust(store: ModelStore) -> None:
    """The probe hold fell between gusts (0.10 m), the verify hold on one: the DOB held it to
    0.20 m, far better than the cascade alone would have in that gust (predicted from d̂)."""
    v, c = _first_fit(store)
    v.wind = _gust
    v.holds_rms = [0.20]
    assert asyncio.run(ownmodel.check_fit(v)) is True, c.verdict
    assert c.verdict is not None and c.verdict["predicted_cascade_rms_m"] > 0.2
    assert "in this hold's wind" in v.reports[-1][1]


def test_a_first_fit_that_rings_is_dropped_however_large_its_estimate(store: ModelStore) -> None:
    """A wrong model: d̂ rings at 2 Hz by ±8 m/s² and the hold is 0.30 m. Ringing is above the
    wind's band: the cascade alone predicted from it is no excuse."""
    v, c = _first_fit(store)
    v.wind = lambda t: (8.0 * math.sin(2.0 * math.pi * 2.0 * t), 8.0 * math.cos(2.0 * math.pi * 2.0 * t))
    v.holds_rms = [0.30]
    assert asyncio.run(ownmodel.check_fit(v)) is False, c.verdict
    assert c.verdict is not None and c.verdict["predicted_cascade_rms_m"] < 0.1


def test_a_first_fit_whose_estimate_wanders_in_calm_air_is_dropped(store: ModelStore) -> None:
    """PX4's SITL: d̂ wandering at 0.15 Hz by 0.8 m/s² with no wind behind it, and the DOB's
    hold about what the cascade alone would have flown against that wander: no better than
    the cascade, so not kept, though the wander looks like a wind."""
    v, c = _first_fit(store)
    v.wind = lambda t: (0.8 * math.sin(2.0 * math.pi * 0.15 * t), 0.0)
    v.steps[-1].rms_err_m = 0.14
    v.holds_rms = [0.32]
    assert asyncio.run(ownmodel.check_fit(v)) is False, c.verdict
    predicted = c.verdict["predicted_cascade_rms_m"]  # type: ignore[index]
    assert 0.2 < predicted < 0.6 and c.verdict["limit_m"] < 0.32  # type: ignore[index]


def test_a_controller_without_a_dob_needs_no_model(store: ModelStore) -> None:
    v = FakeVehicle(has_dob=False)
    ownmodel.attach(v, choose(FakeLink(), store), store)
    assert v.model_choice.source == "no-dob" and not v.dob_inhibited and not ownmodel.pending(v)
