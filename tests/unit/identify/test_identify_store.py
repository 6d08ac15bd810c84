"""The per-vehicle model store (hexdob_gcs.identify.store): a fit stored and read back, the
parameter fingerprint, corrupt files, vehicles kept apart, weak identities, export and
import, and models the controller config refuses."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from synth import fly, lag
from synth_logs import write_tlog

from hexdob_gcs.config import load_controller_config
from hexdob_gcs.flight.models import BUNDLED_SITL_READS, FINGERPRINT_READS
from hexdob_gcs.identify.pipeline import identify_logs
from hexdob_gcs.identify.snippet import result_from_snippet, snippet_text
from hexdob_gcs.identify.store import (
    ENV_VAR,
    LinkInfo,
    ModelStore,
    ParamFingerprint,
    StoreError,
    UnknownModel,
    VehicleIdentity,
    check_fingerprint,
    fingerprint_of,
    float32_text,
    shapes_attitude,
)

DATE = "2025-03-04T05:06:07Z"
LINK = LinkInfo("udpin", "pymavlink", 100.0)
PARAMS = {"ATC_RAT_RLL_P": 0.135, "ATC_RAT_PIT_P": 0.135, "INS_GYRO_FILTER": 20.0, "MOT_SPIN_MIN": 0.15,
          "MOT_THST_HOVER": 0.35, "FS_GCS_ENABLE": 1.0, "GUID_TIMEOUT": 3.0}
UAV = VehicleIdentity.from_vehicle("ardupilot", 1, uid=0x0123_4567_89AB_CDEF, note="ArduCopter 4.6.0")
OTHER = VehicleIdentity.from_vehicle("ardupilot", 1, uid=0x0FED_CBA9_8765_4321)


@pytest.fixture(scope="module")
def result(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """A real identify result: a lag of 0.2 s and 80 ms delay, roll doublets, seeded."""
    f = fly(*lag(0.2), 0.08, rng=np.random.default_rng(11), noise_rad=math.radians(0.2), duration_s=32.0)
    tlog = write_tlog(tmp_path_factory.mktemp("store") / "app.tlog", f, echo_delay_s=0.02)
    return identify_logs([str(tlog)], axis="roll", n_draws=40, seed=3)


@pytest.fixture
def store(tmp_path: Path) -> ModelStore:
    return ModelStore(tmp_path / "models")


def test_a_fit_round_trips_with_its_metadata(store: ModelStore, result: dict[str, Any]) -> None:
    fp = fingerprint_of(PARAMS)
    path = store.save(UAV, result, fp, LINK, saved_utc=DATE)
    assert path == store.root / f"{UAV.key}.toml" and path.name == "ardupilot-uid-0123456789abcdef.toml"
    m = store.load(UAV)
    assert m is not None and m.ok and m.key == UAV.key and m.identity == UAV
    assert m.saved_utc == DATE and m.link == LINK and m.fingerprint == fp
    roll = m.axis("roll")
    fit = result["axes"]["roll"]
    assert roll is not None and roll.status == "ok" and roll.kind == fit["model"]["kind"]
    assert roll.delay_s == pytest.approx(0.08, abs=0.005)
    assert roll.delay_low_s <= roll.delay_s <= roll.delay_high_s
    assert (roll.delay_low_s, roll.delay_high_s) == (fit["intervals"]["delay_s"]["low"],
                                                    fit["intervals"]["delay_s"]["high"])
    assert roll.nrmse == fit["selection"]["candidates"][roll.kind]["validation"]["nrmse"]
    assert dict(m.controller) == {**result["recommendation"]["controller"], "hinf_margin": result["margin"]}
    # the file is the snippet identify --write writes, then [model]: a --controller-config
    # as it is, and a model for analyze --model
    assert path.read_text(encoding="utf-8").startswith(snippet_text(result))
    assert load_controller_config(path).q_tau_s == m.q_tau_s == result["recommendation"]["controller"]["q_tau_s"]
    assert result_from_snippet(str(path))["axes"]["roll"]["model"]["kind"] == roll.kind
    assert store.load(OTHER) is None


def test_a_snippet_text_is_stored_too(store: ModelStore, result: dict[str, Any]) -> None:
    store.save(UAV, snippet_text(result), fingerprint_of(PARAMS), LINK, saved_utc=DATE)
    m = store.load(UAV)
    assert m is not None and m.axis("roll").kind == result["axes"]["roll"]["model"]["kind"]  # type: ignore[union-attr]
    assert math.isnan(m.axis("roll").nrmse)  # type: ignore[union-attr]  # a snippet does not carry it


def test_the_fingerprint_keeps_the_attitude_loop_parameters_at_float32() -> None:
    fp = fingerprint_of(PARAMS)
    assert set(fp.values) == {"ATC_RAT_RLL_P", "ATC_RAT_PIT_P", "INS_GYRO_FILTER", "MOT_SPIN_MIN"}
    assert len(fp.digest) == 12 and int(fp.digest, 16) >= 0
    # a value read back over MAVLink (a float32) is the same parameter value
    as_read = {k: float(np.float32(v)) for k, v in PARAMS.items()}
    assert fingerprint_of(as_read) == fp
    assert float32_text(float(np.float32(0.135))) == "0.135" and float32_text(40.0) == "40"
    assert fingerprint_of({"FS_GCS_ENABLE": 1.0}) == ParamFingerprint() and not ParamFingerprint().known
    assert fingerprint_of({"ATC_RAT_RLL_P": None}).digest == ""
    for name in ("ATC_ANGLE_MAX", "INS_ACCEL_FILTER", "MOT_PWM_MIN", "MC_ROLLRATE_P", "IMU_GYRO_CUTOFF"):
        assert shapes_attitude(name), name
    for name in ("INS_ACCOFFS_X", "MOT_THST_HOVER", "MPC_XY_P", "atc_rat_rll_p", "SIM_WIND_SPD"):
        assert not shapes_attitude(name), name


def test_every_parameter_the_vehicle_is_asked_for_is_in_the_fingerprint() -> None:
    names = [n for reads in FINGERPRINT_READS.values() for n in reads] + list(BUNDLED_SITL_READS)
    assert names and all(shapes_attitude(n) for n in names), [n for n in names if not shapes_attitude(n)]


def test_a_changed_parameter_is_named_and_the_model_not_used(store: ModelStore, result: dict[str, Any]) -> None:
    store.save(UAV, result, fingerprint_of(PARAMS), LINK, saved_utc=DATE)
    m = store.load(UAV)
    assert m is not None
    ok, why = store.check(m, fingerprint_of(PARAMS))
    assert ok and "unchanged" in why
    retuned = {**PARAMS, "ATC_RAT_RLL_P": 0.2, "MOT_SPIN_MIN": None, "ATC_INPUT_TC": 0.15}
    ok, why = store.check(m, fingerprint_of(retuned))
    assert not ok
    assert "ATC_RAT_RLL_P 0.135 -> 0.2" in why
    assert "MOT_SPIN_MIN 0.15 -> not reported now" in why and "ATC_INPUT_TC new: 0.15" in why
    assert "ATC_RAT_PIT_P" not in why and "re-identify" in why and DATE in why
    # the hover thrust it learns in flight is no change of the loop
    assert store.check(m, fingerprint_of({**PARAMS, "MOT_THST_HOVER": 0.41}))[0]
    # a vehicle whose parameters could not be read cannot be checked
    ok, why = store.check(m, ParamFingerprint())
    assert not ok and "could not be read" in why
    ok, why = check_fingerprint(m, "0123456789ab")  # a bare digest: only that it differs
    assert not ok and "0123456789ab" in why


def test_a_model_stored_without_a_fingerprint_is_never_taken_as_checked(store: ModelStore,
                                                                        result: dict[str, Any]) -> None:
    store.save(UAV, result, ParamFingerprint(), LINK, saved_utc=DATE)
    m = store.load(UAV)
    assert m is not None and not m.fingerprint.known
    ok, why = store.check(m, fingerprint_of(PARAMS))
    assert not ok and "no parameter fingerprint" in why


def _break(path: Path, old: str, new: str) -> None:
    text = path.read_text(encoding="utf-8")
    assert old in text, old
    path.write_text(text.replace(old, new, 1), encoding="utf-8")


@pytest.mark.parametrize(("old", "new", "field"), [
    ("[model.vehicle]\nautopilot", "[model.vehicle]\n#autopilot", "model.vehicle.autopilot"),
    ("system_id = 1\n", "system_id = 300\n", "model.vehicle.system_id"),
    ('schema = "hexdob-model/1"', 'schema = "hexdob-model/0"', "model.schema"),
    ("ATC_RAT_RLL_P = 0.135", "ATC_RAT_RLL_P = 0.2", "model.fingerprint.digest"),
    ("loop_rate_hz = 100.0\n\n[model.axes", "loop_rate_hz = -1.0\n\n[model.axes", "model.link.loop_rate_hz"),
    ("saved_utc = ", "saved_utc = 1\n#", "model.saved_utc"),
    ('status = "ok"', 'status = "maybe"', "model.axes.roll.status"),
    ("\nq_tau_s = ", "\nq_tau_s = -", "controller.q_tau_s"),
    ("\n[controller]\n", "\n[controler]\n", "controller"),
])
def test_a_corrupt_file_names_the_field_and_the_listing_goes_on(store: ModelStore, result: dict[str, Any],
                                                                 old: str, new: str, field: str) -> None:
    bad = store.save(UAV, result, fingerprint_of(PARAMS), LINK, saved_utc=DATE)
    store.save(OTHER, result, fingerprint_of(PARAMS), LINK, saved_utc=DATE)
    _break(bad, old, new)
    with pytest.raises(StoreError) as ei:
        store.load(UAV)
    err = ei.value
    assert err.path == str(bad) and err.field == field, str(err)
    assert str(bad) in str(err) and field in str(err) and f"models forget {UAV.key}" in str(err)
    listed = {m.key: m for m in store.list()}
    assert set(listed) == {UAV.key, OTHER.key}
    assert not listed[UAV.key].ok and field in listed[UAV.key].error
    assert listed[OTHER.key].ok and store.load(OTHER) is not None


def test_a_file_that_is_not_toml(store: ModelStore, result: dict[str, Any]) -> None:
    store.save(OTHER, result, fingerprint_of(PARAMS), LINK, saved_utc=DATE)
    store.path_of(UAV.key).write_text("[controller\nq_tau_s = 0.1\n", encoding="utf-8")
    with pytest.raises(StoreError, match="not valid TOML") as ei:
        store.load(UAV)
    assert ei.value.path == str(store.path_of(UAV.key)) and ei.value.field == ""
    assert {m.key: m.ok for m in store.list()} == {UAV.key: False, OTHER.key: True}
    store.forget(UAV.key)  # the fix the message gives: a corrupt file can be forgotten
    assert [m.key for m in store.list()] == [OTHER.key]


def test_a_file_holding_another_vehicle_is_refused(store: ModelStore, result: dict[str, Any]) -> None:
    src = store.save(OTHER, result, fingerprint_of(PARAMS), LINK, saved_utc=DATE)
    store.path_of(UAV.key).write_text(src.read_text(encoding="utf-8"), encoding="utf-8")
    with pytest.raises(StoreError) as ei:
        store.load(UAV)
    assert ei.value.field == "model.key"


def test_two_vehicles_are_kept_apart(store: ModelStore, result: dict[str, Any]) -> None:
    other_res = {**result, "recommendation": {**result["recommendation"],
                                              "controller": {**result["recommendation"]["controller"],
                                                             "q_tau_s": 0.3}}}
    store.save(UAV, result, fingerprint_of(PARAMS), LINK, saved_utc=DATE)
    store.save(OTHER, other_res, fingerprint_of({**PARAMS, "ATC_RAT_RLL_P": 0.2}), LINK, saved_utc=DATE)
    a, b = store.load(UAV), store.load(OTHER)
    assert a is not None and b is not None and a.key != b.key
    assert a.q_tau_s == result["recommendation"]["controller"]["q_tau_s"] and b.q_tau_s == 0.3
    assert a.fingerprint != b.fingerprint
    # the same uid under another autopilot, or alike vehicles without one, are not mixed either
    keys = {VehicleIdentity.from_vehicle(ap, 1, uid=UAV.uid).key for ap in ("px4", "ardupilot")}
    weak = {VehicleIdentity.from_vehicle("ardupilot", sid, frame={"FRAME_CLASS": fc, "FRAME_TYPE": 1}).key
            for sid in (1, 2) for fc in (1, 2)}
    assert len(keys) == 2 and len(weak) == 4
    assert [m.key for m in store.list()] == sorted([UAV.key, OTHER.key])


def test_a_vehicle_without_a_uid_is_a_weak_identity(store: ModelStore, result: dict[str, Any]) -> None:
    w = VehicleIdentity.from_vehicle("px4", 2, frame={"SYS_AUTOSTART": 4001.0, "CA_AIRFRAME": None})
    assert w.weak and w.key == "px4-sys2-sys_autostart-4001"
    assert "weak" in w.label and "SYS_AUTOSTART 4001" in w.label
    bare = VehicleIdentity.from_vehicle("ardupilot", 1)
    assert bare.weak and bare.key == "ardupilot-sys1" and "no frame parameters" in bare.label
    assert not VehicleIdentity.from_vehicle("px4", 1, uid2=bytes(range(1, 19))).weak
    assert VehicleIdentity.from_vehicle("px4", 1, uid2=bytes(18)).weak  # all zero: not reported
    store.save(w, result, fingerprint_of({"MC_ROLL_P": 6.5}), LINK, saved_utc=DATE)
    m = store.load(w)
    assert m is not None and m.identity == w and m.identity.weak and m.as_dict()["vehicle"]["weak"] is True


def test_export_then_import_into_another_store(store: ModelStore, result: dict[str, Any], tmp_path: Path) -> None:
    store.save(UAV, result, fingerprint_of(PARAMS), LINK, saved_utc=DATE)
    out = store.export(UAV.key, tmp_path / "model.toml")
    assert load_controller_config(out).q_tau_s == result["recommendation"]["controller"]["q_tau_s"]
    elsewhere = ModelStore(tmp_path / "elsewhere")
    m = elsewhere.import_(out)
    assert m.key == UAV.key and m.path == elsewhere.path_of(UAV.key)
    assert m.text == store.load(UAV).text  # type: ignore[union-attr]
    assert elsewhere.load(UAV) is not None
    with pytest.raises(UnknownModel) as ei:
        store.export("nosuch", tmp_path / "x.toml")
    assert ei.value.known == [UAV.key] and UAV.key in str(ei.value)


def test_an_import_of_a_bad_file_names_it_and_stores_nothing(store: ModelStore, result: dict[str, Any],
                                                              tmp_path: Path) -> None:
    snippet = tmp_path / "snippet.toml"  # identify --write alone: no vehicle to store it under
    snippet.write_text(snippet_text(result), encoding="utf-8")
    with pytest.raises(StoreError) as ei:
        store.import_(snippet)
    assert ei.value.path == str(snippet) and ei.value.field == "model" and "models export" in str(ei.value)
    store.save(UAV, result, fingerprint_of(PARAMS), LINK, saved_utc=DATE)
    edited = store.export(UAV.key, tmp_path / "edited.toml")
    _break(edited, f'key = "{UAV.key}"', f'key = "{OTHER.key}"')
    with pytest.raises(StoreError) as ei:
        ModelStore(tmp_path / "new").import_(edited)
    assert ei.value.path == str(edited) and ei.value.field == "model.key"
    assert not (tmp_path / "new").exists() or not list((tmp_path / "new").iterdir())


@pytest.mark.parametrize(("key", "value", "field"), [
    ("q_tau_s", 50.0, "controller.q_tau_s"),  # out of the config's range
    ("q_tau_s", 0.001, "controller.q_tau_s"),  # below the stability bound
    ("lag_time_constant_s", 9.0, "controller.lag_time_constant_s"),
])
def test_a_model_out_of_range_is_refused_and_not_stored(store: ModelStore, result: dict[str, Any],
                                                         key: str, value: float, field: str) -> None:
    rec = result["recommendation"]
    bad = {**result, "recommendation": {**rec, "controller": {**rec["controller"], key: value}}}
    with pytest.raises(StoreError) as ei:
        store.save(UAV, bad, fingerprint_of(PARAMS), LINK, saved_utc=DATE)
    assert ei.value.field == field and str(store.path_of(UAV.key)) in str(ei.value)
    assert store.load(UAV) is None and not any(store.root.iterdir())  # not even a temporary file
    with pytest.raises(StoreError, match="no recommendation"):
        store.save(UAV, {**result, "recommendation": None}, fingerprint_of(PARAMS), LINK)


def test_forget_and_the_folder(store: ModelStore, result: dict[str, Any], tmp_path: Path,
                               monkeypatch: pytest.MonkeyPatch) -> None:
    store.save(UAV, result, fingerprint_of(PARAMS), LINK, saved_utc=DATE)
    with pytest.raises(UnknownModel, match="no stored model 'nosuch'"):
        store.forget("nosuch")
    assert store.forget(UAV.key) == store.path_of(UAV.key) and store.list() == []
    monkeypatch.setenv(ENV_VAR, str(tmp_path / "env"))
    assert ModelStore().root == tmp_path / "env"
    monkeypatch.delenv(ENV_VAR)
    assert ModelStore().root.parts[-2:] == ("hexdob-gcs", "models")  # the user's data directory
    assert store.path_of("../../etc/passwd").parent == store.root
