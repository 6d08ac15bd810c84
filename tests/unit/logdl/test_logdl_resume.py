"""Downloads through the asyncio shell and the ``.part`` on disk (an in-memory link,
seeded): a stopped run keeps what arrived and a second continues it; a ``.part`` is
renamed only once it holds every byte of the log's size; the command over loopback UDP."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from fakevehicle import FakeLink, FakeLogs, UdpVehicle, log_bytes

from hexdob_gcs.cli.exits import ExitCode
from hexdob_gcs.cli.main import main
from hexdob_gcs.logdl.core import RequestData
from hexdob_gcs.logdl.mavlink import LogClient, decode_log_packet
from hexdob_gcs.logdl.partfile import PartFile, part_paths

FAST = {"idle_s": 0.15, "retries": 3}


async def _download(logs: FakeLogs, final: Path, log_id: int = 1):  # type: ignore[no-untyped-def]
    client = LogClient(FakeLink(logs), tick_s=0.02)  # type: ignore[arg-type]
    try:
        lister = await client.list_logs(idle_s=0.2)
        entry = lister.entries[log_id]
        return await client.download(entry, final, **FAST)
    finally:
        client.close()


async def test_a_stopped_download_keeps_a_part_and_the_next_run_continues_it(tmp_path: Path) -> None:
    data = log_bytes(100_000, 11)
    final = tmp_path / "log_1.bin"
    part, meta = part_paths(final)
    first = await _download(FakeLogs({1: data}, silent_after=40_050), final)
    assert not first.ok and not final.exists()
    assert "40050 of 100000 bytes" in first.message and "run again to resume" in first.message
    assert part.read_bytes()[:40_050] == data[:40_050]
    assert json.loads(meta.read_text())["ranges"] == [[0, 40_050]]
    again = FakeLogs({1: data}, loss=0.1, seed=3)
    second = await _download(again, final)
    assert second.ok, second.message
    assert final.read_bytes() == data and not part.exists() and not meta.exists()
    assert second.resumed_bytes == 40_050
    asked = [r for r in again.requests if isinstance(r, RequestData)]
    assert asked[0] == RequestData(1, 40_050, 100_000 - 40_050)
    assert any(f"resuming {part.name}: 40050 of 100000" in n for n in second.notes)


async def test_a_part_claiming_more_than_it_holds_is_not_renamed(tmp_path: Path) -> None:
    data = log_bytes(20_000, 12)
    final = tmp_path / "log_1.bin"
    part, meta = part_paths(final)
    entry = FakeLogs({1: data}).entries()[0]
    part.write_bytes(data[:15_000])  # the ranges file says all of it arrived: it did not
    meta.write_text(json.dumps({"schema": "hexdob-logpart/1", "entry": {"id": 1, "size": 20_000,
                                "time_utc": entry.time_utc}, "ranges": [[0, 20_000]]}))
    pf = PartFile(final, entry)
    assert pf.open().as_list() == [(0, 15_000)]
    assert pf.finish() is False and not final.exists()
    pf.close()
    res = await _download(FakeLogs({1: data}), final)
    assert res.ok and final.read_bytes() == data and res.resumed_bytes == 15_000


async def test_a_log_shorter_than_listed_stays_a_part(tmp_path: Path) -> None:
    data = log_bytes(9_000, 13)
    final = tmp_path / "log_1.bin"
    res = await _download(FakeLogs({1: data}, listed={1: 9_500}), final)
    assert not res.ok and not final.exists()
    assert "listed as 9500 bytes" in res.message and "9000 of 9500 bytes" in res.message
    assert part_paths(final)[0].exists()


async def test_a_part_of_another_log_starts_over(tmp_path: Path) -> None:
    data = log_bytes(5_000, 14)
    final = tmp_path / "log_1.bin"
    part, meta = part_paths(final)
    part.write_bytes(b"x" * 3_000)
    meta.write_text(json.dumps({"schema": "hexdob-logpart/1", "entry": {"id": 1, "size": 5_000, "time_utc": 1},
                                "ranges": [[0, 3_000]]}))
    res = await _download(FakeLogs({1: data}), final)
    assert res.ok and final.read_bytes() == data and res.resumed_bytes == 0
    assert any("another log" in n for n in res.notes)


def test_the_packet_decoder_reads_both_messages_and_restores_trailing_zeros() -> None:
    from hexdob_gcs.link.codec import MavCodec

    c = MavCodec(7, 1)
    raw = c.pack(c.mav.log_data_encode(3, 180, 5, [1, 2, 3, 0, 0] + [0] * 85))
    assert len(raw) < 100  # MAVLink 2 dropped the zeros
    assert decode_log_packet(raw, 7) == (120, (180, 3, 5), bytes([1, 2, 3, 0, 0]))
    assert decode_log_packet(raw, 8) is None
    raw = c.pack(c.mav.log_entry_encode(2, 4, 5, 1_700_000_000, 123_456))
    assert decode_log_packet(raw, 7) == (118, (1_700_000_000, 123_456, 2, 4, 5), b"")
    assert decode_log_packet(c.pack(c.mav.heartbeat_encode(6, 8, 0, 0, 4)), 7) is None


@pytest.mark.timeout(60)
def test_the_command_lists_fetches_resumes_and_exits_by_the_table(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                                                  monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr("hexdob_gcs.progress.PLAIN_EVERY_S", 0.0)  # quick: a line per 10 %, not none
    a, b = log_bytes(30_000, 21), log_bytes(120_000, 22)
    logs = FakeLogs({1: a, 2: b}, loss=0.05, seed=5, silent_after=60_000)
    with UdpVehicle(logs) as v:
        url = f"udpout:127.0.0.1:{v.port}"
        base = ["log", "download", "--connect", url, "--timeout", "10"]
        assert main([*base, "--list"]) == ExitCode.OK
        out = capsys.readouterr().out
        assert "2 log(s) on system 1 (px4)" in out and "30.00 kB" in out and "120.00 kB" in out
        # the latest (log 2) stalls after 60 kB: exit 1, the .part kept, no final file
        code = main([*base, "--out", str(tmp_path), "--idle", "0.3", "--retries", "2"])
        err = capsys.readouterr().err
        assert code == ExitCode.INCOMPLETE
        assert "run again to resume" in err and "of 120000 bytes" in err
        assert "% " in err and "left" in err  # plain progress lines (not a terminal)
        finals = [p for p in tmp_path.iterdir() if not p.name.endswith((".part", ".part.json"))]
        assert finals == []
        logs.silent_after = None
        assert main([*base, "--out", str(tmp_path), "--all"]) == ExitCode.OK
        out = capsys.readouterr().out
        names = sorted(p.name for p in tmp_path.iterdir())
        assert len(names) == 2 and all(n.endswith(".ulg") for n in names), names
        assert (tmp_path / names[0]).read_bytes() == a and (tmp_path / names[1]).read_bytes() == b
        assert "kB/s" in out
        assert main([*base, "--out", str(tmp_path), "--id", "2"]) == ExitCode.OK
        assert "already here" in capsys.readouterr().out
        assert main([*base, "--out", str(tmp_path), "--id", "9"]) == ExitCode.INCOMPLETE
        assert "no log 9 on the vehicle (it has 1, 2)" in capsys.readouterr().err


def test_no_vehicle_is_no_connection(capsys: pytest.CaptureFixture[str]) -> None:
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    code = main(["log", "download", "--connect", f"udpin:127.0.0.1:{port}", "--timeout", "0.5", "--list"])
    assert code == ExitCode.NO_CONNECTION
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no vehicle" in err and "Traceback" not in err


