"""The sans-IO core as a radio: air time, the buffer, half duplex, delay steps; radio profiles.

Everything runs on the core's own clock (``t_s`` passed in), so times are exact.
"""

from __future__ import annotations

import math
from typing import Any

import pytest

from hexdob_gcs.cli import main
from hexdob_gcs.proxy.core import ProxyCore, Release
from hexdob_gcs.proxy.profile import PROFILE_DIR, builtin_profiles, load_profile, profile_from_dict
from hexdob_gcs.proxy.radio import AirChannel, AirFrame
from hexdob_gcs.schema import ConfigError

RADIO_PROFILES = ("sik-57k6", "sik-250k", "wifi", "cellular", "radio40", "delay-step")


def _core(raw: dict[str, Any], seed: int = 1) -> ProxyCore:
    return ProxyCore(profile_from_dict(raw), seed)


def _drain(core: ProxyCore, direction: str) -> list[Release]:
    return core.pop_due(direction, math.inf)


def _release_times(core: ProxyCore, direction: str) -> list[float]:
    return [r.release_s for r in _drain(core, direction)]


# -- air time -----------------------------------------------------------------------------


def test_serialisation_delay_is_bytes_times_8_over_the_rate_and_frames_queue_fifo(packer: Any) -> None:
    p = packer()
    frame = p.attitude(1)
    n = len(frame)
    core = _core({"both": {"rate_bps": 8000.0, "frame_overhead_bytes": 10, "air_latency_s": 0.005}})
    air_s = (n + 10) * 8 / 8000.0
    assert core.feed("downlink", 0.0, frame) == []  # a radio frame is scheduled once on the air
    assert core.next_release_s("downlink") == pytest.approx(air_s + 0.005)
    for _ in range(3):  # three more at once: each waits for the one before it
        core.feed("downlink", 0.0, p.attitude(1))
    assert core.pop_due("downlink", air_s + 0.004) == []
    times = _release_times(core, "downlink")
    assert times == pytest.approx([(k + 1) * air_s + 0.005 for k in range(4)], abs=1e-12)
    s = core.stats()["downlink"]
    assert s["air_frames"] == 4 and s["air_bytes"] == 4 * n and s["frames_out"] == 0
    assert s["queue_delay_max_ms"] == pytest.approx(3 * air_s * 1e3, abs=1e-3)
    assert s["queue_delay_mean_ms"] == pytest.approx(1.5 * air_s * 1e3, abs=1e-3)
    assert s["queue_max_bytes"] == 4 * n
    assert core.stats()["uplink"]["air_frames"] == 0  # full duplex: the uplink has its own channel


def test_a_frame_arriving_after_the_air_went_idle_starts_at_once(packer: Any) -> None:
    p = packer()
    n = len(p.attitude(0))
    core = _core({"downlink": {"rate_bps": 10000.0}})
    core.feed("downlink", 0.0, p.attitude(0))
    core.feed("downlink", 1.0, p.attitude(1))
    assert _release_times(core, "downlink") == pytest.approx([n * 8e-4, 1.0 + n * 8e-4])
    # the uplink is not a radio: it goes through as before
    core.feed("uplink", 2.0, p.heartbeat())
    assert _release_times(core, "uplink") == [2.0]


# -- the buffer -----------------------------------------------------------------------------


