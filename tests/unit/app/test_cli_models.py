"""``hexdob-gcs models list|show|forget|export|import`` through the dispatcher, on a store in
a temporary folder (HEXDOB_MODEL_STORE)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from hexdob_gcs.cli import main
from hexdob_gcs.cli.exits import ExitCode
from hexdob_gcs.identify.store import ENV_VAR, LinkInfo, ModelStore, VehicleIdentity, fingerprint_of

#: A model as ``identify --write`` writes it (trimmed: no bootstrap draws, no FRF).
SNIPPET = """\
# Inner-loop model identified by `hexdob-gcs identify` from: a test
[controller]
nominal_model = "lag"
lag_time_constant_s = 0.2
model_delay_s = 0.08
delay_s = 0.13
q_tau_s = 0.125
hinf_margin = 0.5

[identify]
schema = "hexdob-identify/1"
margin = 0.5
loop_rate_hz = 100.0
nominal_axis = "roll"

[identify.roll]
kind = "lag"
delay_s = 0.08
gain = 1.0
T_s = 0.2
"""
SITL = VehicleIdentity.from_vehicle("px4", 1, uid=0xF835FA93BD8A9E5F, note="bundled SITL 1.15.0")
COPTER = VehicleIdentity.from_vehicle("ardupilot", 1, frame={"FRAME_CLASS": 2, "FRAME_TYPE": 1})


@pytest.fixture
def store(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> ModelStore:
    monkeypatch.setenv(ENV_VAR, str(tmp_path / "models"))
    s = ModelStore()
    s.save(SITL, SNIPPET, fingerprint_of({"SIM_ATT_DELAY": 0.1}), LinkInfo("udpin", "pymavlink", 100.0),
           saved_utc="2025-03-04T05:06:07Z")
    s.save(COPTER, SNIPPET.replace("q_tau_s = 0.125", "q_tau_s = 0.2"), fingerprint_of({}),
           LinkInfo("tcp", "mavsdk", 50.0), saved_utc="2025-03-05T00:00:00Z")
    return s


def _run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    rc = main(["models", *argv])
    out, err = capsys.readouterr()
    assert "Traceback" not in err, err
    return rc, out, err


def test_list_prints_one_line_per_vehicle(store: ModelStore, capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, _ = _run(capsys, "list")
    assert rc == ExitCode.OK
    lines = out.splitlines()
    assert str(store.root) in lines[0] and "2 model(s)" in lines[0]
    assert lines[1].split() == ["KEY", "VEHICLE", "SAVED", "(UTC)", "ROLL", "PITCH", "TAU", "FINGERPRINT"]
    sitl = next(ln for ln in lines if ln.startswith(SITL.key))
    assert "bundled SITL" in sitl and "2025-03-04T05:06:07Z" in sitl and "lag 80 ms" in sitl
    assert "0.125 s" in sitl and fingerprint_of({"SIM_ATT_DELAY": 0.1}).digest in sitl
    copter = next(ln for ln in lines if ln.startswith(COPTER.key))
    assert "weak identity" in copter and "0.200 s" in copter and copter.rstrip().endswith("unknown")


def test_list_json_and_an_empty_store(store: ModelStore, capsys: pytest.CaptureFixture[str],
                                      tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    rc, out, _ = _run(capsys, "list", "--json")
    data = json.loads(out)
    assert rc == ExitCode.OK and data["store"] == str(store.root)
    assert [m["key"] for m in data["models"]] == sorted([SITL.key, COPTER.key])
    assert data["models"][1]["axes"]["roll"]["kind"] == "lag"
    monkeypatch.setenv(ENV_VAR, str(tmp_path / "empty"))
    rc, out, _ = _run(capsys, "list")
    assert rc == ExitCode.OK and "no stored models" in out


def test_list_goes_on_past_a_corrupt_file(store: ModelStore, capsys: pytest.CaptureFixture[str]) -> None:
    store.path_of("broken").write_text("this is not TOML [\n", encoding="utf-8")
    rc, out, err = _run(capsys, "list")
    assert rc == ExitCode.INCOMPLETE
    assert SITL.key in out and COPTER.key in out
    broken = next(ln for ln in out.splitlines() if ln.startswith("broken"))
    assert "ERROR" in broken and "not valid TOML" in broken
    assert str(store.path_of("broken")) in err and "models forget broken" in err


def test_show_prints_the_metadata_and_the_toml(store: ModelStore, capsys: pytest.CaptureFixture[str]) -> None:
    rc, out, _ = _run(capsys, "show", SITL.key)
    assert rc == ExitCode.OK
    assert f"key:         {SITL.key}" in out and "link:        udpin (pymavlink), loop 100 Hz" in out
    assert "SIM_ATT_DELAY=0.1" in out and "[controller]" in out and "[model.fingerprint.params]" in out
    rc, out, _ = _run(capsys, "show", SITL.key, "--json")
    data = json.loads(out)
    assert rc == ExitCode.OK and data["vehicle"]["uid"] == "0xf835fa93bd8a9e5f" and "[model]" in data["text"]


def test_forget_deletes_and_an_unknown_key_lists_the_known(store: ModelStore,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    rc, _, err = _run(capsys, "forget", "px4-uid-nosuch")
    assert rc == ExitCode.BAD_INPUT
    assert "no stored model 'px4-uid-nosuch'" in err and SITL.key in err and COPTER.key in err
    rc, out, _ = _run(capsys, "forget", SITL.key)
    assert rc == ExitCode.OK and "forgot" in out
    assert [m.key for m in store.list()] == [COPTER.key]
    rc, _, err = _run(capsys, "show", SITL.key)
    assert rc == ExitCode.BAD_INPUT and COPTER.key in err


def test_export_then_import(store: ModelStore, capsys: pytest.CaptureFixture[str], tmp_path: Path,
                            monkeypatch: pytest.MonkeyPatch) -> None:
    out_file = tmp_path / "sitl-model.toml"
    rc, out, _ = _run(capsys, "export", SITL.key, str(out_file))
    assert rc == ExitCode.OK and out_file.is_file()
    monkeypatch.setenv(ENV_VAR, str(tmp_path / "other-machine"))
    rc, out, _ = _run(capsys, "import", str(out_file))
    assert rc == ExitCode.OK and SITL.key in out
    assert ModelStore().get(SITL.key).text == store.get(SITL.key).text


@pytest.mark.parametrize(("edit", "field"), [
    (("q_tau_s = 0.125", "q_tau_s = 50.0"), "controller.q_tau_s"),
    (("system_id = 1\n", ""), "model.vehicle.system_id"),
    (("[model]", "[model"), ""),
])
def test_import_of_a_bad_file_is_exit_2_naming_file_and_field(store: ModelStore,
                                                             capsys: pytest.CaptureFixture[str],
                                                             tmp_path: Path, edit: tuple[str, str],
                                                             field: str) -> None:
    bad = store.export(SITL.key, tmp_path / "bad.toml")
    bad.write_text(bad.read_text(encoding="utf-8").replace(*edit, 1), encoding="utf-8")
    store.forget(SITL.key)
    rc, _, err = _run(capsys, "import", str(bad))
    assert rc == ExitCode.BAD_INPUT
    assert str(bad) in err and (f"{field}:" if field else "not valid TOML") in err and "models export" in err
    assert [m.key for m in store.list()] == [COPTER.key]  # nothing stored


def test_a_missing_file_and_a_missing_action(store: ModelStore, capsys: pytest.CaptureFixture[str],
                                             tmp_path: Path) -> None:
    rc, _, err = _run(capsys, "import", str(tmp_path / "nope.toml"))
    assert rc == ExitCode.BAD_INPUT and "nope.toml" in err and "cannot read" in err
    with pytest.raises(SystemExit) as ei:
        main(["models"])
    assert ei.value.code == ExitCode.BAD_INPUT
