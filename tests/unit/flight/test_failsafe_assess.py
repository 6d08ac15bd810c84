"""The pre-flight failsafe check's judgement (pure): parameters in, verdict and fixes out."""

from __future__ import annotations

import pytest

from hexdob_gcs.flight.failsafe import assess
from hexdob_gcs.types import Autopilot

#: ArduCopter 4.8's defaults, as its SITL in ../shared/peers reports them
AP_DEFAULTS = {"FS_GCS_ENABLE": 0.0, "FS_GCS_TIMEOUT": 5.0, "FS_OPTIONS": 16.0, "GUID_TIMEOUT": 3.0,
               "FENCE_ENABLE": 0.0, "FENCE_ACTION": 1.0, "FENCE_RADIUS": 150.0, "MAV_GCS_SYSID": 255.0,
               "MAV_GCS_SYSID_HI": 0.0}
PX4_DEFAULTS = {"COM_OF_LOSS_T": 1.0, "COM_OBL_RC_ACT": 0.0, "NAV_RCL_ACT": 2.0, "NAV_DLL_ACT": 0.0,
                "COM_DL_LOSS_T": 10.0}


def fixes(rep: object) -> dict[str, float]:
    return {f.name: f.value for f in rep.fixes}  # type: ignore[attr-defined]


def test_ardupilot_defaults_drift_and_the_fix_names_both_parameters() -> None:
    rep = assess(Autopilot.ARDUPILOT, AP_DEFAULTS, 255)
    assert not rep.safe
    assert "drifts" in rep.app_gone and "FS_GCS_ENABLE = 0" in rep.app_gone
    assert fixes(rep) == {"FS_GCS_ENABLE": 1.0, "FS_GCS_TIMEOUT": 2.0}
    assert "FS_GCS_ENABLE=1 FS_GCS_TIMEOUT=2" in rep.text()


def test_ardupilot_configured_is_safe_and_takes_over_after_fs_gcs_timeout() -> None:
    rep = assess(Autopilot.ARDUPILOT, {**AP_DEFAULTS, "FS_GCS_ENABLE": 1.0, "FS_GCS_TIMEOUT": 2.0}, 255)
    assert rep.safe and not rep.fixes and not rep.problems
    assert rep.takeover_s == 2.0 and rep.takeover_param == "FS_GCS_TIMEOUT"
    assert "RTL" in rep.app_gone and "SAFE" in rep.text()


def test_ardupilot_gcs_id_not_the_apps_never_sees_it_gone() -> None:
    # the second measurement: FS_GCS_ENABLE = 1 by hand, the app as 245, drifted 169-192 m
    rep = assess(Autopilot.ARDUPILOT, {**AP_DEFAULTS, "FS_GCS_ENABLE": 1.0, "FS_GCS_TIMEOUT": 2.0}, 245)
    assert not rep.safe
    assert "MAV_GCS_SYSID = 255 is not the app's system id 245" in rep.problems
    assert fixes(rep) == {"MAV_GCS_SYSID": 245.0}
    assert "--source-system 255" in rep.text()


def test_ardupilot_gcs_id_range_includes_the_app() -> None:
    p = {**AP_DEFAULTS, "FS_GCS_ENABLE": 5.0, "FS_GCS_TIMEOUT": 2.0, "MAV_GCS_SYSID": 240.0,
         "MAV_GCS_SYSID_HI": 250.0}
    rep = assess(Autopilot.ARDUPILOT, p, 245)
    assert rep.safe and "LAND" in rep.app_gone


def test_ardupilot_enabled_at_the_default_timeout_still_drifts_first() -> None:
    # the third measurement: RTL 5.0 s after the kill, 35 m of drift by then
    rep = assess(Autopilot.ARDUPILOT, {**AP_DEFAULTS, "FS_GCS_ENABLE": 1.0}, 255)
    assert not rep.safe
    assert fixes(rep) == {"FS_GCS_TIMEOUT": 2.0}
    assert "drifts downwind meanwhile" in rep.app_gone


def test_ardupilot_short_guid_timeout_is_raised_instead() -> None:
    rep = assess(Autopilot.ARDUPILOT, {**AP_DEFAULTS, "FS_GCS_ENABLE": 1.0, "FS_GCS_TIMEOUT": 2.0,
                                       "GUID_TIMEOUT": 1.0}, 255)
    assert not rep.safe and fixes(rep) == {"GUID_TIMEOUT": 3.0}


def test_ardupilot_older_name_of_the_gcs_id() -> None:
    p = {k: v for k, v in AP_DEFAULTS.items() if k != "MAV_GCS_SYSID"}
    p.update(FS_GCS_ENABLE=1.0, FS_GCS_TIMEOUT=2.0, SYSID_MYGCS=255.0)
    assert assess(Autopilot.ARDUPILOT, p, 255).safe
    rep = assess(Autopilot.ARDUPILOT, {**p, "SYSID_MYGCS": 254.0}, 255)
    assert fixes(rep) == {"SYSID_MYGCS": 255.0}


@pytest.mark.parametrize(("name", "value", "words"), [
    ("FS_GCS_ENABLE", None, "FS_GCS_ENABLE not reported"),
    ("GUID_TIMEOUT", None, "GUID_TIMEOUT not reported"),
    ("MAV_GCS_SYSID", None, "MAV_GCS_SYSID not reported"),
    ("FS_GCS_ENABLE", 9.0, "FS_GCS_ENABLE = 9 is out of its range [0, 7]"),
    ("FS_GCS_TIMEOUT", float("nan"), "FS_GCS_TIMEOUT = nan is out of its range"),
    ("MAV_GCS_SYSID", 0.0, "MAV_GCS_SYSID = 0 is out of its range [1, 255]"),
])
def test_ardupilot_missing_or_out_of_range_refuses_rather_than_guess(name: str, value: float | None,
                                                                     words: str) -> None:
    p = {**AP_DEFAULTS, "FS_GCS_ENABLE": 1.0, "FS_GCS_TIMEOUT": 2.0, name: value}
    rep = assess(Autopilot.ARDUPILOT, p, 255)
    assert not rep.safe and not rep.fixes
    assert any(words in u for u in rep.unreadable), rep.unreadable
    assert words in rep.text()