def test_a_16kB_per_s_stream_through_57k6_fills_the_buffer_then_drops_the_newest(packer: Any) -> None:
    p = packer()
    n = len(p.attitude(0))
    rate_bps, queue = 57600.0, 1850
    core = _core({"downlink": {"rate_bps": rate_bps, "queue_bytes": queue}})
    dt = n / 16000.0  # 16 kB/s of frames
    frames = 3000
    accepted: list[int] = []
    for i in range(frames):
        before = core.stats()["downlink"]["dropped"]["queue"]
        core.feed("downlink", i * dt, p.attitude(i))
        if core.stats()["downlink"]["dropped"]["queue"] == before:
            accepted.append(i)
    out = _drain(core, "downlink")
    s = core.stats()["downlink"]
    # what left is exactly what the buffer took, in order (drop-tail: the newest is dropped)
    assert [int.from_bytes(r.data[10:14], "little") for r in out] == accepted
    assert s["dropped"]["queue"] == frames - len(accepted) > 0
    assert s["air_frames"] == len(accepted) and s["dropped_total"] == s["dropped"]["queue"]
    # the buffer fills before the first drop: 16 kB/s in, 7.2 kB/s out
    kept = set(accepted)
    first_drop = next(i for i in range(frames) if i not in kept)
    fill_s = (queue - n) / (16000.0 - rate_bps / 8)
    assert first_drop * dt == pytest.approx(fill_s, abs=2 * dt + n * 8 / rate_bps)
    assert queue - n < s["queue_max_bytes"] <= queue
    # the queueing delay grows to the buffer's drain time, queue_bytes * 8 / rate
    waits = [r.release_s - i * dt - n * 8 / rate_bps for r, i in zip(out, accepted, strict=True)]
    assert waits[0] == pytest.approx(0.0, abs=1e-12)
    drain_s = queue * 8 / rate_bps
    assert drain_s - 2 * n * 8 / rate_bps < max(waits) <= drain_s
    assert s["queue_delay_max_ms"] == pytest.approx(max(waits) * 1e3, abs=1e-3)
    assert all(b >= a - 1e-12 for a, b in zip(waits[:50], waits[1:51], strict=True))  # growing while it fills
    # the carried rate is the air rate
    span = out[-1].release_s - out[0].release_s
    assert (s["air_bytes"] - n) * 8 / span == pytest.approx(rate_bps, rel=1e-6)


def test_loss_composes_frames_lost_on_the_air_still_take_air_time(packer: Any) -> None:
    p = packer()
    n = len(p.attitude(0))
    core = _core({"downlink": {"rate_bps": 8000.0, "loss": 0.3, "jitter_s": 0.01}}, seed=4)
    for i in range(400):
        core.feed("downlink", i * 0.001, p.attitude(i))
    out = _drain(core, "downlink")
    s = core.stats()["downlink"]
    assert s["air_frames"] == 400 and s["dropped"]["loss"] == 400 - len(out)
    assert 0.2 < s["dropped"]["loss"] / 400 < 0.4
    # jitter and FIFO order as before, counted from the end of the air time
    times = [r.release_s for r in out]
    assert times == sorted(times) and times[-1] <= 400 * n * 8 / 8000.0 + 0.01 + 1e-9
    # the same seed loses the same frames as the same profile without a radio
    plain = _core({"downlink": {"loss": 0.3, "jitter_s": 0.01}}, seed=4)
    q = packer()
    for i in range(400):
        plain.feed("downlink", i * 0.001, q.attitude(i))
    assert plain.stats()["downlink"]["dropped"]["loss"] == s["dropped"]["loss"]


# -- half duplex ---------------------------------------------------------------------------


def _air(turnaround_s: float, window_s: float) -> AirChannel:
    return AirChannel(("uplink", "downlink"), turnaround_s, window_s)


def _starts(air: AirChannel, frames: list[AirFrame], now_s: float = 100.0) -> list[tuple[str, float]]:
    for f in frames:
        air.offer(f)
    return [(f.direction, start) for f, start, _ in air.advance(now_s)]


def test_half_duplex_directions_take_turns_and_each_change_costs_the_turnaround() -> None:
    t_air, ta = 0.010, 0.002
    frames = [AirFrame(d, 0.0, 20, t_air) for d in ("uplink", "uplink", "downlink", "downlink")]
    # no window: whoever waits gets the channel next (uplink first: it is first in order)
    got = _starts(_air(ta, 0.0), frames)
    assert got == [("uplink", 0.0), ("downlink", pytest.approx(t_air + ta)),
                   ("uplink", pytest.approx(2 * t_air + 2 * ta)), ("downlink", pytest.approx(3 * t_air + 3 * ta))]
    # a 25 ms window: a direction keeps the channel for what starts inside its window
    frames = [AirFrame(d, 0.0, 20, t_air) for d in ("uplink",) * 4 + ("downlink",) * 2]
    air = _air(ta, 0.025)
    got = _starts(air, frames)
    assert [d for d, _ in got] == ["uplink"] * 3 + ["downlink"] * 2 + ["uplink"]
    assert got[3][1] == pytest.approx(3 * t_air + ta) and got[5][1] == pytest.approx(5 * t_air + 2 * ta)
    assert air.turnarounds == 2


