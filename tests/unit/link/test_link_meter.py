"""The link meter on synthetic traffic: known delays, jitter, loss, steps, and bad input.

Everything runs on feed time (a seeded event simulation), never on the wall clock.
"""

from __future__ import annotations

import heapq
import math
import random
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import pytest

from hexdob_gcs.link.meter import NO_TIMESYNC_NOTE, LinkMeter, quantile

Delay = Callable[[float], float]
STREAMS = ("LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "HIGHRES_IMU")


def _state(name: str, vehicle_s: float) -> SimpleNamespace:
    if name == "HIGHRES_IMU":
        return SimpleNamespace(time_usec=int(vehicle_s * 1e6))
    return SimpleNamespace(time_boot_ms=int(vehicle_s * 1e3))


def simulate(meter: LinkMeter, duration_s: float, *, down: Delay = lambda t: 0.02, up: Delay = lambda t: 0.02,
             jitter_s: float = 0.0, loss: float = 0.0, rate_hz: float = 50.0, seed: int = 1,
             vehicle_offset_s: float = 123.456, clock_rate: float = 1.0, answer: bool = True,
             t0: float = 1000.0, observe: Callable[[float, LinkMeter], None] | None = None,
             stamps: bool = True) -> None:
    """Feed ``meter`` ``duration_s`` of a vehicle streaming states and answering TIMESYNC.

    The vehicle clock is ``(ground − t0) * clock_rate + vehicle_offset_s``; each frame
    down takes ``down(send time) + U(0, jitter)`` and is lost with probability ``loss``;
    each request up takes ``up(send time)``.
    """
    rng = random.Random(seed)
    events: list[tuple[float, int, str, Any, int | None]] = []
    n = 0
    seq = 0

    def vclock(t: float) -> float:
        return (t - t0) * clock_rate + vehicle_offset_s

    def push(send_t: float, name: str, msg: Any) -> None:
        nonlocal n, seq
        seq = (seq + 1) % 256
        n += 1
        if rng.random() < loss:
            return
        heapq.heappush(events, (send_t + down(send_t) + rng.uniform(0.0, jitter_s), n, name, msg, seq))

    k = 0
    while k / rate_hz < duration_s:
        t = t0 + k / rate_hz
        for name in STREAMS:
            push(t, name, _state(name, vclock(t)) if stamps else SimpleNamespace())
        k += 1
    while events:
        arrival, _, name, msg, s = heapq.heappop(events)
        if meter.timesync_due(arrival):
            ts1 = meter.timesync_request(arrival)
            if answer:
                at_vehicle = arrival + up(arrival)
                push(at_vehicle, "TIMESYNC", SimpleNamespace(tc1=int(vclock(at_vehicle) * 1e9), ts1=ts1))
        meter.feed(arrival, name, msg, s)
        meter.note_rx_bytes(arrival, 40)
        if observe is not None:
            observe(arrival, meter)


def test_known_symmetric_delay_gives_rtt_one_way_ages_and_offset() -> None:
    m = LinkMeter()
    simulate(m, 20.0, down=lambda t: 0.040, up=lambda t: 0.040, jitter_s=0.004)
    q = m.quality()
    assert q.source == "timesync" and q.note == ""
    assert q.rtt_s == pytest.approx(0.082, abs=0.006)
    assert q.rtt_p95_s >= q.rtt_s
    assert q.downlink_s == pytest.approx(0.042, abs=0.006)
    assert q.uplink_s == pytest.approx(0.040, abs=0.006)
    assert q.clock_offset_s == pytest.approx(123.456 - 1000.0, abs=0.005)
    assert 0.001 < q.jitter_s < 0.004
    assert q.vehicle_clock_rate == pytest.approx(1.0, abs=0.01)
    assert q.timesync_answered >= 15 and q.timesync_sent >= q.timesync_answered
    assert q.loss_link == 0.0 and all(v == pytest.approx(0.0, abs=0.01) for v in q.loss_streams.values())
    assert q.rates_hz["HIGHRES_IMU"] == pytest.approx(50.0, rel=0.05)
    assert q.rx_bytes_per_s == pytest.approx(40 * 50 * 3, rel=0.1)
    assert math.isnan(q.tx_bytes_per_s)  # nothing was noted as sent
    d = q.as_dict()
    assert d["source"] == "timesync" and d["tx_bytes_per_s"] is None and isinstance(d["loss_streams"], dict)


def test_asymmetric_change_after_the_offset_is_known_is_told_apart() -> None:
    # 20 ms each way for 15 s (the offset is learnt), then the downlink alone goes to 120 ms
    m = LinkMeter()
    simulate(m, 25.0, down=lambda t: 0.020 if t < 1015.0 else 0.120, up=lambda t: 0.020)
    q = m.quality()
    assert q.rtt_s == pytest.approx(0.140, abs=0.006)
    assert q.downlink_s == pytest.approx(0.120, abs=0.006)
    assert q.uplink_s == pytest.approx(0.020, abs=0.006)


def test_loss_from_sequence_gaps_and_stream_stamps() -> None:
    m = LinkMeter()
    simulate(m, 20.0, loss=0.2, jitter_s=0.002, seed=4)
    q = m.quality()
    assert 0.12 < q.loss_link < 0.28
    for name in STREAMS:
        assert 0.12 < q.loss_streams[name] < 0.28, q.loss_streams
        assert q.rates_hz[name] == pytest.approx(40.0, rel=0.15)
    assert q.rtt_s == pytest.approx(0.040, abs=0.005)  # a lost request is never paired


@pytest.mark.parametrize("direction", ["both", "down"])
@pytest.mark.parametrize("step_t", [1015.0, 1015.13, 1015.6])  # 1015.13: just after a request went out
def test_a_step_from_20_to_120_ms_is_followed_within_2_s_and_bumps_the_revision(direction: str, step_t: float) -> None:
    seen: dict[str, float] = {}
    revisions: list[tuple[float, int]] = []

    def down(t: float) -> float:
        return 0.020 if t < step_t else 0.120

    def up(t: float) -> float:
        return 0.020 if t < step_t or direction == "down" else 0.120

    def observe(t: float, meter: LinkMeter) -> None:
        if t < step_t or len(seen) == 3:
            return
        if not revisions or revisions[-1][1] != meter.revision:
            revisions.append((t, meter.revision))
        q = meter.quality(t)
        want_rtt = 0.240 if direction == "both" else 0.140
        if "down" not in seen and abs(q.downlink_s - 0.120) < 0.02:
            seen["down"] = t
        if "rtt" not in seen and abs(q.rtt_s - want_rtt) < 0.03:
            seen["rtt"] = t
        if "up" not in seen and abs(q.uplink_s - up(t)) < 0.02 and t > step_t + 0.2:
            seen["up"] = t

    m = LinkMeter()
    simulate(m, 22.0, down=down, up=up, jitter_s=0.005, seed=2, observe=observe)
    assert set(seen) == {"down", "rtt", "up"}, seen
    assert max(seen.values()) - step_t <= 2.0, {k: round(v - step_t, 3) for k, v in seen.items()}
    assert revisions and revisions[0][0] - step_t <= 1.0  # the revision moved with the downlink
    assert m.changes[-1][0] > step_t


def test_no_timesync_answer_falls_back_to_timestamps_and_says_so() -> None:
    m = LinkMeter()
    simulate(m, 10.0, down=lambda t: 0.040 if t < 1005.0 else 0.090, answer=False)
    q = m.quality()
    assert q.source == "timestamps" and NO_TIMESYNC_NOTE in q.note
    assert math.isnan(q.rtt_s) and math.isnan(q.uplink_s) and math.isnan(q.clock_offset_s)
    assert q.timesync_sent >= 5 and q.timesync_answered == 0
    # the constant 40 ms is invisible; the 50 ms more is the excess over the fastest frame
    assert q.downlink_s == pytest.approx(0.050, abs=0.005)


def test_a_sped_up_vehicle_clock_gives_no_one_way_ages_but_keeps_the_rtt() -> None:
    m = LinkMeter()
    simulate(m, 10.0, clock_rate=3.0)
    q = m.quality()
    assert q.source == "rtt-only" and "3.00x" in q.note and "unavailable" in q.note
    assert math.isnan(q.downlink_s) and math.isnan(q.jitter_s)
    assert q.rtt_s == pytest.approx(0.040, abs=0.003)
    assert q.uplink_s == pytest.approx(0.020, abs=0.002)  # half the RTT, said in the note
    assert q.vehicle_clock_rate == pytest.approx(3.0, rel=0.05)


def test_timesync_alone_without_states_gives_rtt() -> None:
    m = LinkMeter()
    simulate(m, 8.0, stamps=False)
    q = m.quality()
    assert q.rtt_s == pytest.approx(0.040, abs=0.003) and math.isnan(q.downlink_s)


def test_bad_input_from_the_wire_never_raises() -> None:
    m = LinkMeter()
    simulate(m, 5.0)
    t = 1006.0
    bad: list[tuple[str, Any]] = [
        ("TIMESYNC", SimpleNamespace(tc1=float("nan"), ts1=1)),
        ("TIMESYNC", SimpleNamespace(tc1="x", ts1=None)),
        ("TIMESYNC", SimpleNamespace(tc1=-5, ts1=7)),
        ("TIMESYNC", SimpleNamespace(tc1=1 << 70, ts1=7)),
        ("TIMESYNC", SimpleNamespace(tc1=10, ts1=123456789)),  # unknown ts1
        ("TIMESYNC", SimpleNamespace(tc1=0, ts1=5)),  # the vehicle's own request
        ("TIMESYNC", SimpleNamespace()),
        ("LOCAL_POSITION_NED", SimpleNamespace(time_boot_ms=float("inf"))),
        ("LOCAL_POSITION_NED", SimpleNamespace(time_boot_ms=-1)),
        ("LOCAL_POSITION_NED", SimpleNamespace()),
        ("HIGHRES_IMU", SimpleNamespace(time_usec=1_700_000_000_000_000)),  # epoch time: skipped
        ("ATTITUDE", None),
    ]
    for name, msg in bad:
        m.feed(t, name, msg, seq=None)
    m.feed(float("nan"), "ATTITUDE", SimpleNamespace(time_boot_ms=1))
    m.feed(t, "ATTITUDE", SimpleNamespace(time_boot_ms=1), seq="junk")  # type: ignore[arg-type]
    c = m.counts
    assert c["unknown"] >= 1 and c["vehicle_requests"] == 1 and c["bad"] >= 3 and c["bad_messages"] >= 4
    q = m.quality(t)
    assert q.rtt_s == pytest.approx(0.040, abs=0.003)


def test_duplicated_and_future_answers_and_a_reboot() -> None:
    m = LinkMeter()
    simulate(m, 10.0)
    good = m.quality()
    # a duplicated answer: the second is unknown, not a second sample
    ts1 = m.timesync_request(1011.0)
    m.feed(1011.04, "TIMESYNC", SimpleNamespace(tc1=int((11.02 + 123.456) * 1e9), ts1=ts1))
    m.feed(1011.05, "TIMESYNC", SimpleNamespace(tc1=int((11.02 + 123.456) * 1e9), ts1=ts1))
    assert m.counts["unknown"] >= 1
    # one answer from the future: held as a candidate, the offset is not moved
    ts1 = m.timesync_request(1012.0)
    m.feed(1012.04, "TIMESYNC", SimpleNamespace(tc1=int(9e17), ts1=ts1))
    assert m.quality(1012.05).clock_offset_s == pytest.approx(good.clock_offset_s, abs=0.002)
    # the vehicle reboots: its clock restarts at 0; both the states and TIMESYNC follow
    simulate(m, 12.0, t0=1013.0, vehicle_offset_s=0.5, seed=9)
    q = m.quality()
    assert q.source == "timesync", q.note
    assert q.clock_offset_s == pytest.approx(0.5 - 1013.0, abs=0.005)
    assert q.downlink_s == pytest.approx(0.020, abs=0.004)
    assert m.counts["clock_jumps"] >= 1


def test_quantile() -> None:
    assert quantile([], 0.5) != quantile([], 0.5)
    assert quantile([3.0, 1.0, 2.0], 0.5) == 2.0
    assert quantile([0.0, 10.0], 0.95) == pytest.approx(9.5)