def test_ardupilot_optional_fence_missing_is_fine() -> None:
    p = {k: v for k, v in AP_DEFAULTS.items() if not k.startswith("FENCE")}
    assert assess(Autopilot.ARDUPILOT, {**p, "FS_GCS_ENABLE": 1.0, "FS_GCS_TIMEOUT": 2.0}, 255).safe


def test_ardupilot_fence_is_reported_beside_the_drift() -> None:
    rep = assess(Autopilot.ARDUPILOT, {**AP_DEFAULTS, "FENCE_ENABLE": 1.0}, 255)
    assert "until the fence (150 m" in rep.app_gone and not rep.safe


def test_px4_defaults_are_safe_and_take_over_after_com_of_loss_t() -> None:
    rep = assess(Autopilot.PX4, PX4_DEFAULTS, 245)
    assert rep.safe and rep.takeover_s == 1.0 and rep.takeover_param == "COM_OF_LOSS_T"
    assert "Position mode with a pilot's RC; without one the RC-loss action NAV_RCL_ACT = 2: Return" \
        in rep.targets_stop


@pytest.mark.parametrize(("rcl", "safe"), [(0, False), (1, True), (2, True), (3, True), (5, False), (6, False)])
def test_px4_position_mode_without_rc_is_the_rc_loss_action(rcl: int, safe: bool) -> None:
    rep = assess(Autopilot.PX4, {**PX4_DEFAULTS, "NAV_RCL_ACT": float(rcl)}, 245)
    assert rep.safe is safe
    if not safe:
        assert fixes(rep) == {"COM_OBL_RC_ACT": 5.0} and "NAV_RCL_ACT" in rep.problems[0]


@pytest.mark.parametrize(("act", "safe"), [(0, True), (1, False), (2, False), (3, True), (4, True),
                                           (5, True), (6, False), (7, False)])
def test_px4_offboard_loss_actions(act: int, safe: bool) -> None:
    rep = assess(Autopilot.PX4, {**PX4_DEFAULTS, "COM_OBL_RC_ACT": float(act)}, 245)
    assert rep.safe is safe
    if not safe:
        assert fixes(rep) == {"COM_OBL_RC_ACT": 5.0}


def test_px4_long_offboard_loss_timeout_is_refused() -> None:
    rep = assess(Autopilot.PX4, {**PX4_DEFAULTS, "COM_OF_LOSS_T": 30.0}, 245)
    assert not rep.safe and fixes(rep) == {"COM_OF_LOSS_T": 1.0}
    assert assess(Autopilot.PX4, {**PX4_DEFAULTS, "COM_OF_LOSS_T": 5.0}, 245).safe  # the app's watchdog follows


def test_px4_data_link_action_is_reported_for_a_lost_link() -> None:
    rep = assess(Autopilot.PX4, {**PX4_DEFAULTS, "NAV_DLL_ACT": 2.0}, 245)
    assert rep.safe and "COM_DL_LOSS_T = 10 s the data-link failsafe: Return" in rep.link_lost


def test_px4_missing_parameter_refuses() -> None:
    rep = assess(Autopilot.PX4, {**PX4_DEFAULTS, "COM_OBL_RC_ACT": None}, 245)
    assert not rep.safe and rep.unreadable == ["COM_OBL_RC_ACT not reported by the vehicle (or the read timed out)"]


def test_generic_autopilot_is_never_safe() -> None:
    rep = assess(Autopilot.GENERIC, {}, 245)
    assert not rep.safe and "neither PX4 nor ArduPilot" in rep.problems[0]


class _Link:
    """A vehicle's parameters over a fake link: reads answer, writes echo ``echo`` or the value."""

    autopilot = Autopilot.ARDUPILOT
    source_system = 255

    def __init__(self, params: dict[str, float], refuse: str = "") -> None:
        self.params = dict(params)
        self.refuse = refuse
        self.writes: list[tuple[str, float]] = []

    async def get_param(self, name: str, timeout_s: float = 2.0) -> float | None:
        return self.params.get(name)

    async def set_param(self, name: str, value: float, timeout_s: float = 2.0) -> float | None:
        self.writes.append((name, value))
        if name != self.refuse:
            self.params[name] = value
        return self.params.get(name)


async def test_configure_writes_reads_back_and_checks_again() -> None:
    from hexdob_gcs.flight.failsafe import preflight

    link = _Link(AP_DEFAULTS)
    pre = await preflight(link, "configure")
    assert pre.report.safe and link.writes == [("FS_GCS_ENABLE", 1.0), ("FS_GCS_TIMEOUT", 2.0)]
    assert pre.changes[0].startswith("FS_GCS_ENABLE: 0 -> 1")
    check_only = await preflight(_Link(AP_DEFAULTS), "check")
    assert not check_only.report.safe and not check_only.changes


async def test_configure_that_the_vehicle_does_not_take_is_refused_naming_the_parameter() -> None:
    from hexdob_gcs.flight.failsafe import preflight
    from hexdob_gcs.link.base import CommandDenied

    with pytest.raises(CommandDenied, match="could not set FS_GCS_TIMEOUT = 2 .the vehicle has 5"):
        await preflight(_Link(AP_DEFAULTS, refuse="FS_GCS_TIMEOUT"), "configure")