def test_half_duplex_a_direction_with_nothing_ready_yields_and_the_air_is_shared() -> None:
    air = _air(0.004, 0.1)
    air.offer(AirFrame("downlink", 0.0, 50, 0.01))
    assert [(f.direction, s) for f, s, _ in air.advance(0.0)] == [("downlink", 0.0)]
    # an uplink frame arriving while the downlink holds its window but has nothing ready
    air.offer(AirFrame("uplink", 0.005, 20, 0.004))
    assert air.next_start_s() == pytest.approx(0.014)  # after the downlink frame and a turnaround
    assert air.advance(0.0139) == []  # not decided before its time
    assert [(f.direction, s) for f, s, _ in air.advance(0.014)] == [("uplink", pytest.approx(0.014))]


def test_sik_half_duplex_shares_the_air_between_two_saturated_directions(packer: Any) -> None:
    prof = load_profile("sik-57k6", {"both.loss": 0.0, "both.jitter_s": 0.0})
    core = ProxyCore(prof, 1)
    down, up = packer(1, 1), packer(255, 190)
    t = 0.0
    for i in range(4000):  # 10 kB/s down, 5 kB/s up for 10 s: far beyond the air
        t = i * 0.0025
        core.feed("downlink", t, down.attitude(i))
        if i % 2 == 0:
            core.feed("uplink", t, up.attitude(i))
    core.advance(t)
    s = core.stats()
    busy = s["uplink"]["air_time_s"] + s["downlink"]["air_time_s"]
    turns = s["radio"]["turnarounds"]
    assert s["radio"]["half_duplex"] and turns > 50
    # the channel is never used twice at once: air time plus turnarounds fit in the elapsed time
    assert busy + turns * prof.radio.turnaround_s <= t + 0.2
    assert busy > 0.9 * (t - 0.2 * turns * prof.radio.turnaround_s) - 1.0
    # each direction gets a fair share while both are backlogged (the windows alternate)
    share = s["uplink"]["air_time_s"] / busy
    assert 0.35 < share < 0.65, share
    for d in ("uplink", "downlink"):
        assert s[d]["dropped"]["queue"] > 0 and s[d]["queue_max_bytes"] <= 1850
    # a backlogged frame waits at most its buffer's share of the air plus the other's windows
    assert s["uplink"]["queue_delay_max_ms"] < 1e3 * (2 * 1850 * 8 * (1 + 20 / 40) / prof.uplink.rate_bps + 0.5)


# -- the delay step ---------------------------------------------------------------------------


def test_a_delay_step_takes_effect_at_its_time_on_the_proxy_clock(packer: Any) -> None:
    core = ProxyCore(profile_from_dict({"both": {"delay_s": 0.02, "steps": [{"at_s": 20.0, "delay_s": 0.12}]}}),
                     1, start_s=100.0)
    p = packer()
    for t in (119.0, 119.999, 120.0, 125.0):
        core.feed("downlink", t, p.attitude(0))
    assert _release_times(core, "downlink") == pytest.approx([119.02, 120.019, 120.12, 125.12])


def test_the_delay_step_profile_steps_on_the_vehicle_clock(packer: Any) -> None:
    prof = load_profile("delay-step")
    assert prof.clock == "vehicle" and prof.downlink.steps[0].at_s == 20.0
    core = ProxyCore(prof, 1, start_s=0.0)
    p = packer()
    boot_ms = 3_600_000  # the vehicle booted an hour ago; the step counts from the first frame
    out: list[float] = []
    for k, t in enumerate((0.0, 19.9, 20.0, 30.0)):
        core.feed("downlink", 50.0 + k, p.attitude(boot_ms + int(t * 1000)))
        out += [r.release_s - (50.0 + k) for r in _drain(core, "downlink")]
    assert out == pytest.approx([0.02, 0.02, 0.12, 0.12])


# -- profiles ------------------------------------------------------------------------------


