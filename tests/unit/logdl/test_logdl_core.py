"""The sans-IO download core against a fake vehicle (seeded, simulated clock, no I/O):
lost LOG_DATA refilled, a stall re-requested then failed with what arrived, a log
shorter than listed refused, ranges and the list."""

from __future__ import annotations

import pytest
from fakevehicle import FakeLogs, SimDriver, log_bytes
from hypothesis import given, settings
from hypothesis import strategies as st

from hexdob_gcs.logdl.core import (
    Lister,
    LogEntry,
    Ranges,
    RequestData,
    RequestEnd,
    RequestList,
    Transfer,
    plan,
)


def _entry(logs: FakeLogs, i: int = 1) -> LogEntry:
    return next(e for e in logs.entries() if e.id == i)


def test_a_clean_link_takes_one_request_and_every_byte() -> None:
    logs = FakeLogs({1: log_bytes(10_000, 1)})
    tr = Transfer(_entry(logs))
    sink = bytearray(10_000)
    SimDriver(logs).run(tr, sink)
    assert tr.state == "done" and bytes(sink) == logs.logs[1]
    assert [type(r) for r in logs.requests] == [RequestData, RequestEnd]
    assert logs.requests[0] == RequestData(1, 0, 10_000)
    assert tr.stats.retries == 0 and tr.stats.refills == 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_lost_packets_are_asked_again_until_every_byte_is_here(seed: int) -> None:
    data = log_bytes(200_003, seed)  # not a multiple of 90: a short last packet
    logs = FakeLogs({3: data}, loss=0.2, seed=seed)
    tr = Transfer(_entry(logs, 3), merge_bytes=900)
    sink = bytearray(len(data))
    SimDriver(logs).run(tr, sink)
    assert tr.state == "done", tr.failure
    assert bytes(sink) == data and tr.received == len(data)
    assert tr.stats.refills >= 1
    asked = [r for r in logs.requests if isinstance(r, RequestData)]
    assert len(asked) > 1 and all(r.id == 3 for r in asked)
    # refills ask for the gaps, not the whole log again
    assert sum(r.count for r in asked[1:]) < len(data)


def test_a_stall_is_asked_again_a_bounded_number_of_times_then_fails_keeping_what_arrived() -> None:
    data = log_bytes(50_000, 4)
    logs = FakeLogs({1: data}, silent_after=18_000)
    tr = Transfer(_entry(logs), idle_s=1.0, max_retries=4)
    sink = bytearray(len(data))
    driver = SimDriver(logs)
    driver.run(tr, sink)
    assert tr.state == "failed"
    assert "stalled" in tr.failure and "4 re-requests" in tr.failure
    assert tr.received == 18_000 and bytes(sink[:18_000]) == data[:18_000]
    assert tr.stats.retries == 4
    again = [r for r in logs.requests if isinstance(r, RequestData)][1:]
    assert all(r.ofs == 18_000 for r in again)  # each re-request starts at the first missing byte
    assert isinstance(logs.requests[-1], RequestEnd)
    assert 4.0 <= driver.t <= 6.0  # (retries + 1) idle periods, not more


def test_a_transfer_starting_from_ranges_on_disk_asks_only_for_the_rest() -> None:
    data = log_bytes(30_000, 5)
    logs = FakeLogs({1: data})
    have = Ranges([(0, 9_000), (12_000, 20_000)])
    tr = Transfer(_entry(logs), have, merge_bytes=0)
    sink = bytearray(len(data))
    sink[0:9_000] = data[0:9_000]
    sink[12_000:20_000] = data[12_000:20_000]
    SimDriver(logs).run(tr, sink)
    assert tr.state == "done" and bytes(sink) == data
    asked = [r for r in logs.requests if isinstance(r, RequestData)]
    assert asked[0] == RequestData(1, 9_000, 3_000)
    assert asked[1] == RequestData(1, 20_000, 10_000)


def test_a_complete_have_asks_for_nothing() -> None:
    tr = Transfer(LogEntry(1, 500), Ranges([(0, 500)]))
    assert tr.start(0.0) == [RequestEnd()] and tr.state == "done"


def test_a_log_shorter_than_listed_fails_and_says_so() -> None:
    data = log_bytes(9_000, 6)
    logs = FakeLogs({1: data}, listed={1: 12_000})
    tr = Transfer(_entry(logs))
    SimDriver(logs).run(tr, bytearray(12_000))
    assert tr.state == "failed"
    assert "has 9000 bytes of log 1, which it listed as 12000" in tr.failure
    assert tr.received == 9_000


def test_bytes_past_the_listed_size_are_not_kept() -> None:
    # a log still being written: the vehicle has more than it listed when asked
    data = log_bytes(10_000, 7)
    logs = FakeLogs({1: data}, listed={1: 7_777})
    tr = Transfer(_entry(logs))
    tr.start(0.0)
    writes, _ = tr.on_data(1, 7_740, 90, data[7_740:7_830], 0.1)
    assert [(w.ofs, len(w.data)) for w in writes] == [(7_740, 37)]
    assert tr.stats.beyond_size_bytes == 53


def test_data_of_another_log_is_ignored() -> None:
    tr = Transfer(LogEntry(2, 900))
    tr.start(0.0)
    assert tr.on_data(1, 0, 90, bytes(90), 0.1) == ([], [])
    assert tr.received == 0


def test_the_list_waits_for_every_entry_and_asks_again_when_one_is_lost() -> None:
    logs = FakeLogs({1: b"a" * 10, 2: b"b" * 20, 3: b"c" * 30})
    lister = Lister(idle_s=1.0, retries=2)
    assert lister.start(0.0) == [RequestList()]
    es = logs.entries()
    lister.on_entry(es[0], 0.01)
    lister.on_entry(es[2], 0.02)  # entry 2 lost
    assert not lister.done and lister.poll(0.5) == []
    assert lister.poll(1.1) == [RequestList()]
    for e in es:
        lister.on_entry(e, 1.2)
    assert lister.done and lister.complete and [e.id for e in lister.sorted_entries()] == [1, 2, 3]


def test_no_logs_and_no_answer() -> None:
    lister = Lister()
    lister.start(0.0)
    lister.on_entry(LogEntry(0, 0, 0, 0, 0), 0.1)
    assert lister.done and lister.sorted_entries() == [] and lister.error is None
    silent = Lister(idle_s=1.0, retries=2)
    silent.start(0.0)
    asked = [r for k in range(1, 10) for r in silent.poll(k * 1.0)]
    assert len(asked) == 2 and silent.done
    assert silent.error is not None and "did not answer LOG_REQUEST_LIST (3 tries" in silent.error


def test_plan_merges_close_gaps() -> None:
    assert plan([(0, 10), (15, 20), (100, 110)], 10) == [(0, 20), (100, 110)]
    assert plan([(0, 10), (15, 20)], 0) == [(0, 10), (15, 20)]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 300), st.integers(0, 60)), max_size=30))
def test_ranges_agree_with_a_set_of_bytes(adds: list[tuple[int, int]]) -> None:
    r = Ranges()
    have: set[int] = set()
    for a, n in adds:
        new = r.add(a, a + n)
        fresh = set(range(a, a + n)) - have
        assert sum(b - s for s, b in new) == len(fresh)
        have |= fresh
    assert r.total() == len(have)
    missing = {x for a, b in r.missing_in(0, 400) for x in range(a, b)}
    assert missing == set(range(400)) - have
    spans = r.as_list()
    assert all(a < b for a, b in spans) and all(spans[k][1] < spans[k + 1][0] for k in range(len(spans) - 1))