def test_every_profile_in_the_directory_loads_and_the_radio_ones_say_what_they_are() -> None:
    names = builtin_profiles()
    assert set(RADIO_PROFILES) <= set(names)
    for path in sorted(PROFILE_DIR.glob("*.toml")):
        prof = load_profile(path)
        assert prof.description and prof.name == path.stem
        assert load_profile(prof.name) == prof
    sik = load_profile("sik-57k6")
    assert sik.radio.half_duplex and sik.radio.turnaround_s > 0 and sik.radio.window_s <= 0.131  # MAX_WINDOW
    assert sik.downlink.rate_bps < 64000 and sik.downlink.queue_bytes == 1850
    assert 0.020 <= sik.downlink.air_latency_s <= 0.040
    assert load_profile("sik-250k").uplink.rate_bps > 150e3
    r40 = load_profile("radio40")
    assert (r40.downlink.delay_s, r40.downlink.jitter_s, r40.downlink.loss, r40.downlink.preserve_order) == \
        (0.040, 0.010, 0.05, True)
    cell = load_profile("cellular")
    assert cell.downlink.delay_s == 0.1 and cell.downlink.rate_bps >= 1e6
    assert load_profile("wifi").downlink.burst_p_good_bad > 0


@pytest.mark.parametrize(("raw", "message"), [
    ({"radio": {"half_duplx": True}}, r"radio\.half_duplx: unknown key; allowed keys here are: half_duplex"),
    ({"both": {"rate_bps": -1.0}}, r"both\.rate_bps: -1\.0 is out of range"),
    ({"radio": {"half_duplex": True}}, r"radio\.half_duplex: a shared air channel needs rate_bps > 0"),
    ({"radio": {"turnaround_s": 11.0}}, r"radio\.turnaround_s: 11\.0 is out of range"),
    ({"downlink": {"queue_bytes": 100}}, r"downlink\.queue_bytes: 100: a queue fills only behind a rate limit"),
    ({"both": {"steps": [{"at_s": 5.0, "delay_s": 0.1}, {"at_s": 1.0, "delay_s": 0.2}]}},
     r"both\.steps\[1\]\.at_s: 1\.0: steps must be in increasing at_s"),
    ({"uplink": {"steps": [{"at_s": 5.0}]}}, r"uplink\.steps\[0\]\.delay_s: is required"),
    ({"uplink": {"frame_overhead_bytes": 1.5}}, r"uplink\.frame_overhead_bytes"),
])
def test_bad_radio_keys_are_refused_naming_the_key_path(raw: dict[str, Any], message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        profile_from_dict(raw)


def test_radio_overrides_and_the_cli_error(capsys: pytest.CaptureFixture[str]) -> None:
    p = load_profile("clean", {"radio.half_duplex": True, "both.rate_bps": 64000})
    assert p.radio.half_duplex and p.uplink.rate_bps == 64000
    assert main(["proxy", "--listen", "pty", "--vehicle", "udpin:127.0.0.1:0", "--profile", "sik-57k6",
                 "--set", "radio.window_s=-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "radio.window_s: -1 is out of range" in err[0] and "Traceback" not in err[0]
    assert main(["proxy", "--listen", "udpin:127.0.0.1:0", "--vehicle", "pty"]) == 3
    err = capsys.readouterr().err
    assert "use it with --listen, not --vehicle" in err and "Traceback" not in err
    assert main(["proxy", "--listen", "/dev/ttyUSB0,57600", "--vehicle", "udpin:127.0.0.1:0"]) == 3
    assert "--listen pty[:BAUD]" in capsys.readouterr().err


def test_help_lists_the_radio_keys(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        main(["proxy", "--help"])
    text = capsys.readouterr().out
    for key in ("rate_bps", "queue_bytes", "frame_overhead_bytes", "air_latency_s", "steps", "half_duplex",
                "turnaround_s", "window_s", "pty[:BAUD]"):
        assert key in text, key


def test_switching_to_and_from_a_radio_profile_keeps_buffered_frames(packer: Any) -> None:
    p = packer()
    core = ProxyCore(load_profile("clean"), 1)
    core.feed("downlink", 0.0, p.attitude(0))
    core.set_profile(load_profile("sik-57k6", {"both.loss": 0.0, "both.jitter_s": 0.0}))
    for i in range(1, 6):
        core.feed("downlink", 0.0, p.attitude(i))
    core.feed("uplink", 0.0, p.heartbeat())
    assert core.stats()["downlink"]["queued"] == 6  # one released at once, five in the radio
    core.set_profile(load_profile("clean"))  # full duplex again: the buffered frames still go out
    out = _drain(core, "downlink") + _drain(core, "uplink")
    assert len(out) == 7 and core.stats()["downlink"]["queued"] == core.stats()["uplink"]["queued"] == 0
